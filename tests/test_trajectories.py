"""References beyond the sinusoid: the piecewise quintic against closed forms, the compiled
kernels against the Python evaluation, a user's own reference end to end, the pre-run limit
check, and each shipped kind on a short horizon."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import EXAMPLES, URDF, run_cli

from armbound.control.reference import Piecewise, Sinusoid, kernel_reference, tabulate
from armbound.io.build import load, setup_from_parts
from armbound.sim.simulation import simulate

RNG = np.random.default_rng(7)


def _both_sides(ref: Piecewise, t: float, eps: float = 1e-7):
    return ref(t - eps), ref(t + eps)


def test_hermite_reproduces_a_quintic():
    """The quintic Hermite through samples of a degree-5 polynomial (position, velocity,
    acceleration at uneven times) is that polynomial, to rounding."""
    c = RNG.normal(size=(2, 6))  # two joints, highest power first
    p = [np.poly1d(ci) for ci in c]
    t = np.sort(np.concatenate(([0.0, 3.0], RNG.uniform(0, 3, 5))))
    q = np.array([[pi(tk) for pi in p] for tk in t])
    dq = np.array([[pi.deriv(1)(tk) for pi in p] for tk in t])
    ddq = np.array([[pi.deriv(2)(tk) for pi in p] for tk in t])
    ref = Piecewise.hermite(t, q, dq, ddq)
    for tk in RNG.uniform(0.0, 3.0, 50):
        s = ref(tk)
        np.testing.assert_allclose(s.q, [pi(tk) for pi in p], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(s.dq, [pi.deriv(1)(tk) for pi in p], rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(s.ddq, [pi.deriv(2)(tk) for pi in p], rtol=1e-7, atol=1e-7)


def test_quintic_waypoints_rest_at_each_point_and_are_c2(tmp_path):
    """interpolation = "quintic": the path passes each point at its time with q' = q'' = 0,
    rests for its dwell, and is C2 at every knot; with repeat, q(t + cycle) = q(t)."""
    from armbound.sim.trajectories import quintic_through

    times = np.array([0.0, 1.0, 2.5, 3.0])
    pts = np.array([[0.0, 1.0], [0.5, 0.2], [-0.3, 0.7], [0.0, 1.0]])
    ref = quintic_through(times, pts, np.full(4, 0.2), repeat=True)
    arrive = [0.0, 1.2, 2.9, 3.6]  # each point's time shifted by the dwells before it
    for tk, p in zip(arrive, pts):
        s = ref(tk)
        np.testing.assert_allclose(s.q, p, atol=1e-12)
        np.testing.assert_allclose(s.dq, 0.0, atol=1e-12)
        np.testing.assert_allclose(s.ddq, 0.0, atol=1e-9)
    np.testing.assert_allclose(ref(1.3).q, pts[1], atol=1e-12)  # during the dwell at point 1
    for k in ref.knots[1:-1]:  # C2: each side within O(eps) of the other (q' changes at 60 d / h^3)
        a, b = _both_sides(ref, k)
        for x, y in zip(a, b):
            np.testing.assert_allclose(x, y, atol=1e-4)
    assert ref.period() == pytest.approx(3.8)
    for tk in RNG.uniform(0.0, 3.8, 20):
        np.testing.assert_allclose(ref(tk + 2 * 3.8).q, ref(tk).q, atol=1e-12)
    # the midpoint of a rest-to-rest quintic is the middle of the segment, at speed 15/8 d/h
    mid = ref(0.2 + 0.5)
    np.testing.assert_allclose(mid.q, 0.5 * (pts[0] + pts[1]), atol=1e-12)
    np.testing.assert_allclose(mid.dq, 15 / 8 * (pts[1] - pts[0]) / 1.0, rtol=1e-12)


def test_spline_waypoints_are_c2_and_clamped():
    from armbound.sim.trajectories import spline_through

    times = np.array([0.0, 1.0, 1.7, 3.0])
    pts = RNG.normal(size=(4, 3))
    ref = spline_through(times, pts, repeat=False)
    for tk, p in zip(times, pts):
        np.testing.assert_allclose(ref(tk).q, p, atol=1e-12)
    np.testing.assert_allclose(ref(0.0).dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(ref(1e-12).dq, 0.0, atol=1e-9)
    for k in times[1:-1]:
        a, b = _both_sides(ref, k, 1e-8)
        np.testing.assert_allclose(a.ddq, b.ddq, atol=1e-5)
    # beyond the end it rests at the last point
    s = ref(10.0)
    np.testing.assert_allclose(s.q, pts[-1], atol=1e-12)
    assert np.all(s.dq == 0.0) and np.all(s.ddq == 0.0)


def test_the_reference_kernel_matches_scipy_and_closed_forms():
    """The compiled reference (what every engine and the Python objects evaluate) against scipy's
    own CubicSpline (value, first and second derivative): inside, before the first knot and after
    the last (at rest there, clamped), and wrapped by the cycle (periodic); and the sinusoid
    against a sin(w t + phase) + offset written out."""
    from scipy.interpolate import CubicSpline

    from armbound.control.reference import evaluate
    from armbound.sim.trajectories import spline_through

    times = np.array([0.5, 1.0, 2.0])
    pts = RNG.normal(size=(3, 2))
    pts[-1] = pts[0]
    ts = np.array([0.0, 0.3, 0.5, 0.77, 1.0, 1.5, 2.0, 2.6, 7.3])
    for repeat in (True, False):
        cs = CubicSpline(times, pts, bc_type="periodic" if repeat else "clamped", axis=0)
        got = evaluate(kernel_reference(spline_through(times, pts, repeat), 10.0), ts)
        for k, t in enumerate(ts):
            if repeat:
                tt = times[0] + (t - times[0]) % 1.5
                want = [cs(tt), cs(tt, 1), cs(tt, 2)]
            elif t <= times[0] or t >= times[-1]:
                end = times[0] if t <= times[0] else times[-1]
                want = [cs(end), np.zeros(2), np.zeros(2)]
            else:
                want = [cs(t), cs(t, 1), cs(t, 2)]
            for m in range(3):
                np.testing.assert_allclose(got[m][k], want[m], atol=1e-12, err_msg=f"repeat {repeat}, t {t}, order {m}")
    a, w, ph, off = np.array([0.3, 0.2]), np.array([1.0, 2.0]), np.array([0.1, 0.0]), np.array([0.0, 1.0])
    q, dq, ddq = evaluate(kernel_reference(Sinusoid(a, w, ph, off), 10.0), ts)
    arg = np.outer(ts, w) + ph
    np.testing.assert_allclose(q, a * np.sin(arg) + off, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(dq, a * w * np.cos(arg), rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(ddq, -a * w * w * np.sin(arg), rtol=1e-15, atol=1e-15)


class _MinimumJerkPendulum:
    """A user's own reference: a closed-form sinusoid-like swing, with no kernel arguments."""

    n = 2

    def __call__(self, t):
        from armbound.control.reference import ReferenceSample

        a, w = np.array([0.5, 0.6]), np.array([1.0, 1.5])
        arg = w * t + np.array([0.0, 0.5])
        return ReferenceSample(a * np.sin(arg) + np.array([0.8, -0.4]), a * w * np.cos(arg), -a * w * w * np.sin(arg))


