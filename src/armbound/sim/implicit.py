"""The implicit engine: RODAS4 (Hairer and Wanner's rodas, order 4(3), L-stable, stiffly
accurate) with its step-size control and order-3 dense output.

The arms' closed loops are stiff: small link inertias against the gain K1, the high-gain
observer and the learning loop put eigenvalues far beyond what the tracking needs, and an explicit
method's step is set by its stability limit. A Rosenbrock method takes one Jacobian per step and
solves linear systems with ``I / (h gamma) - J`` instead.

* :class:`RosenbrockNN`, for the NN controllers: the Jacobian from Pinocchio's ABA derivatives
  (the plant) and closed forms (the controller); the weights' block is eliminated by a Schur
  complement and the weights are kept in coefficient form (:mod:`armbound.kernels.rosenbrock`), so
  that no ``(m + n l)^2`` matrix is ever built and each stage costs O(l) per basis vector.
* :class:`RosenbrockGeneric`, for any other closed loop of a small state: the Jacobian by
  forward differences (one right-hand side per state entry and one for time), dense LU; for
  the model-based controller (:class:`ModelBasedLoop`) the plant's part from the ABA
  derivatives and only the torque by differences (one right-hand side per Jacobian, as the NN
  steppers).

Both are stepped by :func:`rodas`, which records on the output grid by dense output and never
changes a state inside a step's stages.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..control import StateFeedbackNN, has_network, has_observer
from ..kernels import rosenbrock as ros
from ..kernels.bundles import WORK_FIELDS, Columns, Work
from .engine import StepFailure, accept_step, clip_step, full_state, nn_arrays

_SAFETY, _MIN_FACTOR, _MAX_FACTOR = 0.9, 0.2, 6.0  # rodas.f: fac1 = 5, fac2 = 1/6


def _active_columns(sel: np.ndarray, n: int, observer: bool) -> np.ndarray:
    """The entries of xi = [x, t] the network's inputs depend on (sorted; m stands for time)."""
    m = 4 * n if observer else 2 * n
    cols: set[int] = set()
    for s in np.asarray(sel, dtype=np.int64):
        blk, j = divmod(int(s), n)
        vcol = 3 * n + j if observer else n + j
        cols |= {0: {j}, 1: {vcol}, 2: {j, m}, 3: {j, vcol, m}, 4: {m}, 5: {m}}[blk]
    return np.array(sorted(cols), dtype=np.int64)


