"""The one exception type the CLI turns into a one-line message and a non-zero exit."""


class ActionbindError(Exception):
    """A user-facing error: bad input, a mismatched config, a missing file or extra.

    The message must name the problem (the file, the field, the expected value); the CLI prints it
    alone, without a traceback.
    """
