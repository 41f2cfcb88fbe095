"""Whether a joint's z2 loop fits the control rate and the observer, checked before a run.

Near the reference the bounded law (30)/(43) acts on each joint's velocity error as
``M_ii z2_i' = -K1_i tanh(z2_i) + ...``, a first-order loop of rate ``K1_i / M_ii`` [1/s]. Its
linear part limits how slow the rest of the loop may be:

* **sampled at period dt, zero-order hold**: ``z2[k+1] = (1 - dt K1 / M) z2[k]`` overshoots for
  ``dt K1 / M > 1`` and diverges for ``dt K1 / M > 2``; the tanh then bounds it to a chatter
  between the torque bounds. The rule asks ``dt K1_i / M_ii <= 1``.
* **the high-gain observer**: the estimate is ``q'/(rho^2 s^2 + lambda1 rho s + 1)``, and the loop
  ``rho^2 s^3 + lambda1 rho s^2 + s + K1 / M`` is Hurwitz iff ``rho K1 / M < lambda1``. The
  rule asks half of that: ``rho K1_i / M_ii <= lambda1 / 2``, where M_ii is here the joint's
  inertia with the other joints free, ``1 / (M^-1)_ii``: near a pose where two axes line up
  (the Panda's joints 1 and 3, 14 and 30 times lighter than M_ii) the observer meets that
  light mode: checked on the diagonal M_ii, the Panda's joint 1 tracked 1.6 times worse with
  the network learning than without.

A third rule is static. Until the network has learned it, the feedback alone,
``-tanh(z1) - K1 tanh(z2)``, must hold the arm against gravity, or the arm sags far off the
reference and the learning starts from a large error: the rule asks
``1 + K1_i >= max |G_i(q_d(t))|`` along the reference (the model-free controllers learn G; this
check uses the URDF before the run only).

A fourth is the sampled observer: held between samples, its estimate of q' is a derivative
filtered at 1 / rho, which a loop of period dt can only realise for ``rho >= dt``.

``M_ii`` is the smallest diagonal entry of the joint-space inertia along the reference (the
lightest the joint gets), from the URDF, before the run. The torque bounds do not depend on any
of this: a joint that breaks the rule chatters inside its bounds, it never leaves them.

Where the gains file leaves ``K1`` out, :func:`rule_gains` chooses it by the same rule, per joint:

    K1_i = max(min(0.5 effort_i, w M_ii, [lambda1 / (4 rho_i)] M_eff_i), 1.25 max |G_i| - 1)

with ``w = 0.25 / dt``, dt the control period in sampled mode and 1 ms in continuous time (gains
a 1 kHz loop can realise), ``M_eff_i = min 1 / (M^-1)_ii``, and the bracket only for an observer
whose rho is given or, sampled, at least dt. Half the effort is left to the network term, which
must learn gravity. Without ``K``, ``K_i = min(50, 3 K1_i / max M_ii)``: the z1 loop (rate K / 2)
stays at most 1.5 times as fast as the slowest z2 loop. Without ``observer.rho``,
``rho_i = lambda1 M_eff_i / (4 K1_i)``, at least dt in sampled mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.layouts import reference_span

#: The rule's limits on dt K1 / M_ii (sampled) and on rho K1 / M_ii / lambda1 (observer).
SAMPLED_LIMIT, OBSERVER_LIMIT = 1.0, 0.5
#: :func:`rule_gains`: the share of a joint's effort given to the feedback K1, the chosen
#: dt K1 / M_ii (a quarter of the limit), the rate [Hz] continuous runs are chosen for, the
#: margin on gravity, and the largest K [1/s].
EFFORT_SHARE, CHOSEN_DT_RATIO, CONTINUOUS_RATE, HOLD_MARGIN, K_MAX = 0.5, 0.25, 1000.0, 1.25, 50.0
#: :func:`rule_gains`: K_i <= K_RATIO K1_i / max M_ii: the z1 loop (rate K / 2) at most 1.5 times
#: as fast as the slowest z2 loop (K1 / max M_ii). Measured on six arms, K_RATIO = 1 and K_MAX = 20
#: left max |z1| over [10, 20] s at 0.035-0.085 rad on four of them; 3 and 50 at 0.014-0.027.
K_RATIO = 3.0


@dataclass(frozen=True)
class RateViolation:
    """A joint whose z2 loop is too fast for the control rate or the observer.

    Attributes:
        joint: its name; index: its position.
        ratio: ``"dt K1 / M_ii"``, ``"rho K1 / M_ii"`` or ``"(1 + K1) / max |G|"``; value: the
            ratio's value; limit: the rule's bound on it.
        message: one line that names the joint, the ratio and the values that would satisfy it.
    """

    joint: str
    index: int
    ratio: str
    value: float
    limit: float
    message: str


@dataclass(frozen=True)
class AlongReference:
    """The robot's inertia and gravity along the reference, from one pass over it.

    Attributes (per joint):
        m_min, m_max: ``min_t`` and ``max_t M_ii(q_d(t))`` [kg m^2] or [kg].
        m_eff: ``min_t 1 / (M^-1)_ii``, the joint's inertia while the others move freely
            (lighter than M_ii where two axes nearly line up).
        g_max: ``max_t |G_i(q_d(t))|`` [N m] or [N].
    """

    m_min: np.ndarray
    m_max: np.ndarray
    m_eff: np.ndarray
    g_max: np.ndarray
    minv: np.ndarray | None = None
    """``M^-1(q_d(t))`` at each sample, ``(samples, n, n)`` (for :func:`seen_inertia`)."""


def along_reference(plant, reference, duration: float, samples: int = 400) -> AlongReference:
    """:class:`AlongReference` over one period of a periodic reference, else over
    ``[0, duration]`` [s], from ``samples`` points."""
    qs = [reference(float(tk)).q for tk in _span(reference, duration, samples)]
    ms = np.array([plant.mass_matrix(q) for q in qs])
    diag = np.diagonal(ms, axis1=1, axis2=2)
    minv = np.linalg.inv(ms)
    eff = 1.0 / np.diagonal(minv, axis1=1, axis2=2)
    g = np.abs(np.array([plant.gravity(q) for q in qs]))
    return AlongReference(diag.min(axis=0), diag.max(axis=0), eff.min(axis=0), g.max(axis=0), minv)


def seen_inertia(along: AlongReference) -> np.ndarray:
    """The inertia [kg m^2] or [kg] each joint's sampled loop meets, the lightest along the
    reference: ``min_t 1 / (M^-1)_ii``, the joint's inertia while the others move freely under
    their own loops (what a torque step on it alone accelerates). It is lighter than M_ii where
    the joint's motion drags the others: 4 to 80 times on wrists whose axes line up."""
    return along.m_eff


