"""Figures of a run, in the layout of the paper's Figs. 1-11, and of compare and sweep studies.

Each function returns :class:`matplotlib.figure.Figure` objects drawn on the non-interactive Agg
canvas; nothing here calls ``show()`` or creates pyplot figures. Labels are mathtext with a unit
in brackets, legends sit outside the axes (right of them), and :func:`encode` writes a figure
as PNG, SVG or PDF. Whoever saves a figure closes it afterwards with :func:`close`.

A :class:`Style` chooses the joints drawn and the paper style (a column's width, small fonts, no
titles inside the figure, a vector format). Series longer than :data:`MAX_DRAWN` samples are
drawn decimated, the minimum and the maximum of each stretch kept (:func:`_drawn`), so a long run
draws fast and its peaks show; the data written to the run folder stay whole.
"""

from __future__ import annotations

import io
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Final, Literal

import matplotlib
import numpy as np
from matplotlib.artist import Artist
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine
from matplotlib.ticker import NullLocator

from ..sim.simulation import SimulationResult
from . import FORMATS, check_format

__all__ = ["FORMATS", "check_format"]  # defined in armbound.viz (no matplotlib), part of this module's names

#: |z1| and the other log-scaled errors are clipped at this floor; exact zeros are not drawn.
LOG_FLOOR = 1e-12

#: A series longer than this is drawn decimated (:func:`_drawn`): 1000 stretches, more than the
#: pixel columns of the widest axes (10 in at 110 dpi), so the min-max envelope is what full
#: data would draw.
MAX_DRAWN = 2000

#: An error panel is drawn on a log scale when its error spans more than this many decades
#: (between its 1st and 99th percentiles of |e| > 0).
LOG_DECADES = 2.0

#: The paper style: a column's width and a two-column figure's [in], and the fonts.
COLUMN_WIDTH, DOUBLE_WIDTH = 3.5, 7.16
PAPER_RC: Final = {
    "font.size": 8,
    "axes.labelsize": 8,
    "axes.titlesize": 8,
    "legend.fontsize": 7,
    "xtick.labelsize": 7,
    "ytick.labelsize": 7,
    "lines.linewidth": 0.8,
}


@dataclass(frozen=True)
class Style:
    """How figures are drawn: ``paper`` (a column wide, small fonts, no titles inside),
    ``joints``, the joints drawn (0-based indices, in order; ``None``: all), and the file
    ``format``."""

    paper: bool = False
    joints: tuple[int, ...] | None = None
    format: str = "png"
    """the file format of the figures (one of :data:`FORMATS`)"""

    def chosen(self, n: int) -> list[int]:
        """The joints drawn of ``n``."""
        return list(range(n)) if self.joints is None else [i for i in self.joints if 0 <= i < n]


DEFAULT_STYLE = Style()


def _rc(style: Style) -> Any:
    """The rcParams of ``style`` for a ``with`` block (the paper style's fonts)."""
    params: Any = PAPER_RC if style.paper else {}
    return matplotlib.rc_context(params)


