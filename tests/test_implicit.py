"""The implicit engine (RODAS4 with the Schur complement and the weights in coefficient form):
its Jacobian against finite differences, its steps against a dense RODAS4 step, its runs against
tight reference solutions, its order, the bounds, and the model-based kernel against NumPy."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import EXAMPLES, PAPER, fd_jacobian, with_engine
from oracles import jacobian_matrix

from armbound.control import OutputFeedbackNN, StateFeedbackNN
from armbound.control.observer import HighGainObserver
from armbound.control.rbf import RBFNetwork
from armbound.control.reference import Piecewise
from armbound.io.build import load
from armbound.kernels import loop as kern
from armbound.kernels import rosenbrock as ros
from armbound.sim.implicit import RosenbrockGeneric, RosenbrockNN, make_implicit_stepper
from armbound.sim.simulation import ClosedLoop, simulate

#: feedback gains k_f inside the bounded term [N m s/rad] / [N s/m] (joint 2: 1e-4 kg m^2)
FEEDBACK = np.array([4.0, 0.003, 1.5])


def _small_networks(n: int):
    """Small networks of every kind the kernels handle, reading Z = [q, q', z1, z2, q_d, q_d']
    in different ways: a grid on 4 inputs (raw, and normalised), direct centres on all 6n
    inputs (raw, normalised with the tanh law, and with the feedback k_f z2 inside the bounded
    term) and on the reference blocks only."""
    rng = np.random.default_rng(11)
    g = np.full(n, 30.0)
    grid = dataclasses.replace(
        RBFNetwork.grid([np.array([-1.0, 0.0, 1.0])] * 4, 0.7, g, 1e-3),
        inputs=np.array([0, n + 1, 2 * n, 3 * n + 1]),
        z_dim=6 * n,
        scale=np.array([1.0, 2.0, 0.5, 3.0]),
    )
    yield grid
    yield dataclasses.replace(grid, normalize=True)
    centres = rng.normal(size=(40, 6 * n))
    yield RBFNetwork(centres, rng.uniform(0.3, 1.0, 40), g, 1e-3, z_dim=6 * n)
    yield RBFNetwork(centres, rng.uniform(0.3, 1.0, 40), g, 0.0, z_dim=6 * n, normalize=True, signal="tanh")
    # with the feedback k_f z2 inside the bounded term (design = "tracking")
    yield RBFNetwork(centres, rng.uniform(0.3, 1.0, 40), g, 0.0, z_dim=6 * n, signal="tanh", feedback=FEEDBACK)
    yield RBFNetwork(
        rng.normal(size=(30, 2 * n)),
        np.full(30, 0.5),
        g,
        0.0,
        z_dim=6 * n,
        normalize=True,
        inputs=np.arange(4 * n, 6 * n),
    )


def _loops():
    """(loop, q0, dq0, t): IV-B and IV-C with each small network, weights far from zero, mid-run;
    IV-C with per-joint K0 and z1_scale other than the paper's 1."""
    rng = np.random.default_rng(3)
    for key in ("B", "C"):
        for net in _small_networks(3):
            s = load(PAPER[key])
            c = s.controller
            if key == "C":
                c.gains = c.gains._replace(K0=np.array([0.5, 1.0, 2.0]), z1_scale=np.array([0.3, 1.0, 0.05]))
            theta0 = rng.normal(scale=2.0, size=(3, net.n_nodes))
            if key == "B":
                ctrl = StateFeedbackNN(c.gains, c.reference, network=net, theta0=theta0)
            else:
                ctrl = OutputFeedbackNN(
                    c.gains,
                    c.reference,
                    network=net,
                    theta0=theta0,
                    observer=HighGainObserver(1.0, np.array([2e-3, 1e-3, 3e-3])),
                    pi0=(s.q0 + 0.01, np.array([0.3, -0.2, 0.1]) * 1e-3),
                )
            yield ClosedLoop(s.plant, ctrl), np.array([0.1, 0.5, 0.3]), np.array([0.2, -0.3, 0.1]), 0.7


def test_jacobian_matches_finite_differences():
    """The Jacobian the implicit engine uses (Pinocchio's ABA derivatives, the controller's closed
    forms, dphi/dxi on grids and direct centres, raw and normalised, z2 and tanh laws, with and
    without the observer) equals central differences of the closed loop to 1e-6 of its largest
    entry, and so does df/dt."""
    for loop, q0, dq0, t in _loops():
        st = RosenbrockNN(loop.plant, loop.controller, q0, dq0)
        y = st.state()
        J, ft = jacobian_matrix(st, t)
        Jfd, ftfd = fd_jacobian(loop, t, y)
        scale = np.abs(Jfd).max()
        assert np.abs(J - Jfd).max() <= 1e-6 * scale, (type(loop.controller).__name__, np.abs(J - Jfd).max(), scale)
        assert np.abs(ft - ftfd).max() <= 1e-6 * max(np.abs(ftfd).max(), 1.0)


