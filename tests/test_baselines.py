"""The baselines with the nominal model (computed torque, PD plus gravity): their laws against
Pinocchio's RNEA, their clamp into the bounds, their gain rule against the bounded law's
linearisation, the gains-file keys, and a compare whose plant mismatch puts the learning
controller ahead of the model-based one (model_gap < 1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import tomllib
from conftest import EXAMPLES

from armbound.control import StateFeedbackNN
from armbound.control.baselines import ComputedTorqueController, PDGravityController, baseline_gains
from armbound.control.rbf import RBFNetwork
from armbound.errors import ConfigError
from armbound.io.build import build, make_baseline
from armbound.io.config import validate_scenario
from armbound.io.results import compute_metrics
from armbound.sim.simulation import simulate
from armbound.studies import compare

DP = (EXAMPLES.parent / "urdf" / "double_pendulum.urdf").resolve()


def _raw(kind: str, **controller) -> dict:
    raw = tomllib.loads((EXAMPLES / "double_pendulum.toml").read_text())
    raw["robot"]["urdf"] = str(DP)
    raw["controller"] = {**raw["controller"], "kind": kind, **controller}
    if kind in ("computed_torque", "pd_gravity", "model_based"):
        del raw["network"]
    return raw


def _setup(raw: dict, tmp_path: Path):
    path = tmp_path / "dp.toml"
    return build(validate_scenario(raw, path), path, meshes_required=False)


def test_laws_against_rnea_and_the_clamp(tmp_path):
    """Within the bounds: computed torque is RNEA(q, q', q_d'' - Kd e' - Kp e) and PD plus
    gravity is G - Kp e - Kd e' (1e-10 N m); far off the reference each joint's torque is its
    bound exactly, and for any state it lies within the bounds."""
    ct = _setup(_raw("computed_torque", Kp=[40.0, 60.0], Kd=[12.0, 15.0]), tmp_path)
    pd = _setup(_raw("pd_gravity", Kp=[30.0, 20.0], Kd=[8.0, 5.0]), tmp_path)
    assert isinstance(ct.controller, ComputedTorqueController) and isinstance(pd.controller, PDGravityController)
    model = pin.buildModelFromUrdf(str(DP))
    data = model.createData()
    lo, hi = ct.controller.torque_lower, ct.controller.torque_upper
    rng = np.random.default_rng(2)
    for _ in range(20):
        t = float(rng.uniform(0, 10))
        ref = ct.controller.reference(t)
        q, dq = ref.q + rng.normal(scale=0.01, size=2), ref.dq + rng.normal(scale=0.01, size=2)
        e, de = q - ref.q, dq - ref.dq
        want = pin.rnea(model, data, q, dq, ref.ddq - np.array([12.0, 15.0]) * de - np.array([40.0, 60.0]) * e)
        assert np.all((want > lo) & (want < hi))  # a state where the clamp is idle
        np.testing.assert_allclose(ct.controller.evaluate(t, q, dq, np.zeros(0)).tau, want, atol=1e-10)
        g = pin.computeGeneralizedGravity(model, data, q)
        want = g - np.array([30.0, 20.0]) * e - np.array([8.0, 5.0]) * de
        np.testing.assert_allclose(pd.controller.evaluate(t, q, dq, np.zeros(0)).tau, want, atol=1e-10)
    for c in (ct.controller, pd.controller):
        far = c.evaluate(0.0, np.array([-3.0, 3.0]), np.array([-20.0, 20.0]), np.zeros(0)).tau
        np.testing.assert_array_equal(far, [c.torque_upper[0], c.torque_lower[1]])
        for _ in range(200):
            q, dq = rng.uniform(-3, 3, 2), rng.normal(scale=20.0, size=2)
            tau = c.evaluate(float(rng.uniform(0, 10)), q, dq, np.zeros(0)).tau
            assert np.all(tau >= c.torque_lower) and np.all(tau <= c.torque_upper)


def test_the_rule_gives_the_bounded_laws_linear_feedback(tmp_path):
    """Left out, PD plus gravity's Kp and Kd are the bounded law's feedback about the reference
    (central differences of -tanh z1 - K1 tanh z2, to 1e-6), and computed torque's are those per
    unit inertia m = sqrt(min M_ii max M_ii) along the reference."""
    s = _setup(_raw("state_feedback", K=[4.0, 6.0], K1=[10.0, 12.0]), tmp_path)
    c = s.controller
    n = c.n
    off = StateFeedbackNN(c.gains, c.reference, network=RBFNetwork(np.zeros((1, 4 * n)), np.ones(1), np.zeros(n), 0.0))
    t = 1.3
    ref = c.reference(t)
    kp, kd = np.empty(n), np.empty(n)
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1e-6
        tq = (
            off.evaluate(t, ref.q + e, ref.dq, off.initial_state()).tau
            - off.evaluate(t, ref.q - e, ref.dq, off.initial_state()).tau
        )
        tv = (
            off.evaluate(t, ref.q, ref.dq + e, off.initial_state()).tau
            - off.evaluate(t, ref.q, ref.dq - e, off.initial_state()).tau
        )
        kp[j], kd[j] = -tq[j] / 2e-6, -tv[j] / 2e-6
    pd = compare.variant(s, "pd_gravity")
    ct = compare.variant(s, "computed_torque")
    assert pd is not None and ct is not None
    np.testing.assert_allclose(pd.controller.Kp, kp, rtol=1e-6)
    np.testing.assert_allclose(pd.controller.Kd, kd, rtol=1e-6)
    diag = np.array([np.diag(s.plant.mass_matrix(c.reference(tk).q)) for tk in np.linspace(0, 4 * np.pi, 2000)])
    m = np.sqrt(diag.min(axis=0) * diag.max(axis=0))
    np.testing.assert_allclose(ct.controller.Kp * m, kp, rtol=1e-3)
    np.testing.assert_allclose(ct.controller.Kd * m, kd, rtol=1e-3)
    assert baseline_gains("pd_gravity", [4.0], [10.0], None)[0][0] == pytest.approx(21.0)


def test_gains_file_keys(tmp_path):
    with pytest.raises(ConfigError, match=r"controller.Kp = \[1.0, 1.0\]: is a gain of controller.kind"):
        _setup(_raw("state_feedback", Kp=[1.0, 1.0]), tmp_path)
    raw = _raw("pd_gravity")
    raw["network"] = {}
    with pytest.raises(ConfigError, match="network: is not used by controller.kind = 'pd_gravity'"):
        _setup(raw, tmp_path)
    with pytest.raises(ConfigError, match=r"controller.Kd = \[1.0\]: has 1 entries, the robot has 2 joints"):
        _setup(_raw("computed_torque", Kd=[1.0]), tmp_path)
    s = _setup(_raw("computed_torque", Kp=[5.0, 6.0]), tmp_path)  # Kd by the rule
    rule = make_baseline("computed_torque", s.controller.gains, s.controller.reference, s.plant, 120.0)
    np.testing.assert_array_equal(s.controller.Kp, [5.0, 6.0])
    np.testing.assert_allclose(s.controller.Kd, rule.Kd)


def test_a_plant_mismatch_puts_the_learning_controller_ahead_of_the_model(tmp_path):
    """The double pendulum with a fast reference, a 2 kg payload and Coulomb friction the models
    do not know: after 20 s the learning controller tracks better than the model-based controller
    with the nominal model (model_gap < 1), and better than computed torque; without the
    mismatch the exact model is far ahead (model_gap > 1)."""
    raw = _raw("state_feedback")
    raw.pop("initial")
    raw["reference"].update(omega=[2.0, 3.0])
    raw["network"] = {"learning_rate": 5.0}
    raw["simulation"].update(duration=20.0, engine="fast")
    exact = _setup(raw, tmp_path)
    raw["plant"] = {"payload": {"mass": 2.0}, "friction": {"viscous": 0.2, "coulomb": 2.0}}
    wrong = _setup(raw, tmp_path)
    gaps = {}
    for label, s in (("exact", exact), ("mismatch", wrong)):
        names = ("nn", "model_based", "computed_torque") if label == "mismatch" else ("nn", "model_based")
        metrics = {}
        for v in names:
            sv = compare.variant(s, v)
            assert sv is not None
            r = simulate(sv)
            assert r.complete, r.message
            metrics[v] = compute_metrics(sv, r)
        gaps[label] = compare.summarize(metrics)
    assert gaps["mismatch"]["model_gap"] < 1.0, gaps["mismatch"]["model_gap"]
    assert gaps["mismatch"]["baselines"]["computed_torque"]["nn_over_baseline"] < 1.0
    assert gaps["exact"]["model_gap"] > 1.0, gaps["exact"]["model_gap"]
