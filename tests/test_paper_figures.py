"""Figures for a paper: decimated drawing that keeps the peaks, log-scale error panels where the
error spans decades, the torque drawn on its own scale against its bounds, compare.png's bar
chart and learning curves on their own scale, and the paper style with chosen joints."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from armbound.cli import main
from armbound.io.build import load
from armbound.io.resources import DEFAULT_SCENARIO, example_path
from armbound.sim.simulation import simulate
from armbound.viz import plots


@pytest.fixture(scope="module")
def run():
    """The paper's default scenario (RRP arm), 0.5 s."""
    setup = load(example_path(DEFAULT_SCENARIO))
    return setup, simulate(setup, duration=0.5)


def test_drawing_decimates_long_series_and_keeps_their_peaks():
    """100 001 samples are drawn as at most MAX_DRAWN + 2, with the first and last samples and
    the global minimum and maximum exactly; a short series is drawn whole."""
    t = np.linspace(0.0, 100.0, 100_001)
    y = np.sin(3.0 * t) * np.exp(-0.01 * t)
    y[54_321] = 7.0  # a spike one sample wide
    td, yd = plots._drawn(t, y)
    assert len(td) <= plots.MAX_DRAWN + 2 and np.all(np.diff(td) > 0)
    assert td[0] == t[0] and td[-1] == t[-1]
    assert yd.max() == 7.0 and yd.min() == y.min()
    short_t, short_y = plots._drawn(t[:500], y[:500])
    assert short_t is not None and np.array_equal(short_t, t[:500]) and np.array_equal(short_y, y[:500])


def _with_error(result, e: np.ndarray):
    tr = result.trajectory
    q = tr.q_d + e[:, None] * np.ones((1, tr.q.shape[1]))
    return dataclasses.replace(result, trajectory=dataclasses.replace(tr, q=q))


def test_the_error_panel_is_logarithmic_where_the_error_spans_decades(run):
    """An error decaying from 0.1 to 4e-6 (4.4 decades) is drawn as |q - q_d| on a log scale;
    an error between 0.01 and 0.03 stays linear and signed."""
    setup, result = run
    t = result.trajectory.t
    names, units = setup.plant.joint_names, setup.plant.joint_units
    decaying = plots.tracking(_with_error(result, 0.1 * np.exp(-20.0 * t)), names, units)
    steady = plots.tracking(_with_error(result, 0.02 + 0.01 * np.sin(10.0 * t)), names, units)
    for fig, scale in ((decaying, "log"), (steady, "linear")):
        panels = [ax for ax in fig.axes if ax.get_gid() == "tracking_error"]
        assert len(panels) == 3 and all(ax.get_yscale() == scale for ax in panels)


def test_the_torque_is_drawn_on_its_own_scale_against_its_bounds(run):
    """Torques at 1 % of the RRP arm's (a few % of their bounds): each mu axis spans the torque
    with a 10 % margin (the torque fills at least 80 % of it) and each bound, off that scale, is
    written at the axis' edge with its value in the gains file's words; the run's own torques,
    near their bounds, are drawn with both bound lines inside the axis."""
    setup, result = run
    tr = result.trajectory
    small = dataclasses.replace(result, trajectory=dataclasses.replace(tr, mu=0.01 * tr.mu))
    names, units = setup.plant.joint_names, setup.plant.joint_units
    fig = plots.torque(small, names, units)
    for i, ax in enumerate(fig.axes):
        lo, hi = ax.get_ylim()
        span = small.trajectory.mu[:, i].max() - small.trajectory.mu[:, i].min()
        assert span / (hi - lo) >= 0.8, (i, span, lo, hi)
        texts = [t.get_text() for t in ax.texts]
        assert any(f"upper bound {result.torque_upper[i]:.4g}" in s for s in texts), texts
        assert any(f"lower bound {result.torque_lower[i]:.4g}" in s for s in texts), texts
    near = plots.torque(result, names, units)
    for i, ax in enumerate(near.axes):
        lo, hi = ax.get_ylim()
        assert lo < result.torque_lower[i] and result.torque_upper[i] < hi
        assert {plots.UPPER_LABEL, plots.LOWER_LABEL} <= {ln.get_label() for ln in ax.get_lines()}


