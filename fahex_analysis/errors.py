"""The project's exception hierarchy.

Every error a user can cause (a bad log, a bad option, a missing signal) is a ``FahexError``;
the CLI turns it into one line and exit code 2. Anything else is a bug and keeps its traceback.
Each class also subclasses the matching builtin so callers can catch either.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path


class FahexError(Exception):
    """Root of all errors raised on purpose by fahex-analysis."""


class ConfigError(FahexError, ValueError):
    """A configuration file or parameter is invalid."""


class RunIdentityError(ConfigError):
    """A run identity (metadata, file name, manifest) breaks the grammar of ``identity``."""


class LogFormatError(FahexError, ValueError):
    """A file is not a readable flight log (wrong format, corrupt, empty)."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class MissingSignalError(FahexError, KeyError):
    """A required signal is absent from a log."""

    def __init__(
        self, path: Path | str, signal: str, available: Iterable[str], *, cause: str = ""
    ) -> None:
        self.path = Path(path)
        self.signal = signal
        self.available = sorted(available)
        self.cause = cause  # e.g. "2 corrupt chunks skipped": the data it may have been in
        listing = ", ".join(self.available) if self.available else "none"
        lost = f", probably in data lost from a damaged log ({cause})" if cause else ""
        super().__init__(
            f"{self.path}: required signal '{signal}' not found{lost}; topics present: {listing}"
        )

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0])


class OutputError(FahexError, OSError):
    """An output cannot be written: a file where a folder belongs, read-only, disk full, locked."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")

    def __str__(self) -> str:  # OSError would otherwise format errno/strerror
        return str(self.args[0])

    def __reduce__(self) -> tuple[type[OutputError], tuple[Path, str]]:  # for worker processes
        return (type(self), (self.path, self.problem))


class EmptyWindowError(FahexError, ValueError):
    """A metric window holds too few samples to give a number."""


class CheckError(FahexError, RuntimeError):
    """A reproducibility check cannot be carried out (e.g. different input logs)."""
