"""What the learning buys, measured so that feedback cannot pass for learning.

A scenario is run, from t = 0 to its duration T, four ways:

* ``nn``: the adaptive NN controller as configured;
* ``off``: the same controller with adaptation off (gamma = 0, theta_hat = 0), i.e. the bounded
  PD-like part alone, through the same code path;
* ``twin``: the same controller with a no-capacity network: one node with phi = 1 everywhere,
  so psi_hat_i = theta_i and the law (32) is the leaky integral
  ``theta_i' = -gamma_t,i (z2_i + varsigma_t theta_i)``. Its leak rate and its quasi-static gain
  are the network's, averaged along the reference: with ``s = mean ||phi(Z_d(t))||^2``,
  ``gamma_t = gamma s`` and ``varsigma_t = varsigma / s`` (so ``gamma_t varsigma_t = gamma
  varsigma`` and ``1 / varsigma_t = s / varsigma``; for varsigma = 0 a pure integral on z2 with
  the network's mean rate). It can represent no function of the state: whatever it achieves is
  feedback;
* ``model_based``: the with-model reference (23) with the same K, K1, mu^+- and reference;
* ``computed_torque`` and ``pd_gravity``: the baselines of :mod:`armbound.control.baselines`,
  clamped into the same bounds, their gains by its rule from the same K and K1;

the last three with the nominal model (the URDF's), whatever the gains file's ``[plant]`` makes
the simulated robot;

and then continued from the NN run's final state, along the continued reference, for as long as
the evaluation window, two ways:

* ``frozen``: the NN's final weights kept, gamma = 0;
* ``zero``: theta_hat = 0, gamma = 0.

Figures of merit, with RMS_j the per-joint RMS of z1, geometric means over the joints:

* ``learning_gain`` = RMS(off) / RMS(nn) over the window;
* ``twin_gain`` = RMS(twin) / RMS(nn) over the window;
* ``frozen_gain`` = RMS(zero) / RMS(frozen) over the continuation: what the stored weights are
  worth without any adaptation;
* ``approximation_error``, per joint: the relative RMS error, along the reference over the
  continuation, of the learned term ``B tanh(B^-1 theta_hat^T phi(Z_d))`` against the ideal
  ``f_d = M(q_d) q_d'' + C(q_d, q_d') q_d' + G(q_d)`` of the simulated plant from Pinocchio, its
  friction added and divided by its actuator gain when a gains file's ``[plant]`` sets them (the
  comparison may use the model; the controller never does). A joint whose f_d leaves its budget (mu^-, mu^+) cannot be
  matched and is reported as saturated;
* ``model_gap`` = RMS(nn) / RMS(model_based) over the window, and ``baselines``: for each of
  ``model_based``, ``computed_torque`` and ``pd_gravity`` its per-joint RMS, their geometric
  mean and ``nn_over_baseline`` = RMS(nn) / RMS(baseline) (below 1: the learning controller
  tracks better).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..control import ModelBasedController, StateFeedbackNN, budget_term, has_network, has_observer
from ..control.layouts import mean_phi_sq, reference_inputs
from ..control.rbf import RBFNetwork
from ..control.reference import Reference
from ..io.build import Setup
from ..io.results import default_window

__all__ = [
    "VARIANTS",
    "CONTINUATIONS",
    "approximation",
    "default_window",
    "learning_gain",
    "mean_phi_sq",
    "model_gap",
    "reference_inputs",
    "summarize",
    "twin_network",
    "variant",
]

#: Variants run from t = 0 (in this order), and the continuations from the NN run's final state.
VARIANTS = ("nn", "off", "twin", "model_based", "computed_torque", "pd_gravity")
#: The variants that use the nominal model: compare.json gives RMS(nn) over each one's RMS.
BASELINES = ("model_based", "computed_torque", "pd_gravity")
CONTINUATIONS = ("frozen", "zero")
_ALONG = 4000  # samples of the reference for the approximation


#: The per-joint metrics compare.json and compare.csv report for each variant, in their order.
JOINT_METRICS = ("rms_z1", "max_abs_z1", "torque_min", "torque_max", "bound_lower", "bound_upper", "effort_limit")


def geometric_mean_ratio(num, den) -> float | None:
    """exp(mean(log(num / den))); ``inf`` or ``0`` where a denominator or numerator is 0;
    ``None`` when an entry is missing (a run that stopped before the window)."""
    if num is None or den is None or any(v is None for v in (*num, *den)):
        return None
    num, den = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    with np.errstate(divide="ignore"):
        return float(np.exp(np.mean(np.log(num) - np.log(den))))


def learning_gain(rms_off, rms_nn) -> float | None:
    """Geometric mean over joints of RMS(adaptation off) / RMS(NN)."""
    return geometric_mean_ratio(rms_off, rms_nn)


def model_gap(rms_nn, rms_model_based) -> float | None:
    """Geometric mean over joints of RMS(NN) / RMS(model-based)."""
    return geometric_mean_ratio(rms_nn, rms_model_based)


def twin_network(network: RBFNetwork, reference, n: int, duration: float) -> RBFNetwork:
    """The one-node twin of ``network``: same leak rate and quasi-static gain on average."""
    s = mean_phi_sq(network, reference, n, duration)
    assert network.z_dim is not None  # RBFNetwork.__post_init__ fills it in
    if not s > 1e-12:  # a network silent along the reference: its twin neither adapts nor leaks
        silent = RBFNetwork.constant(n, np.zeros_like(network.gamma), 0.0, network.z_dim)
        return dataclasses.replace(silent, feedback=network.feedback)
    return dataclasses.replace(
        RBFNetwork.constant(n, network.gamma * s, network.varsigma / s, network.z_dim),
        signal=network.signal,
        feedback=network.feedback,
    )


@dataclasses.dataclass(frozen=True)
class _Shifted:
    """A user's own reference started at ``t0`` [s]: ``self(t) = reference(t0 + t)``."""

    reference: Reference
    t0: float

    @property
    def n(self) -> int:
        return self.reference.n

    def __call__(self, t: float):
        return self.reference(self.t0 + float(t))


