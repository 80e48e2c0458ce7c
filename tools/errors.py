"""Errors that are the user's to fix: reported as one line, never a traceback."""


class UserError(Exception):
    """A mistake in the user's input (file, parameter, bus); ``exit_code`` is returned by the CLI."""

    exit_code = 2

    def __init__(self, message, exit_code=None):
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code