def lightest_inertia(plant, reference, duration: float, samples: int = 400, effective: bool = False) -> np.ndarray:
    """``min_t M_ii(q_d(t))`` per joint [kg m^2] or [kg] (:func:`along_reference`); with
    ``effective``, ``min_t 1 / (M^-1)_ii``."""
    a = along_reference(plant, reference, duration, samples)
    return a.m_eff if effective else a.m_min


def heaviest_gravity(plant, reference, duration: float, samples: int = 400) -> np.ndarray:
    """``max_t |G_i(q_d(t))|`` per joint [N m] or [N] (:func:`along_reference`)."""
    return along_reference(plant, reference, duration, samples).g_max


def heaviest_inertia(plant, reference, duration: float, samples: int = 400) -> np.ndarray:
    """``max_t M_ii(q_d(t))`` per joint [kg m^2] or [kg] (:func:`along_reference`)."""
    return along_reference(plant, reference, duration, samples).m_max


@dataclass(frozen=True)
class RuleGains:
    """Gains chosen by the rule (module docstring).

    Attributes:
        K: [1/s] per joint; K1: [N m] or [N] per joint.
        limited_by: per joint, what set K1: ``"effort"``, ``"rate"`` or ``"gravity"``.
    """

    K: np.ndarray
    K1: np.ndarray
    limited_by: list[str]
    K0: np.ndarray | None = None
    """[N m] or [N] per joint: 1 (the paper's) except where a sampled loop needs less."""
    too_light: dict[str, float] | None = None
    """sampled mode: the joints whose rule gains cannot hold gravity at this rate, with the lowest
    control rate [Hz] at which they could on their own (inf: none up to 100 kHz; NaN: they could
    on their own, not in the coupled loop)."""
    z1_scale: np.ndarray | None = None
    """[rad] or [m] per joint: 1 (the paper's) except where the tanh(z1) term holds gravity."""
    rho: np.ndarray | None = None
    """[s] per joint, sampled output feedback: the observer's rho the design chose (NaN for a
    joint too light for the rate: the gain rule's then)."""


def rule_gains(
    plant,
    reference,
    duration: float,
    control_rate: float | None = None,
    lambda1: float | None = None,
    rho=None,
    loop: SampledLoop | None = None,
) -> RuleGains:
    """``K`` and ``K1`` per joint by the rule (module docstring); with ``loop`` (sampled mode),
    ``K0``, ``K1`` and ``K`` scaled down together until the sampled loop passes the rate rule with
    margin (:func:`sampled_gains`).

    Args:
        plant: the robot (its M, G and effort limits are read along the reference).
        reference: the joint reference; duration: the run's length [s].
        control_rate: [Hz] in sampled mode; None: continuous time (chosen for 1 kHz).
        lambda1, rho: the observer's, where ``rho`` [s] is given (one value or one per joint).
        loop: the sampled loop's measurements (:func:`sampled_loop`).
    """
    n = plant.n
    along = along_reference(plant, reference, duration)
    if loop is not None:
        return sampled_gains(plant, along, loop, lambda1, rho)
    m, m_max, g = along.m_min, along.m_max, along.g_max
    rate = CONTINUOUS_RATE if control_rate is None else float(control_rate)
    w = np.full(n, CHOSEN_DT_RATIO * rate)
    by_rate = w * m
    if lambda1 is not None and (rho is not None or control_rate is not None):
        # the observer's rho is given, or at least the control period: K1 must fit it, on the
        # joint's inertia with the others free
        r = np.broadcast_to(np.asarray(1.0 / rate if rho is None else rho, float), (n,))
        by_rate = np.minimum(by_rate, 0.5 * OBSERVER_LIMIT * lambda1 / r * along.m_eff)
    effort = np.asarray(plant.effort_limit, dtype=float)
    share = np.where(np.isfinite(effort) & (effort > 0), EFFORT_SHARE * effort, np.inf)
    k1 = np.minimum(share, by_rate)
    hold = HOLD_MARGIN * g - 1.0
    limited = ["gravity" if hold[i] > k1[i] else ("rate" if by_rate[i] < share[i] else "effort") for i in range(n)]
    k1 = np.maximum(k1, hold)
    k = np.minimum(K_MAX, K_RATIO * k1 / m_max)
    return RuleGains(k, k1, limited)


def _feedback(c) -> np.ndarray:
    """The feedback gains k_f inside a learning controller's bounded term (zeros without one):
    they add to K1 in the z2 loop's linear gain."""
    net = getattr(c, "network", None)
    fb = None if net is None else net.feedback
    return np.zeros(c.n) if fb is None else np.asarray(fb, dtype=float)


def _span(reference, duration: float, samples: int) -> np.ndarray:
    """Sample times [s] over what the reference layout spans (one period, else the run)."""
    return np.linspace(0.0, reference_span(reference, duration), samples)


