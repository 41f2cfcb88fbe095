"""`armbound run` writes a complete run folder."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from conftest import PAPER

from armbound.cli import main


def test_run_folder_contents(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", str(PAPER["C"]), "--duration", "0.5", "-o", str(out), "--no-progress"])
    printed = capsys.readouterr().out
    assert code == 0
    assert "paper_output_feedback" in printed and "joint_3" in printed
    names = {p.name for p in out.iterdir()}
    assert {
        "timeseries.npz",
        "timeseries.csv",
        "metrics.json",
        "gains.toml",
        "tracking.png",
        "z1.png",
        "mu.png",
        "theta_norm.png",
        "velocity_estimate.png",
    } <= names
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and m["within_bounds"] and m["window_s"] == [0.25, 0.5]
    assert [j["name"] for j in m["joints"]] == ["joint_1", "joint_2", "joint_3"]
    assert m["joints"][0]["bound_lower"] == -13.0 and m["joints"][0]["bound_upper"] == 12.0
    with np.load(out / "timeseries.npz") as z:  # read and closed (an open file is a ResourceWarning)
        ts = {k: z[k] for k in z.files}
    assert ts["t"].shape == (501,) and ts["q"].shape == (501, 3) and ts["theta_norm"].shape == (501, 3)
    assert np.all(np.diff(ts["t"]) > 0)
    np.testing.assert_allclose(ts["z1"], ts["q"] - ts["q_d"], atol=1e-15)
    # metrics are recomputed from the saved series
    half = ts["t"] >= 0.25
    np.testing.assert_allclose(m["joints"][1]["max_abs_z1"], np.abs(ts["z1"][half, 1]).max())
    with open(out / "timeseries.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0][:4] == ["t", "q_joint_1", "q_joint_2", "q_joint_3"] and len(rows) == 502
    np.testing.assert_allclose(float(rows[-1][-1]), ts["mu"][-1, 2], rtol=1e-9)
    # no weight history is stored: nothing of size n * l per sample
    assert all(ts[k].size < 501 * 3 * 10 for k in ts)
    # the whole command's time, phase by phase: each phase took some time, the simulate phase
    # holds the integration, and the phases fit in the total (which the summary prints)
    tm = m["timings_s"]
    assert set(tm) == {"total", "load", "simulate", "write", "figures", "replay"}
    assert all(v > 0 for v in tm.values())
    assert tm["simulate"] >= m["wall_time_s"] - 1e-3
    # each value is rounded to 1 ms, so the phases' sum may pass the total by half a ms a value
    assert sum(v for k, v in tm.items() if k != "total") <= tm["total"] + 0.5e-3 * len(tm)
    line = next(ln for ln in printed.splitlines() if ln.startswith("time "))
    total = float(line.split()[1])
    assert total >= tm["total"] - 5e-3 and "simulate" in line and "figures" in line


def test_phase_lines_on_stderr(tmp_path, capsys):
    """With the progress bar on, one line on stderr names each phase as it begins."""
    out = tmp_path / "run"
    assert main(["run", str(PAPER["B"]), "--duration", "0.2", "-o", str(out)]) == 0
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("armbound: ") and ln.endswith("...")]
    assert err == [
        "armbound: writing the time series (timeseries.npz, timeseries.csv) ...",
        "armbound: drawing the figures (png) ...",
        "armbound: writing the replay (motion.html) ...",
    ]


def test_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("keep me")
    code = main(["run", str(PAPER["A"]), "--duration", "0.1", "-o", str(out), "--no-progress"])
    assert code == 2
    assert "not empty" in capsys.readouterr().err
    assert (out / "old.txt").read_text() == "keep me"


def test_bad_duration_option(capsys):
    assert main(["run", str(PAPER["A"]), "--duration", "-3"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_default_scenario_is_iv_b(tmp_path, capsys):
    """Without a file, `armbound run` runs the bundled Section IV-B preset."""
    out = tmp_path / "default"
    assert main(["run", "--duration", "0.05", "-o", str(out), "--no-progress", "--no-figures"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"] == "paper_state_feedback" and m["controller"] == "state_feedback"


def test_the_compile_notice_is_printed_on_a_real_compile_only(capsys, monkeypatch):
    """The compile notice listens to numba's compile event, which numba fires only when it
    compiles (not when it loads from its cache): one line when a function of armbound's compiles,
    none for a function of another module or one already compiled, never twice in a process."""
    import numba

    from armbound.sim import simulation

    monkeypatch.setattr(simulation._CompileNotice, "shown", False)

    def make(module: str):
        space = {"__name__": module}
        exec("def twice(x):\n    return 2.0 * x\n", space)
        return numba.njit(cache=False)(space["twice"])

    other, ours = make("someone_else.kernels"), make("armbound.kernels.scratch")
    with simulation.compile_notice():
        assert other(1.0) == 2.0  # compiled: not armbound's
    assert capsys.readouterr().err == ""
    with simulation.compile_notice():
        assert ours(1.0) == 2.0  # compiled now: the notice
        assert ours(2.0) == 4.0  # compiled already: nothing more
    err = capsys.readouterr().err.splitlines()
    assert err == [simulation._CompileNotice.MESSAGE]
    again = make("armbound.kernels.scratch2")
    with simulation.compile_notice():
        assert again(1.0) == 2.0  # a second compile in the process: the line was shown
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(simulation._CompileNotice, "shown", False)
    after = make("armbound.kernels.scratch3")
    assert after(1.0) == 2.0  # outside any notice: no listener left registered
    assert capsys.readouterr().err == ""


@pytest.mark.slow
def test_a_warm_cache_prints_no_compile_notice():
    """A run whose kernels are in numba's cache prints no compile notice, however slow the
    machine (the former 3 s timer printed it on a busy machine): the second of two runs in
    fresh processes, the first of which fills the cache if it was empty."""
    import subprocess
    import sys

    code = f"import armbound; s = armbound.load({str(PAPER['B'])!r}, meshes_required=False)"
    code += "; armbound.simulate(s, duration=0.02)"
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=900)
    warm = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=900)
    assert "compiling the numerical kernels" not in warm.stderr, warm.stderr
