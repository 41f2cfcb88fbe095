"""`armbound run` writes a complete run folder."""

from __future__ import annotations

import csv
import json

import numpy as np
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


def test_a_slow_first_step_prints_one_compile_line(capsys, monkeypatch):
    """The compile notice: one line when the first step takes longer than AFTER (numba compiling),
    none when the step comes first, and never twice in a process. The test waits for the notice's
    timer thread to end (join), not for a length of time."""
    from armbound.sim import simulation

    monkeypatch.setattr(simulation._CompileNotice, "shown", False)
    monkeypatch.setattr(simulation._CompileNotice, "AFTER", 600.0)  # never reached before the step
    fast = simulation._CompileNotice()
    fast.wrap(None)(0.0)  # the first step arrives at once
    fast._timer.join(timeout=60)
    assert not fast._timer.is_alive()
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(simulation._CompileNotice, "AFTER", 0.02)
    slow = simulation._CompileNotice()
    slow._timer.join(timeout=60)  # it fires after 0.02 s: no step came
    assert not slow._timer.is_alive()
    slow.cancel()
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("armbound: compiling the numerical kernels")
    again = simulation._CompileNotice()  # AFTER is still 0.02 s and no step comes
    if again._timer.ident is not None:  # a started timer: let it run out
        again._timer.join(timeout=60)
    again.cancel()
    assert capsys.readouterr().err == ""
