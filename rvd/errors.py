"""Errors a user can act on.

Every problem with user input (a scenario, a config, a drive, a dataset, a parameter)
is raised as :class:`UserError` with one line naming the file, the field and the
reason. The ``rvd`` command prints that line without a traceback and exits with
``exit_code`` (2 for bad input, as argparse does; 1 for a drive, dataset or run on disk that is
broken, an output that cannot be written (:class:`OutputError`) and a folder another rvd process
is writing (:class:`LockedError`, :mod:`rvd.locks`)).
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


class OutputError(UserError):
    """An output that cannot be written (missing parent, read-only, no space, no permission, a file in the way).

    One line ``PATH: REASON`` naming the path rvd tried to write and what the system said.
    """

    exit_code = 1

    def __init__(self, path: object, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")

    @classmethod
    def from_os(cls, exc: OSError, path: object = None, what: str = "cannot be written") -> OutputError:
        """The error for ``exc`` raised while writing ``path`` (default: the file the OS error names)."""
        where = exc.filename if path is None and exc.filename is not None else path
        return cls(where if where is not None else "?", f"{what}: {exc.strerror or exc}")


class LockedError(UserError):
    """A folder another rvd process is writing (its lock is held); one line naming that process."""

    exit_code = 1
