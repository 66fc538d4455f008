"""Errors a user can act on.

Every problem with user input (a scenario, a config, a drive, a dataset, a parameter)
is raised as :class:`UserError` with one line naming the file, the field and the
reason. The ``rvd`` command prints that line without a traceback and exits with
``exit_code`` (2 for bad input, as argparse does).
"""

from __future__ import annotations


class UserError(Exception):
    """A problem the user can fix; its message is one line: ``FILE: FIELD: REASON``."""

    exit_code = 2

    def __init__(self, message: str) -> None:
        super().__init__(message.replace("\n", " "))


class ConfigError(UserError, ValueError):
    """A configuration or scenario file that does not validate."""

    def __init__(self, file: str, key: str, reason: str) -> None:
        self.file = file
        self.key = key
        self.reason = reason
        super().__init__(f"{file}: {key}: {reason}")


class DataError(UserError):
    """A drive, dataset or run on disk that is missing, incomplete or corrupt."""

    exit_code = 1
