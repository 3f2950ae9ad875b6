"""The one exception type the CLI turns into a one-line message and a non-zero exit."""


class ActionbindError(Exception):
    """A user-facing error: bad input, a mismatched config, a missing file or extra.

    The message must name the problem (the file, the field, the expected value); the CLI prints it
    alone, without a traceback.
    """


class UsageError(ActionbindError):
    """The command line itself is wrong (a missing argument, an unknown verb): exit status 2, as argparse."""


class ActionbindWarning(UserWarning):
    """Input that works but is probably a mistake (training on an evaluation split): the CLI prints it as one
    ``actionbind VERB: warning: ...`` line and goes on."""


def suggest(name: str, known) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``known`` to a mistyped ``name``, or ``""``."""
    import difflib

    close = difflib.get_close_matches(str(name), list(known), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


_BOX = "│╭╮╰╯┃┏┓┗┛"


def flags_or_usage_error(parse, prog: str):
    """``parse()`` (a ``tyro.cli`` call) with tyro's boxed parse error turned into one :class:`UsageError` line:
    the box's first paragraph, tyro's "perhaps you meant" flags, and where the full help is. Help output (exit
    0) and anything else tyro prints pass through unchanged."""
    import contextlib
    import io
    import sys

    buffer, failed = io.StringIO(), False
    try:
        with contextlib.redirect_stderr(buffer):
            return parse()
    except SystemExit as e:
        failed = e.code not in (0, None)
        if failed:
            raise UsageError(_box_line(buffer.getvalue(), prog)) from None
        raise
    finally:
        if not failed:
            sys.stderr.write(buffer.getvalue())


def parse_flags(cls: type, default, args: list[str], prog: str, description: str = ""):
    """``cls`` from the command-line flags ``args`` over ``default`` (``tyro.cli``), parse errors as one
    :class:`UsageError` line (:func:`flags_or_usage_error`). Nested configs are plain ``--model.<field>`` flags, never
    subcommands: the preset already chose the model kind."""
    import tyro

    return flags_or_usage_error(lambda: tyro.cli(cls, default=default, args=args, prog=prog, description=description,
                                                 config=(tyro.conf.AvoidSubcommands,)), prog)


def _box_line(box: str, prog: str) -> str:
    """tyro's error box (paragraphs split by rules) as one line. Where the terminal takes no box-drawing
    characters (pytest's capture, some locales), tyro draws the box in ASCII: its title is then the first
    paragraph, above a rule of hyphens."""
    sections, current, framed = [], [], False
    for raw in box.splitlines():
        line = raw.strip()
        if line.startswith(("╭", "┏", "╰", "┗")):          # the box's top (its title) and bottom
            framed = True
            continue
        text = line.strip(_BOX).strip()
        if not text or set(text) <= set("─━-"):             # a rule between paragraphs
            if current:
                sections.append(current)
            current = []
            continue
        current.append(text)
    if current:
        sections.append(current)
    if not framed and len(sections) > 1:
        sections = sections[1:]                             # the ASCII box's title
    sections = [s for s in sections if not s[0].startswith("For full helptext")]
    first = " ".join(sections[0]) if sections else (box.strip().splitlines() or ["bad arguments"])[-1]
    hint = ""
    for s in sections[1:]:
        if s[0].lower().startswith("perhaps you meant"):
            flags = [t.split()[0] for t in s[1:] if t.startswith("-")]
            hint = f"; did you mean {', '.join(flags[:3])}?" if flags else ""
    return f"{first}{hint} (see `{prog} --help`)"
