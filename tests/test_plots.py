"""Figures: the tracking error visible (its own panels, |z1| on a log scale), units and mathtext
in every label, legends outside the data, PNG/SVG/PDF output, and readable sweep labels."""

from __future__ import annotations

import dataclasses
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import EXAMPLES, PAPER
from matplotlib.figure import Figure

from armbound.io.build import load
from armbound.io.resources import DEFAULT_SCENARIO, example_path
from armbound.io.results import compute_metrics, write_run
from armbound.sim.simulation import simulate
from armbound.studies.sweep import Sweep, table_rows, write_table
from armbound.viz import plots

UNIT = re.compile(r"\[[^\]]+\]")  # "[rad]", "[N m]", "[s]"


@pytest.fixture(scope="module")
def run():
    """The paper's default scenario (RRP arm: joints in rad, rad, m), 0.5 s."""
    setup = load(example_path(DEFAULT_SCENARIO))
    return setup, simulate(setup, duration=0.5)


@pytest.fixture(scope="module")
def observed():
    """The output-feedback scenario (it has the velocity-estimate figure), 0.3 s."""
    setup = load(PAPER["C"])
    return setup, simulate(setup, duration=0.3)


def _legends(fig) -> list:
    return list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]


def _check_layout(fig) -> None:
    """Every axes has an x and a y label with a unit in brackets; every legend lies inside the
    figure and overlaps no axes (display coordinates, after a draw)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    for ax in fig.axes:
        assert UNIT.search(ax.get_xlabel()), ax.get_xlabel()
        assert UNIT.search(ax.get_ylabel()), ax.get_ylabel()
    legends = _legends(fig)
    for leg in legends:
        box = leg.get_window_extent(renderer)
        assert fig.bbox.x0 - 1 <= box.x0 and box.x1 <= fig.bbox.x1 + 1
        assert fig.bbox.y0 - 1 <= box.y0 and box.y1 <= fig.bbox.y1 + 1
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent(renderer)), (leg, ax)


def _data_lines(ax, n: int) -> list:
    """The lines of ``ax`` that carry a time series of ``n`` samples (not bound or zero lines)."""
    return [ln for ln in ax.get_lines() if len(ln.get_xdata()) == n]


def test_run_figures_log_error_units_mathtext_and_outside_legends(run):
    setup, result = run
    figs = plots.figures(setup, result)
    assert set(figs) == {"tracking", "z1", "mu", "theta_norm"}  # no observer, no Cartesian reference
    for stem, fig in figs.items():
        _check_layout(fig)
        for ax in fig.axes:
            assert "$" in ax.get_ylabel(), (stem, ax.get_ylabel())  # every y label shows a symbol
    assert all(_legends(figs[s]) for s in ("tracking", "mu", "theta_norm"))

    z1 = figs["z1"]
    n = len(result.trajectory.t)
    assert len(z1.axes) == 3 and all(ax.get_yscale() == "log" for ax in z1.axes)
    for i, ax in enumerate(z1.axes):
        (line,) = _data_lines(ax, n)
        y = np.asarray(line.get_ydata(), float)
        assert np.all(y[np.isfinite(y)] >= plots.LOG_FLOOR)
        np.testing.assert_allclose(y, np.maximum(np.abs(result.trajectory.z1[:, i]), plots.LOG_FLOOR), rtol=1e-12)
    assert [ax.get_ylabel() for ax in z1.axes] == [r"$|z_{1,1}|$ [rad]", r"$|z_{1,2}|$ [rad]", r"$|z_{1,3}|$ [m]"]
    # the joint units: q in rad, rad, m; torques in N m, N m, N
    mu = [ax.get_ylabel() for ax in figs["mu"].axes]
    assert mu == [r"$\mu_{1}$ [N m]", r"$\mu_{2}$ [N m]", r"$\mu_{3}$ [N]"]
    # the bounds named in the gains file's keys (no mu_c^+ to confuse with mu_plus), on the
    # axes or, off the torque's scale, written at its edge
    mu_texts = [t.get_text() for leg in _legends(figs["mu"]) for t in leg.get_texts()]
    mu_texts += [t.get_text() for ax in figs["mu"].axes for t in ax.texts]
    assert not any("mu_c" in s for s in mu_texts)
    assert all(any(word in s for s in mu_texts) for word in ("upper bound", "lower bound"))
    assert figs["theta_norm"].axes[0].get_ylabel() == r"$\|\hat\theta_i\|$ [N m or N]"


def test_tracking_figure_has_an_error_panel_equal_to_q_minus_q_d(run):
    setup, result = run
    tr = result.trajectory
    fig = plots.figures(setup, result)["tracking"]
    panels = [ax for ax in fig.axes if ax.get_gid() == "tracking_error"]
    assert len(panels) == 3
    for i, ax in enumerate(panels):
        (line,) = _data_lines(ax, len(tr.t))
        np.testing.assert_array_equal(line.get_xdata(), tr.t)
        e = tr.q[:, i] - tr.q_d[:, i]
        u = setup.plant.joint_units[i]
        a = np.abs(e[np.abs(e) > 0])
        decades = np.log10(np.percentile(a, 99) / np.percentile(a, 1))
        if decades > plots.LOG_DECADES:  # the error spans decades: |q - q_d| on a log scale
            assert ax.get_yscale() == "log"
            np.testing.assert_allclose(line.get_ydata(), plots._floor(e), rtol=1e-12)
            assert ax.get_ylabel() == rf"$|q_{{{i + 1}}} - q_{{d,{i + 1}}}|$ [{u}]"
        else:
            assert ax.get_yscale() == "linear"
            np.testing.assert_allclose(line.get_ydata(), e, rtol=0, atol=1e-12)
            assert ax.get_ylabel() == rf"$q_{{{i + 1}}} - q_{{d,{i + 1}}}$ [{u}]"


def test_z1_figure_never_takes_the_log_of_zero(run):
    setup, result = run
    z1 = result.trajectory.z1.copy()
    z1[:5] = 0.0
    z1[5:8] = 1e-20
    fake = dataclasses.replace(result, trajectory=dataclasses.replace(result.trajectory, z1=z1))
    fig = plots.tracking_error(fake, setup.plant.joint_names, setup.plant.joint_units)
    for ax in fig.axes:
        (line,) = _data_lines(ax, len(z1))
        y = np.asarray(line.get_ydata(), float)
        assert np.all(np.isnan(y[:5])) and np.all(y[5:8] == plots.LOG_FLOOR)
        assert np.all(np.isfinite(y[5:])) and np.all(y[5:] > 0)
    _check_layout(fig)


def test_velocity_estimate_figure(observed):
    setup, result = observed
    figs = plots.figures(setup, result)
    assert "velocity_estimate" in figs
    fig = figs["velocity_estimate"]
    _check_layout(fig)
    assert [ax.get_ylabel() for ax in fig.axes] == [
        r"$\dot q_{1}$ [rad/s]",
        r"$\dot q_{2}$ [rad/s]",
        r"$\dot q_{3}$ [m/s]",
    ]


def test_compare_figure_names_the_window_and_the_continuation():
    t = np.linspace(0.0, 10.0, 201)
    z = np.exp(-t)[:, None] * np.ones((1, 2))
    z[0] = 0.0
    series = {"nn": (t, z), "off": (t, 2 * z), "frozen": (t + 10.0, z), "zero": (t + 10.0, 3 * z)}
    fig = plots.compare_errors(series, ["a", "b"], ["rad", "m"], (5.0, 10.0), (10.0, 20.0))
    _check_layout(fig)
    assert all(ax.get_yscale() == "log" for ax in fig.axes)
    texts = [t.get_text() for leg in _legends(fig) for t in leg.get_texts()]
    assert "metrics window [5, 10] s" in texts and "continuation [10, 20] s" in texts
    assert {"nn", "off", "frozen", "zero"} <= set(texts)
    assert [ax.get_ylabel() for ax in fig.axes] == [r"$|z_{1,1}|$ [rad]", r"$|z_{1,2}|$ [m]"]


def test_learned_term_figure():
    t = np.linspace(0.0, 2.0, 50)
    f = np.stack([np.sin(t), np.cos(t)], axis=1)
    fig = plots.learned_term(
        {"t": t, "f_d": f, "learned": 0.9 * f, "saturated": [False, True], "error": [0.1, 0.2]},
        ["a", "b"],
        ["rad", "m"],
    )
    _check_layout(fig)
    assert [ax.get_ylabel() for ax in fig.axes] == [r"$f_{d,1}$ [N m]", r"$f_{d,2}$ [N]"]


# -- encode and the file formats ---------------------------------------------------------------


def test_encode_png_svg_pdf_and_a_bad_format():
    fig = Figure(figsize=(3.0, 2.0))  # a figure not made by plots: its own canvas
    ax = fig.subplots()
    ax.plot([0, 1], [1, 2], label="x")
    assert plots.FORMATS == ("png", "svg", "pdf")
    assert plots.encode(fig).startswith(b"\x89PNG")
    assert plots.encode(fig, "png").startswith(b"\x89PNG")
    assert plots.encode(fig, "pdf").startswith(b"%PDF")
    root = ET.fromstring(plots.encode(fig, "svg"))
    assert root.tag in ("svg", "{http://www.w3.org/2000/svg}svg")
    with pytest.raises(ValueError, match="png, svg, pdf"):
        plots.encode(fig, "jpg")
    assert fig.axes == [ax]  # encode closes nothing: the figure can still be drawn
    assert plots.encode(fig, "png").startswith(b"\x89PNG")


def test_write_run_svg_writes_svg_figures_only_and_releases_them(run, tmp_path, monkeypatch):
    setup, result = run
    made = []
    real = plots.figure_makers

    def spy(*args):
        def watched(make):
            def draw():
                # one figure held at a time: every figure drawn before is released already
                assert all(not fig.axes for fig in made), "a figure still held when the next is drawn"
                fig = make()
                if fig is not None:
                    made.append(fig)
                return fig

            return draw

        return {k: watched(m) for k, m in real(*args).items()}

    monkeypatch.setattr(plots, "figure_makers", spy)
    monkeypatch.setattr(plots, "_fork_workers", lambda figures, workers: 0)  # drawn here, where the spy sees them
    out = tmp_path / "run"
    written = write_run(out, setup, result, compute_metrics(setup, result), motion=False, figure_format="svg")
    stems = {"tracking", "z1", "mu", "theta_norm"}
    assert {p.name for p in written} >= {f"{s}.svg" for s in stems}
    for s in stems:
        assert ET.parse(out / f"{s}.svg").getroot().tag.endswith("svg")
    assert not list(out.glob("*.png")) and not list(out.glob("*.pdf"))
    assert made and all(not fig.axes for fig in made)  # each figure closed (cleared) once saved

    with pytest.raises(ValueError, match="png, svg, pdf"):
        write_run(tmp_path / "bad", setup, result, compute_metrics(setup, result), motion=False, figure_format="gif")
    assert not (tmp_path / "bad").exists()


# -- sweeps ----------------------------------------------------------------------------------------


def _sweep(swept: list[str]) -> Sweep:
    base = EXAMPLES / "double_pendulum.toml"
    return Sweep(path=base, base=base, name="study", duration=0.4, window=None, learning_gain=False, swept=swept)


def _rows(swept: list[str], values: list[tuple], failed: int | None = None) -> list[dict]:
    rows = []
    for k, vals in enumerate(values):
        bad = k == failed
        joints = [
            {
                "name": nm,
                "rms_z1": None if bad else 1e-3 * (k + 1) * (j + 1),
                "max_abs_z1": None if bad else 0.01,
                "peak_abs_torque": 5.0,
                "bound_lower": -10.0,
                "bound_upper": 10.0,
                "effort_limit": 20.0,
            }
            for j, nm in enumerate(["joint_1", "joint_2"])
        ]
        rows.append(
            {
                "id": f"c{k}",
                "params": dict(zip(swept, vals)),
                "status": "error" if bad else "ok",
                "error": "boom" if bad else "",
                "wall_s": 0.1,
                "joints": joints,
            }
        )
    return rows


def test_sweep_figures_label_keys_with_names_and_units():
    swept = ["controller.K1[0:3]", "plant.payload.mass"]
    header, table = table_rows(
        _sweep(swept), _rows(swept, [(a, b) for a in (20.0, 40.0) for b in (0.0, 1.0)], failed=3)
    )
    figs = plots.sweep_figures(swept, header, table)
    assert set(figs) == {"sweep", "sweep_heatmap"}
    k1, payload = figs["sweep"].axes
    assert "K_1" in k1.get_xlabel() and "[N m]" in k1.get_xlabel() and "controller.K1" not in k1.get_xlabel()
    assert "payload" in payload.get_xlabel() and "[kg]" in payload.get_xlabel()
    assert k1.get_yscale() == "log" and "[rad or m]" in k1.get_ylabel()  # joints' units unknown
    heat = figs["sweep_heatmap"].axes[0]
    assert "K_1" in heat.get_xlabel() and "[N m]" in heat.get_xlabel() and "[kg]" in heat.get_ylabel()
    _check_layout(figs["sweep"])
    figs["sweep_heatmap"].canvas.draw()
    # with the joints' units known (all revolute), the error is in rad
    figs = plots.sweep_figures(swept, header, table, ["rad", "rad"])
    assert figs["sweep"].axes[0].get_ylabel().endswith("[rad]")


def test_parameter_labels():
    label = plots.parameter_label
    assert label("controller.K") == "$K$ [1/s]"
    assert label("controller.K1[0:3]", ["rad", "rad", "m", "rad"]).endswith("joints 1–3 [N m or N]")
    assert label("controller.K1[2]", ["rad", "rad", "m"]).endswith("joint 3 [N]")
    assert label("controller.mu_plus") == r"$\mu^+$ [N m]"
    assert label("plant.friction.viscous", ["m"]) == "viscous friction [N s/m]"
    assert label("reference.omega") == r"reference frequency $\omega$ [rad/s]"
    assert label("observer.rho") == r"observer $\rho$ [s]" and label("simulation.control_rate") == "control rate [Hz]"
    assert label("network.gamma") == r"adaptation gain $\gamma$ [-]"
    assert label("simulation.rtol") == "simulation.rtol"  # unknown: the key, no invented unit


def test_write_table_svg(tmp_path):
    swept = ["controller.K1[0]", "plant.payload.mass"]
    rows = _rows(swept, [(a, b) for a in (5.0, 15.0) for b in (0.0, 0.5)])
    write_table(_sweep(swept), rows, tmp_path, figure_format="svg")
    for stem in ("sweep", "sweep_heatmap"):
        assert ET.parse(tmp_path / f"{stem}.svg").getroot().tag.endswith("svg")
    assert not list(tmp_path.glob("*.png")) and (tmp_path / "sweep.csv").is_file()
    with pytest.raises(ValueError, match="png, svg, pdf"):
        write_table(_sweep(swept), rows, tmp_path / "x", figure_format="eps")


_FORKED_FIGURES = r"""
import hashlib, json, sys, threading
from armbound.io.build import load
from armbound.sim.simulation import simulate
from armbound.viz import plots
setup = load(sys.argv[1])
result = simulate(setup, duration=0.5)
workers = plots._fork_workers(4, None)
def digests(workers):
    figs = plots.encoded_figures(plots.figure_makers(setup, result), workers=workers)
    return {k: hashlib.sha256(v).hexdigest() for k, v in figs}
forked, here = digests(None), digests(1)
t = threading.Thread(target=threading.Event().wait, args=(5,), daemon=True)
t.start()
print(json.dumps({"workers": workers, "forked": forked, "here": here, "with_thread": plots._fork_workers(4, None)}))
"""


def test_figures_drawn_by_forked_processes_are_the_same_bytes():
    """In a process that may fork (a command's: one thread, Linux, two cores), the figures are
    drawn side by side by forked processes; their bytes equal those drawn in the process itself,
    figure for figure and in the same order. A second thread alive rules the fork out."""
    import json
    import os
    import subprocess
    import sys

    if sys.platform != "linux" or len(os.sched_getaffinity(0)) < 2:
        pytest.skip("forked drawing needs Linux and two cores")
    out = subprocess.run(
        [sys.executable, "-c", _FORKED_FIGURES, str(PAPER["C"])], capture_output=True, text=True, check=True
    )
    got = json.loads(out.stdout)
    assert got["workers"] == 2 and got["with_thread"] == 0
    assert list(got["forked"]) == ["tracking", "z1", "mu", "theta_norm", "velocity_estimate"]
    assert got["forked"] == got["here"]
