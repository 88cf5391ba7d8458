"""Errors the shell reports to the user as one line."""


class UsageError(Exception):
    """Bad input from the user (a file, an option): printed as one line, exit code 2."""