def check_rates(setup) -> list[RateViolation]:
    """The joints of ``setup`` that break a rule (empty when all fit)."""
    c, plant, sim = setup.controller, getattr(setup, "nominal", setup.plant), setup.simulation
    sampled = sim.mode == "sampled"
    observer = getattr(c, "observer", None)
    k1, k0 = c.gains.K1, c.gains.K0
    kf = _feedback(c)
    force = ["N" if u == "m" else "N m" for u in plant.joint_units]
    out = []
    along = along_reference(plant, c.reference, sim.duration)
    if getattr(c, "network", None) is not None and not sampled:
        g = along.g_max
        # the feedback inside the network's term (k_f > 0) holds up to its budget as well
        inner = np.where(kf > 0.0, np.minimum(c.gains.mu_plus, -c.gains.mu_minus), 0.0)
        for i, name in enumerate(plant.joint_names):
            if k0[i] + k1[i] + inner[i] < g[i]:
                out.append(
                    RateViolation(
                        name,
                        i,
                        "(K0 + K1) / max |G|",
                        (k0[i] + k1[i]) / g[i],
                        1.0,
                        (
                            f"joint {name!r}: K0 + K1 = {k0[i] + k1[i]:.3g} {force[i]} cannot hold it against gravity "
                            f"({g[i]:.3g} {force[i]} along the reference) until the network has learned it, so the "
                            f"arm sags off the reference at first; controller.K1[{i}] >= {g[i] - k0[i]:.3g} would "
                            f"satisfy it"
                        ),
                    )
                )
    out += check_budgets(setup)
    if sampled:
        return out + check_sampled(setup, along)
    if observer is None:
        return out
    m_eff = along.m_eff
    for i, name in enumerate(plant.joint_names):
        lam = float(observer.lambda1)
        rho = float(observer.rho_per_joint(len(k1))[i])
        rate = (k1[i] + kf[i]) / m_eff[i]  # the joint with the others free; k_f adds to the z2 loop
        with_kf = f", k_f = {kf[i]:.4g}" if kf[i] > 0.0 else ""
        where = (
            f"joint {name!r} (K1 = {k1[i]:g} {force[i]}{with_kf}, "
            f"lightest 1 / (M^-1)_ii = {m_eff[i]:.3g} along the reference)"
        )
        v = rho * rate / lam
        if v > OBSERVER_LIMIT:
            out.append(
                RateViolation(
                    name,
                    i,
                    "rho K1 / M_ii",
                    rho * rate,
                    OBSERVER_LIMIT * lam,
                    (
                        f"{where}: rho K1 / M_ii = {rho * rate:.3g} > lambda1 / 2 = {OBSERVER_LIMIT * lam:.3g}, so "
                        f"the observer lags its z2 loop (unstable above lambda1, then it chatters between its "
                        f"bounds); observer.rho <= {OBSERVER_LIMIT * lam / rate:.3g} s or controller.K1[{i}] <= "
                        f"{OBSERVER_LIMIT * lam * m_eff[i] / rho:.3g} would satisfy it"
                    ),
                )
            )
    return out


# --- the network's budget -----------------------------------------------------------------------

#: :func:`budget_gains` leaves f_d at most this share of the budget (mu^-, mu^+): at f_d = 0.8 B
#: the term B tanh(psi / B) still moves at sech^2(artanh 0.8) = 36 % of its slope at 0.
BUDGET_FILL = 0.8


def desired_term(plant, reference, duration: float, samples: int = 400) -> np.ndarray:
    """``f_d = M(q_d) q_d'' + C(q_d, q_d') q_d' + G(q_d)`` (with the model's joint friction, as
    :meth:`armbound.sim.plant.PinocchioPlant.inverse_dynamics` gives it) at ``samples`` points
    over one period of a periodic reference, else over ``[0, duration]`` [s]: ``(samples, n)``
    [N m] or [N]. On the reference z1 = z2 = 0 and alpha = q_d', so this is the f of eq. (23)
    that the network's term must equal there."""
    rows = []
    for tk in _span(reference, duration, samples):
        r = reference(float(tk))
        rows.append(plant.inverse_dynamics(r.q, r.dq, r.ddq))
    return np.array(rows)


def fitting_k1(f_d: np.ndarray, lower, upper, k0, fill: float = 1.0) -> np.ndarray:
    """The largest K1 per joint [N m] or [N] whose budgets from the bounds (``mu^+ = upper - K0 -
    K1``, ``mu^- = lower + K0 + K1``) hold ``f_d`` within ``fill`` of them (negative: no K1 can)."""
    hi = np.max(f_d, axis=0)
    lo = np.min(f_d, axis=0)
    up = np.asarray(upper, float) - np.asarray(k0, float) - np.maximum(hi, 0.0) / fill
    down = -np.asarray(lower, float) - np.asarray(k0, float) - np.maximum(-lo, 0.0) / fill
    return np.minimum(up, down)


