"""Closed-loop simulation: plant and controller states integrated together.

The integrated state is ``y = [q, q', xc]`` where ``xc`` holds the controller's internal states
(network weights, observer). The right-hand side is a pure function of ``(t, y)``: nothing is
updated or logged inside the integrator's stages. The solver is stepped one accepted step at a
time and its dense output is sampled on the output grid; only per-sample summaries are kept
(``||theta_hat_i||``, never the weights themselves), so memory does not grow with ``n * l * steps``.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np

from ..control import Controller, NonFiniteInput
from ..errors import LeftEnvelope
from .engine import GenericStepper, Sample, StepFailure, dopri5, make_stepper
from .implicit import make_implicit_stepper, rodas
from .plant import PinocchioPlant
from .realtime import DifferenceVelocity, SampledController
from .signals import deferred_signals

if TYPE_CHECKING:
    from .spec import RunSpec, SimulationSettings


def _scipy_method(name: str):
    """scipy's solver class ``name`` (RK45, DOP853 or RK23), imported when the scipy engine runs."""
    from scipy import integrate

    return {"RK45": integrate.RK45, "DOP853": integrate.DOP853, "RK23": integrate.RK23}[name]


@dataclass
class Trajectory:
    """Sampled closed-loop signals, one row per output time.

    Attributes:
        t: times [s], shape ``(N,)``.
        q, dq: plant state [rad] / [m] and [rad/s] / [m/s], ``(N, n)``.
        q_d, dq_d: reference, ``(N, n)``.
        z1, z2: tracking and velocity errors, ``(N, n)``.
        mu: applied torque [N m] / [N], ``(N, n)``.
        theta_norm: ``||theta_hat_i||`` per joint, ``(N, n)`` or ``(N, 0)`` without a network.
        dq_hat: observer velocity estimate, ``(N, n)``, or ``None`` without an observer.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_d: np.ndarray
    dq_d: np.ndarray
    z1: np.ndarray
    z2: np.ndarray
    mu: np.ndarray
    theta_norm: np.ndarray
    dq_hat: np.ndarray | None


@dataclass
class SolverStats:
    """Integrator statistics."""

    method: str
    rtol: float
    atol: float
    engine: str = "implicit"
    nfev: int = 0
    njev: int = 0
    steps: int = 0
    rejected: int = 0
    min_step: float = float("inf")
    max_step: float = 0.0


@dataclass
class SimulationResult:
    """A finished (or stopped) run.

    Attributes:
        trajectory: the sampled signals up to where the run got.
        complete: ``True`` when the run reached its final time.
        message: why it stopped early, empty when complete.
        duration: requested final time [s].
        wall_time: wall-clock time of the integration [s].
        stats: solver statistics.
        torque_lower, torque_upper: the controller's guaranteed bounds [N m] / [N].
        final_state: ``y`` at the last sample (plant and controller states).
    """

    trajectory: Trajectory
    complete: bool
    message: str
    duration: float
    wall_time: float
    stats: SolverStats
    torque_lower: np.ndarray
    torque_upper: np.ndarray
    final_state: np.ndarray = field(repr=False)


class ClosedLoop:
    """The closed-loop vector field ``y' = F(t, y)`` for a plant and a controller."""

    def __init__(self, plant: PinocchioPlant, controller: Controller):
        if plant.n != controller.n:
            raise ValueError(f"plant has {plant.n} joints, the controller {controller.n}")
        self.plant = plant
        self.controller = controller
        self.n = plant.n
        self.nfev = 0

    def initial_state(self, q0: np.ndarray, dq0: np.ndarray) -> np.ndarray:
        return np.concatenate((q0, dq0, self.controller.initial_state()))

    def split(self, y: np.ndarray):
        n = self.n
        return y[:n], y[n : 2 * n], y[2 * n :]

    def control(self, t: float, y: np.ndarray):
        q, dq, xc = self.split(y)
        c = self.controller
        return c.evaluate(t, q, dq if c.uses_velocity else None, xc)

    def __call__(self, t: float, y: np.ndarray) -> np.ndarray:
        self.nfev += 1
        q, dq, _ = self.split(y)
        out = self.control(t, y)
        ddq = self.plant.forward_dynamics(q, dq, out.tau)
        return np.concatenate((dq, ddq, out.xc_dot))