class RosenbrockNN:
    """RODAS4 stages for :class:`StateFeedbackNN` / :class:`OutputFeedbackNN` (continuous time)."""

    def __init__(self, plant, controller: StateFeedbackNN, q0, dq0, horizon: float = 600.0):
        import pinocchio as pin

        net = controller.network
        assert net is not None  # StateFeedbackNN refuses None
        n, ell = controller.n, net.n_nodes
        self.n, self.ell, self.controller = n, ell, controller
        observer = has_observer(controller)
        self.observer = observer
        obs = controller.observer if has_observer(controller) else None
        self.obs = obs
        sel = net.inputs
        assert sel is not None  # RBFNetwork sets it
        grid = net.grid_levels is not None
        cols = _active_columns(sel, n, observer)
        nc = cols.shape[0]
        nb = ros.STAGES + nc
        m = 4 * n if observer else 2 * n
        self.m, self.nb = m, nb
        xc0 = controller.initial_state()
        self.size = 2 * n + xc0.shape[0]
        d = sel.shape[0]
        fshape = net._levels.shape if grid else (1, 1)
        S = ros.STAGES
        values: dict[str, Any] = nn_arrays(controller, q0, dq0, horizon)  # the kernels' arguments by name
        values.update(
            cols=cols,
            fric=np.zeros(n),  # the joint terms' slope is in dq_dv (jacobian), not here
            BV=np.zeros((nb, ell)),
            FS=np.zeros((S + 1, *fshape)),
            GC=np.zeros((max(nc, 1), *fshape)),
            MU=np.zeros(max(nc, 1)),
            EK=np.zeros(fshape),
            TU=np.zeros((nb, n)),
            GB=np.zeros((nb, nb)),
            DT=np.zeros((n, m + 2)),
            DSX=np.zeros((n, m + 2)),
            SJ=np.zeros(n),
            ZX=np.zeros((max(d, 1), max(nc, 1))),
            JS=np.zeros((m, m)),
            piv=np.zeros(m, dtype=np.int64),
            BJ=np.zeros((m, n)),
            FTX=np.zeros(m),
            UX=np.zeros((S, m)),
            W=np.zeros((S, nb, n)),
            WT=np.zeros((S, n)),
            YS=np.zeros((S, m)),
            AT=np.zeros((S, n)),
            BT=np.zeros((S, nb, n)),
            S2=np.zeros((S, n)),
            ynew=np.zeros(m),
            rhs=np.zeros(m),
            cb=np.zeros(nb),
            yx=np.zeros(m),
            ddq=np.zeros(n),
        )
        self.work = Work(*(values[k] for k in WORK_FIELDS))
        self.v = values  # the same arrays, for Python-side access
        self.yf, self.ynew, self.tau, self.TH, self.fric = (values[k] for k in ("yf", "ynew", "tau", "TH", "fric"))
        self.YS, self.ddq = values["YS"], values["ddq"]
        self.rho, self.lam = values["rho"], values["lambda1"]
        model, data = plant.model, plant.data
        self._plant = plant
        self._joint_terms = bool(getattr(plant, "has_joint_terms", False))
        if self._joint_terms:
            self._aba = plant.forward_dynamics
        else:
            self._aba = lambda q, v, tau: pin.aba(model, data, q, v, tau)
        self._derivatives = lambda q, v, tau: pin.computeABADerivatives(model, data, q, v, tau)
        self._data = data
        self.ddq0 = np.zeros(n)
        self._columns: tuple | None = None  # (recorder, its Columns bundle)
        self.njev = 0
        self.nfev = 0

    def set_tolerances(self, rtol: float, atol: float) -> None:
        self._rtol, self._atol = float(rtol), float(atol)

    def jacobian(self, t: float) -> None:
        """The Jacobian's parts at the current state ``(t, yf)``."""
        n = self.n
        ros.ros_jacobian(self.work, t)
        q, v = self.yf[:n], self.yf[n : 2 * n]
        p = self._plant
        tau = p.joint_torque(v, self.tau) if self._joint_terms else self.tau
        self.dq_dq, self.dq_dv, self.minv = self._derivatives(q, v, tau)
        self.ddq0[:] = self._data.ddq
        if self._joint_terms:
            # q'' = ABA(q, v, s tau - f(v)): d/dv gains -M^-1 diag(f'(v)), d/dtau is M^-1 diag(s)
            minv = np.array(self.minv)
            self.dq_dv = self.dq_dv - minv * p.joint_damping(v)[None, :]
            self.minv = minv * p.torque_scale[None, :] if p.torque_scale is not None else minv
        self.njev += 1
        self.nfev += 1

    def attempt(self, t: float, h: float) -> float:
        """One RODAS4 step of size ``h`` from ``t``: the scaled error norm (inf: failed)."""
        n, w = self.n, self.work
        if not ros.ros_prepare(w, t, h, self.ddq0, self.dq_dq, self.dq_dv, self.minv):
            return math.inf
        aba, tau, YS, ddq = self._aba, self.tau, self.YS, self.ddq
        stage = ros.ros_stage
        for i in range(1, ros.STAGES):
            ddq[:] = aba(YS[i, :n], YS[i, n : 2 * n], tau)
            stage(w, i, t, h, ddq)
        self.nfev += ros.STAGES - 1
        return ros.ros_error(w, self._rtol, self._atol)

    @property
    def new_state(self) -> np.ndarray:
        return self.ynew

    @property
    def fast_state(self) -> np.ndarray:
        return self.yf

    def fast_derivative(self) -> np.ndarray:
        """``[q', q'', (pi')]`` at the start of the step (after :meth:`jacobian`)."""
        n, y = self.n, self.yf
        out = np.concatenate((y[n : 2 * n], self.ddq0))
        if self.observer:
            p1, p2 = y[2 * n : 3 * n], y[3 * n :]
            assert self.obs is not None
            out = np.concatenate((out, *self.obs.derivative(p1, p2, y[:n])))
        return out

    def accept(self) -> None:
        ros.ros_accept(self.work)

    def record(self, rec, t: float, x: float | None = None, h: float = 0.0) -> None:
        """Append the outputs at ``t`` to ``rec``: at the step's start (``x`` None) or by dense
        output at ``t = t_n + x h`` of the step just computed (before :meth:`accept`)."""
        k = rec.k
        if self._columns is None or self._columns[0] is not rec:
            self._columns = (rec, Columns(*rec.columns()))
        ros.ros_record(self.work, k, t, -1.0 if x is None else float(x), self._columns[1])
        rec.t[k] = t
        rec.k = k + 1

    def state(self) -> np.ndarray:
        """The full closed-loop state ``[q, q', theta, (pi)]`` at ``t_n``."""
        return full_state(self.yf, self.TH, self.n)