def check_budgets(setup) -> list[RateViolation]:
    """The joints of a learning controller whose f_d along the reference (:func:`desired_term`,
    from the URDF, before the run) leaves the network's budget (mu^-, mu^+): no bounded term
    B tanh(psi / B) can equal it there, so the network cannot learn that joint."""
    c, plant, sim = setup.controller, getattr(setup, "nominal", setup.plant), setup.simulation
    if getattr(c, "network", None) is None:
        return []
    g = c.gains
    f_d = desired_term(plant, c.reference, sim.duration)
    hi, lo = f_d.max(axis=0), f_d.min(axis=0)
    gmax = along_reference(plant, c.reference, sim.duration).g_max
    chosen = set(getattr(setup, "chosen", []) or [])
    from_effort = {"mu_plus", "mu_minus"} <= chosen
    force = ["N" if u == "m" else "N m" for u in plant.joint_units]
    out = []
    for i, name in enumerate(plant.joint_names):
        over_hi = hi[i] - g.mu_plus[i]
        over_lo = g.mu_minus[i] - lo[i]
        if over_hi < 0.0 and over_lo < 0.0:
            continue
        u = force[i]
        if over_hi >= over_lo:
            worst, budget, side = f"up to {hi[i]:.3g}", g.mu_plus[i], "mu_plus"
        else:
            worst, budget, side = f"down to {lo[i]:.3g}", g.mu_minus[i], "mu_minus"
        short = max(over_hi, over_lo)
        if from_effort:
            k1_fit = float(fitting_k1(f_d[:, i : i + 1], [c.torque_lower[i]], [c.torque_upper[i]], [g.K0[i]])[0])
            fix = (
                f"controller.K1[{i}] < {k1_fit:.3g} {u} would leave it room (the budget is the effort less K0 + K1)"
                if k1_fit > 0.0
                else f"the effort leaves no K1 > 0 room for it: the bounds would need {short:.3g} {u} more"
            )
            if 0.0 < k1_fit and k1_fit + g.K0[i] < gmax[i]:
                fix += (
                    f", but K0 + K1 would then hold less than the {gmax[i]:.3g} {u} of gravity along the reference:"
                    " the effort cannot both hold the arm and leave the network room"
                )
        else:
            fix = f"controller.{side}[{i}] beyond {hi[i] if side == 'mu_plus' else lo[i]:.3g} {u} would leave it room"
        out.append(
            RateViolation(
                name,
                i,
                "f_d / budget",
                float(max(hi[i] / g.mu_plus[i], lo[i] / g.mu_minus[i])),
                1.0,
                (
                    f"joint {name!r} cannot learn: f_d {worst} {u} against a budget of {budget:.3g} {u} "
                    f"({short:.3g} {u} short; f_d = M q_d'' + C q_d' + G along the reference spans "
                    f"[{lo[i]:.3g}, {hi[i]:.3g}] {u}, the budget (mu^-, mu^+) = ({g.mu_minus[i]:.3g}, "
                    f"{g.mu_plus[i]:.3g}) {u}); {fix}"
                ),
            )
        )
    return out


# --- the sampled loop's rule (docs/method.md, "The rate rule") ------------------------------------

#: The rule: the linearised sampled loop (:mod:`armbound.sim.discrete_loop`) must be stable, its
#: poles faster than FAST_POLE [rad/s] (what sampling, delay and the velocity filter add; the
#: arm's motion stays below it) damped at least ZETA_MIN, and the torque that the measurement noise
#: drives above 1 / HF_WINDOW at most HF_LIMIT of the joint's half-range (mu_c^+ - mu_c^-) / 2.
ZETA_MIN, FAST_POLE, HF_LIMIT = 0.15, 60.0, 0.05
#: :func:`sampled_gains` designs for twice the rule's margins (ZETA_MIN and HF_LIMIT / 2) and
#: scales the gains by SCALE_STEP at a time.
DESIGN_ZETA, DESIGN_HF, SCALE_STEP = 0.3, 0.025, 0.85


@dataclass(frozen=True)
class SampledLoop:
    """What a sampled run's loop is made of, beside the gains.

    Attributes:
        dt: the control period [s]; delay: measurement delay [samples].
        velocity: ``"measured"``, ``"difference"`` or ``"observer"``; tau: the difference
            filter's time constant [s].
        noise: RMS [rad] or [m] of the measurement noise, quantisation included (``q^2 / 12``).
    """

    dt: float
    delay: int
    velocity: str
    tau: float
    noise: float

    @property
    def rate(self) -> float:
        return 1.0 / self.dt

    def at_rate(self, rate: float) -> SampledLoop:
        """The same loop at another control rate [Hz], the filter scaled with it."""
        k = self.rate / rate
        return SampledLoop(1.0 / rate, self.delay, self.velocity, self.tau * k, self.noise)

    def words(self) -> str:
        v = {"measured": "the measured velocity", "difference": "filtered differences", "observer": "the observer"}
        d = f", {self.delay} sample{'s' if self.delay != 1 else ''} of delay" if self.delay else ""
        return f"at {self.rate:g} Hz{d}, with {v[self.velocity]}"


def sampled_loop(sim, kind: str) -> SampledLoop:
    """The :class:`SampledLoop` of a ``[simulation]`` section in sampled mode, for a controller
    ``kind``."""
    dt = 1.0 / float(sim.control_rate)
    velocity = sim.velocity or ("observer" if kind == "output_feedback" else "measured")
    tau = float(sim.velocity_filter) if sim.velocity_filter is not None else 2.0 * dt
    noise = float(np.hypot(float(sim.noise_q), float(sim.quantization_q) / np.sqrt(12.0)))
    return SampledLoop(dt, int(sim.delay_samples), velocity, tau, noise)


def _rho_for(lambda1: float, m_eff: float, k1: float, dt: float) -> float:
    """The default observer rho [s] (:func:`default_rho`) for one joint."""
    return float(np.clip(0.5 * OBSERVER_LIMIT * lambda1 * m_eff / k1, dt, max(dt, 1e-2)))


def default_rho(lambda1: float, plant, reference, duration: float, K1, dt: float = 0.0) -> np.ndarray:
    """The observer's rho per joint [s] when the gains file gives none: lambda1 M_eff / (4 K1_i),
    half the observer rule's limit (this module's docstring), with M_eff the lightest
    1 / (M^-1)_ii along the reference (the joint's inertia with the others free), kept within
    [max(1e-5, dt), 1e-2] s (``dt`` [s]: the control period of a sampled run, 0 in continuous
    time)."""
    m = lightest_inertia(plant, reference, duration, effective=True)
    lo = max(1e-5, dt)
    return np.clip(0.5 * OBSERVER_LIMIT * lambda1 * m / np.asarray(K1, dtype=float), lo, max(lo, 1e-2))


def joint_loop(
    loop: SampledLoop, m: float, k0: float, k1: float, k: float, lambda1: float, rho: float | None, s0: float = 1.0
):
    """:func:`armbound.sim.discrete_loop.analyse` of one joint in ``loop`` (``s0``: z1_scale)."""
    from .discrete_loop import analyse

    return analyse(
        m,
        loop.dt,
        k0,
        k1,
        k,
        loop.delay,
        loop.velocity,
        loop.tau,
        lambda1,
        rho,
        noise=loop.noise,
        fast=FAST_POLE,
        z1_scale=s0,
    )