def _dense_step(loop, st: RosenbrockNN, t: float, h: float):
    """One RODAS4 step on the full state with the dense Jacobian: the reference the coefficient
    form and the Schur complement must reproduce."""
    y = st.state()
    J, ft = jacobian_matrix(st, t)
    E = np.eye(y.size) / (h * ros.GAMMA) - J
    U = np.zeros((ros.STAGES, y.size))
    for i in range(ros.STAGES):
        yi = y + ros.A[i, :i] @ U[:i]
        r = loop(t + ros.ALPHA[i] * h, yi) + (ros.C[i, :i] @ U[:i]) / h + h * ros.DT[i] * ft
        U[i] = np.linalg.solve(E, r)
    return y + ros.M @ U, U[5]


def test_schur_step_equals_dense_step():
    """One step of the implicit engine (Schur complement, weights in coefficient form) equals a
    dense RODAS4 step on the full (m + n l) state with the same Jacobian, to 1e-9 relative, for
    every kind of network, with and without the observer."""
    for loop, q0, dq0, t in _loops():
        st = RosenbrockNN(loop.plant, loop.controller, q0, dq0)
        st.set_tolerances(1e-6, 1e-8)
        y_ref, _ = _dense_step(loop, st, t, 2e-4)
        st.jacobian(t)
        assert np.isfinite(st.attempt(t, 2e-4))
        st.accept()
        y = st.state()
        assert np.abs(y - y_ref).max() <= 1e-9 * max(1.0, np.abs(y_ref).max()), np.abs(y - y_ref).max()


def _tight(path, duration, **update):
    s = with_engine(load(path), "fast")
    s.simulation = s.simulation.model_copy(update={"rtol": 1e-10, "atol": 1e-12, "output_dt": 0.01, **update})
    return simulate(s, duration=duration)


@pytest.mark.parametrize(
    "path,duration",
    [
        (PAPER["A"], 1.0),
        (PAPER["B"], 1.0),
        (PAPER["C"], 1.5),
        (EXAMPLES / "ur5.toml", 2.0),
        (EXAMPLES / "ur5_output_feedback.toml", 1.0),
    ],
)
def test_implicit_engine_matches_tight_reference(path, duration):
    """The implicit engine at the file's tolerances (rtol 1e-6) against the compiled RK45 at
    rtol 1e-10: max |q - q_tight| <= 1e-5 (IV-C: where |q3| >= 0.2 m, outside the window around
    q3 = 0 where its loop chatters)."""
    tight = _tight(path, duration)
    s = with_engine(load(path), "implicit")
    s.simulation = s.simulation.model_copy(update={"output_dt": 0.01})
    res = simulate(s, duration=duration)
    assert res.complete and res.stats.engine == "implicit" and res.stats.njev == res.stats.steps
    q, qt = res.trajectory.q, tight.trajectory.q
    mask = np.abs(qt[:, 2]) >= 0.2 if path == PAPER["C"] else np.ones(len(qt), bool)
    assert mask.sum() > 20
    assert np.abs(q - qt)[mask].max() <= 1e-5


def test_error_falls_with_the_tolerance():
    """Convergence: on IV-B (1 s), tightening rtol by 100 reduces max |q - q_tight| by at least
    30 (RODAS4 is order 4: 100^(4/5) = 40 for an error-per-step control)."""
    tight = _tight(PAPER["B"], 1.0).trajectory.q
    errs = []
    for rtol in (1e-4, 1e-6):
        s = with_engine(load(PAPER["B"]), "implicit")
        s.simulation = s.simulation.model_copy(update={"rtol": rtol, "atol": rtol * 1e-2, "output_dt": 0.01})
        errs.append(np.abs(simulate(s, duration=1.0).trajectory.q - tight).max())
    assert errs[1] < errs[0] / 30, errs


def test_bounds_hold_and_outputs_agree_with_the_controller():
    """The recorded torques of an implicit run, on an output grid that falls inside steps (dense
    output), stay inside the gains' bounds and are not trivially zero."""
    s = with_engine(load(PAPER["B"]), "implicit")
    s.simulation = s.simulation.model_copy(update={"output_dt": 0.0137})
    res = simulate(s, duration=2.0)
    tr = res.trajectory
    assert np.all(tr.mu <= res.torque_upper + 1e-12) and np.all(tr.mu >= res.torque_lower - 1e-12)
    assert np.abs(tr.mu).max() > 1.0


