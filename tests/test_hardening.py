"""Failures that keep the data, and a corpus of bad inputs (tests/data/bad/).

Every corpus file gets exit status 2 and one line on stderr that names the file, the key and the
value; none prints a traceback. A run that leaves its envelope, or that is interrupted, saves
what it computed and says when, and which joint.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER, as_in_a_terminal, bad_input, bad_input_lines, falling_slider, gains_file, run_argv, run_cli

from armbound.cli import main

BAD = Path(__file__).parent / "data" / "bad"

#: Each corpus file and what its message must contain: the key and the value, and armbound's
#: reason. Where the reason is a library's sentence (pydantic's range and type checks, tomllib's
#: syntax error, expat's XML error), only armbound's part is pinned (the key and value, "TOML
#: syntax error", "malformed XML"), so that a library upgrade does not break the suite.
CORPUS = {
    "toml_syntax.toml": ["TOML syntax error"],
    "wrong_type.toml": ["controller.K = 'stiff'"],
    "wrong_length.toml": ["controller.K = [100.0, 100.0]", "has 2 entries, the robot has 3 joints"],
    "nan_value.toml": ["controller.K1[1] = nan"],
    "inf_value.toml": ["controller.mu_plus[1] = inf"],
    "unknown_key.toml": ["controller.Kv = [1.0, 1.0, 1.0]", "unknown key"],
    "unknown_section.toml": ["simulaton = {'duration': 0.1}", "unknown key"],
    "missing_section.toml": ["controller", "is required"],
    "negative_duration.toml": ["simulation.duration = -1.0"],
    "absurd_duration.toml": ["simulation.duration = 1000000000.0"],
    "negative_step.toml": ["simulation.max_step = -0.001"],
    "absurd_step.toml": ["simulation.output_dt = 100.0", "exceeds simulation.duration = 0.1"],
    "rtol_below_eps.toml": ["simulation.rtol = 1e-17", "below what double precision resolves", "2.2e-15"],
    "output_grid_too_fine.toml": ["simulation.output_dt = 1e-06", "100,000,000,002 samples", "GiB"],
    "max_step_too_small.toml": ["simulation.max_step = 1e-12", "forces at least 1e+13 steps"],
    "control_rate_too_high.toml": ["simulation.control_rate = 10000000.0"],
    "control_periods_too_many.toml": ["simulation.control_rate = 10000.0", "1e+09 control periods"],
    "network_nodes_too_many.toml": ["network.nodes = 1048576"],
    "name_is_a_path.toml": ["name = '../../escape'", "not a path"],
    "network_width_underflows.toml": ["network.width = 1e-200", "squared width"],
    "network_width_overflows.toml": ["network.width = 1e+200", "squared width"],
    "locked_joints_twice.toml": ["robot.locked_joints = ['joint_3', 'joint_3']", "names 'joint_3' twice"],
    "missing_urdf.toml": ["robot.urdf = '../../../urdf/nothere.urdf'", "no such file"],
    "urdf_is_a_directory.toml": ["robot.urdf = '../../../urdf'", "is not a file"],
    "gains_is_a_directory.toml": ["is a directory, expected a TOML gains file"],
    "urdf_malformed_xml.toml": ["robot.urdf = 'malformed.urdf'", "malformed XML"],
    "urdf_not_a_robot.toml": ["robot.urdf = 'not_a_robot.urdf'", "its root element is <html>, not <robot>"],
    "urdf_floating_base.toml": ["robot.urdf = '../urdf/floating_base.urdf'", "floating base"],
    "urdf_zero_mass.toml": ["robot.urdf = 'zero_mass.urdf'", "link 'a' has mass 0 kg but a non-zero inertia"],
    "urdf_negative_mass.toml": ["robot.urdf = '../urdf/negative_mass.urdf'", "link 'a' has mass -1.0 kg"],
    "urdf_non_pd_inertia.toml": ["robot.urdf = '../urdf/non_psd_inertia.urdf'", "not positive semi-definite"],
    "urdf_missing_mesh.toml": ["robot.urdf = '../urdf/missing_mesh.urdf'", "mesh 'meshes/nothere.stl' not found"],
    "urdf_mesh_outside.toml": [
        "robot.urdf = '../urdf/mesh_outside.urdf'",
        "mesh '../bad/malformed.urdf' is outside the URDF's folder",
    ],
    "urdf_joint_without_limits.toml": ["robot.urdf = 'no_limits.urdf'", "joint 'j1' is revolute but has no <limit>"],
    "network_load_missing.toml": ["network.load = 'nothere.npz'", "nothere.npz: no such file"],
    "network_load_not_a_network.toml": ["network.load = 'malformed.urdf'", "not a network file"],
    "network_load_other_robot.toml": [
        "network.load = 'double_pendulum_network.npz'",
        "learned on the joints ['joint_1', 'joint_2']",
        "this robot has",
    ],
    "network_load_with_layout.toml": ["network.nodes = 100", "not used with network.load"],
    "network_gamma_and_learning_rate.toml": ["network.learning_rate = 2.0", "give one of network.gamma"],
    "network_silent.toml": ["network:", "all but silent along the reference", "give network.gamma"],
    "reference_times_not_increasing.toml": ["reference.times[2] = 1.5", "must be above the time before it, 2 s"],
    "reference_one_point.toml": ["reference.points = [[0.0, 0.0]]", "needs at least two points, got 1"],
    "reference_row_width.toml": ["reference.points[1] = [0.5, 0.2, 0.1]", "has 3 entries, the first point 2"],
    "reference_points_per_joint.toml": ["reference.points[0] = [0.0, 0.0, 0.0]", "the robot has 2 joints"],
    "reference_file_nan.toml": ["reference.path = ", "trajectory_nan.csv: q is not finite at row 2 (t = 0.5 s)"],
    "reference_file_missing_column.toml": ["reference.path = ", "no column 'joint_2'"],
    "reference_file_unknown_column.toml": ["reference.path = ", "unknown column 'joint_3'"],
    "reference_file_decreasing_time.toml": ["reference.path = ", "t must increase, but row 3 has t = 0.5 s after 1 s"],
    "reference_unknown_frame.toml": [
        "reference.frame = 'gripper'",
        "is not a frame of the robot",
        "base_link, joint_1, link_1, joint_2, link_2",
    ],
    "reference_unreachable.toml": ["reference.positions[1] = [3.0, 0.0, 3.0]", "cannot be reached by frame 'link_2'"],
    "reference_beyond_limits.toml": [
        "reference:",
        "joint 'joint_1' reaches 4 rad at t = 0 s",
        "above its upper limit 3.14159 rad",
    ],
    "reference_beyond_velocity.toml": [
        "reference:",
        "q_d' of joint 'joint_1' reaches 15 rad/s at t = 0 s",
        "beyond its velocity limit 10 rad/s",
    ],
    "reference_repeat_open.toml": ["reference.points[1] = [0.5, 0.2]", "the path must close"],
    "reference_key_of_another_kind.toml": [
        "reference.amplitude = [0.1, 0.1]",
        "is not a key of reference.kind = 'waypoints'",
    ],
    # files outside their roots, damaged inputs, values whose consequences cannot run
    "urdf_mesh_package_absolute.toml": ["mesh 'package:///etc/passwd'", "'' is not a package name"],
    "urdf_mesh_url.toml": ["mesh 'https://example.com/arm.stl'", "only package://, file:// and file names"],
    "urdf_mesh_damaged.toml": ["mesh_damaged.stl: the mesh has no triangles"],
    "urdf_joint_name_newline.toml": ["joint 'j\\n1' has a name armbound cannot write in one line"],
    "gains_overflow.toml": ["controller.K1[0] = 1e+308", "cap of 1e+09", "so is controller.mu_plus[0] = 1e+308"],
    "gains_above_cap.toml": ["controller.K1[0] = 1e+300", "cap of 1e+09"],
    "network_theta0_huge.toml": ["network.theta0 = 1e+308", "must be within +-1e+12"],
    "quantization_subnormal.toml": ["simulation.quantization_q = 5e-324", "at least 1e-12"],
    "noise_huge.toml": ["simulation.noise_q = 1e+300", "at most 1000"],
    "reference_segment_tiny.toml": ["reference.durations[0] = 1e-300", "the shortest armbound takes is 1e-06 s"],
    "reference_dwell_huge.toml": ["reference.dwell = [1e+300, 0.0]", "at most 1e+07 s"],
    "reference_cartesian_too_long.toml": ["reference.durations = [1000000.0]", "armbound solves at most 200000"],
    "reference_file_text_t.toml": ["trajectory_text_t.npz: not a readable NPZ: t: an array of dtype <U1"],
    "reference_file_structured_t.toml": ["trajectory_structured_t.npz: not a readable NPZ: t: an array of dtype"],
    "reference_file_rows_too_close.toml": ["rows 1 and 2 are 1e-12 s apart"],
    "network_load_nan_centre.toml": ["network.load = 'network_nan_centre.npz'", "centres: not finite"],
    "network_load_bool_as_text.toml": ["normalize: an array of dtype <U5, expected a bool"],
    "network_load_float_inputs.toml": ["inputs: an array of dtype float64, expected integers"],
    "network_load_above_max_nodes.toml": ["has 300 nodes, above network.max_nodes = 100"],
    "name_too_long_in_bytes.toml": ["is 300 bytes long in UTF-8; at most 200"],
    "reference_too_fast.toml": ["reference:", "q_d'' of joint 'joint_1' reaches", "at most 1e+09 rad/s^2"],
}


def test_every_corpus_file_is_checked():
    assert sorted(p.name for p in BAD.glob("*.toml")) == sorted(CORPUS)


def test_the_errors_page_gives_the_corpus_count():
    text = (Path(__file__).parents[1] / "docs" / "errors.md").read_text()
    assert f"a corpus of {len(CORPUS)} such gains files" in " ".join(text.split())


@pytest.mark.parametrize("name", sorted(CORPUS))
def test_bad_input(name, tmp_path, capsys):
    path = BAD / name
    lines = bad_input_lines(run_argv(path, out=tmp_path / "out", motion=True), capsys, *CORPUS[name])
    assert len(lines) == 1 and lines[0].startswith(f"armbound: error: {path}: "), lines
    assert not (tmp_path / "out").exists()  # nothing was run


def test_bad_input_has_no_traceback_from_the_console_script():
    """The installed entry point too: one line, exit 2 (a subprocess, as a user runs it)."""
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys; from armbound.cli import main; sys.exit(main())",
            "run",
            str(BAD / "nan_value.toml"),
            "--no-progress",
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr


@pytest.mark.parametrize("engine", ["implicit", "fast", "scipy"])
def test_divergence_stops_the_run_and_keeps_the_data(tmp_path, capsys, engine):
    path = falling_slider(tmp_path, 5.0, f'\nengine = "{engine}"')
    out = tmp_path / "out"
    assert run_cli(path, out=out) == 1
    err = capsys.readouterr().err
    assert "left the envelope at t = " in err and "joint_3 q = " in err and "below its lower limit -1 m" in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is False and metrics["message"].startswith("left the envelope")
    with np.load(out / "timeseries.npz") as d:
        t, q = d["t"], d["q"]
    assert 0.5 < t[-1] < 5.0 and q[-1, 2] < -1.5  # saved up to and with the sample that left
    assert np.all(q[:-1, 2] >= -1.5)
    assert metrics["simulated_until_s"] == pytest.approx(t[-1])


def test_velocity_cap(tmp_path, capsys):
    path = falling_slider(tmp_path, 5.0, "\nvelocity_cap = 0.8")
    assert run_cli(path, out=tmp_path / "o") == 1
    assert (
        "|q'| = " in capsys.readouterr().err
        and "above the velocity cap 0.8" in (tmp_path / "o" / "metrics.json").read_text()
    )


@pytest.mark.parametrize("signame,status", [("SIGINT", 130), ("SIGTERM", 143), ("SIGHUP", 129)])
def test_ctrl_c_saves_the_partial_run(tmp_path, signame, status):
    """SIGINT, SIGTERM or SIGHUP during a long run: exit 128 + the signal's number, the run
    folder complete with metrics marked incomplete, the weights where the run stopped
    (network.npz), armbound's marker, no lock left and no half-written file."""
    path = gains_file(tmp_path, PAPER["C"], ('engine = "fast"', 'engine = "scipy"'), name="long.toml")  # about 40 s
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from armbound.cli import main; sys.exit(main())",
            "run",
            str(path),
            "--no-figures",
            "--no-motion",
            "-o",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        bufsize=0,
        preexec_fn=as_in_a_terminal,
    )
    # the progress bar shows once the integration has run for 2 s; interrupt once it reports
    # 1 s simulated, well past any first-call compilation (on a loaded machine that can take
    # tens of seconds, and an interrupt inside numba's compiler is not a Ctrl-C of the run)
    seen = ""
    deadline = time.monotonic() + 300
    progressed = re.compile(r"\| ([1-9]\d*\.\d+)/20\.00 s")
    while not progressed.search(seen) and time.monotonic() < deadline and proc.poll() is None:
        seen += proc.stderr.read(1)
    proc.send_signal(getattr(signal, signame))
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise
    err = seen + err
    assert proc.returncode == status, err
    assert "interrupted; partial results saved" in err and "Traceback" not in err
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is False and metrics["message"] == "interrupted"
    assert 0.0 < metrics["simulated_until_s"] < 20.0
    names = sorted(p.name for p in out.iterdir())
    assert names == [".armbound", "gains.toml", "metrics.json", "network.npz", "timeseries.csv", "timeseries.npz"], (
        names
    )


def test_a_run_never_overwrites_an_earlier_one(tmp_path, capsys):
    out = tmp_path / "run"
    args = run_argv(PAPER["A"], duration=0.05, out=out)
    assert main(args) == 0
    before = (out / "metrics.json").read_bytes()
    bad_input(args, capsys, "folder exists and is not empty (use --overwrite)")
    assert (out / "metrics.json").read_bytes() == before
    assert main(args + ["--overwrite"]) == 0