def _passes(a, half_range: float, zeta: float, hf: float) -> bool:
    return a.radius < 1.0 and a.zeta >= zeta and a.hf_torque <= hf * half_range


def _a_over_k(e: float) -> float:
    """A(e) / K = ln cosh e / tanh e (finite at 0)."""
    from ..kernels.arrays import a_over_k

    return float(a_over_k(e))


def sag(k0: float, k1: float, k: float, g: float, s0: float = 1.0) -> float:
    """The static error [rad] or [m] at which the feedback alone holds a load ``g`` [N m] or [N]:
    the root of ``K0 tanh(e / s0) + K1 tanh(A(e)) = g`` (z2 = A(e) at rest; ``A = K ln cosh e /
    tanh e``; ``s0`` the z1_scale),
    inf when ``K0 + K1 <= g`` (the feedback cannot hold it at all). Until the network has learned
    gravity, the arm sags this far off its reference."""
    from ..kernels.arrays import a_over_k

    if g <= 0.0:
        return 0.0
    if k0 + k1 <= g:
        return float("inf")
    lo, hi = 0.0, 1.0
    while k0 * np.tanh(hi / s0) + k1 * np.tanh(k * a_over_k(hi)) < g:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if k0 * np.tanh(mid / s0) + k1 * np.tanh(k * a_over_k(mid)) < g:
            lo = mid
        else:
            hi = mid
    return hi


#: Above this sag [rad] or [m] (:func:`sag`) a sampled learning loop's warning says the arm sags
#: far off its reference at first (the continuous gain rule's K1 >= 1.25 max |G| - 1 leaves
#: 0.03-0.06).
SAG_LIMIT = 0.1
#: A sampled run warns where the sag exceeds SAG_WARN [rad] or [m]: twice the 2e-2 a run is judged
#: by over [10, 20] s (the measured |z1| there is 0.25 to 0.7 times the sag on fourteen arms at
#: 1 kHz, in all but one run: docs/method.md).
SAG_WARN = 0.04
#: :func:`sampled_gains` designs for DESIGN_SAG: the feedback's sag is about twice the largest
#: |z1| over [10, 20] s of a learning run (0.25-0.7 times it on fourteen arms at 1 kHz), so a
#: design at 0.03 tracks within about 2e-2 while the network learns. The tanh(z1) term's scale
#: stays above S0_MIN [rad] or [m], and K0 + K1 within K_SHARE of the effort (the rest is the
#: network's budget).
DESIGN_SAG, S0_MIN, K_SHARE = 0.03, 0.005, 0.75
#: :func:`sampled_gains`: the sampled observer's rho is tried at the control period and this many
#: steps of 25 % above it.
RHO_STEPS = 12


