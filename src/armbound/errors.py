"""Exceptions of armbound. Everything the user can fix derives from :class:`ArmboundError`."""

from __future__ import annotations

from pathlib import Path
from typing import Any


class ArmboundError(Exception):
    """Root of the errors that the command line reports in one line with exit status 2."""


class ConfigError(ArmboundError):
    """A gains file (or a file it names) is wrong.

    Attributes:
        path: the file.
        key: dotted key inside it (``controller.K[1]``), or ``None`` for the whole file.
        value: the offending value, when there is one.
        reason: what is wrong and, where possible, what is valid.
    """

    _MISSING = object()

    def __init__(self, path: str | Path, key: str | None, reason: str, value: Any = _MISSING):
        self.path = str(path)
        self.key = key
        self.value = value
        self.reason = reason
        where = self.path if key is None else f"{self.path}: {key}"
        if value is not ConfigError._MISSING:
            where += f" = {_short(value)}"
        super().__init__(f"{where}: {reason}")

    def __reduce__(self):
        """Picklable, so that a worker process can send it back (parallel runs, sweeps)."""
        args = (self.path, self.key, self.reason)
        return (ConfigError, args if self.value is ConfigError._MISSING else (*args, self.value))


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class ConfigErrors(ArmboundError):
    """Several errors of one gains file, found in one pass; printed one per line.

    Attributes:
        errors: the :class:`ConfigError` s, in the file's order of checks.
    """

    def __init__(self, errors: list[ConfigError]):
        self.errors = list(errors)
        super().__init__("\n".join(str(e) for e in self.errors))

    def __reduce__(self):
        return (ConfigErrors, (self.errors,))


class Collector:
    """Gathers the :class:`ConfigError` s of independent checks, so that one pass reports them all.

    ``with collector:`` around a check records its error and goes on; :meth:`raise_any` raises
    one :class:`ConfigError` or a :class:`ConfigErrors`.
    """

    def __init__(self) -> None:
        self.errors: list[ConfigError] = []

    def __enter__(self) -> "Collector":
        return self

    def __exit__(self, kind, exc, tb) -> bool:
        if isinstance(exc, ConfigErrors):
            self.errors.extend(exc.errors)
            return True
        if isinstance(exc, ConfigError):
            self.errors.append(exc)
            return True
        return False

    def add(self, error: ConfigError) -> None:
        self.errors.append(error)

    def raise_any(self) -> None:
        if len(self.errors) == 1:
            raise self.errors[0]
        if self.errors:
            raise ConfigErrors(self.errors)
