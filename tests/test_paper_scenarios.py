"""The paper's Section IV reproduced: full 20 s runs of IV-A, IV-B and IV-C, and convergence."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import PAPER

from armbound.io.build import load
from armbound.io.results import compute_metrics
from armbound.sim.simulation import simulate

# Upper limits on max |z1| over [10, 20] s ([rad] or [m]); measured values in docs/results.md.
MAX_Z1 = {"A": 1e-2, "B": 1e-2, "C": 0.1}


@pytest.fixture(scope="module", params=["A", "B", "C"])
def paper_run(request):
    setup = load(PAPER[request.param])
    result = simulate(setup)
    return request.param, setup, result, compute_metrics(setup, result)


@pytest.mark.slow
def test_runs_to_the_end(paper_run):
    _, setup, result, metrics = paper_run
    assert result.complete, result.message
    assert result.trajectory.t[-1] == pytest.approx(20.0)
    assert metrics["window_s"] == [10.0, 20.0]


@pytest.mark.slow
def test_bounds_58_60_hold_over_the_whole_run(paper_run):
    """Every sampled torque is inside (58)-(60): [-13, 12], [-12, 13], [-13, 13]."""
    _, _, result, metrics = paper_run
    mu = result.trajectory.mu
    assert np.all(mu >= np.array([-13.0, -12.0, -13.0]))
    assert np.all(mu <= np.array([12.0, 13.0, 13.0]))
    assert metrics["within_bounds"]


@pytest.mark.slow
def test_tracking_error_second_half(paper_run):
    """max |z1| over [10, 20] s below 1e-2 in IV-A and IV-B, below 0.1 in IV-C."""
    key, _, _, metrics = paper_run
    worst = max(j["max_abs_z1"] for j in metrics["joints"])
    assert worst < MAX_Z1[key], metrics["joints"]


@pytest.mark.slow
def test_model_based_tracks_better_than_learning():
    """The with-model reference (IV-A) tracks joints 1 and 2 at least 10x better than the
    paper's learning controller (IV-B) over [10, 12] s (measured: RMS z1 of 3.8e-6 and 1.5e-5 rad
    against 7.3e-4 and 8.6e-4 rad)."""
    rms = {}
    for key in ("A", "B"):
        setup = load(PAPER[key])
        m = compute_metrics(setup, simulate(setup, duration=12.0), window=(10.0, 12.0))
        rms[key] = [j["rms_z1"] for j in m["joints"]]
    for i in (0, 1):
        assert rms["A"][i] * 10 < rms["B"][i], rms


def _tightened(setup, factor=100.0):
    sim = setup.simulation
    setup.simulation = sim.model_copy(update={"rtol": sim.rtol / factor, "atol": sim.atol / factor})
    return setup


@pytest.mark.slow
@pytest.mark.parametrize("key,duration", [("A", 20.0), ("B", 20.0)])
def test_converged_under_tighter_tolerance(key, duration):
    """Tolerances 100x tighter change q by less than 1e-5 over the whole run."""
    base = simulate(load(PAPER[key]), duration=duration)
    tight = simulate(_tightened(load(PAPER[key])), duration=duration)
    assert base.complete and tight.complete
    np.testing.assert_array_equal(base.trajectory.t, tight.trajectory.t)
    diff = np.abs(base.trajectory.q - tight.trajectory.q).max()
    assert diff < 1e-5, diff


@pytest.mark.slow
def test_output_feedback_converged_away_from_q3_crossings():
    """IV-C over [0, 4] s: 100x tighter tolerances change q by less than 1e-5 wherever
    |q3| >= 0.2 m. While |q3| < 0.2 m (M22 < 1.3e-2 kg m^2 against the observer's lag) joint 2
    oscillates with sensitive dependence on initial conditions: there a 1e-9 rad change of
    q2(0) moves q2 by ~0.1 rad, whatever the tolerance (docs/method.md, "Deviations from the paper"); the loop contracts
    again afterwards, which this test checks on the samples after the crossing at t = pi."""
    base = simulate(load(PAPER["C"]), duration=4.0)
    tight = simulate(_tightened(load(PAPER["C"])), duration=4.0)
    assert base.complete and tight.complete
    qb, qt, t = base.trajectory.q, tight.trajectory.q, base.trajectory.t
    away = (np.abs(qb[:, 2]) >= 0.2) & (np.abs(qt[:, 2]) >= 0.2)
    assert np.any(away & (t > 3.5)), "the run must cover the samples after the crossing"
    diff = np.abs(qb - qt)[away].max()
    assert diff < 1e-5, diff
