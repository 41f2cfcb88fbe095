"""Delay compensation in sampled mode: the controller evaluates its reference at the time its
measurement was taken (docs/method.md, "Delay")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
DELAY = 2  # [periods] of 1 ms
AMPLITUDE, OMEGA = np.array([0.5, 0.6]), np.array([1.0, 1.5])


def _rms(compensate: bool) -> np.ndarray:
    """Per joint RMS z1 [rad] over [2, 4] s: the double pendulum without gravity under the
    model-based law (its exact model, so nothing is left to learn) at 1 kHz with a 2 ms
    measurement delay."""
    from armbound.io.build import build
    from armbound.io.config import validate_scenario
    from armbound.sim.simulation import simulate

    path = ROOT / "examples" / "double_pendulum.toml"
    raw = tomllib.loads(path.read_text())
    raw["controller"] = {"kind": "model_based", "K": [10.0, 10.0], "K1": [10.0, 10.0]}
    del raw["network"]
    raw["initial"]["q"] = [0.8, -0.4 + 0.6 * np.sin(0.5)]  # on the reference: no transient
    raw["initial"]["dq"] = (AMPLITUDE * OMEGA * np.cos([0.0, 0.5])).tolist()
    raw["simulation"] = {
        "mode": "sampled",
        "control_rate": 1000.0,
        "delay_samples": DELAY,
        "delay_compensation": compensate,
        "duration": 4.0,
        "output_dt": 1e-3,
    }
    setup = build(validate_scenario(raw, path), path, meshes_required=False)
    # no gravity: the model's torque along the reference then changes slowly, and a torque a few
    # ms late is not what is measured
    setup.plant.model.gravity.linear[:] = 0.0
    r = simulate(setup)
    assert r.complete
    tr = r.trajectory
    late = tr.t >= 2.0
    return np.sqrt(np.mean(tr.z1[late] ** 2, axis=0))


def test_a_late_measurement_against_the_present_reference_lags_by_qd_dot_times_the_delay():
    """Without compensation the error is the lag q_d' x delay: RMS A omega delay / sqrt 2 per
    joint, to 30 % (the loop's own response to the lag adds to it)."""
    lag = AMPLITUDE * OMEGA * DELAY * 1e-3 / np.sqrt(2.0)
    np.testing.assert_allclose(_rms(False), lag, rtol=0.3)


def test_the_reference_at_the_measurement_time_removes_the_lag():
    """With compensation the same loop tracks at least 20x better than the lag."""
    lag = AMPLITUDE * OMEGA * DELAY * 1e-3 / np.sqrt(2.0)
    assert np.all(_rms(True) < 0.05 * lag)


def test_delay_compensation_is_a_sampled_mode_key(tmp_path):
    from armbound.errors import ConfigError
    from armbound.io.config import validate_scenario

    path = ROOT / "examples" / "double_pendulum.toml"
    raw = tomllib.loads(path.read_text())
    raw["simulation"]["delay_compensation"] = False
    with pytest.raises(ConfigError, match="delay_compensation"):
        validate_scenario(raw, path)
