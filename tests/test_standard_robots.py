"""The shipped UR5, Panda and double-pendulum scenarios, and the network layouts that scale."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import EXAMPLES, run_cli

from armbound.io.build import load
from armbound.io.results import compute_metrics
from armbound.sim.simulation import simulate

SHIPPED = {
    "ur5": [
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ],
    "panda": [f"panda_joint{i}" for i in range(1, 8)],
    "double_pendulum": ["joint_1", "joint_2"],
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_scenario_meets_its_targets(name):
    """The whole run (120 s of learning): max |z1| over the last 20 s below 0.01 rad (measured
    1.6e-5 on the UR5 and 1.6e-4 on the Panda with the default design, tracking; 5.8e-3 on the
    double pendulum, which states the learning design), every torque inside
    the URDF effort limits, which are also the guaranteed bounds; the default layout."""
    setup = load(EXAMPLES / f"{name}.toml")
    assert setup.plant.joint_names == SHIPPED[name]
    assert setup.simulation.duration == 120.0
    res = simulate(setup)
    m = compute_metrics(setup, res, window=(100.0, 120.0))
    assert res.complete, res.message
    assert max(j["max_abs_z1"] for j in m["joints"]) < 0.01, m["joints"]
    assert all(j["peak_abs_torque"] <= j["effort_limit"] for j in m["joints"])
    np.testing.assert_allclose(setup.controller.torque_upper, setup.plant.effort_limit)
    nodes = 300 if name == "double_pendulum" else 150  # 150 per period of the slowest joint
    assert {k: m["network"][k] for k in ("layout", "nodes", "inputs", "normalize", "varsigma")} == {
        "layout": "reference",
        "nodes": nodes,
        "inputs": 2 * len(SHIPPED[name]),
        "normalize": False,
        "varsigma": 0.0,
    }


def test_tracking_error_shrinks_on_ur5():
    """The learning design improves with time: on the UR5 the worst joint's RMS |z1| over
    [20, 30] s is at least 5x below its RMS over [0, 10] s (measured 8.5x)."""
    setup = load(EXAMPLES / "ur5.toml")
    tr = simulate(setup, duration=30.0).trajectory

    def worst(a, b):
        m = (tr.t >= a) & (tr.t < b)
        return np.sqrt(np.mean(tr.z1[m] ** 2, axis=0)).max()

    assert worst(20.0, 30.0) * 5 < worst(0.0, 10.0)


def _network_file(tmp_path, body: str):
    text = (EXAMPLES / "ur5.toml").read_text()
    start, end = text.index("[network]"), text.index("[simulation]")
    p = tmp_path / "net.toml"
    p.write_text(text[:start] + "[network]\n" + body + "\n" + text[end:])
    return p


def test_halton_layout(tmp_path):
    p = _network_file(
        tmp_path,
        'layout = "halton"\ninputs = ["q"]\nscaling = "reference"\nnodes = 300\n'
        "width = 2.0\nseed = 3\ngamma = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\nvarsigma = 0.0",
    )
    net = load(p).controller.network
    assert net.n_nodes == 300 and net.n_inputs == 6 and net.z_dim == 36  # Z = [q, q', z1, z2, q_d, q_d']
    assert np.all(np.abs(net.centres) <= 1.0)
    np.testing.assert_allclose(net.eta2, (2.0 * 2.0 / 300 ** (1 / 6)) ** 2)
    np.testing.assert_array_equal(net.inputs, np.arange(6))  # q is the first block of Z


def test_reference_layout_lies_on_the_reference(tmp_path):
    """Centres at (q_d(t_k), q_d'(t_k)) in scaled units, t_k evenly over one period (2 pi s on
    the UR5, 150 of them): q_d scaled by centre and amplitude, q_d' by amplitude x omega, read
    from the q_d and q_d' blocks of Z = [q, q', z1, z2, q_d, q_d']."""
    setup = load(EXAMPLES / "ur5.toml")
    net, ref = setup.controller.network, setup.controller.reference
    t = np.linspace(0.0, 2 * np.pi, 150, endpoint=False)
    amp = np.maximum(np.abs(ref.amplitude), 0.05)
    q_scaled = (np.array([ref(tk).q for tk in t]) - ref.offset) / amp
    dq_scaled = np.array([ref(tk).dq for tk in t]) / np.maximum(amp * ref.omega, 0.05)
    np.testing.assert_allclose(net.centres[:, :6], q_scaled, atol=1e-12)
    np.testing.assert_allclose(net.centres[:, 6:], dq_scaled, atol=1e-12)
    np.testing.assert_array_equal(net.inputs, np.arange(24, 36))


def test_grid_over_chosen_inputs(tmp_path):
    p = _network_file(
        tmp_path,
        'layout = "grid"\ninputs = ["z2"]\nlevels = [-1.0, 0.0, 1.0]\neta2 = 0.5\n'
        "gamma = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\nvarsigma = 0.0",
    )
    net = load(p).controller.network
    assert net.n_nodes == 3**6 and net.grid_levels is not None
    np.testing.assert_array_equal(net.inputs, np.arange(18, 24))


def test_paper_grid_on_a_ur5_is_refused(tmp_path, capsys):
    p = _network_file(
        tmp_path,
        'layout = "grid"\nlevels = [-1.0, 1.0]\neta2 = 1.0\ngamma = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\nvarsigma = 0.0',
    )
    assert run_cli(p, figures=True, motion=True) == 2
    err = capsys.readouterr().err
    assert "network.levels" in err and "2^24 = 16777216 nodes" in err and "'reference'" in err


