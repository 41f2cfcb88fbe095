"""Learning told apart from feedback: the twin, the frozen continuation, the learned term against
Pinocchio's f_d, and network.npz (store, reload, refuse what does not fit)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pinocchio as pin
import pytest
from conftest import EXAMPLES, gains_file, run_cli
from scipy.special import i0e

from armbound.cli import main
from armbound.control.netfile import read_network
from armbound.control.rbf import RBFNetwork
from armbound.control.reference import Sinusoid
from armbound.io.build import load
from armbound.sim.simulation import simulate
from armbound.studies import compare

DP = EXAMPLES / "double_pendulum.toml"


def test_shifted_reference_continues_the_original():
    ref = Sinusoid(np.array([0.5, 0.3]), np.array([1.0, 1.7]), np.array([0.2, -1.0]), np.array([0.1, 0.0]))
    later = ref.shifted(123.4)
    for t in (0.0, 0.37, 5.0):
        for a, b in zip(later(t), ref(123.4 + t)):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "omega, period",
    [((1.0, 1.0), 2 * np.pi), ((1.0, 1.5), 4 * np.pi), ((2.0, 3.0), 2 * np.pi), ((1.0, np.sqrt(2.0)), None)],
)
def test_reference_period(omega, period):
    ref = Sinusoid(np.ones(2), np.array(omega), np.zeros(2), np.zeros(2))
    if period is None:
        assert ref.period() is None
    else:
        assert ref.period() == pytest.approx(period, rel=1e-12)
        for a, b in zip(ref(0.3), ref(0.3 + period)):
            np.testing.assert_allclose(a, b, atol=1e-12)


def test_constant_network_is_one_everywhere():
    net = RBFNetwork.constant(3, np.array([1.0, 2.0, 3.0]), 0.5, z_dim=18)
    rng = np.random.default_rng(0)
    for z in rng.normal(scale=1e3, size=(20, 18)):
        assert net.phi(z).tolist() == [1.0]
    assert net.n_nodes == 1


def test_mean_phi_sq_against_the_closed_form():
    """One node at the reference's centre, q_d = a sin(w t): ||phi||^2 = exp(-2 a^2 sin^2 / eta^2),
    whose mean over whole periods is exp(-a^2/eta^2) I0(a^2/eta^2) = i0e(a^2/eta^2)."""
    a, eta2 = 0.8, 0.5
    ref = Sinusoid(np.array([a]), np.array([2.0]), np.zeros(1), np.zeros(1))
    net = RBFNetwork(np.zeros((1, 1)), np.array([eta2]), np.ones(1), 0.0, inputs=np.array([0]), z_dim=6)
    duration = 50 * np.pi  # 50 periods
    got = compare.mean_phi_sq(net, ref, 1, duration)
    assert got == pytest.approx(i0e(a * a / eta2), rel=2e-3)


def test_twin_has_the_network_leak_and_quasi_static_gain():
    setup = load(DP)
    c = setup.controller
    twin = compare.variant(setup, "twin", duration=20.0).controller
    s = compare.mean_phi_sq(c.network, c.reference, c.n, 20.0)
    assert twin.network.n_nodes == 1 and type(twin) is type(c)
    np.testing.assert_allclose(twin.network.gamma, c.network.gamma * s, rtol=1e-12)
    if c.network.varsigma > 0:
        np.testing.assert_allclose(
            twin.network.gamma * twin.network.varsigma, c.network.gamma * c.network.varsigma, rtol=1e-12
        )
        assert 1.0 / twin.network.varsigma == pytest.approx(s / c.network.varsigma, rel=1e-12)
    else:
        assert twin.network.varsigma == 0.0
    assert twin.gains is c.gains and twin.reference is c.reference


def test_continuations_start_from_the_final_state():
    setup = load(DP)
    res = simulate(setup, duration=1.0)
    n, ell = setup.plant.n, setup.controller.network.n_nodes
    y = res.final_state
    frozen = compare.variant(setup, "frozen", final_state=y, t_final=1.0)
    zero = compare.variant(setup, "zero", final_state=y, t_final=1.0)
    for v in (frozen, zero):
        np.testing.assert_array_equal(v.q0, y[:n])
        np.testing.assert_array_equal(v.dq0, y[n : 2 * n])
        assert np.all(v.controller.network.gamma == 0)
        np.testing.assert_allclose(v.controller.reference(0.0).q, setup.controller.reference(1.0).q, atol=1e-12)
    np.testing.assert_array_equal(frozen.controller.initial_state(), y[2 * n : 2 * n + n * ell])
    assert not np.any(zero.controller.initial_state())
    # frozen stays frozen
    r = simulate(frozen, duration=0.5)
    np.testing.assert_array_equal(r.final_state[2 * n :], y[2 * n : 2 * n + n * ell])


def test_approximation_against_pinocchio_inverse_dynamics():
    """f_d is Pinocchio's RNEA along the reference; theta = 0 has relative error exactly 1 on
    every joint; weights fitted by least squares to f_d along the reference get below 1 %."""
    setup = load(DP)
    c, plant = setup.controller, setup.plant
    n, ell = c.n, c.network.n_nodes
    ap0 = compare.approximation(setup, np.zeros((n, ell)), 3.0, 4 * np.pi)
    for k in (0, len(ap0["t"]) // 3, len(ap0["t"]) - 1):
        r = c.reference(float(ap0["t"][k]))
        np.testing.assert_allclose(ap0["f_d"][k], pin.rnea(plant.model, plant.data, r.q, r.dq, r.ddq), atol=1e-9)
    np.testing.assert_allclose(ap0["error"], 1.0, rtol=1e-12)
    assert not ap0["saturated"].any()
    # an oracle: weights that represent psi = B artanh(f_d / B) by least squares
    t = np.linspace(0.0, 4 * np.pi, 3000)
    z = compare.reference_inputs(c.reference, n, t)
    phi = np.array([c.network.phi(zk) for zk in z])
    f = np.array(
        [
            plant.mass_matrix(r.q) @ r.ddq + plant.coriolis_matrix(r.q, r.dq) @ r.dq + plant.gravity(r.q)
            for r in (c.reference(tk) for tk in t)
        ]
    )
    b = np.where(f >= 0, c.gains.mu_plus, c.gains.mu_minus)
    psi = b * np.arctanh(f / b)
    theta = np.linalg.lstsq(phi, psi, rcond=None)[0].T
    ap = compare.approximation(setup, theta, 0.0, 4 * np.pi)
    assert np.all(ap["error"] < 0.01), ap["error"]


def test_saturated_joints_are_flagged():
    setup = load(DP)
    c = setup.controller
    small = c.gains._replace(mu_plus=np.full(c.n, 0.5), mu_minus=np.full(c.n, -0.5))
    import dataclasses

    s2 = dataclasses.replace(setup, controller=dataclasses.replace(c, gains=small))
    ap = compare.approximation(s2, np.zeros((c.n, c.network.n_nodes)), 0.0, 10.0)
    assert ap["saturated"].all()


def test_network_file_round_trip_and_frozen_reload(tmp_path):
    """A run writes network.npz with the final weights; a gains file that loads it with gamma = 0
    starts from those weights and keeps them."""
    out = tmp_path / "learn"
    assert run_cli(DP, duration=1, out=out) == 0
    stored = read_network(out / "network.npz")
    setup = load(DP)
    net = setup.controller.network
    np.testing.assert_array_equal(stored.network.centres, net.centres)
    np.testing.assert_array_equal(stored.network.eta2, net.eta2)
    np.testing.assert_array_equal(stored.network.inputs, net.inputs)
    np.testing.assert_array_equal(stored.network.scale, net.scale)
    assert stored.joint_names == setup.plant.joint_names
    res = simulate(setup, duration=1.0)
    n = setup.plant.n
    np.testing.assert_allclose(stored.theta.reshape(-1), res.final_state[2 * n :], rtol=1e-12, atol=1e-15)
    assert np.abs(stored.theta).max() > 0

    text = DP.read_text()
    network = text[text.index("[network]") : text.index("[simulation]")]
    frozen = '[network]\nload = "learn/network.npz"\ngamma = [0.0, 0.0]\n\n'
    frozen_file = gains_file(tmp_path, DP, (network, frozen), name="frozen.toml")
    again = load(frozen_file)
    np.testing.assert_array_equal(again.controller.initial_state(), stored.theta.reshape(-1))
    r2 = simulate(again, duration=0.3)
    np.testing.assert_array_equal(r2.final_state[2 * n :], stored.theta.reshape(-1))


def _loading_file(tmp_path, robot_lines: str, network: str, n: int) -> str:
    return (
        f'{robot_lines}\n[initial]\nq = {[0.0] * n}\n[reference]\nkind = "sinusoid"\n'
        f'amplitude = {[0.1] * n}\nomega = {[1.0] * n}\n[controller]\nkind = "state_feedback"\n'
        f"K = {[10.0] * n}\nK1 = {[5.0] * n}\nmu_plus = {[5.0] * n}\nmu_minus = {[-5.0] * n}\n"
        f"[network]\n{network}\n[simulation]\nduration = 0.1\n"
    )


@pytest.mark.parametrize(
    "case, network, expect",
    [
        ("other_robot", 'load = "net.npz"', ["network.load = 'net.npz'", "learned on the joints"]),
        ("missing", 'load = "nothere.npz"', ["network.load = 'nothere.npz'", "no such file"]),
        ("not_npz", 'load = "robot.urdf"', ["network.load = 'robot.urdf'", "not a network file"]),
        ("with_layout", 'load = "net.npz"\nnodes = 10', ["network.nodes = 10", "not used with network.load"]),
    ],
)
def test_network_file_that_does_not_fit(tmp_path, capsys, case, network, expect):
    """A stored double-pendulum network refused on the 3-joint RRP arm, a missing or foreign file,
    and layout keys beside load: one line, status 2."""
    out = tmp_path / "dp"
    assert run_cli(DP, duration=0.05, out=out) == 0
    shutil.copy(out / "network.npz", tmp_path / "net.npz")
    shutil.copy(EXAMPLES.parent / "urdf" / "rrp.urdf", tmp_path / "robot.urdf")
    f = tmp_path / f"{case}.toml"
    f.write_text(_loading_file(tmp_path, '[robot]\nurdf = "robot.urdf"', network, 3))
    capsys.readouterr()
    assert run_cli(f, out=tmp_path / "r", figures=True, motion=True) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(f) in err, err
    for piece in expect:
        assert piece in err, err


def test_learned_network_beats_zero_and_its_twin(tmp_path):
    """`armbound compare` on the double pendulum with a faster reference (omega = 2 and 3 rad/s,
    common period 2 pi s) and learning_rate = 4 /s, 40 s of learning, window [30, 40] s. The
    final weights, frozen, track at least 20x better than theta = 0 over the 10 s continuation
    (measured 77x); the network beats its one-node twin at least 3x (measured 10.1x); the
    learned term is within 10 % of Pinocchio's f_d on both joints (measured 1.7 % and 2.3 %)."""
    f = gains_file(
        tmp_path,
        DP,
        ("omega = [1.0, 1.5]", "omega = [2.0, 3.0]"),
        ("\nlearning_rate = 1.25", "\nlearning_rate = 4.0"),
        name="dp_fast.toml",
    )
    assert "omega = [2.0, 3.0]" in f.read_text() and "learning_rate = 4.0" in f.read_text()
    out = tmp_path / "cmp"
    assert main(["compare", str(f), "--duration", "40", "--window", "30", "40", "-o", str(out)]) == 0
    s = json.loads((out / "compare.json").read_text())
    assert s["frozen_gain"] >= 20, s["frozen_gain"]
    assert s["twin_gain"] >= 3, s["twin_gain"]
    assert s["learning_gain"] >= 10, s["learning_gain"]
    assert len(s["approximation_error"]) == 2 and max(s["approximation_error"]) <= 0.10, s["approximation_error"]
    assert s["variants"]["frozen"]["window_s"] == [0.0, 10.0]
    for png in ("compare.png", "learned.png"):
        assert (out / png).stat().st_size > 10_000
    assert [
        v for v in ("nn", "off", "twin", "model_based", "frozen", "zero") if (out / v / "motion.html").exists()
    ] == ["nn"]
    stored = read_network(out / "nn" / "network.npz")
    assert stored.network.n_nodes == 300  # one common period, 2 pi s: 150 per period (pi s) of joint 1