def sampled_gains(plant, along: AlongReference, loop: SampledLoop, lambda1: float | None, rho=None) -> RuleGains:
    """The rule's gains for a sampled loop: per joint, the continuous rule's K1 for this rate
    (``max(min(0.5 effort, 0.25 M_ii / dt), 1.25 max |G| - 1)``) and its
    ``K = min(K_MAX, K_RATIO K1 / max M_ii)``; then K1 scaled down by SCALE_STEP at a time, with
    ``K0 = min(1, K1 K / 2)`` (the tanh(z1) term never more than doubles the loop's stiffness:
    the paper's 1 on any joint heavy enough), until the linearised loop passes the rule with
    twice its margins on the inertia the loop meets (:func:`seen_inertia`). A joint whose gains
    then let the arm sag more than SAG_WARN under its gravity (:func:`sag`) is too light for the
    rate: it is listed in ``too_light`` with the lowest rate at which it is not."""
    n = plant.n
    effort = np.asarray(plant.effort_limit, dtype=float)
    has_effort = np.isfinite(effort) & (effort > 0)
    share = np.where(has_effort, EFFORT_SHARE * effort, np.inf)
    g = along.g_max
    lam = 2.0 if lambda1 is None else float(lambda1)
    half = np.where(has_effort, effort, np.inf)
    m_seen = seen_inertia(along)

    def fits(lp: SampledLoop, i: int, k0: float, k1: float, k: float, s0: float = 1.0):
        """The observer's rho [s] (None without one) with which joint i passes the rule with the
        design's margins, or False. Without a given rho, the best damped of the gain rule's
        rho and RHO_STEPS steps of 25 % up from the control period."""
        hi = half[i] if np.isfinite(half[i]) else 2.0 * (k0 + k1)
        if lp.velocity != "observer":
            return (
                None
                if _passes(joint_loop(lp, m_seen[i], k0, k1, k, lam, None, s0), hi, DESIGN_ZETA, DESIGN_HF)
                else False
            )
        if rho is not None:
            r = _entry(rho, i)
            return r if _passes(joint_loop(lp, m_seen[i], k0, k1, k, lam, r, s0), hi, DESIGN_ZETA, DESIGN_HF) else False
        best: float | bool = False
        best_zeta = -1.0
        steps = (lp.dt * 1.25**j for j in range(RHO_STEPS))
        for r in [_rho_for(lam, along.m_eff[i], k1, lp.dt), *(x for x in steps if x <= max(lp.dt, 1e-2))]:
            a = joint_loop(lp, m_seen[i], k0, k1, k, lam, r, s0)
            if _passes(a, hi, DESIGN_ZETA, DESIGN_HF) and a.zeta > best_zeta:
                best, best_zeta = r, a.zeta
        return best

    def hold_k0(i: int, k0i: float, k1i: float, ki: float) -> float:
        """The K0 [N m] or [N] with which the tanh(z1 / s0) term holds what K1's term leaves of
        HOLD_MARGIN max |G_i| at DESIGN_SAG, within K_SHARE of the effort with K1."""
        cap = K_SHARE * effort[i] - k1i if has_effort[i] else np.inf
        held = k1i * np.tanh(ki * _a_over_k(DESIGN_SAG))
        return float(min(max(k0i, HOLD_MARGIN * g[i] - held), cap))

    def joint(lp: SampledLoop, i: int) -> tuple[float, float, float, float, float | None, bool, bool]:
        """(K0, z1_scale, K1, K, rho) of joint i designed for ``lp``; whether K1 was scaled down;
        whether the design passes the rule and holds gravity within DESIGN_SAG."""
        k1_start = max(min(share[i], CHOSEN_DT_RATIO / lp.dt * along.m_min[i]), HOLD_MARGIN * g[i] - 1.0, 1e-9)
        ki = min(K_MAX, K_RATIO * k1_start / along.m_max[i])  # the z1 loop's rate stays
        scale = 1.0
        while True:
            k1i = k1_start * scale
            k0i = min(1.0, 0.5 * k1i * ki)
            r = fits(lp, i, k0i, k1i, ki)
            if r is not False:
                break
            if scale < 1e-6:
                return k0i, 1.0, k1i, ki, None, True, False
            scale *= SCALE_STEP
        e0 = sag(k0i, k1i, ki, g[i])
        if e0 <= DESIGN_SAG:
            return k0i, 1.0, k1i, ki, r, scale < 1.0, True
        # K1 (a damping gain the rate keeps small, or its share of the effort) holds gravity only
        # e0 off the reference: the tanh(z1 / s0) term holds the rest, K0 what K1's term leaves at
        # DESIGN_SAG, with a scale as small as the loop allows (its stiffness K0 / s0 is what the
        # loop meets), down to DESIGN_SAG
        plain = (k0i, 1.0, k1i, ki, r, scale < 1.0, e0 <= SAG_WARN)
        k0h = hold_k0(i, k0i, k1i, ki)
        if not k0h > 0.0:
            return plain
        found: tuple | None = None
        best = e0
        s0 = 1.0
        while s0 >= S0_MIN:
            r2 = fits(lp, i, k0h, k1i, ki, s0)
            if r2 is False:
                break
            e = sag(k0h, k1i, ki, g[i], s0)
            if e <= SAG_WARN and e < best:
                found, best = (k0h, s0, k1i, ki, r2, True, True), e
            if e <= DESIGN_SAG:
                break
            s0 *= SCALE_STEP
        return found if found is not None else plain

    w = CHOSEN_DT_RATIO / loop.dt
    limited = [
        "gravity"
        if HOLD_MARGIN * g[i] - 1.0 > min(share[i], w * along.m_min[i])
        else ("rate" if w * along.m_min[i] < share[i] else "effort")
        for i in range(n)
    ]
    k0, s0, k1, k = np.ones(n), np.ones(n), np.zeros(n), np.zeros(n)
    rhos = np.full(n, np.nan)
    too_light: dict[str, float] = {}
    for i, name in enumerate(plant.joint_names):
        k0[i], s0[i], k1[i], k[i], r, scaled, ok = joint(loop, i)
        if r is not None:
            rhos[i] = r
        if scaled:
            limited[i] = "sampled loop"
        if not ok:
            rate = loop.rate
            while rate < 1e5:
                rate *= 1.25
                if joint(loop.at_rate(rate), i)[-1]:
                    break
            too_light[name] = rate if rate < 1e5 else float("inf")
            limited[i] = "too light"
    # the joints together: a joint that takes part in a coupled mode that breaks the rule, or
    # whose torque the others' noise drives too far, has its K1 scaled down (and the K0 that
    # follows it), until the coupled loop passes with the design's margins
    rho_all = np.where(np.isfinite(rhos), rhos, loop.dt) if loop.velocity == "observer" else None
    span = np.where(np.isfinite(half), half, 2.0 * (k0 + k1))
    for _ in range(COUPLED_ROUNDS):
        v = coupled_verdict(along, loop, k0, s0, k1, k, lam, rho_all, span, 2.0 * COUPLED_ZETA, DESIGN_HF)
        if v.passes():
            break
        for j in np.flatnonzero(v.blame).tolist():
            k1[j] *= SCALE_STEP
            if s0[j] == 1.0:
                k0[j] = min(1.0, 0.5 * k1[j] * k[j])
            limited[j] = "coupled loop"
    # a joint whose K1 the coupled loop kept too small to hold gravity: the tanh(z1 / s0) term
    # holds it, as for one joint, with a scale as small as the coupled loop allows
    for i, name in enumerate(plant.joint_names):
        if name in too_light or sag(k0[i], k1[i], k[i], g[i], s0[i]) <= SAG_WARN:
            continue
        k0h = hold_k0(i, k0[i], k1[i], k[i])
        best = None
        if k0h > 0.0:
            trial_k0, trial_s0 = k0.copy(), s0.copy()
            trial_k0[i] = k0h
            sc = s0[i]
            while sc >= S0_MIN:
                trial_s0[i] = sc
                v = coupled_verdict(
                    along, loop, trial_k0, trial_s0, k1, k, lam, rho_all, span, 2.0 * COUPLED_ZETA, DESIGN_HF
                )
                if not v.passes():
                    break
                e = sag(k0h, k1[i], k[i], g[i], sc)
                if e <= SAG_WARN:
                    best = sc
                if e <= DESIGN_SAG:
                    break
                sc *= SCALE_STEP
        if best is not None:
            k0[i], s0[i] = k0h, best
            continue
        too_light[name] = float("nan")  # what the coupled loop allows cannot hold it
        limited[i] = "too light"
    return RuleGains(k, k1, limited, k0, too_light, s0, None if loop.velocity != "observer" else rhos)


#: :func:`sampled_feedback` drops a joint's k_f to 0 once it is below this share of its K1.
KF_FLOOR = 0.05


