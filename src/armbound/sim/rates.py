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


def along_reference(plant, reference, duration: float, samples: int = 400) -> AlongReference:
    """:class:`AlongReference` over one period of a periodic reference, else over
    ``[0, duration]`` [s], from ``samples`` points."""
    qs = [reference(float(tk)).q for tk in _span(reference, duration, samples)]
    ms = np.array([plant.mass_matrix(q) for q in qs])
    diag = np.diagonal(ms, axis1=1, axis2=2)
    eff = 1.0 / np.diagonal(np.linalg.inv(ms), axis1=1, axis2=2)
    g = np.abs(np.array([plant.gravity(q) for q in qs]))
    return AlongReference(diag.min(axis=0), diag.max(axis=0), eff.min(axis=0), g.max(axis=0))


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


def rule_gains(
    plant, reference, duration: float, control_rate: float | None = None, lambda1: float | None = None, rho=None
) -> RuleGains:
    """``K`` and ``K1`` per joint by the rule (module docstring).

    Args:
        plant: the robot (its M, G and effort limits are read along the reference).
        reference: the joint reference; duration: the run's length [s].
        control_rate: [Hz] in sampled mode; None: continuous time (chosen for 1 kHz).
        lambda1, rho: the observer's, where ``rho`` [s] is given (one value or one per joint).
    """
    n = plant.n
    along = along_reference(plant, reference, duration)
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


def _span(reference, duration: float, samples: int) -> np.ndarray:
    """Sample times [s] over what the reference layout spans (one period, else the run)."""
    return np.linspace(0.0, reference_span(reference, duration), samples)


def check_rates(setup) -> list[RateViolation]:
    """The joints of ``setup`` that break a rule (empty when all fit)."""
    c, plant, sim = setup.controller, getattr(setup, "nominal", setup.plant), setup.simulation
    sampled = sim.mode == "sampled"
    observer = getattr(c, "observer", None)
    k1 = c.gains.K1
    force = ["N" if u == "m" else "N m" for u in plant.joint_units]
    out = []
    along = along_reference(plant, c.reference, sim.duration)
    if getattr(c, "network", None) is not None:
        g = along.g_max
        for i, name in enumerate(plant.joint_names):
            if 1.0 + k1[i] < g[i]:
                out.append(
                    RateViolation(
                        name,
                        i,
                        "(1 + K1) / max |G|",
                        (1.0 + k1[i]) / g[i],
                        1.0,
                        (
                            f"joint {name!r}: 1 + K1 = {1.0 + k1[i]:.3g} {force[i]} cannot hold it against gravity "
                            f"({g[i]:.3g} {force[i]} along the reference) until the network has learned it, so the "
                            f"arm sags off the reference at first; controller.K1[{i}] >= {g[i] - 1.0:.3g} would "
                            f"satisfy it"
                        ),
                    )
                )
    if not sampled and observer is None:
        return out
    m, m_eff = along.m_min, along.m_eff
    for i, name in enumerate(plant.joint_names):
        rate = k1[i] / m[i]  # [1/s]
        where = f"joint {name!r} (K1 = {k1[i]:g} {force[i]}, lightest M_ii = {m[i]:.3g} along the reference)"
        if sampled:
            dt = 1.0 / sim.control_rate
            v = dt * rate
            if v > SAMPLED_LIMIT:
                out.append(
                    RateViolation(
                        name,
                        i,
                        "dt K1 / M_ii",
                        v,
                        SAMPLED_LIMIT,
                        (
                            f"{where}: dt K1 / M_ii = {v:.3g} > {SAMPLED_LIMIT:g} at {sim.control_rate:g} Hz, so its "
                            f"sampled z2 loop overshoots (it chatters between its bounds above 2); "
                            f"controller.K1[{i}] <= {SAMPLED_LIMIT * m[i] / dt:.3g} or simulation.control_rate >= "
                            f"{rate / SAMPLED_LIMIT:.4g} Hz would satisfy it"
                        ),
                    )
                )
        if observer is not None:
            lam = float(observer.lambda1)
            rho = float(observer.rho_per_joint(len(k1))[i])
            rate = k1[i] / m_eff[i]  # the joint with the others free
            where = (
                f"joint {name!r} (K1 = {k1[i]:g} {force[i]}, lightest 1 / (M^-1)_ii = {m_eff[i]:.3g} "
                f"along the reference)"
            )
            v = rho * rate / lam
            if sampled and rho < 1.0 / sim.control_rate:
                dt = 1.0 / sim.control_rate
                out.append(
                    RateViolation(
                        name,
                        i,
                        "rho / dt",
                        rho / dt,
                        1.0,
                        (
                            f"joint {name!r}: observer rho = {rho:.3g} s is shorter than the control period "
                            f"{dt:.3g} s, so between samples its estimate of q' decays towards 0; "
                            f"observer.rho >= {dt:.3g} s would satisfy it"
                        ),
                    )
                )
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