def _one_shot(tmp_path, name: str, design: str, duration: float, repeat: bool | None = None):
    """A shipped file with its [network] replaced by ``design`` alone and its duration set to
    ``duration`` [s] (high_gain lays its centres over the run, as on a file of that length)."""
    import re

    text = (EXAMPLES / f"{name}.toml").read_text()
    start, end = text.index("[network]"), text.index("[simulation]")
    text = text[:start] + f'[network]\ndesign = "{design}"\n\n' + text[end:]
    text = re.sub(r"(?m)^duration = .*$", f"duration = {duration:g}", text)
    if repeat is not None:
        text = re.sub(r"(?m)^repeat = .*$", f"repeat = {'true' if repeat else 'false'}", text)
    f = tmp_path / f"{name}_{design}.toml"
    f.write_text(text)
    return load(f)


def _late_max(result) -> float:
    """max |z1| over every joint after 1 s [rad]."""
    tr = result.trajectory
    return float(np.abs(tr.z1[tr.t >= 1.0]).max())


def test_tracking_design_holds_a_path_run_once(tmp_path):
    """The UR5's reference run once (one period, 6.3 s): the default design (tracking) holds it
    within 1.5x of high_gain's max |z1| after 1 s (measured 0.10x: 1.15e-3 against 1.18e-2 rad),
    the learning design not within 5x of it (measured 0.159 rad, 14x), and every torque stays
    inside the bounds."""
    runs = {d: simulate(_one_shot(tmp_path, "ur5", d, 6.3)) for d in ("tracking", "high_gain", "learning")}
    assert all(r.complete for r in runs.values())
    m = {d: _late_max(r) for d, r in runs.items()}
    assert m["tracking"] <= 1.5 * m["high_gain"], m
    assert m["learning"] > 5.0 * m["tracking"], m
    for r in runs.values():
        assert np.all(r.trajectory.mu <= r.torque_upper + 1e-9) and np.all(r.trajectory.mu >= r.torque_lower - 1e-9)


@pytest.mark.slow
def test_pick_and_place_run_once_tracks_and_stores_nothing(tmp_path):
    """The Panda's pick-and-place run once (10 s, repeat = false), the default design: the hand
    within 5 mm of its path (measured 0.245 mm; high_gain 1.73 mm, learning 22.6 mm), and
    `armbound compare` says that nothing is stored: frozen gain within [0.5, 2] (measured 1.39),
    the learned term more than 40 % off f_d on every joint (measured 50-108 %)."""
    setup = _one_shot(tmp_path, "panda_cartesian", "tracking", 10.0, repeat=False)
    res = simulate(setup)
    from armbound.io.results import compute_metrics

    ee = compute_metrics(setup, res)["ee_position_error"]
    assert res.complete and ee["max"] <= 5e-3, ee
    out = tmp_path / "cmp"
    f = tmp_path / "panda_cartesian_tracking.toml"
    assert main(["compare", str(f), "-o", str(out), "--no-figures"]) == 0
    s = json.loads((out / "compare.json").read_text())
    assert 0.5 <= s["frozen_gain"] <= 2.0, s["frozen_gain"]
    assert min(s["approximation_error"]) > 0.4, s["approximation_error"]
