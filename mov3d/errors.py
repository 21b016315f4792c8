"""Exceptions that mean "the user must change something" (shown as one line by the CLI)."""


class Mov3dError(Exception):
    """A user-facing error: bad option, missing root, bad recipe key. The CLI prints it as one line."""


class ConfigError(Mov3dError):
    """A recipe or an override is wrong (unknown key, wrong type, missing required value)."""


class InputError(Exception):
    """One input file is bad. Caught per item and recorded as a failures row; never stops a run.

    ``error_type`` is a short stable category (``parse_error``, ``unsupported``, ``empty``, ...) that the
    failures manifest and the end-of-run summary group by.
    """

    def __init__(self, error_type: str, message: str):
        super().__init__(message)
        self.error_type = error_type
        self.message = message