def sampled_feedback(
    along: AlongReference, loop: SampledLoop, k0, s0, k1, k, half, rate: float, lambda1: float | None, rho=None
) -> np.ndarray:
    """The tracking design's feedback gains k_f [N m s/rad] or [N s/m] for a sampled loop: per
    joint, the z2 loop's gain K1 + k_f starts at ``rate`` [1/s] times the joint's lightest M_ii
    (the continuous rule's) and is scaled down by SCALE_STEP at a time until the linearised
    sampled loop passes the rule with twice its margins on the inertia it meets; then the joints
    that take part in a coupled mode that breaks it have their k_f scaled down the same way.
    k_f adds to K1 in the loop's linear gain (damping K1 + k_f, stiffness K0 / s0 + (K1 + k_f) K
    / 2): it is the share of the loop's gain the rate leaves beyond K1, 0 where the rate already
    keeps K1 small. ``half``: each joint's half-range [N m] or [N]; ``rho``: the observer's, per
    joint (None without one)."""
    n = len(k1)
    k0, s0, k1, k = (np.asarray(v, dtype=float).reshape(-1) for v in (k0, s0, k1, k))
    half = np.asarray(half, dtype=float)
    lam = 2.0 if lambda1 is None else float(lambda1)
    m_seen = seen_inertia(along)
    kf = np.zeros(n)
    for i in range(n):
        r = None if rho is None else _entry(rho, i)
        total = rate * float(along.m_min[i])
        while total > k1[i] * (1.0 + KF_FLOOR):
            a = joint_loop(loop, float(m_seen[i]), float(k0[i]), total, float(k[i]), lam, r, float(s0[i]))
            if _passes(a, float(half[i]), DESIGN_ZETA, DESIGN_HF):
                kf[i] = total - k1[i]
                break
            total *= SCALE_STEP
    rho_all = None if rho is None else np.broadcast_to(np.asarray(rho, dtype=float), (n,))
    for _ in range(COUPLED_ROUNDS):
        if not np.any(kf > 0.0):
            break
        v = coupled_verdict(along, loop, k0, s0, k1 + kf, k, lam, rho_all, half, 2.0 * COUPLED_ZETA, DESIGN_HF)
        blamed = v.blame & (kf > 0.0)
        if not np.any(blamed):
            break
        kf[blamed] *= SCALE_STEP
        kf[kf < KF_FLOOR * k1] = 0.0
    return kf


def _entry(v, i: int) -> float:
    a = np.asarray(v, dtype=float).reshape(-1)
    return float(a[i] if a.size > 1 else a[0])


def sampled_sags(setup, along: AlongReference) -> np.ndarray:
    """[rad] or [m] per joint: how far a sampled learning loop's feedback lets the arm sag off its
    reference against the gravity along it before the network has learned it (:func:`sag`,
    with K1 + k_f); zeros for a controller without a network."""
    c = setup.controller
    g, kf = c.gains, _feedback(c)
    if getattr(c, "network", None) is None:
        return np.zeros(c.n)
    return np.array(
        [
            sag(float(g.K0[i]), float(g.K1[i] + kf[i]), float(g.K[i]), float(along.g_max[i]), float(g.z1_scale[i]))
            for i in range(c.n)
        ]
    )


def check_sampled(setup, along: AlongReference) -> list[RateViolation]:
    """The joints of a sampled run whose linearised loop breaks the rule (module section
    "the sampled loop's rule"), each with the values that would satisfy it."""
    c, plant, sim = setup.controller, getattr(setup, "nominal", setup.plant), setup.simulation
    loop = sampled_loop(sim, c.kind)
    g = c.gains
    kf = _feedback(c)  # k_f adds to K1 in the loop's linear gain
    observer = getattr(c, "observer", None)
    lam = float(observer.lambda1) if observer is not None else 1.0
    rhos = observer.rho_per_joint(c.n) if observer is not None else None
    m_seen = seen_inertia(along)
    lower, upper = c.torque_lower, c.torque_upper
    force = ["N" if u == "m" else "N m" for u in plant.joint_units]
    unit = ["kg" if u == "m" else "kg m^2" for u in plant.joint_units]
    out = []
    sags = sampled_sags(setup, along)
    for i, name in enumerate(plant.joint_names):
        half = 0.5 * (upper[i] - lower[i])
        rho_i = None if rhos is None else float(rhos[i])
        k0, k1, k, s0 = float(g.K0[i]), float(g.K1[i] + kf[i]), float(g.K[i]), float(g.z1_scale[i])
        e = float(sags[i])
        if e > SAG_WARN:
            gi = float(along.g_max[i])
            lo, hi = k1, max(2.0 * k1, 1.0)
            while sag(k0, hi, k, gi, s0) > SAG_WARN:
                hi *= 2.0
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if sag(k0, mid, k, gi, s0) > SAG_WARN else (lo, mid)
            sagged = (
                "cannot hold it at all" if not np.isfinite(e) else f"holds it only {e:.3g} {plant.joint_units[i]} off"
            )
            then = (
                "so the arm sags far off its reference at first"
                if e > SAG_LIMIT
                else f"so |z1| stays above about {SAG_WARN / 2:g} {plant.joint_units[i]} for the first tens of seconds"
            )
            with_kf = " + k_f" if kf[i] > 0.0 else ""
            out.append(
                RateViolation(
                    name,
                    i,
                    "sag",
                    e,
                    SAG_WARN,
                    (
                        f"joint {name!r}: its feedback (K0 = {k0:.3g}, z1_scale = {s0:.3g}, K1{with_kf} = {k1:.3g} "
                        f"{force[i]}, K = {k:.3g} /s) {sagged} the reference against the gravity along it "
                        f"({gi:.3g} {force[i]}) until the network has learned it (more than {SAG_WARN:g}), {then}; "
                        f"controller.K1[{i}] >= {hi - (k1 - float(g.K1[i])):.3g} if the sampled loop allows it, or a "
                        f"larger controller.K0[{i}] with a smaller controller.z1_scale[{i}] (armbound init --mode "
                        f"sampled designs them), would satisfy it"
                    ),
                )
            )
        a = joint_loop(loop, m_seen[i], k0, k1, k, lam, rho_i, s0)
        if _passes(a, half, ZETA_MIN, HF_LIMIT):
            continue
        what = _failure(a.radius, a.zeta, ZETA_MIN, a.hf_torque / half)
        # what would satisfy it: the gains scaled down together, or a faster loop
        scale = 1.0
        while scale > 1e-8:
            scale *= SCALE_STEP
            b = joint_loop(loop, m_seen[i], min(k0, k0 * scale), k1 * scale, k, lam, rho_i, s0)
            if _passes(b, half, ZETA_MIN, HF_LIMIT):
                break
        rate = loop.rate
        while rate < 1e6:
            rate *= 1.25
            lp = loop.at_rate(rate)
            if _passes(joint_loop(lp, m_seen[i], k0, k1, k, lam, rho_i, s0), half, ZETA_MIN, HF_LIMIT):
                break
        ratio = loop.dt * k1 / m_seen[i]
        out.append(
            RateViolation(
                name,
                i,
                "dt K1 / m",
                ratio,
                float(ratio * scale),
                (
                    f"joint {name!r}: its sampled loop {loop.words()} {what}, on the inertia it meets, "
                    f"{m_seen[i]:.3g} {unit[i]} (dt K1 / m = {ratio:.3g}, K0 = {k0:g}, K1 = {k1:g} {force[i]}); "
                    f"controller.K1[{i}] <= {k1 * scale:.3g} with controller.K0[{i}] <= {min(k0, k0 * scale):.3g}, "
                    f"or simulation.control_rate >= {rate:.4g} Hz would satisfy it"
                ),
            )
        )
    # every joint at once: the modes M couples, and the noise one joint's loop drives into another
    warned = {v.index for v in out if v.ratio != "sag"}
    v = coupled_verdict(
        along, loop, g.K0, g.z1_scale, g.K1 + kf, g.K, lam, rhos, 0.5 * (upper - lower), COUPLED_ZETA, HF_LIMIT
    )
    for i, name in enumerate(plant.joint_names):
        if not v.blame[i] or i in warned:
            continue
        what = _failure(v.radius, v.zeta, COUPLED_ZETA, v.hf[i])
        out.append(
            RateViolation(
                name,
                i,
                "coupled loop",
                float(v.hf[i]),
                HF_LIMIT,
                (
                    f"joint {name!r}: the sampled loop of every joint together {loop.words()}, coupled through the "
                    f"inertia, {what} on this joint; a smaller controller.K1[{i}] (and the K1 of the joints it "
                    f"moves with), or a faster simulation.control_rate, would satisfy it; armbound init --mode "
                    f"sampled chooses gains that do"
                ),
            )
        )
    return out


