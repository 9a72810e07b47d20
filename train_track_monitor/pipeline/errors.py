"""Errors the drivers raise for the command line to report."""


class UsageError(Exception):
    """Bad input from the user: reported in one line, exit code 2."""
