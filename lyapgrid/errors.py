"""Errors caused by user input: the CLI prints them as one line (no traceback)."""


class UserError(Exception):
    """Bad argument, file or data; the message says what was wrong and where."""
