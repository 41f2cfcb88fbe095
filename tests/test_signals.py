"""Signals while a run steps (armbound.sim.signals): held, then raised at the next step.

numba's dispatcher reads a StructRef argument's ``_numba_type_`` from C and clears any error it
meets there, so a ``KeyboardInterrupt`` raised by a handler at that moment was lost and the run
went on (a paced live run that ignored Ctrl-C). These tests raise the signal at known places."""

from __future__ import annotations

import signal

import numba
import numpy as np
import pytest
from conftest import PAPER, with_engine
from numba.core import types as numba_types
from numba.experimental import structref

from armbound.errors import Terminated
from armbound.io.build import load
from armbound.sim.signals import deferred_signals
from armbound.sim.simulation import simulate


def test_a_signal_in_the_block_waits_for_check_and_then_raises():
    before = signal.getsignal(signal.SIGINT)
    reached = []
    with pytest.raises(KeyboardInterrupt), deferred_signals() as check:
        signal.raise_signal(signal.SIGINT)
        reached.append("after the signal")  # held: the block goes on
        check()
        reached.append("after check")
    assert reached == ["after the signal"]
    assert signal.getsignal(signal.SIGINT) is before


def test_without_a_signal_check_does_nothing_and_the_handlers_come_back():
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with deferred_signals() as check:
        assert signal.getsignal(signal.SIGINT) is not before[signal.SIGINT]
        for _ in range(3):
            check()
    assert {s: signal.getsignal(s) for s in before} == before


def test_a_second_signal_is_raised_at_once():
    reached = []
    with pytest.raises(KeyboardInterrupt), deferred_signals():
        signal.raise_signal(signal.SIGINT)
        reached.append(1)
        signal.raise_signal(signal.SIGINT)
        reached.append(2)
    assert reached == [1]


def test_a_signal_held_at_the_end_of_the_block_is_raised_on_leaving_it():
    reached = []
    with pytest.raises(KeyboardInterrupt), deferred_signals():
        signal.raise_signal(signal.SIGINT)
        reached.append(1)
    assert reached == [1]


def test_sigterm_goes_to_its_former_handler():
    def terminate(signum, frame):
        raise Terminated(signum)

    before = signal.signal(signal.SIGTERM, terminate)
    try:
        with pytest.raises(Terminated) as caught, deferred_signals() as check:
            signal.raise_signal(signal.SIGTERM)
            check()
        assert caught.value.args[0] == signal.SIGTERM
        assert signal.getsignal(signal.SIGTERM) is terminate
    finally:
        signal.signal(signal.SIGTERM, before)


def test_an_ignored_signal_stays_ignored():
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with deferred_signals() as check:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            signal.raise_signal(signal.SIGINT)
            check()
    finally:
        signal.signal(signal.SIGINT, before)


@pytest.mark.parametrize("engine", ["implicit", "fast"])
def test_ctrl_c_in_a_run_stops_it_at_the_next_step_with_the_samples_so_far(engine):
    """SIGINT raised from inside the run (the progress callback at t >= 0.5 s): the run ends
    "interrupted" within a step or two of it, keeps its samples up to there, and restores the
    handler."""
    setup = with_engine(load(PAPER["B"]), engine)
    before = signal.getsignal(signal.SIGINT)
    sent = []

    def progress(t):
        if t >= 0.5 and not sent:
            sent.append(t)
            signal.raise_signal(signal.SIGINT)

    result = simulate(setup, duration=5.0, progress=progress)
    assert result.message == "interrupted" and not result.complete
    t = result.trajectory.t
    assert sent and 0.5 - setup.simulation.output_dt <= t[-1] <= sent[0] + 0.05, (sent, t[-1])
    assert np.isfinite(result.trajectory.q).all()
    assert signal.getsignal(signal.SIGINT) is before


@structref.register
class _BoxType(numba_types.StructRef):
    pass


class _Box(structref.StructRefProxy):
    """A StructRef whose ``_numba_type_`` (read by numba's dispatcher from C) raises SIGINT once
    when armed: the signal then comes where the run's own kernels receive it."""

    armed = False

    @property
    def _numba_type_(self):
        if _Box.armed:
            _Box.armed = False
            signal.raise_signal(signal.SIGINT)
        return super()._numba_type_


structref.define_proxy(_Box, _BoxType, ["x"])


@numba.njit(cache=False)
def _first(box):
    return box.x[0]


def test_numba_loses_a_keyboardinterrupt_raised_while_it_reads_a_structref():
    """The cause, kept as a test: if numba stops clearing the error, the hold may go."""
    box = _Box(np.zeros(1))
    _first(box)
    _Box.armed = True
    assert _first(box) == 0.0  # returns normally: the KeyboardInterrupt is gone


def test_ctrl_c_while_a_kernel_reads_its_structref_still_stops_the_run():
    """SIGINT raised inside numba's read of a StructRef during the run: the run stops there
    (before the hold, it ran to its end)."""
    box = _Box(np.zeros(1))
    _first(box)
    sent = []

    def progress(t):
        if t >= 0.5 and not sent:
            sent.append(t)
            _Box.armed = True
        _first(box)

    result = simulate(load(PAPER["B"]), duration=3.0, progress=progress)
    assert sent and result.message == "interrupted" and not result.complete
    assert result.trajectory.t[-1] <= sent[0] + 0.05