def shifted(reference, t0: float):
    """``reference`` started at ``t0`` [s]: its own ``shifted`` (exact for the built-in kinds),
    else a wrapper."""
    return reference.shifted(t0) if hasattr(reference, "shifted") else _Shifted(reference, float(t0))


def variant(
    setup: Setup,
    name: str,
    duration: float | None = None,
    final_state: np.ndarray | None = None,
    t_final: float | None = None,
) -> Setup | None:
    """The setup of one variant, or ``None`` where it does not apply (``nn``, ``twin`` and the
    continuations of a model-based file). ``duration`` [s]: the run's, for the twin's average;
    ``final_state`` (the NN run's ``[q, q', theta, (pi)]``) and ``t_final`` [s]: where the
    continuations start."""
    c = setup.controller
    if name == "nn":
        return setup if has_network(c) else None
    if name == "model_based":
        mb = ModelBasedController(c.gains, c.reference, model=setup.nominal)
        return dataclasses.replace(setup, name=f"{setup.name}-model_based", controller=mb)
    if name in ("computed_torque", "pd_gravity"):
        from ..io.build import make_baseline

        d = setup.simulation.duration if duration is None else duration
        base = make_baseline(name, c.gains, c.reference, setup.nominal, d)
        return dataclasses.replace(setup, name=f"{setup.name}-{name}", controller=base)
    if name == "off":
        if has_network(c):
            assert c.network is not None  # StateFeedbackNN refuses None
            net = dataclasses.replace(c.network, gamma=np.zeros_like(c.network.gamma))
            off = dataclasses.replace(c, network=net, theta0=0.0)
        else:  # a model-based file: the bounded part alone, psi = 0
            n = c.n
            net = RBFNetwork(np.zeros((1, 4 * n)), np.ones(1), np.zeros(n), 0.0)
            off = StateFeedbackNN(c.gains, c.reference, network=net)
        return dataclasses.replace(setup, name=f"{setup.name}-off", controller=off)
    if not has_network(c):
        return None
    assert c.network is not None  # StateFeedbackNN refuses None
    if name == "twin":
        d = setup.simulation.duration if duration is None else duration
        twin = dataclasses.replace(c, network=twin_network(c.network, c.reference, c.n, d), theta0=0.0)
        return dataclasses.replace(setup, name=f"{setup.name}-twin", controller=twin)
    if name in CONTINUATIONS:
        if final_state is None or t_final is None:
            raise ValueError(f"the {name!r} continuation needs the NN run's final state and time")
        n = c.n
        y = np.asarray(final_state, dtype=float)
        theta = c.theta(y[2 * n :]).copy() if name == "frozen" else 0.0
        net = dataclasses.replace(c.network, gamma=np.zeros_like(c.network.gamma))
        extra: dict[str, Any] = {}
        if has_observer(c):
            extra["pi0"] = tuple(p.copy() for p in c.observer_state(y[2 * n :]))
        cont = dataclasses.replace(c, network=net, theta0=theta, reference=shifted(c.reference, t_final), **extra)
        return dataclasses.replace(
            setup, name=f"{setup.name}-{name}", controller=cont, q0=y[:n].copy(), dq0=y[n : 2 * n].copy()
        )
    raise ValueError(f"unknown variant {name!r}; known: {', '.join(VARIANTS + CONTINUATIONS)}")