def test_the_paper_style_draws_the_chosen_joints_a_column_wide_without_titles(run):
    """Style(paper, joints 3 then 1): every figure a column (3.5 in) or two (7.16 in) wide, no
    title inside, the z1 panels those of joints 3 and 1 in that order, and a vector PDF."""
    setup, result = run
    figs = plots.figures(setup, result, plots.Style(paper=True, joints=(2, 0)))
    for stem, fig in figs.items():
        width = fig.get_size_inches()[0]
        assert width in (plots.COLUMN_WIDTH, plots.DOUBLE_WIDTH), stem
        assert fig._suptitle is None, stem
        assert all(not ax.get_title(loc) for ax in fig.axes for loc in ("left", "center", "right")), stem
    assert [ax.get_ylabel() for ax in figs["z1"].axes] == [r"$|z_{1,3}|$ [m]", r"$|z_{1,1}|$ [rad]"]
    assert len([ax for ax in figs["tracking"].axes if ax.get_gid() == "tracking_error"]) == 2
    assert plots.encode(figs["z1"], "pdf").startswith(b"%PDF")
    for fig in figs.values():
        plots.close(fig)


def test_compare_draws_the_rms_bars_and_the_learning_curves_on_their_scale():
    """With the model-based variant at 1e-10: it is a bar (every variant's RMS, log scale, the
    heights as given) and no curve, so the curves' axes start near the learning variants'
    errors (above 1e-6), not at 1e-10."""
    t = np.linspace(0.0, 10.0, 201)
    z = (1e-2 * np.exp(-0.3 * t) + 1e-4)[:, None] * np.ones((1, 2))
    series = {"nn": (t, z), "off": (t, 3 * z), "model_based": (t, 1e-10 * np.ones_like(z))}
    rms = {"nn": [1e-3, 2e-3], "off": [3e-3, 6e-3], "model_based": [1e-10, 2e-10]}
    fig = plots.compare_errors(series, ["a", "b"], ["rad", "rad"], (5.0, 10.0), None, rms)
    bars = [ax for ax in fig.axes if ax.get_gid() == "rms_bars"]
    assert len(bars) == 1 and bars[0].get_yscale() == "log"
    heights = sorted(p.get_height() for p in bars[0].patches)
    assert heights == pytest.approx(sorted(x for v in rms.values() for x in v), rel=1e-12)
    curves = [ax for ax in fig.axes if ax.get_gid() != "rms_bars"]
    assert len(curves) == 2
    for ax in curves:
        labels = [ln.get_label() for ln in ax.get_lines()]
        assert "model_based" not in labels and {"nn", "off"} <= set(labels)
        assert ax.get_ylim()[0] > 1e-6
    plots.close(fig)


def test_run_with_the_paper_style_and_chosen_joints(tmp_path, capsys):
    """`armbound run --figure-style paper --joints q3 1`: PDF figures (no PNG), of those joints;
    an unknown joint is one error line naming the joints."""
    out = tmp_path / "run"
    argv = ["run", "--duration", "0.2", "--no-progress", "--no-motion", "-o", str(out)]
    assert main([*argv, "--figure-style", "paper", "--joints", "3", "1"]) == 0
    assert (out / "z1.pdf").read_bytes().startswith(b"%PDF") and not list(out.glob("*.png"))
    assert json.loads((out / "metrics.json").read_text())["complete"]
    capsys.readouterr()
    assert main([*argv[:-1], str(tmp_path / "bad"), "--joints", "elbow"]) == 2
    # (the paper's IV-B budget of joint 3 is below its f_d: the budget check's warning comes first)
    err = [x for x in capsys.readouterr().err.strip().splitlines() if "cannot learn" not in x]
    assert len(err) == 1 and "--joints: 'elbow'" in err[0] and "its joints:" in err[0]