def _drawn(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` as drawn: whole up to :data:`MAX_DRAWN` samples, else the first and last
    samples and, in each of about MAX_DRAWN / 2 equal stretches, the samples of its minimum and
    maximum, in time order (the peaks survive; a stretch that is all NaN keeps its first sample)."""
    t, y = np.asarray(t), np.asarray(y)
    n = len(t)
    if n <= MAX_DRAWN:
        return t, y
    width = -(-n // (MAX_DRAWN // 2))  # samples per stretch
    rows = -(-n // width)
    padded = np.full(rows * width, np.nan)
    padded[:n] = y
    block = padded.reshape(rows, width)
    nan = np.isnan(block)
    lo = np.where(nan, np.inf, block).argmin(axis=1)  # an all-NaN stretch: its first sample
    hi = np.where(nan, -np.inf, block).argmax(axis=1)
    start = np.arange(rows) * width
    idx = np.unique(np.concatenate(([0, n - 1], start + lo, start + hi)))
    idx = idx[idx < n]
    return t[idx], y[idx]


#: A log axis spanning more than this many decades draws no minor ticks (nor their grid): they
#: would be too dense to read, and each costs a tick's layout.
MINOR_DECADES = 4.0


def _semilogy(ax, x: np.ndarray, y: np.ndarray, *args, **kwargs):
    """``ax.semilogy`` of ``(x, y)``, without minor ticks when ``y`` spans more than
    :data:`MINOR_DECADES` decades."""
    lines = ax.semilogy(x, y, *args, **kwargs)
    a = np.asarray(y, float)
    a = a[np.isfinite(a) & (a > 0)]
    if a.size and np.log10(a.max() / a.min()) > MINOR_DECADES:
        ax.yaxis.set_minor_locator(NullLocator())
    return lines


def _spans_decades(e: np.ndarray) -> bool:
    """Whether |e| spans more than :data:`LOG_DECADES` decades (1st to 99th percentile of the
    nonzero finite values)."""
    a = np.abs(np.asarray(e, float))
    a = a[np.isfinite(a) & (a > 0)]
    if a.size < 2:
        return False
    lo, hi = np.percentile(a, [1.0, 99.0])
    return bool(lo > 0 and np.log10(hi / lo) > LOG_DECADES)


#: Where every legend goes: in the figure's right margin, beside the axes (constrained layout
#: makes room for it, so it covers no data), and clear of the title.
_OUTSIDE: Final = "outside right center"


def encode(fig: Figure, fmt: str = "png") -> bytes:
    """The bytes of ``fig`` as ``fmt`` (one of :data:`FORMATS`): PNG at 110 dpi; all cropped to
    what is drawn (``bbox_inches="tight"``), except a figure laid out already (constrained layout,
    or the fixed margins of :func:`_place`), which fills its canvas (cropping it would lay it out
    and draw it again). SVG and PDF carry
    no date and SVG ids are salted with a constant, so the same figure drawn afresh gives the
    same bytes. The figure stays open."""
    check_format(fmt)
    kwargs: dict = {"format": fmt}
    if not isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine) and getattr(fig, _GRID, None) is None:
        kwargs["bbox_inches"] = "tight"
    if fmt == "png":
        kwargs["dpi"] = 110
    elif fmt == "svg":
        kwargs["metadata"] = {"Date": None}
    else:
        kwargs["metadata"] = {"CreationDate": None}
    with io.BytesIO() as buf, matplotlib.rc_context({"svg.hashsalt": "armbound"}):
        fig.savefig(buf, **kwargs)
        return buf.getvalue()


def close(fig: Figure) -> None:
    """Release ``fig`` once it is saved: closed in pyplot if pyplot manages it, and its artists
    dropped, so that a long sweep does not hold every figure it drew until the next garbage
    collection."""
    plt = sys.modules.get("matplotlib.pyplot")  # only a loaded pyplot can manage a figure
    if plt is not None:
        plt.close(fig)
    fig.clear()


# -- labels --------------------------------------------------------------------------------------


def _text(name: str) -> str:
    """A name shown as plain text inside a label that also holds mathtext ("$" escaped)."""
    return str(name).replace("$", r"\$")


def _torque_unit(unit: str) -> str:
    """The generalized force of a joint measured in ``unit``: N for prismatic, N m for revolute."""
    return "N" if unit == "m" else "N m"


def _joined(units) -> str:
    """One unit if all agree, else those present, "rad or m"."""
    seen = list(dict.fromkeys(units))
    return " or ".join(seen) if seen else "-"


def _floor(a: np.ndarray) -> np.ndarray:
    """``|a|`` for a log axis: clipped at :data:`LOG_FLOOR`, exact zeros (and NaN) masked."""
    a = np.abs(np.asarray(a, float))
    return np.where(a > 0, np.maximum(a, LOG_FLOOR), np.nan)


def _title(ax, text: str, style: Style = DEFAULT_STYLE, **kwargs) -> None:
    """An axes title, left out in the paper style (the caption says it)."""
    if not style.paper:
        ax.set_title(text, **kwargs)


def _legend(fig: Figure, ncols: int = 1) -> None:
    """One legend for the whole figure, outside the axes: every labelled artist of every axes,
    each label once."""
    handles: list[Artist] = []
    labels: list[str] = []
    for ax in fig.axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if not handles:
        return
    grid = getattr(fig, _GRID, None)
    if grid is None:
        fig.legend(handles, labels, loc=_OUTSIDE, fontsize=8, ncols=ncols)
        return
    # a laid-out grid: the legend in the right margin, which is made as wide as the legend
    legend = fig.legend(handles, labels, loc="center right", fontsize=8, ncols=ncols, borderaxespad=0.3)
    canvas = fig.canvas
    assert isinstance(canvas, FigureCanvasAgg)  # _new draws on Agg
    wide = legend.get_window_extent(canvas.get_renderer()).width / fig.dpi
    rows, cols = grid
    _place(fig, rows, cols, right=wide + 0.25)


#: The attribute of a figure whose stacked axes :func:`_place` lays out (screen style): its
#: rows and columns.
_GRID = "_armbound_grid"

#: The margins of stacked axes in the screen style [in]: left of the first column (tick labels
#: and the y label), between columns, above (the title), below, and between rows (a panel's x
#: labels and the next one's title).
_MARGIN_IN: Final = {"left": 0.95, "wspace": 1.05, "top": 0.6, "bottom": 0.55, "hspace": 0.78}


def _place(fig: Figure, rows: int, cols: int, right: float = 0.2) -> None:
    """Lay out ``fig``'s grid of axes with the fixed margins of :data:`_MARGIN_IN` and ``right``
    [in] on the right: one layout, no constrained-layout passes over every tick label."""
    w, h = fig.get_size_inches()
    m = _MARGIN_IN
    inner_w = w - m["left"] - right - (cols - 1) * m["wspace"]
    inner_h = h - m["top"] - m["bottom"] - (rows - 1) * m["hspace"]
    fig.subplots_adjust(
        left=m["left"] / w,
        right=1.0 - right / w,
        top=1.0 - m["top"] / h,
        bottom=m["bottom"] / h,
        wspace=m["wspace"] * cols / max(inner_w, 0.1),
        hspace=m["hspace"] * rows / max(inner_h, 0.1),
    )


def _new(figsize: tuple[float, float], layout: Literal["constrained"] | None = "constrained") -> Figure:
    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)  # draws without pyplot, so fig.canvas.draw() renders
    return fig


def _axes(
    n: int, title: str, cols: int = 1, width: float = 7.5, style: Style = DEFAULT_STYLE
) -> tuple[Figure, np.ndarray]:
    """``n`` rows of ``cols`` axes sharing the time axis, each with its own ``t [s]`` label; in
    the paper style a column (or two) wide and without the title."""
    if style.paper:
        fig = _new((COLUMN_WIDTH if cols == 1 else DOUBLE_WIDTH, 1.25 * n + 0.45))
    else:  # fixed margins (_place): constrained layout would measure every tick label twice more
        fig = _new((width, 2.3 * n + 0.7), layout=None)
    axes = fig.subplots(n, cols, sharex=True, squeeze=False)
    if not style.paper:
        fig.suptitle(title, y=1.0 - 0.12 / fig.get_size_inches()[1], va="top")
        setattr(fig, _GRID, (n, cols))
        _place(fig, n, cols)
    for ax in axes.flat:
        ax.set_xlabel("$t$ [s]")
        ax.tick_params(labelbottom=True)
        ax.grid(True, which="both", alpha=0.3)
    return fig, axes


# -- the figures of a run --------------------------------------------------------------------------


def tracking(result: SimulationResult, names: list[str], units: list[str], style: Style = DEFAULT_STYLE) -> Figure:
    """Per joint (one row each): ``q`` against ``q_d`` on the left (paper Figs. 1, 4, 8) and the
    tracking error ``q - q_d`` on the right, where it can be seen: on a log scale as
    ``|q - q_d|`` when it spans more than :data:`LOG_DECADES` decades (a start far off and a
    small steady state), else linear. The error axes have the gid ``"tracking_error"``."""
    tr = result.trajectory
    joints = style.chosen(tr.q.shape[1])
    fig, axes = _axes(
        len(joints), r"Tracking: $q$ against $q_d$, and the error $q - q_d$", cols=2, width=10.0, style=style
    )
    for row, i in enumerate(joints):
        k, u = i + 1, units[i]
        a, b = axes[row]
        a.plot(*_drawn(tr.t, tr.q_d[:, i]), "k--", lw=1.2, label=r"$q_d$ (reference)")
        a.plot(*_drawn(tr.t, tr.q[:, i]), color="tab:blue", lw=1.0, label=r"$q$ (arm)")
        a.set_ylabel(rf"$q_{{{k}}}$ [{u}]")
        _title(a, _text(names[i]), style, loc="left", fontsize=9)
        e = tr.q[:, i] - tr.q_d[:, i]
        if _spans_decades(e):
            _semilogy(b, *_drawn(tr.t, _floor(e)), color="tab:red", lw=1.0, label=r"$|q - q_d|$ (error)")
            b.set_ylabel(rf"$|q_{{{k}}} - q_{{d,{k}}}|$ [{u}]")
        else:
            b.axhline(0.0, color="0.6", lw=0.6)
            b.plot(*_drawn(tr.t, e), color="tab:red", lw=1.0, label=r"$q - q_d$ (error)")
            b.set_ylabel(rf"$q_{{{k}}} - q_{{d,{k}}}$ [{u}]")
        _title(b, f"{_text(names[i])}: tracking error", style, loc="left", fontsize=9)
        b.set_gid("tracking_error")
    _legend(fig)
    return fig


def tracking_error(
    result: SimulationResult, names: list[str], units: list[str], style: Style = DEFAULT_STYLE
) -> Figure:
    """``|z1| = |x1 - x_d|`` per joint on a log scale (paper Figs. 2, 5, 9): the start and the
    steady state both show. Values are clipped at :data:`LOG_FLOOR`; exact zeros are not drawn."""
    tr = result.trajectory
    joints = style.chosen(tr.q.shape[1])
    fig, axes = _axes(len(joints), r"Tracking error $|z_1| = |x_1 - x_d|$ (log scale)", style=style)
    for ax, i in zip(axes[:, 0], joints):
        _semilogy(ax, *_drawn(tr.t, _floor(tr.z1[:, i])), color="tab:red", lw=1.0)
        ax.set_ylabel(rf"$|z_{{1,{i + 1}}}|$ [{units[i]}]")
        _title(ax, _text(names[i]), style, loc="left", fontsize=9)
    return fig


#: The bounds' legend labels, in the gains file's keys: mu_c^+- = +-(1 + K1) + mu_plus / mu_minus.
UPPER_LABEL, LOWER_LABEL = "upper bound 1 + K1 + mu_plus", "lower bound -(1 + K1) + mu_minus"


def torque(result: SimulationResult, names: list[str], units: list[str], style: Style = DEFAULT_STYLE) -> Figure:
    """``mu`` per joint with both guaranteed bounds (paper Figs. 3, 6, 10), the axis fitted to
    the torque (10 % margin) so that a torque far inside its bounds does not draw flat: a bound
    off that scale is drawn as a labelled arrow at the axis' edge, its value written."""
    tr = result.trajectory
    joints = style.chosen(tr.q.shape[1])
    fig, axes = _axes(len(joints), r"Control input $\mu$ and its guaranteed bounds", style=style)
    for ax, i in zip(axes[:, 0], joints):
        force = _torque_unit(units[i])
        ax.plot(*_drawn(tr.t, tr.mu[:, i]), lw=1.0, label=r"$\mu$ (torque)")
        mu = tr.mu[:, i][np.isfinite(tr.mu[:, i])]
        lo, hi = (float(mu.min()), float(mu.max())) if mu.size else (-1.0, 1.0)
        pad = 0.1 * (hi - lo) if hi > lo else max(abs(hi), 1e-3) * 0.1
        view = (lo - pad, hi + pad)
        for bound, colour, label, edge in (
            (result.torque_upper[i], "r", UPPER_LABEL, 1),
            (result.torque_lower[i], "m", LOWER_LABEL, 0),
        ):
            if not np.isfinite(bound):
                continue
            if view[0] <= bound <= view[1] or abs(bound - (hi if edge else lo)) <= 3 * (hi - lo + pad):
                ax.axhline(bound, color=colour, ls="--", lw=1.0, label=label)
                view = (min(view[0], bound - pad), max(view[1], bound + pad))
            else:  # far off the torque's scale: an arrow at the edge with the value
                ax.annotate(
                    f"{'↑' if edge else '↓'} {label.split(' ', 2)[0]} bound {bound:.4g} {force}",
                    xy=(0.99, 0.97 if edge else 0.03),
                    xycoords="axes fraction",
                    ha="right",
                    va="top" if edge else "bottom",
                    fontsize=7,
                    color=colour,
                )
        ax.set_ylim(*view)
        ax.set_ylabel(rf"$\mu_{{{i + 1}}}$ [{force}]")
        _title(ax, _text(names[i]), style, loc="left", fontsize=9)
    _legend(fig)
    return fig


def weight_norms(
    result: SimulationResult, names: list[str], units: list[str] | None = None, style: Style = DEFAULT_STYLE
) -> Figure | None:
    """``||theta_hat_i||`` per joint (paper Figs. 7, 11); ``None`` without a network. The basis
    functions are dimensionless, so a joint's weights have the unit of its torque (``units``:
    the joints' units, default all revolute)."""
    tr = result.trajectory
    n = tr.theta_norm.shape[1]
    if n == 0:
        return None
    joints = style.chosen(n)
    forces = [_torque_unit(u) for u in (units or ["rad"] * n)]
    fig = _new((COLUMN_WIDTH, 2.2) if style.paper else (7.5, 3.4))
    ax = fig.subplots()
    for i in joints:
        ax.plot(
            *_drawn(tr.t, tr.theta_norm[:, i]),
            lw=1.2,
            label=rf"$\|\hat\theta_{{{i + 1}}}\|$ ({_text(names[i])}) [{forces[i]}]",
        )
    ax.set_xlabel("$t$ [s]")
    ax.set_ylabel(rf"$\|\hat\theta_i\|$ [{_joined(forces[i] for i in joints)}]")
    _title(ax, "Euclidean norm of the weight vectors", style)
    ax.grid(True, alpha=0.3)
    _legend(fig)
    return fig


def velocity_estimate(
    result: SimulationResult, names: list[str], units: list[str], style: Style = DEFAULT_STYLE
) -> Figure | None:
    """Observer estimate ``x2_hat`` against ``x2``; ``None`` without an observer."""
    tr = result.trajectory
    if tr.dq_hat is None:
        return None
    joints = style.chosen(tr.q.shape[1])
    fig, axes = _axes(len(joints), r"High-gain observer: $x_2$ and $\hat x_2$", style=style)
    for ax, i in zip(axes[:, 0], joints):
        ax.plot(*_drawn(tr.t, tr.dq[:, i]), "k", lw=1.0, label=r"$x_2 = \dot q$")
        ax.plot(*_drawn(tr.t, tr.dq_hat[:, i]), lw=0.8, alpha=0.8, label=r"$\hat x_2$ (observer)")
        lo, hi = np.percentile(tr.dq[:, i], [0.5, 99.5])
        pad = 0.5 * (hi - lo) + 1e-3
        ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(rf"$\dot q_{{{i + 1}}}$ [{units[i]}/s]")
        _title(ax, _text(names[i]), style, loc="left", fontsize=9)
    _legend(fig)
    return fig


def ee_path(setup, result: SimulationResult, style: Style = DEFAULT_STYLE) -> Figure | None:
    """A Cartesian reference: the frame's path against its reference path, seen from above
    (x, y) and from the side (x, z) [m], and the distance between them over time [m]."""
    ref = setup.controller.reference
    tr = result.trajectory
    if not hasattr(ref, "ee_position") or len(tr.t) == 0:
        return None
    from ..sim.ik import frame_positions

    plant = setup.plant
    keep = np.unique(np.linspace(0, len(tr.t) - 1, min(len(tr.t), MAX_DRAWN)).astype(int))
    t = tr.t[keep]
    actual = frame_positions(plant, plant.model.getFrameId(ref.frame), tr.q[keep])
    wanted = ref.ee_position(t)
    fig = _new((DOUBLE_WIDTH, 2.4) if style.paper else (11.0, 4.0))
    a, b, c = fig.subplots(1, 3)
    if not style.paper:
        fig.suptitle(f"End effector {_text(repr(ref.frame))}: path against its reference")
    for ax, (i, j) in ((a, (0, 1)), (b, (0, 2))):
        ax.plot(wanted[:, i], wanted[:, j], "--", color="tab:blue", label=r"reference $p_d$")
        ax.plot(actual[:, i], actual[:, j], color="tab:orange", lw=0.8, label=r"the arm $p$")
        ax.set_xlabel(f"${'xyz'[i]}$ [m]")
        ax.set_ylabel(f"${'xyz'[j]}$ [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    c.semilogy(t, _floor(np.linalg.norm(actual - wanted, axis=1)), color="tab:red")
    c.set_xlabel("$t$ [s]")
    c.set_ylabel(r"$\|p - p_d\|$ [m]")
    _title(c, "position error", style, fontsize=9)
    c.grid(True, which="both", alpha=0.3)
    _legend(fig)
    return fig


def figure_makers(
    setup, result: SimulationResult, style: Style = DEFAULT_STYLE
) -> dict[str, Callable[[], Figure | None]]:
    """Each figure of a run by file stem, as a function that draws it (None where it does not
    apply): the run folder draws, saves and releases one at a time, so that one figure's canvas
    is held at once, not all of them."""
    names, units = setup.plant.joint_names, setup.plant.joint_units

    def styled(draw: Callable[[], Figure | None]) -> Callable[[], Figure | None]:
        def make() -> Figure | None:
            with _rc(style):
                return draw()

        return make

    return {
        "ee_path": styled(lambda: ee_path(setup, result, style)),
        "tracking": styled(lambda: tracking(result, names, units, style)),
        "z1": styled(lambda: tracking_error(result, names, units, style)),
        "mu": styled(lambda: torque(result, names, units, style)),
        "theta_norm": styled(lambda: weight_norms(result, names, units, style)),
        "velocity_estimate": styled(lambda: velocity_estimate(result, names, units, style)),
    }


#: :func:`encoded_figures` draws the figures on at most this many processes.
FIGURE_WORKERS: Final = 2

#: The figures a forked drawing process draws: (makers, format), set in the parent just before
#: the fork, so the children inherit the run's arrays instead of receiving them pickled.
_PENDING: tuple[dict[str, Callable[[], Figure | None]], str] | None = None


def _fork_workers(figures: int, workers: int | None) -> int:
    """How many forked processes may draw ``figures`` figures (0 or 1: draw them here). Only
    where forking is safe and pays: Linux, a main process (not a sweep's or compare's worker,
    which share the cores already) with no other thread (a fork copies no thread, and a lock
    one held would stay held), at least two figures and two usable cores."""
    import multiprocessing
    import os
    import threading

    if sys.platform != "linux" or figures < 2 or threading.active_count() != 1:
        return 0
    if multiprocessing.parent_process() is not None:
        return 0
    cores = len(os.sched_getaffinity(0))
    return min(FIGURE_WORKERS if workers is None else workers, cores, figures)


def _quiet_child() -> None:
    """A drawing process leaves Ctrl-C to its parent (which stops the pool) and ends at once
    on SIGTERM or SIGHUP, printing nothing."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


def _encoded(make: Callable[[], Figure | None], fmt: str) -> bytes | None:
    """The figure ``make`` draws, encoded as ``fmt`` and released (None: it does not apply)."""
    fig = make()
    if fig is None:
        return None
    try:
        return encode(fig, fmt)
    finally:  # released, also when encoding it fails
        close(fig)


def _draw_pending(stem: str) -> bytes | None:
    """In a drawing process: the figure ``stem`` of :data:`_PENDING`, encoded (None: it does not
    apply to this run)."""
    assert _PENDING is not None  # set before the fork
    makers, fmt = _PENDING
    return _encoded(makers[stem], fmt)


def encoded_figures(
    makers: dict[str, Callable[[], Figure | None]], fmt: str = "png", workers: int | None = None
) -> Iterator[tuple[str, bytes]]:
    """``(stem, bytes)`` of each figure of ``makers`` (:func:`figure_makers`) that applies, in
    their order, encoded as ``fmt``. Drawn by forked processes side by side where that is safe
    (:func:`_fork_workers`; ``workers``: at most this many, default :data:`FIGURE_WORKERS`), else
    here one at a time, each released once encoded. The same bytes either way."""
    global _PENDING
    check_format(fmt)
    stems = list(makers)
    n = _fork_workers(len(stems), workers)
    if n >= 2:
        import multiprocessing

        _PENDING = (makers, fmt)
        try:
            with multiprocessing.get_context("fork").Pool(n, initializer=_quiet_child) as pool:
                for stem, data in zip(stems, pool.imap(_draw_pending, stems), strict=True):
                    if data is not None:
                        yield stem, data
        finally:
            _PENDING = None
        return
    for stem, make in makers.items():  # one figure held at a time
        data = _encoded(make, fmt)
        if data is not None:
            yield stem, data


def figures(setup, result: SimulationResult, style: Style = DEFAULT_STYLE) -> dict[str, Figure]:
    """All the figures of a run, by file stem (``tracking``, ``z1``, ``mu`` and, where they
    apply, ``theta_norm``, ``velocity_estimate`` and ``ee_path``), drawn in ``style``."""
    out = {k: make() for k, make in figure_makers(setup, result, style).items()}
    return {k: v for k, v in out.items() if v is not None}


# -- compare ---------------------------------------------------------------------------------------

#: The variants that do not learn online beside the network's: left out of the curves of
#: :func:`compare_errors` (their error, near 1e-10 for the model-based controller, would set the
#: scale), shown in its bar chart.
NOT_LEARNING = ("model_based",)
#: Each variant's colour, the same in the bars and the curves.
_VARIANT_COLOURS = {"nn": "C0", "off": "C1", "twin": "C2", "model_based": "C3", "frozen": "k", "zero": "0.55"}


def compare_errors(
    series: dict[str, tuple[np.ndarray, np.ndarray]],
    names: list[str],
    units: list[str],
    window: tuple[float, float],
    continuation: tuple[float, float] | None = None,
    rms: dict[str, list[float | None]] | None = None,
    style: Style = DEFAULT_STYLE,
) -> Figure:
    """|z1| of each variant per joint, on a log scale, with the evaluation window shaded (and the
    continuation, where the frozen and zero runs go on from the NN run's end), both named in
    the legend; ``series[variant] = (t, z1)``. The curves are those of the variants that learn
    (all but :data:`NOT_LEARNING`), on their own scale. With ``rms`` (``rms[variant]``: the RMS
    |z1| per joint over the variant's window, ``None`` where it has none), a first row of bars,
    one group per joint and one bar per variant, on a log scale: every variant side by side,
    the model-based one included."""
    joints = style.chosen(len(names))
    rows = len(joints) + (1 if rms else 0)
    with _rc(style):
        if style.paper:
            fig = _new((COLUMN_WIDTH, 1.25 * rows + 0.45))
        else:
            fig = _new((8.5, 2.3 * rows + 0.7))
            fig.suptitle(r"Tracking error $|z_1|$: NN, adaptation off, twin, model-based; then frozen and zero")
        grid = fig.subplots(rows, 1, squeeze=False)[:, 0]
        if rms:
            bar, curves = grid[0], grid[1:]
            variants = list(rms)
            width = 0.8 / max(len(variants), 1)
            for k, v in enumerate(variants):
                vals = [rms[v][i] if i < len(rms[v]) else None for i in joints]
                heights = [np.nan if x is None or not x > 0 else max(float(x), LOG_FLOOR) for x in vals]
                x = np.arange(len(joints)) + (k - (len(variants) - 1) / 2) * width
                bar.bar(x, heights, width, label=_text(v), color=_VARIANT_COLOURS.get(v, f"C{k}"))
            bar.set_yscale("log")
            bar.set_xticks(range(len(joints)), [f"joint {i + 1}" for i in joints])
            bar.set_xlabel("joint [-]")
            bar.set_ylabel(rf"RMS $|z_1|$ [{_joined(units[i] for i in joints)}]")
            bar.grid(True, axis="y", which="both", alpha=0.3)
            bar.set_gid("rms_bars")
            _title(bar, "RMS over each variant's window", style, loc="left", fontsize=9)
        else:
            curves = grid
        styles = {v: {"color": c} for v, c in _VARIANT_COLOURS.items()}
        styles["zero"] = {"color": _VARIANT_COLOURS["zero"], "ls": "--"}
        for ax in curves[1:]:
            ax.sharex(curves[0])
        for ax, i in zip(curves, joints):
            ax.set_xlabel("$t$ [s]")
            ax.grid(True, which="both", alpha=0.3)
            for label, (t, z1) in series.items():
                if label in NOT_LEARNING:
                    continue
                ax.semilogy(*_drawn(t, _floor(z1[:, i])), lw=0.9, label=_text(label), **styles.get(label, {}))
            ax.axvspan(*window, color="0.9", zorder=0, label=f"metrics window [{window[0]:g}, {window[1]:g}] s")
            if continuation is not None:
                ax.axvspan(
                    *continuation,
                    color="#dde8f5",
                    zorder=0,
                    label=f"continuation [{continuation[0]:g}, {continuation[1]:g}] s",
                )
            ax.set_ylabel(rf"$|z_{{1,{i + 1}}}|$ [{units[i]}]")
            _title(ax, _text(names[i]), style, loc="left", fontsize=9)
        _legend(fig)
    return fig


def learned_term(approx: dict, names: list[str], units: list[str]) -> Figure:
    """The learned term B tanh(B^-1 theta^T phi(Z_d)) against the ideal f_d along the reference,
    per joint (``approx`` from :func:`armbound.studies.compare.approximation`)."""
    n = len(names)
    fig, axes = _axes(n, r"What the network learned: its term against $f_d = M\ddot q_d + C\dot q_d + G$", width=8.5)
    t = approx["t"]
    for i, ax in enumerate(axes[:, 0]):
        ax.plot(t, approx["f_d"][:, i], color="k", lw=1.6, label=r"$f_d$ (Pinocchio)")
        ax.plot(
            t,
            approx["learned"][:, i],
            color="tab:orange",
            lw=1.0,
            ls="--",
            label=r"$B\tanh(B^{-1}\hat{\theta}{}^{T}\phi(Z_d))$ (final weights)",
        )
        sat = " (saturated)" if approx["saturated"][i] else ""
        ax.set_ylabel(rf"$f_{{d,{i + 1}}}$ [{_torque_unit(units[i])}]")
        ax.set_title(_text(names[i]), loc="left", fontsize=9)
        ax.set_title(f"relative RMS error {approx['error'][i]:.2%}{sat}", fontsize=8, loc="right")
    _legend(fig)
    return fig


# -- sweeps ----------------------------------------------------------------------------------------

#: Swept keys by name: (label, unit). A unit of None is per joint, from the joints' units:
#: "force" is N m or N, "friction" N m s/rad or N s/m, "position" rad or m.
PARAMETERS: dict[str, tuple[str, str | None]] = {
    "controller.K": (r"$K$", "1/s"),
    "controller.K1": (r"torque budget gain $K_1$", "force"),
    "controller.mu_plus": (r"$\mu^+$", "force"),
    "controller.mu_minus": (r"$\mu^-$", "force"),
    "network.width": ("network width", "-"),
    "network.learning_rate": ("learning rate", "1/s"),
    "network.gamma": (r"adaptation gain $\gamma$", "-"),
    "network.varsigma": (r"leakage $\varsigma$", "-"),
    "observer.lambda1": (r"observer $\lambda_1$", "-"),
    "observer.rho": (r"observer $\rho$", "s"),
    "simulation.control_rate": ("control rate", "Hz"),
    "plant.mass_scale": ("mass scale", "-"),
    "plant.inertia_scale": ("inertia scale", "-"),
    "plant.payload.mass": ("payload", "kg"),
    "plant.friction.viscous": ("viscous friction", "friction"),
    "plant.friction.coulomb": ("Coulomb friction", "force"),
    "plant.damping": ("joint damping", "friction"),
    "plant.torque_scale": ("actuator gain", "-"),
    "reference.amplitude": ("reference amplitude", "position"),
    "reference.omega": (r"reference frequency $\omega$", "rad/s"),
}
_PER_JOINT = {
    "force": {"rad": "N m", "m": "N"},
    "friction": {"rad": "N m s/rad", "m": "N s/m"},
    "position": {"rad": "rad", "m": "m"},
}
_INDEX = re.compile(r"(.*)\[(\d+)(:)?(\d+)?\]")


def parameter_label(key: str, joint_units: list[str] | None = None) -> str:
    """An axis label for the swept ``key`` (as in a sweep file: ``controller.K1[0:3]``): a
    readable name, the joints it sets, and the unit in brackets. Per-joint units follow
    ``joint_units`` (default: revolute joints); a key not in :data:`PARAMETERS` is shown as
    written, with no unit."""
    m = _INDEX.fullmatch(key)
    base, joints = (m.group(1), m) if m else (key, None)
    if base not in PARAMETERS:
        return _text(key)
    name, unit = PARAMETERS[base]
    idx: list[int] | None = None  # the joints (0-based) the key sets; None: all or unknown
    where = ""
    if joints is not None:
        lo, colon, hi = int(joints.group(2)), joints.group(3), joints.group(4)
        if not colon:
            idx, where = [lo], f", joint {lo + 1}"
        elif hi is not None:
            idx, where = list(range(lo, int(hi))), f", joints {lo + 1}–{int(hi)}"
        else:
            where = f", joints {lo + 1}–last"
            idx = list(range(lo, len(joint_units))) if joint_units else None
    if unit in _PER_JOINT:
        table = _PER_JOINT[unit]
        if joint_units:
            chosen = [joint_units[i] for i in idx if i < len(joint_units)] if idx is not None else joint_units
            unit = _joined(table.get(u, table["rad"]) for u in (chosen or joint_units))
        else:
            unit = table["rad"]
    return f"{name}{where} [{unit}]"


def _error_label(joint_units: list[str] | None) -> str:
    unit = _joined(joint_units) if joint_units else "rad or m"
    return rf"worst joint's RMS $|z_1|$ [{unit}]"


def sweep_figures(
    swept: list[str], header: list[str], table: list[list], joint_units: list[str] | None = None
) -> dict[str, Figure]:
    """By file stem: ``sweep``, the worst joint's RMS |z1| against each swept scalar parameter
    (failed or incomplete cases as red crosses at their last value, or at the largest error
    when they have none); ``sweep_heatmap`` when two scalar parameters are swept: that metric on
    their grid (the median over the other parameters). ``header`` and ``table`` as from
    :func:`armbound.studies.sweep.table_rows`; ``joint_units`` (``"rad"``/``"m"`` per joint) give the
    units of the error and of per-joint parameters (unknown: the error is in [rad or m])."""
    col = {h: i for i, h in enumerate(header)}
    scalar = [
        k for k in swept if all(isinstance(r[col[k]], (int, float)) and not isinstance(r[col[k]], bool) for r in table)
    ]
    out: dict[str, Figure] = {}
    if not scalar or not table:
        return out
    ylabel = _error_label(joint_units)
    ok = np.array([r[col["status"]] == "ok" for r in table])
    y = np.array([np.nan if r[col["worst_rms_z1"]] is None else r[col["worst_rms_z1"]] for r in table], float)
    y_log = _floor(y)
    fig = _new((4.4 * len(scalar) + 1.8, 3.6))
    for a, k in zip(fig.subplots(1, len(scalar), squeeze=False)[0], scalar):
        x = np.array([r[col[k]] for r in table], float)
        a.semilogy(x[ok], y_log[ok], "o", ms=4, label="completed")
        if np.any(~ok):
            top = np.nanmax(y_log) if np.any(np.isfinite(y_log)) else 1.0
            bad_y = np.where(np.isfinite(y_log[~ok]), y_log[~ok], top)
            a.semilogy(x[~ok], bad_y, "rx", label="failed or stopped")
        a.set_xlabel(parameter_label(k, joint_units))
        a.set_ylabel(ylabel)
        a.grid(True, which="both", alpha=0.3)
    fig.suptitle("sweep: tracking error against each parameter")
    _legend(fig)
    out["sweep"] = fig
    if len(scalar) == 2:
        kx, ky = scalar
        xs = sorted({r[col[kx]] for r in table})
        ys = sorted({r[col[ky]] for r in table})
        grid = np.full((len(ys), len(xs)), np.nan)
        for i, yv in enumerate(ys):
            for j, xv in enumerate(xs):
                vals = [
                    v
                    for r, v, good in zip(table, y, ok)
                    if r[col[kx]] == xv and r[col[ky]] == yv and good and np.isfinite(v)
                ]
                if vals:
                    grid[i, j] = np.median(vals)
        fig = _new((5.6, 4.4))
        a = fig.subplots()
        shown = np.where(np.isnan(grid), np.nan, np.maximum(grid, LOG_FLOOR))  # log colours: no zeros
        finite = shown[np.isfinite(shown)]
        norm = LogNorm(finite.min(), finite.max()) if finite.size and finite.min() < finite.max() else None
        im = a.imshow(shown, origin="lower", aspect="auto", cmap="viridis", norm=norm, interpolation="none")
        a.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
        a.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
        a.set_xlabel(parameter_label(kx, joint_units))
        a.set_ylabel(parameter_label(ky, joint_units))
        for i in range(len(ys)):
            for j in range(len(xs)):
                failed = np.isnan(grid[i, j])  # dark text on an empty (white) cell and on yellow
                dark = failed or im.norm(shown[i, j]) > 0.6  # type: ignore[operator]  # matplotlib's stub: Normalize() of a float is typed ArrayLike
                a.text(
                    j,
                    i,
                    "failed" if failed else f"{grid[i, j]:.1e}",
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="k" if dark else "w",
                )
        fig.colorbar(im, ax=a, label=ylabel)
        a.set_title("sweep: tracking error (median over the other parameters)", fontsize=9)
        out["sweep_heatmap"] = fig
    return out
