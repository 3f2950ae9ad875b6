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