def approximation(setup: Setup, theta: np.ndarray, t0: float, length: float) -> dict:
    """The learned term against the ideal f_d along the reference over ``[t0, t0 + length]`` [s].

    Returns ``t`` [s], ``learned`` and ``f_d`` ``(N, n)`` [N m] / [N], and per joint the relative
    RMS error ``error = RMS(learned - f_d) / RMS(f_d)`` and ``saturated`` (f_d leaves the budget
    (mu^-, mu^+) somewhere in the span, so no bounded term can match it)."""
    c, plant = setup.controller, setup.plant
    n = c.n
    t = np.linspace(t0, t0 + length, min(_ALONG, max(200, int(length * 200))))
    z = reference_inputs(c.reference, n, t)
    assert has_network(c) and c.network is not None  # an NN setup: only it learns a term
    net = c.network
    psi = np.array([net.output(theta, net.phi(zk)) for zk in z])
    g = c.gains
    learned = np.array([budget_term(p, g.mu_plus, g.mu_minus) for p in psi])
    f_d = np.empty_like(learned)
    for k, tk in enumerate(t):
        r = c.reference(float(tk))
        f_d[k] = plant.inverse_dynamics(r.q, r.dq, r.ddq)
    rms_f = np.sqrt(np.mean(f_d**2, axis=0))
    err = np.sqrt(np.mean((learned - f_d) ** 2, axis=0)) / np.where(rms_f > 0, rms_f, np.nan)
    sat = (f_d.max(axis=0) >= g.mu_plus) | (f_d.min(axis=0) <= g.mu_minus)
    return {"t": t, "learned": learned, "f_d": f_d, "error": err, "saturated": sat}


def _geomean(values) -> float | None:
    """The geometric mean of per-joint values (``None`` when one is missing)."""
    if values is None or any(v is None for v in values):
        return None
    with np.errstate(divide="ignore"):
        return float(np.exp(np.mean(np.log(np.asarray(values, dtype=float)))))


def _rms(metrics: dict | None) -> list | None:
    if metrics is None:
        return None
    return [j["rms_z1"] for j in metrics["joints"]]


