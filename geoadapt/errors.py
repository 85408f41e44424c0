"""Errors that the command line reports as one line and exit code 2 (usage and spec errors)."""


class UsageError(Exception):
    """Bad input from the user: a wrong argument, a malformed spec, a missing or corrupt file.

    The message names the argument, field or file; the CLI prints it on one line and exits with 2.
    """