def test_layout_keys_checked(tmp_path, capsys):
    p = _network_file(
        tmp_path,
        'layout = "reference"\nlevels = [-1.0, 1.0]\nnodes = 10\n'
        "gamma = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\nvarsigma = 0.0",
    )
    assert run_cli(p, figures=True, motion=True) == 2
    assert "network.levels = [-1.0, 1.0]: is not used by network.layout = 'reference'" in capsys.readouterr().err


def test_normalized_phi_sums_to_one(tmp_path):
    p = _network_file(
        tmp_path,
        'layout = "halton"\ninputs = ["q"]\nnodes = 64\nnormalize = true\n'
        "gamma = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\nvarsigma = 0.0",
    )
    net = load(p).controller.network
    z = np.random.default_rng(2).normal(size=36)
    assert net.phi(z).sum() == pytest.approx(1.0, rel=1e-12)


def test_default_network_design(tmp_path):
    """An empty [network] gets the default ("tracking") design: 150 centres over one period of
    the reference in the scaled (q_d, q_d'), eta = 4 x spacing, varsigma = 0, the feedback
    k_f,i = max(0, 4000 /s x min_t M_ii(q_d(t)) - K1_i) inside the bounded term (M from
    Pinocchio's CRBA along the reference, by hand here) and gamma_i = 1.25 /s x (K1_i + k_f,i) /
    mean ||phi||^2 along the reference; design = "learning" has k_f = 0 and gamma_i = 1.25 /s x
    K1_i / mean ||phi||^2; design = "high_gain" gets the former default, 600 centres over the
    run, gamma = 1e4, varsigma = 1e-2."""
    import pinocchio as pin

    from armbound.control.layouts import mean_phi_sq, reference_span

    setup = load(_network_file(tmp_path, ""))
    net, c = setup.controller.network, setup.controller
    assert setup.layout == "reference" and net.n_nodes == 150
    np.testing.assert_array_equal(net.inputs, np.arange(24, 36))
    s = mean_phi_sq(net, c.reference, 6, setup.simulation.duration)
    assert 3.0 < s < 7.0  # about sqrt(pi / 2) x 4 = 5.0 nodes' worth along a 1-D path
    model, data = setup.plant.model, setup.plant.data
    ts = np.linspace(0.0, reference_span(c.reference, setup.simulation.duration), 400)
    m = np.array([np.diag(pin.crba(model, data, c.reference(t).q)) for t in ts]).min(axis=0)
    kf = np.maximum(0.0, 4000.0 * m - c.gains.K1)
    assert np.all(kf > 0.0)  # the UR5's K1 = 40 / 10 N m is below 4000 /s x its inertia on every joint
    np.testing.assert_allclose(net.feedback, kf, rtol=1e-9)
    np.testing.assert_allclose(net.gamma, 1.25 * (c.gains.K1 + kf) / s, rtol=1e-9)
    learning = load(_network_file(tmp_path, 'design = "learning"')).controller.network
    assert learning.feedback is None or not np.any(learning.feedback)
    np.testing.assert_allclose(learning.gamma, 1.25 * c.gains.K1 / s, rtol=1e-12)
    assert net.varsigma == 0.0 and not net.normalize
    gaps = np.median(np.linalg.norm(np.diff(net.centres, axis=0), axis=1))
    np.testing.assert_allclose(net.eta2, (4.0 * gaps) ** 2, rtol=1e-12)
    high = load(_network_file(tmp_path, 'design = "high_gain"')).controller.network
    assert high.n_nodes == 600 and high.varsigma == 1e-2
    np.testing.assert_array_equal(high.gamma, np.full(6, 1e4))
    rate = load(_network_file(tmp_path, 'design = "learning"\nlearning_rate = 2.5')).controller.network
    np.testing.assert_allclose(rate.gamma, 2.0 * learning.gamma, rtol=1e-12)


def test_network_reads_the_reference_not_the_state(tmp_path):
    """With inputs [qd, dqd], phi depends on t only: the same at any measured state, and the
    compiled torque equals the NumPy reference controller's."""
    from armbound.control.sampled import SampledController

    setup = load(EXAMPLES / "ur5.toml")
    c = setup.controller
    rng = np.random.default_rng(5)
    xc = c.initial_state().copy()
    xc[: c.n * c.network.n_nodes] = rng.normal(scale=0.1, size=c.n * c.network.n_nodes)
    ref = c.reference(0.7)
    z_a = np.concatenate((ref.q + 0.1, ref.dq, np.zeros(12), ref.q, ref.dq))
    z_b = np.concatenate((ref.q - 0.3, ref.dq + 1.0, np.ones(12), ref.q, ref.dq))
    np.testing.assert_array_equal(c.network.phi(z_a), c.network.phi(z_b))
    q, dq = ref.q + rng.normal(scale=0.05, size=6), ref.dq + rng.normal(scale=0.1, size=6)
    rt = SampledController(c, dt=1e-3)
    rt.xc[:] = xc
    np.testing.assert_allclose(rt.step(0.7, q, dq), c.evaluate(0.7, q, dq, xc).tau, rtol=1e-12, atol=1e-12)