def test_a_users_own_reference_end_to_end():
    """A reference object with only ``n`` and ``__call__`` runs through the fast engine, the
    sampled controller and the model-based controller, and tracks as the same sinusoid built in
    does (the kernels see its quintic tabulation: within 1e-6 rad)."""
    from armbound.control import ModelBasedController, StateFeedbackNN
    from armbound.control.sampled import SampledController

    base = load(EXAMPLES / "double_pendulum.toml")
    c = base.controller
    own = _MinimumJerkPendulum()
    assert np.abs(tabulate(own, 3.0).__call__(1.234).q - own(1.234).q).max() < 1e-10
    twin = StateFeedbackNN(c.gains, own, network=c.network)
    a = simulate(setup_from_parts(base.plant, twin, base.q0, base.dq0, name="own", duration=2.0))
    b = simulate(setup_from_parts(base.plant, c, base.q0, base.dq0, name="builtin", duration=2.0))
    assert a.complete and b.complete
    np.testing.assert_allclose(a.trajectory.z1, b.trajectory.z1, atol=1e-6)
    np.testing.assert_allclose(a.trajectory.q_d, b.trajectory.q_d, atol=1e-9)
    sc_own, sc_ref = SampledController(twin, 1e-3, horizon=2.0), SampledController(c, 1e-3)
    q, dq = base.q0.copy(), np.zeros(2)
    np.testing.assert_allclose(sc_own.step(0.5, q, dq), sc_ref.step(0.5, q, dq), atol=1e-8)
    mb_own = ModelBasedController(c.gains, own, model=base.plant)
    mb_ref = ModelBasedController(c.gains, c.reference, model=base.plant)
    np.testing.assert_allclose(
        mb_own.evaluate(0.7, q, dq, np.empty(0)).tau, mb_ref.evaluate(0.7, q, dq, np.empty(0)).tau, atol=1e-7
    )


