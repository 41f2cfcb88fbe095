"""The fast engine: Dormand-Prince 5(4), the pair of scipy's RK45, with its step-size control and
dense output, stepped in Python with every operation on the state compiled.

Two steppers share the loop :func:`dopri5`:

* :class:`NNStepper`, for the NN controllers. The weights obey a linear law, so each stage value
  of theta lies in span{theta_n, phi_0, ..., phi_6} (phi_k: the activations at stage k). The
  stepper keeps the coefficients of that span, the Gram matrix of the phi_k and theta_n . phi_k,
  and forms theta once per accepted step. This is still the Dormand-Prince method on the full
  state, with O(l) work per stage instead of O(n l). The weights' error estimate comes from the
  same coefficients; each joint's is scaled by atol + rtol times the RMS of its weights, where
  scipy scales each weight by its own magnitude.
* :class:`GenericStepper`, for any controller: full-state stages through
  :class:`armbound.sim.simulation.ClosedLoop`. The model-based controller uses it, because it needs
  M, C and G from Pinocchio at every stage.

Pinocchio's ABA gives q'' at every stage, and the right-hand side is a pure function of (t, y).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ..control import Controller, StateFeedbackNN, has_network, has_observer
from ..errors import StepFailure
from ..kernels import loop as kern
from ..kernels.bundles import DOPRI_FIELDS, Columns, Dopri

# The tableau of scipy's RK45 (scipy.integrate.RK45.C, A, B, E, P), written out as it writes
# them, so that a run does not import scipy.integrate (tests/test_command_speed.py checks them
# against scipy's, bit for bit).
_C = np.array([0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1], dtype=float)
_A = np.zeros((7, 7))
_A[:6, :5] = np.array(
    [
        [0, 0, 0, 0, 0],
        [1 / 5, 0, 0, 0, 0],
        [3 / 40, 9 / 40, 0, 0, 0],
        [44 / 45, -56 / 15, 32 / 9, 0, 0],
        [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0],
        [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    ],
    dtype=float,
)
_A[6, :6] = np.array(
    [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84], dtype=float
)  # B: stage 7 (FSAL) is at the new state
_E = np.array([-71 / 57600, 0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40], dtype=float)
_P = np.array(
    [
        [1, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
        [0, 0, 0, 0],
        [0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
        [0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
        [0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
        [0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
        [0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
    ],
    dtype=float,
)
_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 10.0


class Sample(NamedTuple):
    """What the recorder keeps at one output time (copies)."""

    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    theta_norm: np.ndarray
    dq_hat: np.ndarray | None


def _aba_of(plant):
    """Pinocchio's ABA bound to the plant's model and data (one call less per stage); the
    plant's own method when the joints feel more than the commanded torque (friction, an
    actuator gain)."""
    import pinocchio as pin

    if getattr(plant, "has_joint_terms", getattr(plant, "friction", None) is not None):
        return plant.forward_dynamics
    model, data = plant.model, plant.data
    return lambda q, v, tau: pin.aba(model, data, q, v, tau)


def nn_arrays(controller: StateFeedbackNN, q0, dq0, horizon: float) -> dict:
    """What both engines' NN steppers bundle first, by field name: n, observer, lambda1, rho, the
    controller's law and network (bundles.Law, bundles.Net), the fast state yf = [q, q', (pi)] at
    the start, the weights TH and their squared norms TN, and the per-joint buffers tau, z1, z2,
    v, and phi_x."""
    net = controller.network
    assert net is not None  # StateFeedbackNN refuses None
    n, ell = controller.n, net.n_nodes
    obs = controller.observer if has_observer(controller) else None
    xc0 = controller.initial_state()
    theta = np.ascontiguousarray(controller.theta(xc0).copy())
    return dict(
        n=n,
        observer=obs is not None,
        lambda1=float(obs.lambda1) if obs else 1.0,
        rho=obs.rho_per_joint(n) if obs else np.ones(n),
        law=controller.kernel_law(horizon),
        net=net.kernel_net(n),
        yf=np.concatenate((q0, dq0, xc0[n * ell :])).astype(float),
        TH=theta,
        TN=np.sum(theta**2, axis=1),
        tau=np.zeros(n),
        z1=np.zeros(n),
        z2=np.zeros(n),
        v=np.zeros(n),
        phi_x=np.zeros(ell),
    )


class NNStepper:
    """Dormand-Prince stages for :class:`StateFeedbackNN` / :class:`OutputFeedbackNN`."""

    def __init__(self, plant, controller: StateFeedbackNN, q0, dq0, horizon: float = 600.0):
        net = controller.network
        assert net is not None  # StateFeedbackNN refuses None
        n, ell = controller.n, net.n_nodes
        self.n, self.ell, self.controller = n, ell, controller
        self.observer = has_observer(controller)
        xc0 = controller.initial_state()
        m = 4 * n if self.observer else 2 * n
        self.m = m
        self.size = 2 * n + xc0.shape[0]
        fshape = net._levels.shape if net.grid_levels is not None else (1, 1)
        # the stepper's arrays, by the names of bundles.DOPRI_FIELDS (kept here for Python's use)
        a = nn_arrays(controller, q0, dq0, horizon)
        a.update(
            E=_E,
            pmat=_P,
            KF=np.zeros((7, m)),
            PHI=np.zeros((7, ell)),
            FS=np.zeros((7, *fshape)),
            FX=np.zeros(fshape),
            U=np.zeros((7, n)),
            G=np.zeros((7, 7)),
            CC=np.ones((7, n)),
            D=np.zeros((7, 7, n)),
            S=np.zeros((7, n)),
            norms=np.empty(n),
            cx=np.empty(n),
            dx=np.empty((7, n)),
            wbuf=np.empty(7),
            dk=np.empty(7),
            yf_x=np.empty(m),
        )
        self.w = Dopri(*(a[k] for k in DOPRI_FIELDS))
        self.a = a
        self.yf, self.KF, self.TH, self.TN, self.tau = a["yf"], a["KF"], a["TH"], a["TN"], a["tau"]
        self.yf_new, self.yf_tmp = np.empty(m), np.empty(m)
        self._fd = _aba_of(plant)
        self._views = {id(b): (b[:n], b[n : 2 * n]) for b in (self.yf_tmp, self.yf_new)}
        self._ddq = [self.KF[s, n : 2 * n] for s in range(7)]
        self._columns: tuple | None = None  # (recorder, its Columns bundle)

    def stage(self, s: int, t: float, h: float, arow: np.ndarray, out: np.ndarray) -> None:
        kern.dopri_stage(s, t, h, arow, out, self.w)
        q, v = self._views[id(out)]
        self._ddq[s][:] = self._fd(q, v, self.tau)

    def start(self, t0: float = 0.0) -> None:
        self.stage(0, t0, 0.0, np.zeros(7), self.yf_tmp)

    def step(self, t: float, h: float) -> None:
        g, fd, w, tau, ddq = kern.dopri_stage, self._fd, self.w, self.tau, self._ddq
        tmp, new = self.yf_tmp, self.yf_new
        qt, vt = self._views[id(tmp)]
        for i in range(1, 6):
            g(i, t + _C[i] * h, h, _A[i], tmp, w)
            ddq[i][:] = fd(qt, vt, tau)
        g(6, t + h, h, _A[6], new, w)
        qn, vn = self._views[id(new)]
        ddq[6][:] = fd(qn, vn, tau)

    @property
    def explicit(self):
        """(state, stage derivatives, scratch buffer) of the explicitly stored states."""
        return self.yf, self.KF, self.yf_tmp

    def error_norm(self, h: float, rtol: float, atol: float) -> float:
        fast = kern.dopri_fast_error(h, self.w, self.yf_new, rtol, atol)
        slow = kern.dopri_theta_error(h, self.w, rtol, atol)
        return math.sqrt((fast + slow) / self.size)

    @property
    def new_state(self) -> np.ndarray:
        """The step's new explicit state ``[q, q', (pi)]`` (the weights follow from it)."""
        return self.yf_new

    def accept(self) -> None:
        kern.dopri_accept(self.w)
        self.yf[:] = self.yf_new  # buffers stay in place: the bundle holds them
        self.KF[0] = self.KF[6]

    def record(self, rec, t: float, x: float | None = None, h: float = 0.0) -> None:
        """Append the outputs at ``t`` to ``rec``: at the current state (``x`` None) or by dense
        output at ``t = t_n + x h`` of the step just computed (before :meth:`accept`)."""
        a = self.a
        if x is None:
            a["cx"][:] = 1.0
            a["dx"][:] = 0.0
            yf = self.yf
        else:
            kern.dopri_dense(x, h, self.w)
            yf = a["yf_x"]
        if self._columns is None or self._columns[0] is not rec:
            self._columns = (rec, Columns(*rec.columns()))
        k = rec.k
        kern.dopri_record(k, t, yf, self.w, self._columns[1])
        rec.t[k] = t
        rec.k = k + 1

    def state(self) -> np.ndarray:
        """The full closed-loop state ``[q, q', theta, (pi)]`` at ``t_n``."""
        return full_state(self.yf, self.TH, self.n)


def full_state(yf: np.ndarray, theta: np.ndarray, n: int) -> np.ndarray:
    """``[q, q', theta, (pi)]`` from the fast state ``yf = [q, q', (pi)]`` and the weights."""
    return np.concatenate((yf[: 2 * n], theta.reshape(-1), yf[2 * n :]))


class GenericStepper:
    """Full-state Dormand-Prince stages of ``loop(t, y)``: the closed loop
    (:class:`armbound.sim.simulation.ClosedLoop`) or any vector field (then without outputs)."""

    def __init__(self, loop, y0: np.ndarray):
        self.loop = loop
        self.controller: Controller | None = getattr(loop, "controller", None)
        size = y0.shape[0]
        self.size = size
        self.y, self.y_new, self.ytmp = y0.copy(), np.empty(size), np.empty(size)
        self.ks = np.zeros((7, size))

    def stage(self, s, t, h, arow, out) -> None:
        kern.combine(self.y, self.ks, arow, h, out)
        self.ks[s] = self.loop(t, out)

    def start(self, t0: float = 0.0) -> None:
        self.ks[0] = self.loop(t0, self.y)

    def step(self, t: float, h: float) -> None:
        for i in range(1, 6):
            self.stage(i, t + _C[i] * h, h, _A[i], self.ytmp)
        self.stage(6, t + h, h, _A[6], self.y_new)

    @property
    def explicit(self):
        """(state, stage derivatives, scratch buffer)."""
        return self.y, self.ks, self.ytmp

    def error_norm(self, h, rtol, atol) -> float:
        return kern.error_norm(self.y, self.y_new, self.ks, _E, h, rtol, atol)

    @property
    def new_state(self) -> np.ndarray:
        """The step's new state ``[q, q', xc]``."""
        return self.y_new

    def accept(self) -> None:
        self.y, self.y_new = self.y_new, self.y
        self.ks[0] = self.ks[6]

    def record(self, rec, t: float, x: float | None = None, h: float = 0.0) -> None:
        """As :meth:`NNStepper.record`."""
        if x is None:
            rec.record(t, self.output(t, self.y))
        else:
            kern.dense_eval(self.y, self.ks, _P, h, x, self.ytmp)
            rec.record(t, self.output(t, self.ytmp))

    def output(self, t, y) -> Sample:
        """Outputs at an arbitrary full state ``y``."""
        loop, c = self.loop, self.controller
        assert c is not None  # outputs are only asked of a closed loop
        q, dq, xc = loop.split(y)
        out = loop.control(t, y)
        return Sample(q.copy(), dq.copy(), out.tau, out.z1, out.z2, c.theta_norms(xc), c.velocity_estimate(xc))

    def state(self) -> np.ndarray:
        return self.y.copy()


def make_stepper(loop, q0, dq0, horizon: float = 600.0):
    """The stepper of ``loop``'s controller; ``horizon`` [s]: how far a user's own reference
    (one without ``kernel_args``) is tabulated for the kernels."""
    c = loop.controller
    if has_network(c):
        return NNStepper(loop.plant, c, q0, dq0, horizon)
    return GenericStepper(loop, loop.initial_state(q0, dq0))


def dopri5(
    stepper,
    t_end: float,
    rtol: float,
    atol: float,
    max_step: float,
    t_out: np.ndarray,
    rec,
    progress: Callable | None,
    stats,
    t0: float = 0.0,
    h0: float | None = None,
) -> float:
    """Integrate from ``t0`` to ``t_end``, recording into ``rec`` (a recorder with ``k``, ``t``,
    ``arrays``, ``theta_norm``, ``dq_hat`` and ``record(t, Sample)``) at each ``t_out`` (sorted,
    from ``t0``). ``h0``: first step to try (default: estimated). Returns the next step it would
    try."""
    stepper.start(t0)
    stats.nfev += 1
    t, j = t0, 0
    while j < len(t_out) and t_out[j] <= t0:
        stepper.record(rec, float(t_out[j]))
        j += 1
    if h0 is None:
        h = _initial_step(stepper, rtol, atol, t0, t_end)
        stats.nfev += 1
    else:
        h = h0
    rejected = False
    while t < t_end:
        h, last = clip_step(t, h, t_end, max_step)
        stepper.step(t, h)
        stats.nfev += 6
        err = stepper.error_norm(h, rtol, atol)
        if not math.isfinite(err):
            bad = np.flatnonzero(~np.isfinite(stepper.new_state))
            if bad.size:
                raise StepFailure(f"non-finite state at t = {t + h:.6g} s", int(bad[0]))
            err = 1e10
        if err < 1.0:
            factor = _MAX_FACTOR if err == 0.0 else min(_MAX_FACTOR, _SAFETY * err**-0.2)
            if rejected:
                factor = min(1.0, factor)
            t_new = t_end if last else t + h
            j = accept_step(stepper, rec, t_out, j, t, h, t_new, stats)
            t = t_new
            h *= factor
            rejected = False
            if progress is not None:
                progress(t)
        else:
            h *= max(_MIN_FACTOR, _SAFETY * err**-0.2)
            rejected = True
            stats.rejected += 1
    return h


def clip_step(t: float, h: float, t_end: float, max_step: float) -> tuple[float, bool]:
    """The step [s] to try from ``t``: ``h`` at most ``max_step``, and the rest of the way to
    ``t_end`` exactly when that is reached (then ``last`` is True). Raises :class:`StepFailure`
    when the step has underflowed."""
    h = min(h, max_step)
    last = t + h >= t_end - 1e-12 * max(1.0, abs(t_end))
    if last:
        return t_end - t, True
    if h < 10 * np.spacing(t):
        raise StepFailure(f"step size underflow at t = {t:.6g} s")
    return h, False


def accept_step(stepper, rec, t_out: np.ndarray, j: int, t: float, h: float, t_new: float, stats) -> int:
    """Record the outputs ``t_out[j:]`` up to ``t_new`` by the dense output of the step from
    ``t`` of size ``h``, check them against the envelope, accept the step and count it. Returns
    the index of the next output."""
    while j < len(t_out) and t_out[j] <= t_new:
        stepper.record(rec, float(t_out[j]), (t_out[j] - t) / h, h)
        j += 1
    if rec is not None:
        rec.check_new()
    stepper.accept()
    stats.steps += 1
    stats.min_step = min(stats.min_step, h)
    stats.max_step = max(stats.max_step, h)
    return j


def _initial_step(stepper, rtol, atol, t0, t_end) -> float:
    """Hairer, Norsett and Wanner's starting step for order 5 (as scipy's select_initial_step),
    on the states the stepper integrates explicitly (``stepper.explicit``: the weights of the
    coefficient form start at rest and are left out)."""
    y, ks, buf = stepper.explicit
    scale = atol + np.abs(y) * rtol
    d0 = np.sqrt(np.mean((y / scale) ** 2))
    d1 = np.sqrt(np.mean((ks[0] / scale) ** 2))
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, t_end - t0)
    arow = np.zeros(7)
    arow[0] = 1.0
    stepper.stage(1, t0 + h0, h0, arow, buf)  # ks[1] = f(t0 + h0, y + h0 f0)
    d2 = np.sqrt(np.mean(((ks[1] - ks[0]) / scale) ** 2)) / h0
    h1 = max(1e-6, h0 * 1e-3) if d1 <= 1e-15 and d2 <= 1e-15 else (0.01 / max(d1, d2)) ** 0.2
    return min(100 * h0, h1, t_end - t0)
