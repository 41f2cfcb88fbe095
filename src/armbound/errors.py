"""Exceptions of armbound, in one hierarchy.

::

ArmboundError
├── InputError            bad input the user can fix; the command line exits 2
│   ├── ConfigError       a gains file, or a file it names, is wrong (ConfigErrors: several)
│   ├── MeshError         a mesh that is missing, outside the known roots, or unreadable
│   ├── NetworkFileError  a network.npz that cannot be read (also a ValueError)
│   ├── ViewerError       a run folder that cannot be shown, a server that cannot start
│   └── StarterError      a robot that init or inspect cannot use
└── RunError              a run that cannot go on; a run stops early and exits 1
    ├── StepFailure       the integrator cannot continue (also a RuntimeError)
    ├── LeftEnvelope      the plant left its envelope (also a RuntimeError)
    └── NonFiniteInput    a controller was given NaN or inf (also a ValueError)

KeyboardInterrupt
├── Terminated            SIGTERM or SIGHUP, handled as Ctrl-C
└── SweepInterrupted      a sweep stopped after its finished cases were written
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class ArmboundError(Exception):
    """Root of armbound's errors (see the module docstring)."""


class InputError(ArmboundError):
    """Bad input the user can fix: the command line prints it in one line and exits 2."""


class RunError(ArmboundError):
    """A run that cannot go on: it stops early, keeps what it computed, and exits 1."""


class ConfigError(InputError):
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


class ConfigErrors(InputError):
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

    def __enter__(self) -> Collector:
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
        """Record ``error``."""
        self.errors.append(error)

    def raise_any(self) -> None:
        """Raise the one error recorded, or a :class:`ConfigErrors` of several; nothing if none."""
        if len(self.errors) == 1:
            raise self.errors[0]
        if self.errors:
            raise ConfigErrors(self.errors)


class MeshError(InputError):
    """A mesh that is missing, outside the known roots, or cannot be decoded."""


class NetworkFileError(InputError, ValueError):
    """A network file that cannot be read or does not describe a network."""


class ViewerError(InputError):
    """A run folder that cannot be shown, or a server that cannot start."""


class StarterError(InputError):
    """A robot or URDF that init or inspect cannot use."""


class StepFailure(RunError, RuntimeError):
    """The integrator cannot continue (non-finite state, step size underflow).

    Attributes:
        index: the first non-finite entry of the new state ``[q, q', ...]``, when known.
    """

    def __init__(self, message: str, index: int | None = None):
        super().__init__(message)
        self.index = index


class LeftEnvelope(RunError, RuntimeError):
    """The plant left the configured envelope (position limits plus a margin, a velocity cap)."""


class NonFiniteInput(RunError, ValueError):
    """A controller was given a NaN or infinite input; no torque is returned."""


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, handled as Ctrl-C is (the run saves what it computed); ``signum``
    gives the exit status 128 + signum."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class SweepInterrupted(KeyboardInterrupt):
    """A sweep stopped by Ctrl-C, SIGTERM or SIGHUP after its finished cases were written."""

    def __init__(self, folder: Path, done: int, total: int):
        super().__init__(folder, done, total)
        self.folder, self.done, self.total = folder, done, total
