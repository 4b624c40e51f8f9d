"""Errors that the command line reports as one clear line, without a traceback."""


class SetupError(RuntimeError):
    """A problem the user must fix: a bad flag or file, a router that cannot be reached."""