#: :func:`coupled_verdict` checks the coupled loop at this many poses along the reference (evenly
#: spread, and each joint's lightest).
COUPLED_POSES = 5
#: :func:`sampled_gains` scales the blamed joints' K1 at most this many times.
COUPLED_ROUNDS = 30
#: The coupled loop's damping limit (its modes mix joints; measured runs hold down to about 0.1).
COUPLED_ZETA = 0.05


@dataclass(frozen=True)
class CoupledVerdict:
    """The coupled loop (:func:`armbound.sim.discrete_loop.analyse_coupled`) at its worst pose.

    Attributes:
        radius, zeta: the largest pole magnitude and the smallest damping ratio of fast poles.
        hf: per joint, the largest noise-driven high-frequency torque as a share of its half-range.
        blame: per joint, whether it takes part (share >= PARTICIPATION) in a mode that breaks
            the rule, or its own torque's noise does.
    """

    radius: float
    zeta: float
    hf: np.ndarray
    blame: np.ndarray

    def passes(self) -> bool:
        return not bool(np.any(self.blame))


#: A joint takes part in a mode whose motion puts at least this share on it.
PARTICIPATION = 0.2


def _poses(along: AlongReference) -> list[int]:
    assert along.minv is not None
    count = along.minv.shape[0]
    picks = set(np.linspace(0, count - 1, COUPLED_POSES).astype(int).tolist())
    eff = 1.0 / np.diagonal(along.minv, axis1=1, axis2=2)
    picks.update(int(j) for j in np.argmin(eff, axis=0))
    return sorted(picks)


def _failure(radius: float, zeta: float, zeta_min: float, hf_fraction: float) -> str:
    """How a sampled loop breaks the rule, in the words of the warnings: unstable, ringing, or
    chattering (``hf_fraction``: its noise-driven torque as a share of the half-range)."""
    if radius >= 1.0:
        return f"is unstable (pole radius {radius:.3g})"
    if zeta < zeta_min:
        return f"rings (damping {zeta:.2g} < {zeta_min:g})"
    return f"chatters (noise-driven high-frequency torque {hf_fraction:.1%} of its half-range)"


def coupled_verdict(
    along: AlongReference, loop: SampledLoop, k0, s0, k1, k, lam: float, rho, half, zeta_min: float, hf_limit: float
) -> CoupledVerdict:
    """Every joint's loop at once, coupled through M^-1, at :func:`_poses`: unstable or lightly
    damped modes blame the joints that move in them, and a joint whose torque's noise exceeds
    ``hf_limit`` of its ``half`` range is blamed too."""
    from .discrete_loop import analyse_coupled, coupled_law

    assert along.minv is not None
    n = along.minv.shape[1]
    blame = np.zeros(n, dtype=bool)
    hf = np.zeros(n)
    radius, zeta = 0.0, 1.0
    law = coupled_law(n, loop.dt, k0, k1, k, loop.delay, loop.velocity, loop.tau, lam, rho, s0)
    for j in _poses(along):
        c = analyse_coupled(
            along.minv[j],
            loop.dt,
            k0,
            k1,
            k,
            loop.delay,
            loop.velocity,
            loop.tau,
            lam,
            rho,
            loop.noise,
            fast=FAST_POLE,
            z1_scale=s0,
            law=law,
        )
        radius, zeta = max(radius, c.radius), min(zeta, c.zeta)
        frac = c.hf_torque / half
        hf = np.maximum(hf, frac)
        if c.radius >= 1.0 or c.zeta < zeta_min:
            blame |= c.unstable >= PARTICIPATION
        blame |= frac > hf_limit
    return CoupledVerdict(radius, zeta, hf, blame)
