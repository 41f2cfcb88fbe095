"""Figures of a run, in the layout of the paper's Figs. 1-11. Each function returns a
:class:`matplotlib.figure.Figure`; nothing here calls ``show()`` or touches pyplot's state."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .simulation import SimulationResult


def _axes(n: int, title: str) -> tuple[Figure, list]:
    fig = Figure(figsize=(7.0, 2.1 * n + 0.6), layout="constrained")
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    fig.suptitle(title)
    axes[-1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, list(axes)


def _unit(names: list[str], units: list[str], i: int) -> str:
    return f"{names[i]} [{units[i]}]"


def tracking(result: SimulationResult, names: list[str], units: list[str]) -> Figure:
    """``x1`` against ``x_d`` per joint (paper Figs. 1, 4, 8)."""
    tr = result.trajectory
    fig, axes = _axes(tr.q.shape[1], "Tracking: x1 and x_d")
    for i, ax in enumerate(axes):
        ax.plot(tr.t, tr.q_d[:, i], "k--", lw=1.2, label="x_d")
        ax.plot(tr.t, tr.q[:, i], lw=1.2, label="x1")
        ax.set_ylabel(_unit(names, units, i))
    axes[0].legend(loc="upper right", fontsize=8)
    return fig


def tracking_error(result: SimulationResult, names: list[str], units: list[str]) -> Figure:
    """``z1 = x1 - x_d`` per joint (paper Figs. 2, 5, 9)."""
    tr = result.trajectory
    fig, axes = _axes(tr.q.shape[1], "Tracking error z1 = x1 - x_d")
    for i, ax in enumerate(axes):
        ax.plot(tr.t, tr.z1[:, i], lw=1.0)
        ax.set_ylabel(_unit(names, units, i))
    return fig


def torque(result: SimulationResult, names: list[str], units: list[str]) -> Figure:
    """``mu`` per joint with both guaranteed bounds (paper Figs. 3, 6, 10)."""
    tr = result.trajectory
    fig, axes = _axes(tr.q.shape[1], "Control input mu and its bounds mu_c")
    for i, ax in enumerate(axes):
        ax.plot(tr.t, tr.mu[:, i], lw=1.0, label="mu")
        ax.axhline(result.torque_upper[i], color="r", ls="--", lw=1.0, label="mu_c+")
        ax.axhline(result.torque_lower[i], color="m", ls="--", lw=1.0, label="mu_c-")
        unit = "N" if units[i] == "m" else "N m"
        ax.set_ylabel(f"{names[i]} [{unit}]")
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    return fig


def weight_norms(result: SimulationResult, names: list[str]) -> Figure | None:
    """``||theta_hat_i||`` per joint (paper Figs. 7, 11); ``None`` without a network."""
    tr = result.trajectory
    if tr.theta_norm.shape[1] == 0:
        return None
    fig = Figure(figsize=(7.0, 3.2), layout="constrained")
    ax = fig.subplots()
    for i in range(tr.theta_norm.shape[1]):
        ax.plot(tr.t, tr.theta_norm[:, i], lw=1.2, label=f"||theta_{i + 1}|| ({names[i]})")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("||theta_hat_i||")
    ax.set_title("Euclidean norm of the weight vectors")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def velocity_estimate(result: SimulationResult, names: list[str], units: list[str]) -> Figure | None:
    """Observer estimate ``x2_hat`` against ``x2``; ``None`` without an observer."""
    tr = result.trajectory
    if tr.dq_hat is None:
        return None
    fig, axes = _axes(tr.q.shape[1], "High-gain observer: x2 and x2_hat")
    for i, ax in enumerate(axes):
        ax.plot(tr.t, tr.dq[:, i], "k", lw=1.0, label="x2")
        ax.plot(tr.t, tr.dq_hat[:, i], lw=0.8, alpha=0.8, label="x2_hat")
        lo, hi = np.percentile(tr.dq[:, i], [0.5, 99.5])
        pad = 0.5 * (hi - lo) + 1e-3
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(f"{names[i]} [{units[i]}/s]")
    axes[0].legend(loc="upper right", fontsize=8)
    return fig


def ee_path(setup, result: SimulationResult) -> Figure | None:
    """A Cartesian reference: the frame's path against its reference path, seen from above
    (x, y) and from the side (x, z) [m], and the distance between them over time [m]."""
    ref = setup.controller.reference
    tr = result.trajectory
    if not hasattr(ref, "ee_position") or len(tr.t) == 0:
        return None
    from .ik import frame_positions

    plant = setup.plant
    actual = frame_positions(plant, plant.model.getFrameId(ref.frame), tr.q)
    wanted = ref.ee_position(tr.t)
    fig = Figure(figsize=(10.0, 4.0), layout="constrained")
    a, b, c = fig.subplots(1, 3)
    fig.suptitle(f"End effector {ref.frame!r}: path against its reference")
    for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
        ax.plot(wanted[:, i], wanted[:, j], "--", color="tab:blue", label="reference")
        ax.plot(actual[:, i], actual[:, j], color="tab:orange", lw=0.8, label="the arm")
        ax.set_xlabel(f"{'xyz'[i]} [m]")
        ax.set_ylabel(f"{'xyz'[j]} [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    a.legend(loc="best", fontsize="small")
    c.semilogy(tr.t, np.maximum(np.linalg.norm(actual - wanted, axis=1), 1e-12))
    c.set_xlabel("t [s]")
    c.set_ylabel("position error [m]")
    c.grid(True, alpha=0.3)
    return fig


def figures(setup, result: SimulationResult) -> dict[str, Figure]:
    """All the figures of a run, by file name (``tracking.png``, ``z1.png``, ``mu.png`` and, where
    they apply, ``theta_norm.png``, ``velocity_estimate.png`` and ``ee_path.png``)."""
    names, units = setup.plant.joint_names, setup.plant.joint_units
    out = {
        "ee_path.png": ee_path(setup, result),
        "tracking.png": tracking(result, names, units),
        "z1.png": tracking_error(result, names, units),
        "mu.png": torque(result, names, units),
        "theta_norm.png": weight_norms(result, names),
        "velocity_estimate.png": velocity_estimate(result, names, units),
    }
    return {k: v for k, v in out.items() if v is not None}


def compare_errors(series: dict[str, tuple[np.ndarray, np.ndarray]], names: list[str],
                   units: list[str], window: tuple[float, float],
                   continuation: tuple[float, float] | None = None) -> Figure:
    """|z1| of each variant per joint, on a log scale, with the evaluation window shaded (and the
    continuation, where the frozen and zero runs go on from the NN run's end);
    ``series[variant] = (t, z1)``."""
    n = len(names)
    fig, axes = _axes(n, "Tracking error |z1|: NN, adaptation off, twin, model-based; then frozen and zero")
    styles = {"frozen": dict(color="k"), "zero": dict(color="0.55", ls="--")}
    for i, ax in enumerate(axes):
        for label, (t, z1) in series.items():
            ax.semilogy(t, np.abs(z1[:, i]) + 1e-16, lw=0.9, label=label, **styles.get(label, {}))
        ax.axvspan(*window, color="0.9", zorder=0)
        if continuation is not None:
            ax.axvspan(*continuation, color="#dde8f5", zorder=0)
        ax.set_ylabel(f"{names[i]} [{units[i]}]")
    axes[0].legend(loc="upper right", fontsize=8, ncol=3)
    return fig


def learned_term(approx: dict, names: list[str], units: list[str]) -> Figure:
    """The learned term B tanh(B^-1 theta^T phi(Z_d)) against the ideal f_d along the reference,
    per joint (``approx`` from :func:`armbound.compare.approximation`)."""
    n = len(names)
    fig, axes = _axes(n, "What the network learned: its term against f_d = M q_d'' + C q_d' + G")
    t = approx["t"]
    force = {"m": "N", "rad": "N m"}
    for i, ax in enumerate(axes):
        ax.plot(t, approx["f_d"][:, i], color="k", lw=1.6, label="f_d (Pinocchio)")
        ax.plot(t, approx["learned"][:, i], color="tab:orange", lw=1.0, ls="--", label="learned (final weights)")
        sat = " (saturated)" if approx["saturated"][i] else ""
        ax.set_ylabel(f"{names[i]} [{force.get(units[i], 'N m')}]")
        ax.set_title(f"relative RMS error {approx['error'][i]:.2%}{sat}", fontsize=8, loc="right")
    axes[0].legend(loc="upper left", fontsize=8, ncol=2)
    return fig


def sweep_figures(swept: list[str], header: list[str], table: list[list]) -> dict[str, Figure]:
    """``sweep.png``: the worst joint's RMS |z1| against each swept scalar parameter (failed or
    incomplete cases as red crosses at their last value); ``sweep_heatmap.png`` when two scalar
    parameters are swept: that metric on their grid (the median over the other parameters)."""
    col = {h: i for i, h in enumerate(header)}
    scalar = [k for k in swept if all(isinstance(r[col[k]], (int, float)) and not isinstance(r[col[k]], bool)
                                      for r in table)]
    out: dict[str, Figure] = {}
    if not scalar:
        return out
    ok = np.array([r[col["status"]] == "ok" for r in table])
    y = np.array([np.nan if r[col["worst_rms_z1"]] is None else r[col["worst_rms_z1"]] for r in table], float)
    fig = Figure(figsize=(4.2 * len(scalar), 3.4), layout="constrained")
    for a, k in zip(fig.subplots(1, len(scalar), squeeze=False)[0], scalar):
        x = np.array([r[col[k]] for r in table], float)
        a.semilogy(x[ok], y[ok], "o", ms=4, label="completed")
        if np.any(~ok):
            bad_y = np.where(np.isfinite(y[~ok]), y[~ok], np.nanmax(y) if np.any(np.isfinite(y)) else 1.0)
            a.semilogy(x[~ok], bad_y, "rx", label="failed or stopped")
        a.set_xlabel(k)
        a.set_ylabel("worst joint's RMS |z1|")
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle("sweep: tracking error against each parameter")
    out["sweep.png"] = fig
    if len(scalar) == 2:
        kx, ky = scalar
        xs = sorted({r[col[kx]] for r in table})
        ys = sorted({r[col[ky]] for r in table})
        grid = np.full((len(ys), len(xs)), np.nan)
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                vals = [v for r, v, good in zip(table, y, ok) if r[col[kx]] == xv and r[col[ky]] == yv and good]
                if vals:
                    grid[i, j] = np.median(vals)
        fig = Figure(figsize=(5.2, 4.2), layout="constrained")
        a = fig.subplots()
        im = a.imshow(np.log10(grid), origin="lower", aspect="auto", cmap="viridis")
        a.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
        a.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
        a.set_xlabel(kx)
        a.set_ylabel(ky)
        for i in range(len(ys)):
            for j in range(len(xs)):
                a.text(j, i, "failed" if np.isnan(grid[i, j]) else f"{grid[i, j]:.1e}", ha="center", va="center",
                       fontsize=7, color="w")
        fig.colorbar(im, ax=a, label="log10 worst joint's RMS |z1|")
        a.set_title("sweep: tracking error")
        out["sweep_heatmap.png"] = fig
    return out