class ModelBasedLoop:
    """The model-based closed loop ``[q', q''] = F(t, [q, q'])`` with the controller compiled
    (:func:`armbound.kernels.loop.mb_torque`): per evaluation the model's M, C and G, one kernel
    call and Pinocchio's ABA."""

    def __init__(self, plant, controller):
        from ..kernels import loop as kern

        self.n = plant.n
        self.model = controller.model
        self._args = (controller.kernel_law(600.0),)  # a user's own reference is tabulated over 600 s
        self._torque = kern.mb_torque
        self._fd = plant.forward_dynamics
        self._plant = plant
        self.tau, self.z1, self.z2 = np.zeros(self.n), np.zeros(self.n), np.zeros(self.n)
        self.nfev = 0

    def control(self, t: float, y: np.ndarray) -> bool:
        n, m = self.n, self.model
        q, dq = y[:n], y[n:]
        return self._torque(
            float(t),
            q,
            dq,
            m.mass_matrix(q),
            m.coriolis_matrix(q, dq),
            m.gravity(q),
            *self._args,
            self.tau,
            self.z1,
            self.z2,
        )

    def __call__(self, t: float, y: np.ndarray) -> np.ndarray:
        self.nfev += 1
        n = self.n
        if not self.control(t, y):
            return np.full(2 * n, np.nan)
        return np.concatenate((y[n:], self._fd(y[:n], y[n:], self.tau)))

    def jacobian(self, t: float, y: np.ndarray):
        """``(F(t, y), dF/dy, dF/dt)``: the plant's part from Pinocchio's ABA derivatives (with
        the plant's friction slope and actuator gain), the torque's by forward differences of
        the compiled torque alone, reusing the model's terms that a column does not change (M
        and G do not depend on q', none of them on t). One right-hand side: the base point (the
        torque's columns call the model and the kernel, not the plant's dynamics)."""
        n, m, torque, args = self.n, self.model, self._torque, self._args
        q, dq = y[:n], y[n:]
        Mq, Cq, Gq = m.mass_matrix(q), m.coriolis_matrix(q, dq), m.gravity(q)
        tau, z1, z2 = self.tau, self.z1, self.z2
        t = float(t)
        self.nfev += 1
        if not torque(t, q, dq, Mq, Cq, Gq, *args, tau, z1, z2):
            nan = np.full(2 * n, np.nan)
            return nan, np.full((2 * n, 2 * n), np.nan), nan
        tau0 = tau.copy()
        dtau = np.empty((n, 2 * n + 1))
        eps = math.sqrt(np.finfo(float).eps)
        for c in range(2 * n):
            d = eps * max(1.0, abs(y[c]))
            yp = y.copy()
            yp[c] += d
            qp, dqp = yp[:n], yp[n:]
            if c < n:
                torque(t, qp, dqp, m.mass_matrix(qp), m.coriolis_matrix(qp, dqp), m.gravity(qp), *args, tau, z1, z2)
            else:
                torque(t, qp, dqp, Mq, m.coriolis_matrix(qp, dqp), Gq, *args, tau, z1, z2)
            dtau[:, c] = (tau - tau0) / d
        dt = eps * max(1.0, abs(t))
        torque(t + dt, q, dq, Mq, Cq, Gq, *args, tau, z1, z2)
        dtau[:, 2 * n] = (tau - tau0) / dt
        tau[:] = tau0
        return plant_jacobian(self._plant, q, dq, tau0, dtau)

    def output(self, t: float, y: np.ndarray):
        from .engine import Sample

        n = self.n
        if not self.control(t, y):
            from ..control import NonFiniteInput

            raise NonFiniteInput(f"model_based controller: non-finite torque at t = {t!r}")
        return Sample(y[:n].copy(), y[n:].copy(), self.tau.copy(), self.z1.copy(), self.z2.copy(), np.zeros(0), None)