#: Without ``simulation.velocity_cap``, the cap is this many times each joint's URDF velocity
#: limit: far above anything an actuator delivers, so it catches a blow-up and nothing else (the
#: paper's IV-C reaches 10x on joint 2 while |q3| < 0.2 m).
VELOCITY_CAP_FACTOR = 100.0


@dataclass
class Envelope:
    """Where a run may go: ``lower <= q <= upper`` and ``|q'| <= velocity_cap``, per joint.

    Attributes:
        lower, upper: the URDF position limits minus and plus ``margin`` [rad] / [m].
        velocity_cap: [rad/s] / [m/s] (``inf``: none).
        margin: [rad] / [m]; names, units: the joints', for the messages.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity_cap: np.ndarray
    margin: float
    names: list[str]
    units: list[str]

    @classmethod
    def of(cls, plant, sim) -> Envelope:
        margin = float(sim.limit_margin)
        if sim.velocity_cap is not None:
            cap = np.full(plant.n, float(sim.velocity_cap))
        else:
            vl = np.asarray(plant.velocity_limit, dtype=float)
            cap = np.where(np.isfinite(vl) & (vl > 0), VELOCITY_CAP_FACTOR * vl, np.inf)
        return cls(
            plant.lower - margin, plant.upper + margin, cap, margin, list(plant.joint_names), list(plant.joint_units)
        )

    def violation(self, t: np.ndarray, q: np.ndarray, dq: np.ndarray) -> tuple[int, str] | None:
        """The first sample outside the envelope: ``(row, one-line message)``, or ``None``."""
        bad = (
            ~np.isfinite(q) | (q < self.lower) | (q > self.upper) | ~np.isfinite(dq) | (np.abs(dq) > self.velocity_cap)
        )
        if not bad.any():
            return None
        r, j = (int(x) for x in np.argwhere(bad)[0])
        return r, self._message(t, q, dq, r, j)

    def _message(self, t, q, dq, r: int, j: int) -> str:
        name, unit, v, w = self.names[j], self.units[j], q[r, j], dq[r, j]
        where = f"left the envelope at t = {t[r]:.6g} s: {name}"
        if not np.isfinite(v) or not np.isfinite(w):
            return f"{where} has a non-finite state (q = {v}, q' = {w})"
        if v < self.lower[j]:
            return (
                f"{where} q = {v:.4g} {unit}, below its lower limit {self.lower[j] + self.margin:.4g} "
                f"{unit} minus the margin {self.margin:g} {unit} (simulation.limit_margin)"
            )
        if v > self.upper[j]:
            return (
                f"{where} q = {v:.4g} {unit}, above its upper limit {self.upper[j] - self.margin:.4g} "
                f"{unit} plus the margin {self.margin:g} {unit} (simulation.limit_margin)"
            )
        return (
            f"{where} |q'| = {abs(w):.4g} {unit}/s, above the velocity cap {self.velocity_cap[j]:.4g} "
            f"{unit}/s (simulation.velocity_cap)"
        )


class _Recorder:
    """Keeps per-sample summaries (never the weights); stops the run when a new sample leaves
    the envelope (:meth:`check_new`)."""

    def __init__(self, loop: ClosedLoop, n_samples: int, envelope: Envelope | None = None):
        n = loop.n
        c = loop.controller
        self.loop = loop
        self.envelope = envelope
        self.checked = 0
        self.k = 0
        self.t = np.empty(n_samples)
        self.arrays = {k: np.empty((n_samples, n)) for k in ("q", "dq", "q_d", "dq_d", "z1", "z2", "mu")}
        xc0 = c.initial_state()
        self.theta_norm = np.empty((n_samples, len(c.theta_norms(xc0))))
        self.dq_hat = np.empty((n_samples, n)) if c.velocity_estimate(xc0) is not None else None

    def columns(self) -> tuple[np.ndarray, ...]:
        """The output arrays a compiled recorder writes row by row: q, q', q_d, q_d', z1, z2, the
        torque, the weight norms and the velocity estimate (the weight norms again, unwritten,
        without an observer)."""
        a = self.arrays
        dq_hat = self.dq_hat if self.dq_hat is not None else self.theta_norm
        return (a["q"], a["dq"], a["q_d"], a["dq_d"], a["z1"], a["z2"], a["mu"], self.theta_norm, dq_hat)

    def record(self, t: float, s: Sample) -> None:
        k = self.k
        ref = self.loop.controller.reference(t)
        a = self.arrays
        self.t[k] = t
        a["q"][k], a["dq"][k], a["q_d"][k], a["dq_d"][k] = s.q, s.dq, ref.q, ref.dq
        a["z1"][k], a["z2"][k], a["mu"][k] = s.z1, s.z2, s.tau
        self.theta_norm[k] = s.theta_norm
        if self.dq_hat is not None:
            self.dq_hat[k] = s.dq_hat
        self.k += 1

    def check_new(self) -> None:
        """Raise :class:`LeftEnvelope` if a sample recorded since the last call is outside the
        envelope; the recording then ends with that sample."""
        k0, k = self.checked, self.k
        self.checked = k
        if self.envelope is None or k == k0:
            return
        found = self.envelope.violation(self.t[k0:k], self.arrays["q"][k0:k], self.arrays["dq"][k0:k])
        if found is not None:
            self.k = self.checked = k0 + found[0] + 1
            raise LeftEnvelope(found[1])

    def trajectory(self) -> Trajectory:
        k = self.k
        a = {key: v[:k] for key, v in self.arrays.items()}
        return Trajectory(
            self.t[:k], theta_norm=self.theta_norm[:k], dq_hat=None if self.dq_hat is None else self.dq_hat[:k], **a
        )


#: What a run may need before it starts: the output samples' memory [bytes] and the number of
#: steps the step limit or the control rate forces (a lower bound of the steps taken).
MAX_SAMPLE_BYTES = 2 * 2**30
MAX_FORCED_STEPS = 10**8


def check_budget(setup: RunSpec, duration: float | None = None) -> None:
    """Raise :class:`armbound.errors.ConfigError` when a run of ``duration`` [s] (default: the
    file's) would need more than :data:`MAX_SAMPLE_BYTES` for its output samples or more than
    :data:`MAX_FORCED_STEPS` steps forced by ``max_step`` or ``control_rate``; the message gives
    what it would need."""
    from ..errors import ConfigError

    sim = setup.simulation
    t_end = float(sim.duration if duration is None else duration)
    where = setup.source if setup.source is not None else setup.name
    n = setup.plant.n
    samples = math.floor(t_end / sim.output_dt + 1e-9) + 2
    need = samples * (10 * n + 1) * 8
    if need > MAX_SAMPLE_BYTES:
        raise ConfigError(
            where,
            "simulation.output_dt",
            f"{samples:,} samples of {n} joints over {t_end:g} s would need about "
            f"{need / 2**30:.3g} GiB; at most {MAX_SAMPLE_BYTES / 2**30:g} GiB: raise output_dt or "
            "shorten the run",
            sim.output_dt,
        )
    if sim.mode == "sampled":
        periods = t_end * sim.control_rate
        if periods > MAX_FORCED_STEPS:
            raise ConfigError(
                where,
                "simulation.control_rate",
                f"{periods:.3g} control periods over {t_end:g} s; at most {MAX_FORCED_STEPS:.0e}: "
                "lower the rate or shorten the run",
                sim.control_rate,
            )
    if math.isfinite(sim.max_step) and t_end / sim.max_step > MAX_FORCED_STEPS:
        raise ConfigError(
            where,
            "simulation.max_step",
            f"forces at least {t_end / sim.max_step:.3g} steps over {t_end:g} s; at most "
            f"{MAX_FORCED_STEPS:.0e}: raise max_step or shorten the run",
            sim.max_step,
        )


def simulate(
    setup: RunSpec,
    duration: float | None = None,
    progress: Callable[[float], None] | None = None,
    samples: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], float | None] | None = None,
) -> SimulationResult:
    """Integrate the closed loop of ``setup`` from 0 to ``duration`` [s] (default: the file's).

    ``progress(t)`` is called after every accepted step. ``samples(t, q, q_d, mu)``, when given,
    is called at the same places with the samples recorded since its last call (read-only views
    of the recording: times [s], ``q`` and ``q_d`` [rad] / [m], the torque [N m] / [N]; never a
    state inside a step; the live view, :mod:`armbound.viz.live`); it returns the simulated time
    [s] before which it has no use for a call (None: the next step). A failure of the integrator or a
    non-finite state stops the run; the samples up to there are kept and the result is marked
    incomplete. ``KeyboardInterrupt`` does the same, with ``message = "interrupted"``.
    """
    sim = setup.simulation
    t_end = float(sim.duration if duration is None else duration)
    check_budget(setup, t_end)
    loop = ClosedLoop(setup.plant, setup.controller)
    y0 = loop.initial_state(setup.q0, setup.dq0)
    n_out = int(np.floor(t_end / sim.output_dt + 1e-9)) + 1
    t_out = np.arange(n_out) * sim.output_dt
    if t_out[-1] < t_end - 1e-12:
        t_out = np.append(t_out, t_end)
    runner_class = RUNNERS[runner_kind(sim)]
    stats = SolverStats(runner_class.method or sim.method, sim.rtol, sim.atol, runner_class.engine)
    complete, message = False, ""
    start = time.perf_counter()
    notice = _CompileNotice()
    rec = _Recorder(loop, len(t_out), Envelope.of(setup.plant, sim))
    if samples is not None:
        progress = _with_samples(rec, progress, samples)
    # a signal waits for the run's next step (sim/signals.py), also while numba compiles below
    with deferred_signals() as check:
        runner = runner_class(loop, setup, t_end, y0)
        try:
            complete, message = runner.run(t_end, t_out, sim, rec, _checked(progress, check), stats)
            check()
        except (StepFailure, NonFiniteInput, LeftEnvelope) as exc:
            message = str(exc)
            idx = getattr(exc, "index", None)
            if idx is not None and idx < 2 * loop.n:
                message += f" ({setup.plant.joint_names[idx % loop.n]}, {'q' if idx < loop.n else 'velocity'})"
        except KeyboardInterrupt:  # in the run: complete stays False; after its last step: True
            message = "interrupted"
        finally:
            notice.cancel()
    wall = time.perf_counter() - start
    runner.count(stats)
    return SimulationResult(
        rec.trajectory(),
        complete,
        message,
        t_end,
        wall,
        stats,
        setup.controller.torque_lower,
        setup.controller.torque_upper,
        runner.state(),
    )


def _checked(progress, check: Callable[[], None]) -> Callable[[float], None]:
    """``progress`` (None: nothing), after ``check``: the held signal's handler, if one came."""
    if progress is None:
        return lambda t: check()

    def checked(t: float) -> None:
        check()
        progress(t)

    return checked


def _with_samples(rec: _Recorder, progress, samples) -> Callable[[float], None]:
    """``progress``, followed by ``samples`` with the rows ``rec`` has recorded since, once the
    step reaches the time ``samples`` last asked for (a step costs a comparison until then)."""
    seen = [0]
    due = [-math.inf]
    columns = [rec.t, rec.arrays["q"], rec.arrays["q_d"], rec.arrays["mu"]]

    def progress_and_samples(t: float) -> None:
        if progress is not None:
            progress(t)
        if t < due[0]:
            return
        k0, k = seen[0], rec.k
        if k > k0:
            seen[0] = k
            views = [v[k0:k] for v in columns]
            for v in views:
                v.flags.writeable = False
            wanted = samples(*views)
            due[0] = -math.inf if wanted is None else float(wanted)

    return progress_and_samples


class _CompileNotice:
    """One line on stderr when numba compiles one of armbound's kernels: a real miss of its disk
    cache, which happens once after an install (or an edit of the kernels) and takes 20-60 s.
    It listens to numba's ``numba:compile`` event, which numba fires only when it compiles (not
    when it loads a kernel from its cache); the bundles' constructors are cached as the kernels
    are (:mod:`armbound.kernels.bundles`), and numba's own helpers are not armbound's kernels and
    print nothing. Printed at most once per process."""

    shown = False
    MESSAGE = "armbound: compiling the numerical kernels; once after an install (numba caches them), 20-60 s"

    def __init__(self) -> None:
        from numba.core import event

        notice = self

        class _Listener(event.Listener):
            def on_start(self, ev) -> None:
                notice.compiling(ev.data.get("dispatcher"))

            def on_end(self, ev) -> None:
                pass

        self._listener = _Listener()
        self._registered = True
        event.register("numba:compile", self._listener)

    @staticmethod
    def is_kernel(dispatcher) -> bool:
        """Whether ``dispatcher`` is one of armbound's compiled functions."""
        module = getattr(getattr(dispatcher, "py_func", None), "__module__", None) or ""
        return module.startswith("armbound.")

    def compiling(self, dispatcher) -> None:
        if _CompileNotice.shown or not self.is_kernel(dispatcher):
            return
        _CompileNotice.shown = True
        print(self.MESSAGE, file=sys.stderr, flush=True)

    def cancel(self) -> None:
        if self._registered:
            from numba.core import event

            event.unregister("numba:compile", self._listener)
            self._registered = False


@contextmanager
def compile_notice():
    """Print :class:`_CompileNotice`'s line if armbound's kernels compile inside the block."""
    notice = _CompileNotice()
    try:
        yield notice
    finally:
        notice.cancel()


def _finished(rec: _Recorder, n_out: int) -> tuple[bool, str]:
    if rec.k == n_out:
        return True, ""
    return False, f"stopped at t = {rec.t[rec.k - 1]:.6g} s before the last sample"


class Runner(Protocol):
    """How ``simulate`` drives one engine: built from the loop, the setup, the final time [s] and
    the initial state ``y0``; :meth:`run` integrates and records the samples, :meth:`state` is
    the state where it stopped, :meth:`count` puts the engine's own counts into the statistics.
    ``method``: the integration method's name (None: ``simulation.method``); ``engine``: the
    name ``SolverStats.engine`` reports."""

    method: ClassVar[str | None]
    engine: ClassVar[str]

    def __init__(self, loop: ClosedLoop, setup: RunSpec, t_end: float, y0: np.ndarray) -> None: ...

    def run(self, t_end, t_out, sim, rec, progress, stats) -> tuple[bool, str]: ...

    def state(self) -> np.ndarray: ...

    def count(self, stats: SolverStats) -> None: ...


class _FastRun:
    """armbound's Dormand-Prince engine (:mod:`armbound.sim.engine`)."""

    method: ClassVar[str | None] = None
    engine: ClassVar[str] = "fast"

    def __init__(self, loop: ClosedLoop, setup: RunSpec, t_end: float, y0: np.ndarray):
        self.stepper = make_stepper(loop, setup.q0, setup.dq0, t_end + 1.0)

    def count(self, stats: SolverStats) -> None:
        """The Dormand-Prince loop counts its evaluations as it steps."""

    def run(self, t_end, t_out, sim, rec, progress, stats) -> tuple[bool, str]:
        dopri5(self.stepper, t_end, sim.rtol, sim.atol, sim.max_step, t_out, rec, progress, stats)
        return _finished(rec, len(t_out))

    def state(self) -> np.ndarray:
        return self.stepper.state()


class _ImplicitRun:
    """armbound's RODAS4 engine (:mod:`armbound.sim.implicit`)."""

    method: ClassVar[str | None] = "RODAS4"
    engine: ClassVar[str] = "implicit"

    def __init__(self, loop: ClosedLoop, setup: RunSpec, t_end: float, y0: np.ndarray):
        gen = GenericStepper(loop, y0)
        self.stepper = make_implicit_stepper(loop, setup.q0, setup.dq0, t_end + 1.0, gen.output)

    def count(self, stats: SolverStats) -> None:
        """The stepper's right-hand-side and Jacobian evaluations."""
        stats.nfev, stats.njev = self.stepper.nfev, self.stepper.njev

    def run(self, t_end, t_out, sim, rec, progress, stats) -> tuple[bool, str]:
        rodas(self.stepper, t_end, sim.rtol, sim.atol, sim.max_step, t_out, rec, progress, stats)
        return _finished(rec, len(t_out))

    def state(self) -> np.ndarray:
        return self.stepper.state()


class _ScipyRun:
    """scipy's solver classes, stepped one accepted step at a time and sampled by dense output."""

    method: ClassVar[str | None] = None
    engine: ClassVar[str] = "scipy"

    def __init__(self, loop: ClosedLoop, setup: RunSpec, t_end: float, y0: np.ndarray):
        self.loop = loop
        self.y = y0.copy()
        self.sampler = GenericStepper(loop, y0)

    def count(self, stats: SolverStats) -> None:
        """scipy's solver calls the loop: its evaluations are the loop's count."""
        stats.nfev = self.loop.nfev

    def run(self, t_end, t_out, sim, rec, progress, stats) -> tuple[bool, str]:
        solver = _scipy_method(sim.method)(
            self.loop, 0.0, self.y, t_end, rtol=sim.rtol, atol=sim.atol, max_step=sim.max_step
        )
        rec.record(0.0, self.sampler.output(0.0, self.y))
        rec.check_new()
        j = 1
        while solver.status == "running":
            t_old = solver.t
            msg = solver.step()
            if solver.status == "failed":
                return False, f"integrator failed at t = {solver.t:.6g} s: {msg}"
            if not np.all(np.isfinite(solver.y)):
                raise StepFailure(
                    f"non-finite state at t = {solver.t:.6g} s", int(np.flatnonzero(~np.isfinite(solver.y))[0])
                )
            h = solver.t - t_old
            stats.steps += 1
            stats.min_step = min(stats.min_step, h)
            stats.max_step = max(stats.max_step, h)
            if j < len(t_out) and t_out[j] <= solver.t:
                dense = solver.dense_output()
                while j < len(t_out) and t_out[j] <= solver.t:
                    y = solver.y if t_out[j] == solver.t else dense(t_out[j])
                    rec.record(float(t_out[j]), self.sampler.output(float(t_out[j]), y))
                    j += 1
                rec.check_new()
            self.y = solver.y.copy()
            if progress is not None:
                progress(solver.t)
        return _finished(rec, len(t_out))

    def state(self) -> np.ndarray:
        return self.y.copy()


class _SampledRun:
    """The controller as a sampled-data step at ``control_rate`` with zero-order hold; the plant
    alone is integrated between samples by the Dormand-Prince engine (restarted at each sample,
    where the torque jumps). The measurement model: q rounded to the encoder resolution
    ``quantization_q``, plus Gaussian noise ``noise_q`` from ``seed``, reaching the controller
    ``delay_samples`` periods late (with ``delay_compensation``, the controller evaluates its
    reference at the measurement's time); the velocity the controller gets is the true one,
    q_d' plus the filtered difference of the measured tracking error, or (output feedback) its
    observer's."""

    method: ClassVar[str | None] = None
    engine: ClassVar[str] = "fast"  # the plant between samples: the Dormand-Prince engine

    def __init__(self, loop: ClosedLoop, setup: RunSpec, t_end: float, y0: np.ndarray):
        sim = setup.simulation
        self.loop = loop
        self.dt = 1.0 / sim.control_rate
        self.rt = SampledController(loop.controller, self.dt, t_end + 1.0)
        self.rng = np.random.default_rng(sim.seed)
        self.noise = float(sim.noise_q)
        self.quantum = float(sim.quantization_q)
        self.delay = int(sim.delay_samples)
        #: [s] how far back the controller evaluates its reference (docs/method.md, "Delay")
        self.lag = self.delay * self.dt if sim.delay_compensation else 0.0
        n = loop.n
        self.n = n
        tau_v = sim.velocity_filter if sim.velocity_filter is not None else 2.0 * self.dt
        self.difference = DifferenceVelocity(n, self.dt, tau_v) if sim.velocity == "difference" else None
        self._queue: deque = deque(maxlen=self.delay + 1)  # the last delay + 1 measurements
        self.tau = np.zeros(n)
        fd = loop.plant.forward_dynamics

        def plant_rhs(t, y):
            return np.concatenate((y[n:], fd(y[:n], y[n:], self.tau)))

        self.stepper = GenericStepper(plant_rhs, np.concatenate((setup.q0, setup.dq0)))

    def run(self, t_end, t_out, sim, rec, progress, stats) -> tuple[bool, str]:
        dt, n, rt = self.dt, self.n, self.rt
        uses_v = self.loop.controller.uses_velocity
        ref = self.loop.controller.reference
        n_steps = int(np.floor(t_end / dt + 1e-9))
        every = int(round(sim.output_dt / dt))
        expected = n_steps // every + 1
        h = None
        empty = np.zeros(0)
        for k in range(n_steps + 1):
            t = k * dt
            y = self.stepper.y
            q, dq = y[:n].copy(), y[n:].copy()
            q_meas, dq_meas = self._measure(t, q, dq)
            if k % every == 0:
                norms, v_hat = rt.theta_norms(), rt.velocity_estimate()
            # the reference at the time the measurement was taken (the first one is held till then)
            tau = rt.step(max(t - self.lag, 0.0), q_meas, dq_meas if uses_v else None)
            if k % every == 0:
                rec.record(t, Sample(q, dq, tau, q - ref(t).q, rt.z2.copy(), norms, v_hat))
                rec.check_new()
            if k == n_steps:
                break
            self.tau[:] = tau
            h = dopri5(
                self.stepper, t + dt, sim.rtol, sim.atol, min(sim.max_step, dt), empty, None, None, stats, t0=t, h0=h
            )
            if progress is not None:
                progress(t + dt)
        if rec.k == expected:
            return True, ""
        return False, f"stopped at t = {rec.t[rec.k - 1]:.6g} s before the last sample"

    def _measure(self, t: float, q: np.ndarray, dq: np.ndarray):
        """(q, q') as the controller receives them this period, measured at ``t`` [s]."""
        qm = np.round(q / self.quantum) * self.quantum if self.quantum > 0 else q
        if self.noise > 0:
            qm = qm + self.noise * self.rng.standard_normal(self.n)
        if self.difference is not None:
            # the filtered difference of the tracking error, plus the reference's own velocity:
            # the filter's lag then acts on the error alone (as the rate rule models it), not on
            # the reference's motion (docs/method.md, "What the controller measures")
            r = self.loop.controller.reference(t)
            vm = r.dq + self.difference.update(qm - r.q)
        else:
            vm = dq
        if self.delay == 0:
            return qm, vm
        self._queue.append((qm, vm))
        return self._queue[0]  # the oldest kept: delay periods ago (the first one at the start)

    def state(self) -> np.ndarray:
        return np.concatenate((self.stepper.y, self.rt.xc))

    def count(self, stats: SolverStats) -> None:
        """The plant's Dormand-Prince steps count their evaluations as they go."""


#: The runner of each kind of run (:func:`runner_kind`): the sampled-data loop, or the
#: continuous-time engine that ``simulation.engine`` names.
RUNNERS: dict[str, type[Runner]] = {
    "sampled": _SampledRun,
    "implicit": _ImplicitRun,
    "fast": _FastRun,
    "scipy": _ScipyRun,
}


def runner_kind(sim: SimulationSettings) -> str:
    """The key of ``sim``'s runner in :data:`RUNNERS`: ``"sampled"`` for a sampled-data loop
    (whatever the engine), else ``simulation.engine``."""
    return "sampled" if sim.mode == "sampled" else sim.engine