def summarize(metrics: dict[str, dict], approx: dict | None = None, joint_names=None) -> dict:
    """The comparison from the variants' metrics (``compute_metrics`` output, continuations
    included) and :func:`approximation`'s result."""
    rms = {k: _rms(m) for k, m in metrics.items()}
    first = metrics.get("nn", next(iter(metrics.values())))
    out = {"variants": {}, "window_s": first["window_s"]}
    for k, m in metrics.items():
        out["variants"][k] = {
            "controller": m["controller"],
            "complete": m["complete"],
            "message": m["message"],
            "window_s": m["window_s"],
            "wall_time_s": m["wall_time_s"],
            "joints": [{key: j[key] for key in ("name", "unit", *JOINT_METRICS)} for j in m["joints"]],
        }
    out["stopped_early"] = {k: m["message"] for k, m in metrics.items() if not m["complete"]}
    ratio = geometric_mean_ratio

    def per_joint(num, den):
        if rms.get(num) is None or rms.get(den) is None:
            return None
        return [
            None if a is None or b is None else (a / b if b > 0 else float("inf")) for a, b in zip(rms[num], rms[den])
        ]

    has_nn = "nn" in rms
    out["learning_gain"] = ratio(rms.get("off"), rms.get("nn")) if has_nn else None
    out["frozen_gain"] = ratio(rms.get("zero"), rms.get("frozen")) if "frozen" in rms else None
    out["twin_gain"] = ratio(rms.get("twin"), rms.get("nn")) if "twin" in rms else None
    out["model_gap"] = ratio(rms.get("nn"), rms.get("model_based")) if has_nn else None
    out["off_over_model_based"] = ratio(rms.get("off"), rms.get("model_based"))
    out["baselines"] = {
        k: {
            "rms_z1": rms[k],
            "rms_z1_geomean": _geomean(rms[k]),
            "nn_over_baseline": ratio(rms.get("nn"), rms[k]) if has_nn else None,
        }
        for k in BASELINES
        if k in rms
    }
    out["per_joint"] = {
        "learning_gain": per_joint("off", "nn"),
        "frozen_gain": per_joint("zero", "frozen"),
        "twin_gain": per_joint("twin", "nn"),
    }
    if approx is not None:
        out["approximation_error"] = [float(e) for e in approx["error"]]
        out["approximation"] = {
            "span_s": [float(approx["t"][0]), float(approx["t"][-1])],
            "joints": [
                {
                    "name": nm,
                    "error": float(e),
                    "saturated": bool(s),
                    "f_d_min": float(f.min()),
                    "f_d_max": float(f.max()),
                }
                for nm, e, s, f in zip(joint_names, approx["error"], approx["saturated"], approx["f_d"].T)
            ],
        }
    else:
        out["approximation_error"] = None
    return out


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def _num(x, spec: str) -> str:
    """``x`` formatted, or "-" where a variant that stopped early has no value."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def table(summary: dict) -> str:
    """The comparison as printed text."""
    lines: list[str] = []
    w = max([14, *(len(j["name"]) for v in summary["variants"].values() for j in v["joints"])])
    for k, v in summary["variants"].items():
        lo, hi = v["window_s"]
        if not lines or k in CONTINUATIONS[:1]:
            lines.append(
                f"per-joint RMS and max |z1| over [{lo:g}, {hi:g}] s"
                + (" of the continuation" if k in CONTINUATIONS else "")
            )
            lines.append(f"{'variant':<12} {'joint':<{w}} {'RMS z1':>10} {'max|z1|':>10} {'torque range':>20}")
        for j in v["joints"]:
            rms, mx = _num(j.get("rms_z1"), ".3e"), _num(j.get("max_abs_z1"), ".3e")
            lines.append(
                f"{k:<12} {j['name']:<{w}} {rms:>10} {mx:>10} "
                f"[{_num(j.get('torque_min'), '8.3f'):>8}, {_num(j.get('torque_max'), '8.3f'):>8}]"
            )
        if not v["complete"]:
            lines.append(f"{k:<12} STOPPED EARLY: {v['message']}")
    lines.append(
        "learning gain (off / nn): "
        + _fmt(summary["learning_gain"])
        + "   frozen gain (zero / frozen): "
        + _fmt(summary["frozen_gain"])
        + "   twin gain (twin / nn): "
        + _fmt(summary["twin_gain"])
        + "   model gap (nn / model_based): "
        + _fmt(summary["model_gap"])
    )
    base = summary.get("baselines") or {}
    if base and summary.get("learning_gain") is not None:
        lines.append(
            "nn over each baseline with the nominal model (RMS z1, below 1: nn tracks better): "
            + ", ".join(f"{k} {_fmt(v['nn_over_baseline'])}" for k, v in base.items())
        )
    ap = summary.get("approximation")
    if ap:
        lines.append(
            "learned term against f_d along the reference, relative RMS error: "
            + ", ".join(
                f"{j['name']} {_num(j.get('error'), '.2%')}" + (" (saturated)" if j.get("saturated") else "")
                for j in ap["joints"]
            )
        )
    return "\n".join(lines)


def csv_rows(summary: dict) -> list[list]:
    rows = [
        [
            "variant",
            "joint",
            "window_start_s",
            "window_end_s",
            *JOINT_METRICS,
            "complete",
        ]
    ]
    for k, v in summary["variants"].items():
        for j in v["joints"]:
            rows.append(
                [
                    k,
                    j["name"],
                    *v["window_s"],
                    *(j[key] for key in JOINT_METRICS),
                    v["complete"],
                ]
            )
    return rows
