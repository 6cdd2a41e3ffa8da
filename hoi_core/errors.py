"""Errors that reach the user as one clear line (what was wrong, in which file or argument)."""


class HoiError(Exception):
    """A user-facing error: bad input, a missing file, a broken dependency.

    The CLI prints ``error: <message>`` and exits with status 2; no traceback.
    """


class InputError(HoiError, ValueError):
    """Bad input data or argument (names the file or argument at fault)."""
