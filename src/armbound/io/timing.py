"""The wall time of a command, phase by phase: what ``armbound run`` reports in its summary and
in ``metrics.json`` (``timings_s``), and the line on stderr that says what it is doing."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

#: The phases of a run, in order: everything before the integration (imports, reading the
#: files, building the model and the network, loading the compiled kernels), the integration,
#: the figures, the replay (motion.html) and the other files (time series, network, metrics).
PHASES = ("load", "simulate", "figures", "replay", "write")

#: perf_counter [s] when this module was first imported, the fallback start of the process.
_IMPORTED = time.perf_counter()


def process_age() -> float:
    """Seconds since this process started [s]: from the kernel's start time (Linux, 10 ms
    resolution), else since armbound's timing module was imported."""
    try:
        with open("/proc/self/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime", encoding="ascii") as f:
            uptime = float(f.read().split()[0])
        age = uptime - int(fields[19]) / os.sysconf("SC_CLK_TCK")
        if 0.0 <= age < 1e7:
            return age
    except (OSError, ValueError, IndexError, AttributeError):
        pass
    return time.perf_counter() - _IMPORTED


class Phases:
    """Wall time [s] per phase of one command, counted from the process's start.

    ``announce(text)``, when given, is called as each announced phase begins (the CLI prints
    ``text`` on stderr); :meth:`as_dict` gives the times, ``load`` being the time from the
    start to the first phase timed. ``from_process_start``: count from the process's start
    (a command), else from now (a task in a worker process that runs several)."""

    def __init__(self, announce: Callable[[str], None] | None = None, from_process_start: bool = True) -> None:
        self.announce = announce
        self._start = time.perf_counter() - (process_age() if from_process_start else 0.0)
        self.times: dict[str, float] = {}
        self._first: float | None = None

    @contextmanager
    def __call__(self, name: str, what: str | None = None) -> Iterator[None]:
        """Time the ``with`` block as phase ``name`` (added to it if it ran before);
        ``what``: the line announced as it starts (none: not announced)."""
        if self.announce is not None and what:
            self.announce(what)
        t = time.perf_counter()
        if self._first is None:
            self._first = t
        try:
            yield
        finally:
            self.times[name] = self.times.get(name, 0.0) + time.perf_counter() - t

    def total(self) -> float:
        """Seconds since the process started [s]."""
        return time.perf_counter() - self._start

    def as_dict(self) -> dict[str, float]:
        """``{"total": ..., "load": ..., and each phase timed}`` [s], rounded to 1 ms."""
        out = {"total": self.total()}
        if self._first is not None:
            out["load"] = self._first - self._start
        out.update(self.times)
        return {k: round(v, 3) for k, v in out.items()}


def stderr_line(text: str) -> None:
    """Print ``armbound: TEXT`` on stderr at once."""
    print(f"armbound: {text}", file=sys.stderr, flush=True)


def line(timings: dict[str, float]) -> str:
    """One line of the summary: the total, then each phase [s]."""
    parts = [f"{k} {timings[k]:.2f} s" for k in PHASES if k in timings]
    return f"time {timings['total']:.2f} s in all: " + ", ".join(parts)
