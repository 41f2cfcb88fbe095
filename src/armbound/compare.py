"""What the learning buys: a scenario run three ways.

* ``nn``: the adaptive NN controller as configured;
* ``off``: the same controller with adaptation off (gamma = 0, theta_hat = 0), i.e. the bounded
  PD-like part alone, through the same code path;
* ``model_based``: the with-model reference (23) with the same K, K1, mu^+- and reference.

Figures of merit over the evaluation window (default: the second half of the run), with RMS_j
the per-joint RMS of z1:

* learning gain = geometric mean over joints of RMS_j(off) / RMS_j(nn);
* model gap = geometric mean over joints of RMS_j(nn) / RMS_j(model_based).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .build import Setup
from .controllers import ModelBasedController, StateFeedbackNN
from .rbf import RBFNetwork

VARIANTS = ("nn", "off", "model_based")


def geometric_mean_ratio(num: np.ndarray, den: np.ndarray) -> float:
    """exp(mean(log(num / den))); ``inf`` or ``0`` where a denominator or numerator is 0."""
    num, den = np.asarray(num, dtype=float), np.asarray(den, dtype=float)
    with np.errstate(divide="ignore"):
        return float(np.exp(np.mean(np.log(num) - np.log(den))))


def learning_gain(rms_off, rms_nn) -> float:
    """Geometric mean over joints of RMS(adaptation off) / RMS(NN)."""
    return geometric_mean_ratio(rms_off, rms_nn)


def model_gap(rms_nn, rms_model_based) -> float:
    """Geometric mean over joints of RMS(NN) / RMS(model-based)."""
    return geometric_mean_ratio(rms_nn, rms_model_based)


def variant(setup: Setup, name: str) -> Setup | None:
    """The setup for one variant, or ``None`` (``nn`` of a model-based file)."""
    c = setup.controller
    nn = isinstance(c, StateFeedbackNN)
    if name == "nn":
        return setup if nn else None
    if name == "model_based":
        mb = ModelBasedController(c.gains, c.reference, model=setup.plant)
        return dataclasses.replace(setup, name=f"{setup.name}-model_based", controller=mb)
    if name == "off":
        if nn:
            net = dataclasses.replace(c.network, gamma=np.zeros_like(c.network.gamma))
            off = dataclasses.replace(c, network=net, theta0=0.0)
        else:  # a model-based file: the bounded part alone, psi = 0
            n = c.n
            net = RBFNetwork(np.zeros((1, 4 * n)), np.ones(1), np.zeros(n), 0.0)
            off = StateFeedbackNN(c.gains, c.reference, network=net)
        return dataclasses.replace(setup, name=f"{setup.name}-off", controller=off)
    raise ValueError(f"unknown variant {name!r}; known: {', '.join(VARIANTS)}")


def summarize(metrics: dict[str, dict]) -> dict:
    """The comparison table from the variants' metrics (``compute_metrics`` output)."""
    rms = {k: np.array([j["rms_z1"] for j in m["joints"]]) for k, m in metrics.items()}
    out = {"variants": {}, "window_s": next(iter(metrics.values()))["window_s"]}
    for k, m in metrics.items():
        out["variants"][k] = {
            "controller": m["controller"],
            "complete": m["complete"],
            "wall_time_s": m["wall_time_s"],
            "joints": [{key: j[key] for key in ("name", "unit", "rms_z1", "max_abs_z1", "torque_min",
                                                "torque_max", "bound_lower", "bound_upper", "effort_limit")}
                       for j in m["joints"]],
        }
    out["learning_gain"] = learning_gain(rms["off"], rms["nn"]) if "nn" in rms else None
    out["model_gap"] = model_gap(rms["nn"], rms["model_based"]) if "nn" in rms else None
    out["off_over_model_based"] = model_gap(rms["off"], rms["model_based"])
    return out


def table(summary: dict) -> str:
    """The comparison as printed text."""
    lo, hi = summary["window_s"]
    names = [j["name"] for j in next(iter(summary["variants"].values()))["joints"]]
    lines = [f"per-joint RMS and max |z1| over [{lo:g}, {hi:g}] s"]
    lines.append(f"{'variant':<12} {'joint':<14} {'RMS z1':>10} {'max|z1|':>10} {'torque range':>20}")
    for k, v in summary["variants"].items():
        for j, jn in zip(v["joints"], names):
            lines.append(f"{k:<12} {jn[:14]:<14} {j['rms_z1']:>10.3e} {j['max_abs_z1']:>10.3e} "
                         f"[{j['torque_min']:8.3f}, {j['torque_max']:8.3f}]")
    lg, mg = summary["learning_gain"], summary["model_gap"]
    lines.append("learning gain (off / nn): " + ("-" if lg is None else f"{lg:.3g}")
                 + "   model gap (nn / model_based): " + ("-" if mg is None else f"{mg:.3g}"))
    return "\n".join(lines)


def csv_rows(summary: dict) -> list[list]:
    rows = [["variant", "joint", "rms_z1", "max_abs_z1", "torque_min", "torque_max", "bound_lower",
             "bound_upper", "effort_limit"]]
    for k, v in summary["variants"].items():
        for j in v["joints"]:
            rows.append([k, j["name"], j["rms_z1"], j["max_abs_z1"], j["torque_min"], j["torque_max"],
                         j["bound_lower"], j["bound_upper"], j["effort_limit"]])
    return rows
