"""Ctrl-C, SIGTERM and SIGHUP held while a simulation runs, and raised at its next step.

A Python signal handler runs between two bytecodes of the main thread, wherever they are. In a
run they are often inside numba's dispatcher, which reads a StructRef argument's
``_numba_type_`` property from C and clears any error it meets there: a ``KeyboardInterrupt``
raised at that moment vanishes, and the run goes on as if the signal had never come (seen as a
paced live run that ignored Ctrl-C). So while the integration loop runs, the handlers of these
signals only note the signal, and :func:`deferred_signals`'s ``check``, called after every step,
hands it to the handler that was installed before (which raises ``KeyboardInterrupt``, or
:class:`armbound.errors.Terminated`, as it would have). A second signal while one is held is
handed on at once: a run stuck in a long compile still stops on the second Ctrl-C.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType

#: The signals held while a run steps.
HELD = tuple(getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name))


@contextmanager
def deferred_signals() -> Iterator[Callable[[], None]]:
    """Hold :data:`HELD` for the ``with`` block, which calls the ``check`` it is given after
    every step: ``check()`` hands a held signal to its former handler (which may raise). Only
    the signals whose handler is a Python function are held (not an ignored or default one);
    outside the main thread nothing is held and ``check`` does nothing. On leaving the block the
    former handlers come back, and a signal still held is handed on then."""
    if threading.current_thread() is not threading.main_thread():
        yield _nothing
        return
    former: dict[int, Callable] = {}
    held: list[tuple[int, FrameType | None]] = []

    def restore() -> None:
        for signum, handler in former.items():
            signal.signal(signum, handler)
        former.clear()

    def check() -> None:  # the first held signal to its former handler, the handlers restored
        if held:
            signum, frame = held.pop(0)
            handler = former.get(signum)
            restore()
            if handler is not None:
                handler(signum, frame)

    def hold(signum: int, frame: FrameType | None) -> None:
        held.append((signum, frame))
        if len(held) > 1:  # a second one: at once
            check()

    for signum in HELD:
        handler = signal.getsignal(signum)
        if callable(handler):
            former[signum] = handler
            signal.signal(signum, hold)

    try:
        yield check
    finally:
        try:
            check()
        finally:
            restore()


def _nothing() -> None:
    return None
