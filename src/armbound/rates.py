"""Whether a joint's z2 loop fits the control rate and the observer, checked before a run.

Near the reference the bounded law (30)/(43) acts on each joint's velocity error as
``M_ii z2_i' = -K1_i tanh(z2_i) + ...``, a first-order loop of rate ``K1_i / M_ii`` [1/s]. Its
linear part limits how slow the rest of the loop may be:

* **sampled at period dt, zero-order hold**: ``z2[k+1] = (1 - dt K1 / M) z2[k]`` overshoots for
  ``dt K1 / M > 1`` and diverges for ``dt K1 / M > 2``; the tanh then bounds it to a chatter
  between the torque bounds. The rule asks ``dt K1_i / M_ii <= 1``.
* **the high-gain observer**: the estimate is ``q'/(rho^2 s^2 + lambda1 rho s + 1)``, and the loop
  ``rho^2 s^3 + lambda1 rho s^2 + s + K1 / M`` is Hurwitz iff ``rho K1 / M < lambda1``. The
  rule asks half of that: ``rho K1_i / M_ii <= lambda1 / 2``.

A third rule is static. Until the network has learned it, the feedback alone,
``-tanh(z1) - K1 tanh(z2)``, must hold the arm against gravity, or the arm sags far off the
reference and the learning starts from a large error: the rule asks
``1 + K1_i >= max |G_i(q_d(t))|`` along the reference (the model-free controllers learn G; this
check uses the URDF before the run only).

``M_ii`` is the smallest diagonal entry of the joint-space inertia along the reference (the
lightest the joint gets), from the URDF, before the run. The torque bounds do not depend on any
of this: a joint that breaks the rule chatters inside its bounds, it never leaves them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layouts import reference_span

#: The rule's limits on dt K1 / M_ii (sampled) and on rho K1 / M_ii / lambda1 (observer).
SAMPLED_LIMIT, OBSERVER_LIMIT = 1.0, 0.5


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


def lightest_inertia(plant, reference, duration: float, samples: int = 400) -> np.ndarray:
    """``min_t M_ii(q_d(t))`` per joint [kg m^2] or [kg], over one period of a periodic
    reference, else over ``[0, duration]`` [s]."""
    return np.array([np.diag(plant.mass_matrix(reference(float(tk)).q))
                     for tk in _span(reference, duration, samples)]).min(axis=0)


def heaviest_gravity(plant, reference, duration: float, samples: int = 400) -> np.ndarray:
    """``max_t |G_i(q_d(t))|`` per joint [N m] or [N], over the span of :func:`lightest_inertia`."""
    return np.abs(np.array([plant.gravity(reference(float(tk)).q) for tk in _span(reference, duration, samples)])).max(axis=0)


def _span(reference, duration: float, samples: int) -> np.ndarray:
    """Sample times [s] over what the reference layout spans (one period, else the run)."""
    return np.linspace(0.0, reference_span(reference, duration), samples)


def check_rates(setup) -> list[RateViolation]:
    """The joints of ``setup`` that break a rule (empty when all fit)."""
    c, plant, sim = setup.controller, setup.plant, setup.simulation
    sampled = sim.mode == "sampled"
    observer = getattr(c, "observer", None)
    k1 = c.gains.K1
    force = ["N" if u == "m" else "N m" for u in plant.joint_units]
    out = []
    if getattr(c, "network", None) is not None:
        g = heaviest_gravity(plant, c.reference, sim.duration)
        for i, name in enumerate(plant.joint_names):
            if 1.0 + k1[i] < g[i]:
                out.append(RateViolation(name, i, "(1 + K1) / max |G|", (1.0 + k1[i]) / g[i], 1.0, (
                    f"joint {name!r}: 1 + K1 = {1.0 + k1[i]:.3g} {force[i]} cannot hold it against gravity "
                    f"({g[i]:.3g} {force[i]} along the reference) until the network has learned it, so the "
                    f"arm sags off the reference at first; controller.K1[{i}] >= {g[i] - 1.0:.3g} would "
                    f"satisfy it")))
    if not sampled and observer is None:
        return out
    m = lightest_inertia(plant, c.reference, sim.duration)
    for i, name in enumerate(plant.joint_names):
        rate = k1[i] / m[i]  # [1/s]
        where = f"joint {name!r} (K1 = {k1[i]:g} {force[i]}, lightest M_ii = {m[i]:.3g} along the reference)"
        if sampled:
            dt = 1.0 / sim.control_rate
            v = dt * rate
            if v > SAMPLED_LIMIT:
                out.append(RateViolation(name, i, "dt K1 / M_ii", v, SAMPLED_LIMIT, (
                    f"{where}: dt K1 / M_ii = {v:.3g} > {SAMPLED_LIMIT:g} at {sim.control_rate:g} Hz, so its "
                    f"sampled z2 loop overshoots (it chatters between its bounds above 2); "
                    f"controller.K1[{i}] <= {SAMPLED_LIMIT * m[i] / dt:.3g} or simulation.control_rate >= "
                    f"{rate / SAMPLED_LIMIT:.4g} Hz would satisfy it")))
        if observer is not None:
            lam = float(observer.lambda1)
            rho = float(observer.rho_per_joint(len(k1))[i])
            v = rho * rate / lam
            if v > OBSERVER_LIMIT:
                out.append(RateViolation(name, i, "rho K1 / M_ii", rho * rate, OBSERVER_LIMIT * lam, (
                    f"{where}: rho K1 / M_ii = {rho * rate:.3g} > lambda1 / 2 = {OBSERVER_LIMIT * lam:.3g}, so "
                    f"the observer lags its z2 loop (unstable above lambda1, then it chatters between its "
                    f"bounds); observer.rho <= {OBSERVER_LIMIT * lam / rate:.3g} s or controller.K1[{i}] <= "
                    f"{OBSERVER_LIMIT * lam * m[i] / rho:.3g} would satisfy it")))
    return out