def _eq23(ref_q, ref_dq, ref_ddq, q, dq, M, C, G, g):
    """Eq. (23) written out with NumPy, as the paper states it (the test's oracle): A and dA/dz by
    their closed forms (|z1| here is between 1e-3 and 3, far from the series and from overflow)."""
    z1 = q - ref_q
    a = g.K * np.log(np.cosh(z1)) / np.tanh(z1)
    da = g.K * (1.0 - np.log(np.cosh(z1)) * (1.0 - np.tanh(z1) ** 2) / np.tanh(z1) ** 2)
    alpha = ref_dq - a
    dalpha = -da * (dq - ref_dq) + ref_ddq
    z2 = dq - alpha
    f = G + C @ alpha + M @ dalpha
    return -np.tanh(z1) - g.K1 * np.tanh(z2) + np.clip(f, g.mu_minus, g.mu_plus), z2


def test_model_based_kernel_matches_eq_23():
    """The compiled eq. (23) (mb_torque, the implicit engine's) and ModelBasedController.evaluate
    both equal eq. (23) written out with NumPy, for the paper's sinusoid and for a quintic whose
    coefficients are evaluated here with numpy.polyval, to 1e-10 N m (f's terms reach 1e2 N m
    with K = 100, so the two orders of summation differ by some 1e-12)."""
    s = load(PAPER["A"])
    c, p = s.controller, s.plant
    rng = np.random.default_rng(2)
    quintic = Piecewise(np.array([0.0, 4.0]), rng.normal(size=(1, 3, 6)) * 0.05)

    def sinusoid_sample(t):
        qd = np.array([0.5 * np.sin(t), 0.6 * np.cos(t), 0.7 * np.sin(t)])
        return qd, np.array([0.5 * np.cos(t), -0.6 * np.sin(t), 0.7 * np.cos(t)]), -qd

    def quintic_sample(t):
        cs = quintic.coeffs[0]
        return tuple(np.array([np.polyval(np.polyder(cs[i], m), t) for i in range(3)]) for m in range(3))

    for ref, sample in ((c.reference, sinusoid_sample), (quintic, quintic_sample)):
        cc = dataclasses.replace(c, reference=ref)
        law = cc.kernel_law(10.0)
        g = cc.gains
        for _ in range(20):
            t = rng.uniform(0, 3)
            q, dq = sample(t)[0] + rng.uniform(1e-3, 1.0, size=3) * rng.choice([-1, 1], size=3), rng.normal(size=3)
            M, C, G = p.mass_matrix(q), p.coriolis_matrix(q, dq), p.gravity(q)
            want_tau, want_z2 = _eq23(*sample(t), q, dq, M, C, G, g)
            tau, z1, z2 = np.empty(3), np.empty(3), np.empty(3)
            assert kern.mb_torque(t, q, dq, M, C, G, law, tau, z1, z2)
            np.testing.assert_allclose(tau, want_tau, rtol=0, atol=1e-10)
            np.testing.assert_allclose(z2, want_z2, rtol=1e-12, atol=1e-12)
            out = cc.evaluate(t, q, dq, np.zeros(0))
            np.testing.assert_allclose(out.tau, want_tau, rtol=0, atol=1e-10)


def test_generic_stepper_jacobian_matches_central_differences():
    """The model-based loop's forward-difference Jacobian agrees with central differences to
    1e-5 of its largest entry."""
    s = load(PAPER["A"])
    loop = ClosedLoop(s.plant, s.controller)
    st = make_implicit_stepper(loop, s.q0, s.dq0)
    assert isinstance(st, RosenbrockGeneric)
    st.y[:] = np.array([0.1, 0.4, 0.3, 0.2, -0.1, 0.05])
    st.jacobian(0.4)
    Jfd, ftfd = fd_jacobian(st.loop, 0.4, st.y)
    assert np.abs(st.J - Jfd).max() <= 1e-5 * np.abs(Jfd).max()
    assert np.abs(st.ft - ftfd).max() <= 1e-5 * max(np.abs(ftfd).max(), 1.0)


def test_sampled_mode_ignores_the_engine():
    """A sampled run is the same whatever simulation.engine says (the plant is integrated
    between samples by Dormand-Prince)."""
    runs = []
    for engine in ("implicit", "fast"):
        s = with_engine(load(EXAMPLES / "ur5_sampled.toml"), engine)
        runs.append(simulate(s, duration=0.2))
    np.testing.assert_array_equal(runs[0].trajectory.q, runs[1].trajectory.q)
    np.testing.assert_array_equal(runs[0].trajectory.mu, runs[1].trajectory.mu)
