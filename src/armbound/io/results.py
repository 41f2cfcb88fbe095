"""Metrics of a run and the run folder: time series, metrics.json, figures."""

from __future__ import annotations

import csv
import io
import json
import os
import sys
import tempfile
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from ..control import StateFeedbackNN
from ..sim.simulation import SimulationResult
from ..viz import check_format
from .build import Setup
from .timing import Phases

if TYPE_CHECKING:
    from ..sim.trajectories import CartesianPath
    from ..viz import plots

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


def default_run_folder(name: str, root: Path = Path("runs")) -> Path:
    """``runs/<name>-<YYYYmmdd-HHMMSS>``, with a suffix if that exists already."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    base = root / f"{name}-{stamp}"
    folder, k = base, 1
    while folder.exists():
        folder = base.with_name(f"{base.name}-{k}")
        k += 1
    return folder


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: Permissions of written files: what open() would give (mkstemp's are 0600).
_FILE_MODE = 0o666 & ~_umask()


def _atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to a temporary file beside ``path`` and rename it: ``path`` is either the
    old file or the whole new one, never half of it."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _columns(setup: Setup, result: SimulationResult) -> tuple[list[str], np.ndarray]:
    tr = result.trajectory
    names = setup.plant.joint_names
    header, cols = ["t"], [tr.t[:, None]]
    for label, arr in (("q", tr.q), ("q_d", tr.q_d), ("mu", tr.mu)):
        header += [f"{label}_{nm}" for nm in names]
        cols.append(arr)
    return header, np.hstack(cols)


def final_weights(setup: Setup, result: SimulationResult) -> np.ndarray | None:
    """theta_hat ``(n, l)`` at the end of the run (``None`` without a network)."""
    c = setup.controller
    if not isinstance(c, StateFeedbackNN):  # the controllers with a network
        return None
    return c.theta(result.final_state[2 * setup.plant.n :]).copy()


def write_run(
    folder: Path,
    setup: Setup,
    result: SimulationResult,
    metrics: dict[str, Any],
    figures: bool = True,
    motion: bool = True,
    figure_format: str = "png",
    written: list[Path] | None = None,
    style: plots.Style | None = None,
    phases: Phases | None = None,
    fps: float | None = None,
) -> list[Path]:
    """Write the run folder; returns the files written (also appended to ``written`` as they
    are). Each file is written atomically, and ``metrics.json`` last.

    ``figure_format``: the figures are ``STEM.<figure_format>``, one of :data:`plots.FORMATS`
    (png, svg, pdf; another is :class:`ValueError` before anything is written); ``style``: the
    joints drawn and the paper style (:class:`armbound.viz.plots.Style`).

    ``motion``: also write ``motion.html``, the offline meshcat replay (see :mod:`armbound.viz.viewer`);
    a robot that cannot be drawn gets a warning on stderr instead, and the rest is still written.

    ``fps``: the replay's frames per second of simulated time (default
    :data:`armbound.viz.viewer.FPS`). ``phases``: times the phases ``write``, ``figures`` and
    ``replay`` (:class:`armbound.io.timing.Phases`) and announces each as it starts."""
    check_format(figure_format)
    phases = Phases() if phases is None else phases
    folder.mkdir(parents=True, exist_ok=True)
    tr = result.trajectory
    written = [] if written is None else written  # the caller's list: it sees what an interrupt left

    with phases("write", "writing the time series (timeseries.npz, timeseries.csv)"):
        _write_series(folder, setup, result, written)

    if figures and len(tr.t) > 1:
        with phases("figures", f"drawing the figures ({figure_format})"):
            from ..viz import plots  # matplotlib: only a run that draws imports it

            figs = plots.figures(setup, result, style) if style is not None else plots.figures(setup, result)
            try:
                for stem, fig in figs.items():
                    path = folder / f"{stem}.{figure_format}"
                    _atomic_write(path, plots.encode(fig, figure_format))
                    written.append(path)
            finally:  # every figure released, also when a write fails
                for fig in figs.values():
                    plots.close(fig)

    if motion and len(tr.t) > 0:
        with phases("replay", "writing the replay (motion.html)"):
            _write_motion(folder, setup, result, metrics, written, fps)
    # last: a folder whose metrics.json says the run is saved holds every other file
    with phases("write"):
        metrics["timings_s"] = phases.as_dict()
        write_metrics(folder, metrics)
    written.append(folder / "metrics.json")
    return written


def _write_motion(
    folder: Path, setup: Setup, result: SimulationResult, metrics: dict[str, Any], written: list, fps: float | None
) -> None:
    """``motion.html``, or a warning on stderr saying why not."""
    tr = result.trajectory
    from ..viz import viewer

    try:
        m = (
            viewer.Motion(
                tr.t,
                tr.q,
                tr.q_d,
                tr.mu,
                result.torque_lower,
                result.torque_upper,
                metrics["robot_model"],
                setup.name,
            )
            if metrics.get("robot_model")
            else None
        )
        if m is None:
            print(
                f"warning: {folder / 'motion.html'}: not written, the robot was not loaded from a URDF",
                file=sys.stderr,
            )
        else:
            html = viewer.motion_page(m, viewer.FPS if fps is None else fps)
            _atomic_write(folder / "motion.html", html.encode())
            written.append(folder / "motion.html")
    except viewer.ViewerError as exc:
        print(f"warning: {folder / 'motion.html'}: not written: {exc}", file=sys.stderr)


def _write_series(folder: Path, setup: Setup, result: SimulationResult, written: list) -> None:
    """``timeseries.npz``, ``timeseries.csv``, ``network.npz`` (with a network) and ``gains.toml``."""
    tr = result.trajectory
    arrays = {k: getattr(tr, k) for k in ("t", "q", "dq", "q_d", "dq_d", "z1", "z2", "mu", "theta_norm")}
    if tr.dq_hat is not None:
        arrays["dq_hat"] = tr.dq_hat
    arrays["torque_lower"], arrays["torque_upper"] = result.torque_lower, result.torque_upper
    arrays["joint_names"] = np.array(setup.plant.joint_names)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    _atomic_write(folder / "timeseries.npz", buf.getvalue())
    written.append(folder / "timeseries.npz")

    header, table = _columns(setup, result)
    text = io.StringIO()
    w = csv.writer(text, lineterminator="\n")
    w.writerow(header)
    w.writerows([[f"{x:.10g}" for x in row] for row in table])
    _atomic_write(folder / "timeseries.csv", text.getvalue().encode())
    written.append(folder / "timeseries.csv")

    weights = final_weights(setup, result)
    if weights is not None:
        from ..control.netfile import network_bytes

        c = setup.controller
        assert isinstance(c, StateFeedbackNN) and c.network is not None  # final_weights gave its weights
        _atomic_write(
            folder / "network.npz",
            network_bytes(c.network, weights, setup.plant.source, setup.plant.joint_names),
        )
        written.append(folder / "network.npz")

    if setup.source_bytes is not None:  # the gains file as it was read, whatever became of it since
        _atomic_write(folder / "gains.toml", setup.source_bytes)
        written.append(folder / "gains.toml")


def write_metrics(folder: Path, metrics: dict[str, Any]) -> Path:
    """Write ``metrics.json`` (atomically); returns its path."""
    _atomic_write(folder / "metrics.json", (json.dumps(metrics, indent=2, default=_plain) + "\n").encode())
    return folder / "metrics.json"


def _plain(value):
    """JSON for the NumPy scalars a metric may hold."""
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON")