def plant_jacobian(plant, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, dtau: np.ndarray):
    """``(F, dF/dy, dF/dt)`` of ``[q', q''] = [q', ABA(q, q', tau(t, q, q'))]`` at the commanded
    torque ``tau`` with its derivative ``dtau`` = ``[dtau/dq, dtau/dq', dtau/dt]`` ``(n, 2n + 1)``:
    the plant's part from Pinocchio's ABA derivatives, with its friction slope and actuator gain
    (:meth:`armbound.sim.plant.PinocchioPlant.joint_torque`)."""
    import pinocchio as pin

    n = q.shape[0]
    joint = bool(getattr(plant, "has_joint_terms", False))
    applied = plant.joint_torque(dq, tau) if joint else tau
    dq_dq, dq_dv, minv = pin.computeABADerivatives(plant.model, plant.data, q, dq, applied)
    f0 = np.concatenate((dq, plant.data.ddq))
    minv = np.array(minv)
    dq_dv = np.array(dq_dv)
    if joint:
        dq_dv = dq_dv - minv * plant.joint_damping(dq)[None, :]
        if plant.torque_scale is not None:
            minv = minv * plant.torque_scale[None, :]
    J = np.zeros((2 * n, 2 * n))
    J[:n, n:] = np.eye(n)
    J[n:, :n] = dq_dq + minv @ dtau[:, :n]
    J[n:, n:] = dq_dv + minv @ dtau[:, n : 2 * n]
    ft = np.zeros(2 * n)
    ft[n:] = minv @ dtau[:, 2 * n]
    return f0, J, ft