def test_fast_and_scipy_engines_agree_on_waypoints(tmp_path):
    """The compiled engine and scipy's RK45 on the NumPy controller, 1 s of the UR5 waypoint
    cycle: the same trajectory to 1e-5 rad."""
    base = load(EXAMPLES / "ur5_waypoints.toml")
    fast = simulate(base, 1.0)
    sc = simulate(
        type(base)(**{**base.__dict__, "simulation": base.simulation.model_copy(update={"engine": "scipy"})}), 1.0
    )
    assert fast.complete and sc.complete
    np.testing.assert_allclose(fast.trajectory.q, sc.trajectory.q, atol=1e-5)


@pytest.mark.parametrize(
    "name, extra",
    [
        ("ur5_waypoints", []),
        ("panda_trajectory_file", []),
        ("panda_cartesian", []),
    ],
)
def test_each_kind_runs_from_its_gains_file(tmp_path, name, extra):
    """Each shipped kind, 1 s: complete, torques within bounds, started on the reference
    (z1(0) = 0, [initial] q left out or on the path), the peaks of the reference in
    metrics.json, and for the Cartesian path the end-effector error."""
    out = tmp_path / "run"
    assert run_cli(EXAMPLES / f"{name}.toml", duration=1, out=out, figures=True, extra=extra) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and m["within_bounds"]
    assert len(m["reference"]["peak_velocity"]) == len(m["joints"])
    assert all(v > 0 for v in m["reference"]["peak_acceleration"])
    with np.load(out / "timeseries.npz") as ts:  # closed here: an open file is a ResourceWarning
        assert np.abs(ts["z1"][0]).max() < 1e-3
    if name == "panda_cartesian":
        e = m["ee_position_error"]
        assert e["frame"] == "panda_hand" and 0 <= e["rms"] <= e["max"] < 0.1
        assert (out / "ee_path.png").is_file()


def test_cartesian_ik_puts_the_frame_on_the_path():
    """The joint reference of the Cartesian example puts panda_hand on the reference positions
    (within the IK's tolerance at its samples, and within 1 mm between them) with the hand
    pointing down, and inside the joint limits."""
    import pinocchio as pin

    from armbound.sim.ik import frame_positions

    s = load(EXAMPLES / "panda_cartesian.toml")
    ref, plant = s.controller.reference, s.plant
    fid = plant.model.getFrameId("panda_hand")
    t = np.linspace(0.0, ref.period(), 400)
    q = np.array([ref(tk).q for tk in t])
    assert np.all(q >= plant.lower - 1e-6) and np.all(q <= plant.upper + 1e-6)
    err = np.linalg.norm(frame_positions(plant, fid, q) - ref.ee_position(t), axis=1)
    assert err.max() < 1e-3, err.max()
    for qk in q[::40]:
        pin.forwardKinematics(plant.model, plant.data, qk)
        pin.updateFramePlacement(plant.model, plant.data, fid)
        z = plant.data.oMf[fid].rotation[:, 2]
        assert z[2] < -0.999  # the hand's z axis points down


def test_initial_state_defaults_to_the_reference(tmp_path):
    """Without [initial], the run starts at q_d(0) with q_d'(0)."""
    text = (EXAMPLES / "double_pendulum.toml").read_text()
    text = text.replace('"../urdf/', f'"{URDF.as_posix()}/')
    a = text.index("[initial]")
    b = text.index("[reference]")
    f = tmp_path / "dp.toml"
    f.write_text(text[:a] + text[b:])
    s = load(f)
    r0 = s.controller.reference(0.0)
    np.testing.assert_allclose(s.q0, r0.q)
    np.testing.assert_allclose(s.dq0, r0.dq)


def test_continuations_of_a_users_reference_start_where_it_was():
    """compare's frozen and zero continuations shift the reference: a user's reference without
    ``shifted`` is wrapped, and the wrapped one at t equals the original at t0 + t."""
    from armbound.studies.compare import shifted

    own = _MinimumJerkPendulum()
    later = shifted(own, 3.25)
    for t in (0.0, 0.4, 2.0):
        np.testing.assert_allclose(later(t).q, own(3.25 + t).q, atol=0.0)
    assert later.n == 2
    ref = load(EXAMPLES / "ur5_waypoints.toml").controller.reference
    np.testing.assert_allclose(shifted(ref, 4.0)(1.5).q, ref(5.5).q, atol=1e-12)
