"""Messages that tell the truth: a misspelled robot suggests the close name, the values a rule
chose are printed and listed in metrics.json (rho included), a URDF copied out of its package
names the installed package root, bravo7's missing efforts are said, and the summary states its
window once for every column (the torque range over the same window), a path run once being
judged over its motion."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import EXAMPLES, ROOT, run_argv, run_cli

from armbound.cli import main
from armbound.io.build import load


def test_a_misspelled_robot_suggests_the_close_name(tmp_path, capsys):
    assert main(["init", "pandaa", "-o", str(tmp_path / "p.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "did you mean 'panda'?" in err[0], err
    assert "ur5" not in err[0] and len(err[0]) < 200  # no list of every robot


def test_every_value_a_rule_chose_is_printed_and_in_chosen_by_rule(tmp_path, capsys):
    """ur5_output_feedback.toml leaves rho, mu_plus, mu_minus and gamma to their rules: the run
    prints each with its values, and metrics.json lists them in chosen_by_rule with the same
    values (printed to 3 significant digits)."""
    out = tmp_path / "run"
    argv = run_argv(EXAMPLES / "ur5_output_feedback.toml", duration=0.02, figures=True, motion=True)
    assert main([*argv, "--no-figures", "--no-motion", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    line = next(ln for ln in err.splitlines() if "chosen by rule:" in ln)
    m = json.loads((out / "metrics.json").read_text())
    chosen = m["gains"]["chosen_by_rule"]
    assert {"rho", "mu_plus", "mu_minus", "gamma"} <= set(chosen)
    for key in chosen:
        values = m["gains"][key] if key in m["gains"] else m["network"][key]
        assert f"{key} = [{', '.join(f'{x:.3g}' for x in values)}]" in line, key


def test_a_urdf_copied_out_of_its_package_names_the_installed_root(tmp_path, capsys, monkeypatch):
    """The Panda's URDF copied alone: init writes a file that runs (meshes are the run's
    matter), the run that draws the robot stops with one line that names the installed root of
    example-robot-data, and with ROS_PACKAGE_PATH set to that root the meshes are found."""
    from armbound.sim.robots import robot_urdf

    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    urdf, _ = robot_urdf("panda")
    shutil.copy(urdf, tmp_path / "panda.urdf")
    gains = tmp_path / "panda.toml"
    assert main(["init", str(tmp_path / "panda.urdf"), "-o", str(gains)]) == 0
    capsys.readouterr()
    assert run_cli(gains, duration=0.01, out=tmp_path / "r", figures=True, motion=True) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "set ROS_PACKAGE_PATH=" in err[0], err
    root = err[0].split("set ROS_PACKAGE_PATH=")[1].split(")")[0]
    assert (tmp_path.__class__(root) / "example-robot-data" / "robots" / "panda_description" / "meshes").is_dir()
    monkeypatch.setenv("ROS_PACKAGE_PATH", root)
    assert load(gains).plant.n == 7  # the meshes are found now


def test_bravo7s_file_says_which_joints_have_no_effort(tmp_path):
    """bravo7_gripper's URDF gives no effort for three joints: the description says so and names
    them, instead of "bounds from the URDF efforts"."""
    from armbound.io.starter import load_plant, resolve_target

    plant = load_plant(resolve_target("bravo7_gripper"))
    none = [nm for nm, e in zip(plant.joint_names, plant.effort_limit) if not (np.isfinite(e) and e > 0)]
    assert len(none) == 3
    gains = tmp_path / "b.toml"
    assert main(["init", "bravo7_gripper", "-o", str(gains)]) == 0
    description = next(ln for ln in gains.read_text().splitlines() if ln.startswith("description"))
    assert all(nm in description for nm in none) and "none in the URDF" in description


def test_the_summary_states_its_window_once_for_every_column(tmp_path, capsys):
    """A 0.5 s run: one line states the window [0.25, 0.5] s, and each joint's torque range is
    the min and max of its torque over that window (timeseries.npz, to the printed 1e-3)."""
    out = tmp_path / "run"
    argv = ["run", "--duration", "0.5", "--no-progress", "--no-figures", "--no-motion", "-o", str(out)]
    assert main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert sum("window" in ln for ln in lines) == 1 and "over the window [0.25, 0.5] s:" in lines
    with np.load(out / "timeseries.npz") as ts:
        t, mu, names = ts["t"], ts["mu"], [str(x) for x in ts["joint_names"]]
    win = (t >= 0.25 - 1e-12) & (t <= 0.5 + 1e-12)
    for i, name in enumerate(names):
        row = next(ln for ln in lines if ln.startswith(name + " "))
        lo, hi = (float(x) for x in row.split("[")[1].split("]")[0].split(","))
        assert lo == pytest.approx(mu[win, i].min(), abs=1e-3) and hi == pytest.approx(mu[win, i].max(), abs=1e-3)
        assert (mu[:, i].min(), mu[:, i].max()) != pytest.approx((lo, hi), abs=1e-3)  # not the whole run's
    assert any(ln.startswith("torque within its bounds over the whole run [0, 0.5] s: yes") for ln in lines)


PENDULUM = """
[robot]
urdf = "{urdf}"
[reference]
kind = "waypoints"
points = [[0.8, -0.4], [1.1, -0.8], [0.8, -0.4]]
durations = [1.0, 1.0]
repeat = {repeat}
[controller]
kind = "state_feedback"
[network]
[simulation]
duration = 6.0
"""


@pytest.mark.parametrize("repeat, window", [("false", [0.0, 2.0]), ("true", [3.0, 6.0])])
def test_a_path_run_once_is_judged_over_its_motion(tmp_path, repeat, window):
    """A waypoint path that ends at 2 s, run for 6 s: run once, the default window is its motion
    [0, 2] s (not the hold after it); repeated, the second half of the run as for any run."""
    from armbound.io.results import compute_metrics
    from armbound.sim.simulation import simulate

    f = tmp_path / "p.toml"
    f.write_text(PENDULUM.format(urdf=ROOT / "urdf" / "double_pendulum.urdf", repeat=repeat))
    setup = load(f, meshes_required=False)
    m = compute_metrics(setup, simulate(setup))
    assert m["window_s"] == window


def test_the_readmes_python_snippet_runs_from_any_folder(tmp_path):
    """The README's "From Python" snippet finds its gains file wherever it runs: here from an
    empty folder, not the repository root."""
    import subprocess
    import sys

    text = (ROOT / "README.md").read_text()
    section = text.split("## From Python", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip(), "the snippet prints the RMS and the bounds"