class BaselineLoop:
    """The closed loop ``[q', q''] = F(t, [q, q'])`` of a baseline (computed torque, PD plus
    gravity: :mod:`armbound.control.baselines`) whose model is a Pinocchio plant: the torque
    from the controller, its Jacobian in closed form from Pinocchio's RNEA (computed torque is
    RNEA(q, q', q_d'' - Kd e' - Kp e)) or gravity derivatives, zero where the clamp holds the
    torque, and by a difference in t; the plant's part as :func:`plant_jacobian`. One
    right-hand side per Jacobian. A right-hand side computes the clamped torque alone (the
    controller's ``evaluate`` also forms z1 and z2, which only the output samples need), with
    the bounds computed once: the same torque in less time."""

    def __init__(self, plant, controller):
        self.n = plant.n
        self.c = controller
        self._plant = plant
        self._fd = plant.forward_dynamics
        self.nfev = 0
        self._empty = np.zeros(0)
        self._lower, self._upper = controller.torque_lower.copy(), controller.torque_upper.copy()

    def _torque(self, t: float, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(tau, raw)``: the clamped torque and the law before the clamp [N m] or [N], as the
        controller's ``evaluate`` computes them (a non-finite input is NonFiniteInput)."""
        if not (math.isfinite(t) and np.isfinite(q).all() and np.isfinite(dq).all()):
            self.c.check_inputs(t, q, dq)  # raises its NonFiniteInput
        raw = self.c.unclamped(t, q, dq)
        return np.clip(raw, self._lower, self._upper), raw

    def __call__(self, t: float, y: np.ndarray) -> np.ndarray:
        self.nfev += 1
        n = self.n
        q, dq = y[:n], y[n:]
        tau = self._torque(t, q, dq)[0]
        return np.concatenate((dq, self._fd(q, dq, tau)))

    def jacobian(self, t: float, y: np.ndarray):
        import pinocchio as pin

        n, c = self.n, self.c
        q, dq = y[:n], y[n:]
        self.nfev += 1
        tau, raw = self._torque(t, q, dq)
        free = ((raw > self._lower) & (raw < self._upper)).astype(float)
        model = c.model
        if c.kind == "computed_torque":
            ref = c.reference(t)
            a = ref.ddq - c.Kd * (dq - ref.dq) - c.Kp * (q - ref.q)
            dr_dq, dr_dv, M = (np.array(x) for x in pin.computeRNEADerivatives(model.model, model.data, q, dq, a))
            M = np.triu(M) + np.triu(M, 1).T
            dtq, dtv = dr_dq - M * c.Kp[None, :], dr_dv - M * c.Kd[None, :]
        else:
            dtq = np.array(pin.computeGeneralizedGravityDerivatives(model.model, model.data, q)) - np.diag(c.Kp)
            dtv = -np.diag(c.Kd)
        dt = math.sqrt(np.finfo(float).eps) * max(1.0, abs(float(t)))
        dtt = (c.unclamped(float(t) + dt, q, dq) - raw) / dt
        dtau = np.concatenate((dtq, dtv, dtt[:, None]), axis=1) * free[:, None]
        return plant_jacobian(self._plant, q, dq, tau, dtau)

    def output(self, t: float, y: np.ndarray):
        from .engine import Sample

        n = self.n
        out = self.c.evaluate(t, y[:n], y[n:], self._empty)
        return Sample(y[:n].copy(), y[n:].copy(), out.tau, out.z1, out.z2, np.zeros(0), None)


class RosenbrockGeneric:
    """RODAS4 on ``loop(t, y)`` with a forward-difference Jacobian (for closed loops of a small
    state: the model-based controller's is ``[q, q']``)."""

    def __init__(self, loop, y0: np.ndarray, output: Callable | None = None):
        self.loop = loop
        self.y = np.asarray(y0, dtype=float).copy()
        size = self.y.shape[0]
        self.size = size
        self.U = np.zeros((ros.STAGES, size))
        self.ynew = np.zeros(size)
        self.point = np.zeros(size)
        self.E = np.zeros((size, size))
        self.piv = np.zeros(size, dtype=np.int64)
        self.f0 = np.zeros(size)
        self.njev = 0
        self.nfev = 0
        self._output = output

    def set_tolerances(self, rtol: float, atol: float) -> None:
        self._rtol, self._atol = float(rtol), float(atol)

    def jacobian(self, t: float) -> None:
        if hasattr(self.loop, "jacobian"):
            before = self.loop.nfev
            self.f0[:], self.J, self.ft = self.loop.jacobian(t, self.y)
            self.njev += 1
            self.nfev += self.loop.nfev - before  # what the loop's own Jacobian evaluated
            return
        y, f = self.y, self.loop
        f0 = np.asarray(f(t, y), dtype=float)
        self.f0[:] = f0
        size = self.size
        J = np.empty((size, size))
        eps = np.sqrt(np.finfo(float).eps)
        for c in range(size):
            d = eps * max(1.0, abs(y[c]))
            yp = y.copy()
            yp[c] += d
            J[:, c] = (np.asarray(f(t, yp)) - f0) / d
        dt = eps * max(1.0, abs(t))
        self.ft = (np.asarray(f(t + dt, y)) - f0) / dt
        self.J = J
        self.nfev += size + 2
        self.njev += 1

    def attempt(self, t: float, h: float) -> float:
        if not ros.gen_prepare(self.J, h, self.E, self.piv):
            return math.inf
        y, U, point, f = self.y, self.U, self.point, self.loop
        ros.gen_stage(0, h, y, self.f0, self.ft, self.E, self.piv, U, point)
        for i in range(1, ros.STAGES):
            ros.gen_stage(i, h, y, f(t + ros.ALPHA[i] * h, point), self.ft, self.E, self.piv, U, point)
        self.nfev += ros.STAGES - 1
        self.ynew[:] = point
        err = ros.gen_error(y, self.ynew, U, self._rtol, self._atol)
        return err if math.isfinite(err) else math.inf

    @property
    def new_state(self) -> np.ndarray:
        return self.ynew

    @property
    def fast_state(self) -> np.ndarray:
        return self.y

    def fast_derivative(self) -> np.ndarray:
        return self.f0

    def accept(self) -> None:
        self.y = self.ynew.copy()

    def dense(self, x: float) -> np.ndarray:
        out = np.empty(self.size)
        ros.gen_dense(self.y, self.U, float(x), out)
        return out

    def record(self, rec, t: float, x: float | None = None, h: float = 0.0) -> None:
        y = self.y if x is None else self.dense(x)
        if self._output is None:
            raise TypeError("RosenbrockGeneric.record needs the output function (output=)")
        rec.record(t, self._output(t, y))

    def state(self) -> np.ndarray:
        return self.y.copy()


def make_implicit_stepper(loop, q0, dq0, horizon: float = 600.0, output: Callable | None = None):
    """The implicit stepper of ``loop``'s controller (``output(t, y)``: the samples of a generic
    loop)."""
    from ..control import ModelBasedController

    c = loop.controller
    if has_network(c):
        return RosenbrockNN(loop.plant, c, q0, dq0, horizon)
    if isinstance(c, ModelBasedController):
        mb = ModelBasedLoop(loop.plant, c)
        return RosenbrockGeneric(mb, np.concatenate((q0, dq0)), mb.output)
    from ..control.baselines import ComputedTorqueController, PDGravityController
    from .plant import PinocchioPlant

    if isinstance(c, (ComputedTorqueController, PDGravityController)) and isinstance(c.model, PinocchioPlant):
        bl = BaselineLoop(loop.plant, c)
        return RosenbrockGeneric(bl, np.concatenate((q0, dq0)), bl.output)
    return RosenbrockGeneric(loop, loop.initial_state(q0, dq0), output)


def rodas(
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
    """Integrate from ``t0`` to ``t_end`` with RODAS4, recording into ``rec`` at each ``t_out``
    (sorted, from ``t0``) by dense output. Returns the next step it would try."""
    stepper.set_tolerances(rtol, atol)
    t, j = t0, 0
    stepper.jacobian(t)
    while j < len(t_out) and t_out[j] <= t0:
        stepper.record(rec, float(t_out[j]))
        j += 1
    if rec is not None:
        rec.check_new()
    h = h0 if h0 is not None else _initial_step(stepper, rtol, atol, t0, t_end)
    rejected = False
    h_acc: float | None = None  # the last accepted step and its error, for the predictive control
    err_acc = 1.0
    while t < t_end:
        h, last = clip_step(t, h, t_end, max_step)
        err = stepper.attempt(t, h)
        if not math.isfinite(err):
            bad = np.flatnonzero(~np.isfinite(stepper.new_state))
            if bad.size and h < 1e-12 * max(1.0, abs(t)):
                raise StepFailure(f"non-finite state at t = {t + h:.6g} s", int(bad[0]))
            err = 1e10
        if err <= 1.0:
            factor = _MAX_FACTOR if err == 0.0 else min(_MAX_FACTOR, max(_MIN_FACTOR, _SAFETY * err**-0.25))
            if h_acc is not None and err > 0.0:
                # Gustafsson's predictive control (rodas.f, PRED): the smaller of the two steps
                pred = (h / h_acc) * (err_acc / err**2) ** 0.25 * _SAFETY
                factor = min(factor, min(_MAX_FACTOR, max(_MIN_FACTOR, pred)))
            h_acc, err_acc = h, max(1e-2, err)
            if rejected:
                factor = min(1.0, factor)
            t_new = t_end if last else t + h
            j = accept_step(stepper, rec, t_out, j, t, h, t_new, stats)
            t = t_new
            if t < t_end:
                stepper.jacobian(t)
            h *= factor
            rejected = False
            if progress is not None:
                progress(t)
        else:
            h *= max(_MIN_FACTOR, _SAFETY * err**-0.25)
            rejected = True
            stats.rejected += 1
    return h


def _initial_step(stepper, rtol, atol, t0, t_end) -> float:
    """A first step from the size of the fast state and its derivative (Hairer, Norsett and
    Wanner's first guess, for order 4); the step-size control corrects it within a few steps."""
    y = stepper.fast_state
    f = stepper.fast_derivative()
    scale = atol + np.abs(y) * rtol
    d0 = np.sqrt(np.mean((y / scale) ** 2))
    d1 = np.sqrt(np.mean((f / scale) ** 2))
    h = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    return min(h, t_end - t0)
