"""What a run is judged by: the per-joint errors over an evaluation window, the torque against
its bounds, the high-frequency share of the torque, and the run's timing and solver counts, as
``metrics.json`` holds them (:func:`compute_metrics`); the studies compare and sweep these.
:mod:`armbound.io.results` re-exports the names, for the code that imports them from there."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, cast

import numpy as np

if TYPE_CHECKING:
    from ..io.build import Setup
    from ..sim.simulation import SimulationResult
    from ..sim.trajectories import CartesianPath


#: The default evaluation window is the last this many seconds of the run, or its second half
#: when the run is shorter than twice that (a learning run is judged where it has learned).
DEFAULT_WINDOW_S = 20.0


def default_window(duration: float) -> tuple[float, float]:
    """The last ``DEFAULT_WINDOW_S`` of a run of ``duration`` [s], or its second half if that is
    shorter [s]."""
    return (max(0.5 * duration, duration - DEFAULT_WINDOW_S), duration)


def run_window(setup: Setup, duration: float) -> tuple[float, float]:
    """The default window of a run of ``duration`` [s]: :func:`default_window`, but for a path
    that runs once (a waypoint, file or Cartesian reference without ``repeat``) the motion,
    ``[0, min(end of the path, duration)]`` [s], so that the errors describe the motion and not
    the hold after it."""
    ref = setup.controller.reference
    knots = getattr(ref, "knots", None)
    if knots is not None and getattr(ref, "cycle", None) is None and len(knots):
        return (0.0, float(min(max(float(knots[-1]), 0.0), duration)) or duration)
    return default_window(duration)


def chosen_values(setup: Setup) -> dict[str, list[float]]:
    """The values of ``setup.chosen`` (the keys a rule chose), per joint."""
    c = setup.controller
    g = c.gains
    obs = getattr(c, "observer", None)
    net = getattr(c, "network", None)
    table: dict[str, Any] = {
        "K": g.K,
        "K1": g.K1,
        "mu_plus": g.mu_plus,
        "mu_minus": g.mu_minus,
        "rho": None if obs is None else obs.rho_per_joint(c.n),
        "gamma": None if net is None else net.gamma,
        "feedback_gain": None if net is None else net.feedback,
    }
    out = {}
    for k in setup.chosen:  # a key of the gains not in the table (another rule's) is read off the gains
        value = table[k] if k in table else getattr(g, k, None)
        if value is not None:
            out[k] = [float(x) for x in np.atleast_1d(value)]
    return out


def window_mask(t: np.ndarray, duration: float, window: tuple[float, float] | None = None) -> np.ndarray:
    """Samples in the evaluation window; default :func:`default_window`."""
    lo, hi = window if window is not None else default_window(duration)
    return (t >= lo - 1e-12) & (t <= hi + 1e-12)


#: A torque beyond this fraction of its bound counts in ``near_bound_fraction``.
NEAR_BOUND = 0.9
#: ``hf_torque_fraction``: the torque minus its moving average over HF_WINDOW_S [s], after
#: HF_SETTLE_S [s]; above HF_WARN of the half-range a run warns that it chatters.
HF_WINDOW_S, HF_SETTLE_S, HF_WARN = 0.021, 5.0, 0.05


def high_frequency_fraction(
    t: np.ndarray, mu: np.ndarray, lower: np.ndarray, upper: np.ndarray, settle: float = HF_SETTLE_S
) -> np.ndarray:
    """Per joint, the RMS of the torque's high-frequency part, ``mu`` minus its centred moving
    average over :data:`HF_WINDOW_S` [s], over ``t >= settle`` [s] (the whole run when it is
    shorter), as a fraction of the joint's half-range ``(mu_c^+ - mu_c^-) / 2``: chatter in the
    loop, whatever the torque's level. NaN without enough samples, with samples further apart
    than a fifth of the window (a 10 ms output grid cannot show it), or with an infinite bound."""
    n = mu.shape[1] if mu.ndim == 2 else 0
    out = np.full(n, np.nan)
    if len(t) < 3:
        return out
    dt = float(np.median(np.diff(t)))
    if not dt <= HF_WINDOW_S / 5.0:  # samples too sparse to tell chatter from motion
        return out
    width = max(3, int(round(HF_WINDOW_S / dt)) | 1)  # odd: centred
    if len(t) < 2 * width:
        return out
    start = settle if t[-1] - settle > 2 * width * dt else t[0]
    kernel = np.full(width, 1.0 / width)
    half = 0.5 * (np.asarray(upper, float) - np.asarray(lower, float))
    for i in range(n):
        avg = np.convolve(mu[:, i], kernel, mode="same")
        keep = (t >= start) & (np.arange(len(t)) >= width // 2) & (np.arange(len(t)) < len(t) - width // 2)
        if np.any(keep) and np.isfinite(half[i]) and half[i] > 0:
            hf = mu[keep, i] - avg[keep]
            out[i] = float(np.sqrt(np.mean(hf * hf)) / half[i])
    return out


def compute_metrics(
    setup: Setup, result: SimulationResult, window: tuple[float, float] | None = None
) -> dict[str, Any]:
    """Per-joint RMS and max ``|z1|`` over the window, torque range against the bounds, timing.

    All values are plain Python floats/lists, ready for JSON.
    """
    tr = result.trajectory
    plant = setup.plant
    lo, hi = window if window is not None else run_window(setup, result.duration)
    m = window_mask(tr.t, result.duration, (lo, hi))
    has_window = bool(np.any(m))
    z1 = tr.z1[m]
    joints = []
    any_sample = len(tr.t) > 0
    hf = high_frequency_fraction(tr.t, tr.mu, result.torque_lower, result.torque_upper)
    for i, name in enumerate(plant.joint_names):
        mu = tr.mu[:, i] if any_sample else np.full(1, np.nan)
        joints.append(
            {
                "name": name,
                "unit": plant.joint_units[i],
                "rms_z1": float(np.sqrt(np.mean(z1[:, i] ** 2))) if has_window else None,
                "max_abs_z1": float(np.max(np.abs(z1[:, i]))) if has_window else None,
                "torque_min": float(mu.min()),
                "torque_max": float(mu.max()),
                "window_torque_min": float(tr.mu[m, i].min()) if has_window else None,
                "window_torque_max": float(tr.mu[m, i].max()) if has_window else None,
                "bound_lower": float(result.torque_lower[i]),
                "bound_upper": float(result.torque_upper[i]),
                "effort_limit": float(plant.effort_limit[i]),
                "peak_abs_torque": float(np.abs(mu).max()),
                "peak_over_effort": (
                    float(np.abs(mu).max() / plant.effort_limit[i]) if plant.effort_limit[i] > 0 else None
                ),
                "within_bounds": bool(mu.min() >= result.torque_lower[i] and mu.max() <= result.torque_upper[i]),
                "near_bound_fraction": (
                    float(
                        np.mean(
                            (tr.mu[m, i] > NEAR_BOUND * result.torque_upper[i])
                            | (tr.mu[m, i] < NEAR_BOUND * result.torque_lower[i])
                        )
                    )
                    if has_window
                    else None
                ),
                "hf_torque_fraction": None if np.isnan(hf[i]) else float(hf[i]),
                "final_theta_norm": float(tr.theta_norm[-1, i]) if tr.theta_norm.shape[1] and any_sample else None,
            }
        )
    st = result.stats
    net = getattr(setup.controller, "network", None)
    network = (
        None
        if net is None
        else {
            "layout": setup.layout or "custom",
            "nodes": int(net.n_nodes),
            "inputs": int(net.n_inputs),
            "normalize": bool(net.normalize),
            "gamma": [float(g) for g in net.gamma],
            "varsigma": float(net.varsigma),
            "feedback_gain": [0.0] * len(net.gamma) if net.feedback is None else [float(k) for k in net.feedback],
        }
    )
    c = setup.controller
    obs = getattr(c, "observer", None)
    gains = {
        "K": c.gains.K.tolist(),
        "K1": c.gains.K1.tolist(),
        "K0": c.gains.K0.tolist(),
        "z1_scale": c.gains.z1_scale.tolist(),
        "mu_plus": c.gains.mu_plus.tolist(),
        "mu_minus": c.gains.mu_minus.tolist(),
        "rho": None if obs is None else obs.rho_per_joint(c.n).tolist(),
        "chosen_by_rule": list(getattr(setup, "chosen", [])),
    }
    ref = c.reference
    reference = {"kind": type(ref).__name__, **(getattr(setup, "reference_peaks", None) or {})}
    ee = None
    if hasattr(ref, "ee_position") and has_window:
        from ..sim.ik import frame_positions

        path_ref = cast("CartesianPath", ref)  # the reference with an end-effector path
        fid = plant.model.getFrameId(path_ref.frame)
        err = np.linalg.norm(frame_positions(plant, fid, tr.q[m]) - path_ref.ee_position(tr.t[m]), axis=1)
        ee = {"frame": path_ref.frame, "rms": float(np.sqrt(np.mean(err**2))), "max": float(err.max())}
    return {
        "scenario": setup.name,
        "gains_file": str(setup.source) if setup.source else None,
        "controller": setup.controller.kind,
        "robot": plant.source,
        "robot_model": (
            {
                "urdf": str(plant.urdf_path),
                "package_dirs": list(plant.package_dirs),
                "locked_joints": list(plant.locked_joints),
            }
            if plant.urdf_path
            else None
        ),
        "inputs": [r.as_dict() for r in getattr(setup, "inputs", [])],
        "gains": gains,
        "plant": {"as_urdf": not plant.mismatch, **plant.mismatch},
        "reference": reference,
        **({"ee_position_error": ee} if ee is not None else {}),
        "network": network,
        "complete": result.complete,
        "message": result.message,
        "duration_s": result.duration,
        "simulated_until_s": float(tr.t[-1]) if any_sample else 0.0,
        "window_s": [lo, hi],
        "joints": joints,
        "within_bounds": all(j["within_bounds"] for j in joints),
        "wall_time_s": result.wall_time,
        "solver": {
            "engine": st.engine,
            "method": st.method,
            "rtol": st.rtol,
            "atol": st.atol,
            "rhs_calls": st.nfev,
            "jacobian_calls": st.njev,
            "steps": st.steps,
            "rejected_steps": st.rejected,
            "min_step_s": float(st.min_step) if st.steps else None,
            "max_step_s": float(st.max_step) if st.steps else None,
        },
    }
