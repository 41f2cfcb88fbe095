"""Faults around the output folder: names that would leave it, folders armbound did not create,
folders that cannot be written, a folder in use by another run, a write that fails after the
run. Each is one line on stderr, status 2 (or the run's own status, with the results kept), no
traceback, and nothing outside the folder written or deleted."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from conftest import PAPER, example_text, falling_slider

from armbound.cli import main
from armbound.io import outdir


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("armbound: error:")]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err), err
    return errors[0]


def _gains(tmp_path: Path, name_line: str = "") -> Path:
    text = example_text(PAPER["B"])
    if name_line:
        text = text.replace('name = "paper_state_feedback"', name_line)
    p = tmp_path / "g.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("name", ["../escape", "/tmp/abs", "a/b", "..", "tab\tname", "x" * 201])
def test_scenario_name_is_a_name(tmp_path, capsys, name):
    """A scenario name that is a path (separator, '..', absolute), has a control character or is
    too long is refused before anything is written."""
    p = _gains(tmp_path, f"name = {json.dumps(name)}")
    before = set(tmp_path.iterdir())
    assert main(["run", str(p), "--no-progress", "--duration", "0.01"]) == 2
    line = _one_line_error(capsys)
    assert "name" in line
    assert set(tmp_path.iterdir()) == before
    assert not (Path("runs") / "escape").exists()


def test_sweep_name_is_a_name(tmp_path, capsys):
    s = tmp_path / "s.toml"
    s.write_text(
        f'base = "{PAPER["B"]}"\nname = "../../evil"\nduration = 0.01\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0]\n'
    )
    assert main(["sweep", str(s), "--no-progress", "-o", str(tmp_path / "o")]) == 2
    assert "name" in _one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_overwrite_never_deletes_a_foreign_folder(tmp_path, capsys):
    """--overwrite empties only a folder that armbound created (it holds the marker)."""
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    p = _gains(tmp_path)
    for cmd in (["run", str(p), "--duration", "0.01", "--no-progress"], ["compare", str(p), "--duration", "0.01"]):
        assert main([*cmd, "--no-figures", "-o", str(foreign), "--overwrite"]) == 2
        assert "did not create it" in _one_line_error(capsys)
        assert (foreign / "thesis.tex").read_text() == "precious"
    s = tmp_path / "s.toml"
    s.write_text(f'base = "{p}"\nduration = 0.01\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0]\n')
    for extra in ([], ["--overwrite"]):
        assert main(["sweep", str(s), "--no-progress", "-o", str(foreign), *extra]) == 2
        assert "did not create it" in _one_line_error(capsys)
        assert sorted(x.name for x in foreign.iterdir()) == ["thesis.tex"]


def test_overwrite_replaces_armbounds_own_folder(tmp_path, capsys):
    p = _gains(tmp_path)
    out = tmp_path / "run"
    args = ["run", str(p), "--duration", "0.01", "--no-progress", "--no-figures", "--no-motion", "-o", str(out)]
    assert main(args) == 0
    (out / "stale.txt").write_text("from before")
    assert main(args) == 2  # not empty, no --overwrite
    assert "not empty" in _one_line_error(capsys)
    before = (out / "metrics.json").stat().st_mtime_ns
    assert main([*args, "--overwrite"]) == 0
    # armbound's own files are replaced; a file it did not write stays
    assert (out / "stale.txt").read_text() == "from before"
    assert (out / "metrics.json").stat().st_mtime_ns != before and (out / outdir.MARKER).exists()
    marker = json.loads((out / outdir.MARKER).read_text())
    assert "stale.txt" not in marker["files"] and {"metrics.json", "timeseries.npz", "gains.toml"} <= set(
        marker["files"]
    )


def test_folder_that_cannot_be_created(tmp_path, capsys):
    """A folder under a file, or on a pseudo-filesystem: status 2 before the run, one line."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    p = _gains(tmp_path)
    for out in (blocker / "run", Path("/proc/armbound-cannot-be-here")):
        assert main(["run", str(p), "--no-progress", "--duration", "0.01", "-o", str(out)]) == 2
        line = _one_line_error(capsys)
        assert str(out) in line and "cannot create or write" in line


def test_a_folder_in_use_is_refused(tmp_path, capsys):
    """A live process's lock in the folder: even --overwrite is refused, and nothing is touched."""
    p = _gains(tmp_path)
    out = tmp_path / "run"
    args = ["run", str(p), "--duration", "0.01", "--no-progress", "--no-figures", "--no-motion", "-o", str(out)]
    assert main(args) == 0
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / outdir.LOCK).write_text(f"{holder.pid}\n")
        assert main([*args, "--overwrite"]) == 2
        line = _one_line_error(capsys)
        assert "in use by another armbound process" in line and str(holder.pid) in line
        assert (out / "metrics.json").exists()
    finally:
        holder.kill()
        holder.wait()
    # a lock whose process is gone does not block
    assert main([*args, "--overwrite"]) == 0


def test_a_failed_write_after_the_run_keeps_the_results(tmp_path, capsys, monkeypatch):
    """The folder was writable before the run and is not after: the run is saved in a fallback
    folder, named in one line."""
    from armbound.io import results

    real = results.write_run
    calls = []

    def flaky(folder, *a, **k):
        calls.append(folder)
        if len(calls) == 1:
            raise OSError(28, "No space left on device")
        return real(folder, *a, **k)

    monkeypatch.setattr(results, "write_run", flaky)
    p = _gains(tmp_path)
    out = tmp_path / "run"
    assert (
        main(["run", str(p), "--duration", "0.02", "--no-progress", "--no-figures", "--no-motion", "-o", str(out)]) == 0
    )
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "cannot write the run" in x)
    spare = Path(line.rsplit("saved it in ", 1)[1])
    assert "No space left on device" in line and "Traceback" not in err
    assert json.loads((spare / "metrics.json").read_text())["complete"]
    assert spare != out and spare.parent == Path(tempfile.gettempdir())


def test_compare_table_reports_a_variant_that_stopped_early():
    """A variant that stopped before its window (no samples there: every value None) is printed
    as stopped early, with the other variants' numbers, instead of crashing the table."""
    from armbound.studies import compare

    def variant(values, complete=True, message=""):
        joints = [
            {"name": "joint_1", "rms_z1": values, "max_abs_z1": values, "torque_min": values, "torque_max": values}
        ]
        return {"window_s": [10.0, 20.0], "joints": joints, "complete": complete, "message": message}

    summary = {
        "variants": {"nn": variant(1e-3), "off": variant(None, False, "left the envelope at t = 0.5 s")},
        "learning_gain": None,
        "frozen_gain": None,
        "twin_gain": None,
        "model_gap": None,
        "approximation": {"joints": [{"name": "joint_1", "error": None, "saturated": False}]},
    }
    text = compare.table(summary)
    assert "off          STOPPED EARLY: left the envelope at t = 0.5 s" in text
    assert "1.000e-03" in text and "learned term" in text


@pytest.mark.parametrize(
    "address", ["tcp//nohost:8786", "tcp://host:99999", "http://host:8786", "tcp://:8786", "nonsense"]
)
def test_a_malformed_scheduler_address_is_refused_before_anything_is_written(tmp_path, capsys, address):
    s = tmp_path / "s.toml"
    s.write_text(f'base = "{PAPER["B"]}"\nduration = 0.01\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0]\n')
    out = tmp_path / "o"
    assert main(["sweep", str(s), "--no-progress", "-o", str(out), "--scheduler", address]) == 2
    line = _one_line_error(capsys)
    assert "--scheduler" in line and "not a scheduler address" in line
    assert not out.exists()


def test_a_listener_that_is_not_dask_fails_within_the_timeout(tmp_path, capsys):
    """A TCP listener that accepts and never speaks: one line, within the stated timeout."""
    import socket
    import threading
    import time

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    held = []
    stop = threading.Event()

    def accept():
        srv.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(srv.accept()[0])
            except OSError:
                pass

    threading.Thread(target=accept, daemon=True).start()
    s = tmp_path / "s.toml"
    s.write_text(f'base = "{PAPER["B"]}"\nduration = 0.01\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0]\n')
    start = time.monotonic()
    try:
        code = main(
            [
                "sweep",
                str(s),
                "--no-progress",
                "-o",
                str(tmp_path / "o"),
                "--scheduler",
                f"tcp://127.0.0.1:{srv.getsockname()[1]}",
                "--scheduler-timeout",
                "2",
            ]
        )
    finally:
        stop.set()
        for c in held:
            c.close()
        srv.close()
    assert code == 2
    assert "--scheduler tcp://127.0.0.1:" in _one_line_error(capsys)
    assert time.monotonic() - start < 2 + 5 + 10


def test_a_sweep_case_says_which_of_its_runs_stopped_early(tmp_path, monkeypatch):
    """learning_gain = true: when the learning-off run leaves its envelope, the case is
    incomplete, its error says it was that run and why, and both runs' outcomes are recorded."""
    from armbound.io.build import load
    from armbound.studies import compare
    from armbound.studies.sweep import run_case

    falls = falling_slider(tmp_path, duration=3.0)
    monkeypatch.setattr(compare, "variant", lambda setup, name, *a, **k: load(falls))
    row = run_case(str(PAPER["B"]), {}, duration=0.2, window=(0.1, 0.2), learning_gain=True)
    assert row["runs"]["nn"]["complete"] and not row["runs"]["off"]["complete"]
    assert row["status"] == "incomplete"
    assert row["error"].startswith("the learning-off run: left the envelope")


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "run"
    assert (
        main(
            [
                "run",
                str(PAPER["B"]),
                "--duration",
                "0.02",
                "--no-progress",
                "--no-figures",
                "--no-motion",
                "-o",
                str(out),
            ]
        )
        == 0
    )
    return out


def _damaged(run_folder: Path, tmp_path: Path, how: str) -> Path:
    import shutil

    import numpy as np

    d = tmp_path / how
    shutil.copytree(run_folder, d)
    if how == "metrics_garbage":
        (d / "metrics.json").write_bytes(b"\x00\xff{not json")
    elif how == "metrics_list":
        (d / "metrics.json").write_text("[1, 2]")
    elif how == "npz_truncated":
        data = (d / "timeseries.npz").read_bytes()
        (d / "timeseries.npz").write_bytes(data[: len(data) // 3])
    elif how == "npz_missing_q":
        with np.load(d / "timeseries.npz") as z:
            arrays = {k: z[k] for k in z.files if k != "q"}
        np.savez(d / "timeseries.npz", **arrays)
    elif how == "npz_wrong_shape":
        with np.load(d / "timeseries.npz") as z:
            arrays = {k: z[k] for k in z.files}
        arrays["q"] = arrays["q"][:, :2]
        np.savez(d / "timeseries.npz", **arrays)
    elif how == "robot_not_a_dict":
        m = json.loads((d / "metrics.json").read_text())
        m["robot_model"] = 7
        (d / "metrics.json").write_text(json.dumps(m))
    return d


@pytest.mark.parametrize(
    "how", ["metrics_garbage", "metrics_list", "npz_truncated", "npz_missing_q", "npz_wrong_shape", "robot_not_a_dict"]
)
def test_view_of_a_damaged_folder_is_one_line(run_folder, tmp_path, capsys, how):
    d = _damaged(run_folder, tmp_path, how)
    assert main(["view", str(d)]) == 2
    line = _one_line_error(capsys)
    assert str(d) in line


def test_view_with_a_host_that_is_not_here_is_one_line(run_folder, capsys):
    assert main(["view", str(run_folder), "--host", "no-such-host.invalid"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--host no-such-host.invalid" in err[0], err


# ---- meshes: containment, decoding, --no-motion ----------------------------------------------

_TETRA = """# made by hand; SECRET-COMMENT-7f3a must never reach a page
o tetra
v 0 0 0
v 0.1 0 0
v 0 0.1 0
v 0 0 0.1
f 1 3 2
f 1 2 4
f 1 4 3
f 2 3 4
"""


def _one_joint_robot(folder: Path, mesh_filename: str) -> Path:
    """A one-joint arm whose link is drawn by ``mesh_filename`` (as written in the URDF)."""
    folder.mkdir(parents=True, exist_ok=True)
    urdf = folder / "arm.urdf"
    urdf.write_text(f"""<?xml version="1.0"?>
<robot name="one">
  <link name="base"/>
  <link name="a"><inertial><origin xyz="0 0 0.2"/><mass value="1.0"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><geometry><mesh filename="{mesh_filename}"/></geometry></visual></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="20" velocity="5"/></joint>
</robot>
""")
    gains = folder / "g.toml"
    gains.write_text(f"""name = "one"
[robot]
urdf = "{urdf}"
[initial]
q = [0.1]
[reference]
kind = "sinusoid"
amplitude = [0.3]
omega = [1.0]
[controller]
kind = "model_based"
K = [10.0]
K1 = [5.0]
[simulation]
duration = 0.05
""")
    return gains


def _run(gains: Path, out: Path, *extra: str) -> int:
    return main(["run", str(gains), "--no-progress", "--no-figures", "-o", str(out), *extra])


@pytest.mark.parametrize("how", ["absolute", "dotdot", "symlink", "package_above", "file_url"])
def test_a_mesh_outside_the_known_roots_is_an_error_naming_it(tmp_path, capsys, how):
    """A mesh is read only from the URDF's folder, its package and the known package roots: an
    absolute path, '..', a symbolic link out of the folder, or a package:// name that would be
    found by searching the folders above the URDF are refused, with or without --no-motion."""
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "tetra.obj").write_text(_TETRA)
    robot = tmp_path / "pkg" / "robot"
    robot.mkdir(parents=True)
    name = {
        "absolute": str(outside / "tetra.obj"),
        "dotdot": "../../elsewhere/tetra.obj",
        "symlink": "link.obj",
        "package_above": "package://elsewhere/tetra.obj",
        "file_url": f"file://{outside / 'tetra.obj'}",
    }[how]
    if how == "symlink":
        (robot / "link.obj").symlink_to(outside / "tetra.obj")
    gains = _one_joint_robot(robot, name)
    for extra in ([], ["--no-motion"]):
        out = tmp_path / f"out{len(extra)}"
        if how == "package_above" and extra:
            # not found under any root, so a warning when nothing will draw it
            assert _run(gains, out, *extra) == 0
            assert f"{name!r} not found" in capsys.readouterr().err
            continue
        assert _run(gains, out, *extra) == 2
        line = _one_line_error(capsys)
        assert repr(name) in line, line
        assert not out.exists()


def test_a_package_mesh_resolves_through_ros_package_path(tmp_path, capsys, monkeypatch):
    share = tmp_path / "share"
    (share / "my_pkg" / "meshes").mkdir(parents=True)
    (share / "my_pkg" / "meshes" / "tetra.obj").write_text(_TETRA)
    gains = _one_joint_robot(tmp_path / "robot", "package://my_pkg/meshes/tetra.obj")
    assert _run(gains, tmp_path / "refused") == 2  # no root holds my_pkg
    assert "'package://my_pkg/meshes/tetra.obj' not found" in _one_line_error(capsys)
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(share))
    assert _run(gains, tmp_path / "out") == 0
    assert (tmp_path / "out" / "motion.html").is_file()


def test_a_missing_mesh_is_a_warning_with_no_motion(tmp_path, capsys):
    gains = _one_joint_robot(tmp_path / "robot", "meshes/nothere.stl")
    assert _run(gains, tmp_path / "drawn") == 2
    assert "'meshes/nothere.stl' not found" in _one_line_error(capsys)
    assert _run(gains, tmp_path / "out", "--no-motion") == 0
    err = capsys.readouterr().err
    assert "warning" in err and "'meshes/nothere.stl' not found" in err and "Traceback" not in err
    assert (tmp_path / "out" / "metrics.json").is_file()


def _page_scene(html: str) -> dict:
    """The compact scene a motion.html embeds (armbound.viz.viewer.replay_scene)."""
    import re

    return json.loads(re.search(r"var armboundScene = (.*?);\n", html).group(1))


def test_motion_html_embeds_decoded_geometry_not_the_file(tmp_path):
    """The page carries the mesh's vertices and faces, once for the arm and its ghost, and none of
    the file's bytes (its comment, its object name); the faces keep the file's outward winding."""
    import base64

    import numpy as np

    robot = tmp_path / "robot"
    (robot / "meshes").mkdir(parents=True)
    (robot / "meshes" / "tetra.obj").write_text(_TETRA)
    gains = _one_joint_robot(robot, "meshes/tetra.obj")
    assert _run(gains, tmp_path / "out") == 0
    html = (tmp_path / "out" / "motion.html").read_text()
    assert "SECRET-COMMENT" not in html and "tetra" not in html.split("</script>", 1)[1]
    scene = _page_scene(html)
    assert len(scene["parts"]) == 1 and [n["part"] for n in scene["nodes"]] == [0, 0]  # the arm and its ghost
    part = scene["parts"][0]
    q = np.frombuffer(base64.b64decode(part["position"]), dtype="<u2").reshape(-1, 3)
    pos = np.array(part["offset"]) + q * np.array(part["step"])
    faces = np.frombuffer(base64.b64decode(part["index"]), dtype="<u2").reshape(-1, 3)
    expected = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]])
    assert sorted(map(tuple, pos.round(6))) == sorted(map(tuple, expected))
    assert faces.shape == (4, 3) and set(faces.ravel()) == {0, 1, 2, 3}
    # every face's normal (b - a) x (c - a) points away from the solid
    a, b, c = (pos[faces[:, k]] for k in range(3))
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), (a + b + c) / 3 - pos.mean(axis=0))
    assert np.all(outward > 0)


def test_an_example_robot_data_urdf_given_by_path_finds_its_package_meshes(tmp_path, capsys):
    """package://example-robot-data/... resolves for the URDF given by path: its package is the
    folder above it that holds example-robot-data's package.xml."""
    from armbound.sim.robots import robot_urdf

    urdf, _ = robot_urdf("ur5")
    text = Path(PAPER["B"].parent / "ur5.toml").read_text()
    gains = tmp_path / "ur5_by_path.toml"
    gains.write_text(text.replace('[robot]\nname = "ur5"', f'[robot]\nurdf = "{urdf}"'))
    assert f'urdf = "{urdf}"' in gains.read_text()
    assert (
        main(["run", str(gains), "--no-progress", "--no-figures", "--duration", "0.01", "-o", str(tmp_path / "out")])
        == 0
    )
    assert "could not be found" not in capsys.readouterr().err
    assert (tmp_path / "out" / "motion.html").is_file()


# ---- a signal to the parent of parallel runs ---------------------------------------------------


def _long_rrp(tmp_path: Path, name: str) -> Path:
    """The paper's IV-C file on the NumPy engine (no compilation; about 40 s for its 20 s)."""
    text = example_text(PAPER["C"])
    text = text.replace('engine = "fast"', 'engine = "scipy"').replace(
        'name = "paper_output_feedback"', f'name = "{name}"'
    )
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    return p


def _terminate_when_running(proc, folders, count: int, timeout: float = 300) -> tuple[str, str]:
    """Send SIGTERM to ``proc`` alone once ``count`` run folders under ``folders`` are locked (their
    simulations have started), and return its output."""
    import signal
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if len(list(Path(folders).glob("*/.armbound.lock"))) >= count:
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    time.sleep(1.0)  # into the integration, past loading the URDF
    proc.send_signal(signal.SIGTERM)
    try:
        return proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise


def _cli(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", "import sys; from armbound.cli import main; sys.exit(main())", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_sigterm_to_parallel_runs_reaches_the_workers(tmp_path):
    """SIGTERM sent to the parent of two parallel runs (not to its process group) stops both
    workers' simulations, which save their partial runs; the parent exits 143 within seconds."""
    files = [_long_rrp(tmp_path, n) for n in ("first", "second")]
    proc = _cli("run", *map(str, files), "--no-figures", "--no-motion", "--no-progress", cwd=tmp_path)
    out, err = _terminate_when_running(proc, tmp_path / "runs", 2)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    folders = sorted((tmp_path / "runs").iterdir())
    assert len(folders) == 2
    for f in folders:
        metrics = json.loads((f / "metrics.json").read_text())
        assert metrics["complete"] is False and metrics["message"] == "interrupted", f
        assert not (f / ".armbound.lock").exists()


def test_sigterm_to_compare_keeps_the_variants_that_ran(tmp_path):
    """SIGTERM to `armbound compare`: the two running variants save their partial runs, the
    queued ones never start, and compare.json reports which stopped early and which are missing."""
    gains = _long_rrp(tmp_path, "cmp")
    proc = _cli("compare", str(gains), "--no-figures", "-o", str(tmp_path / "c"), cwd=tmp_path)
    out, err = _terminate_when_running(proc, tmp_path / "c", 2)
    assert proc.returncode == 143, err
    assert "Traceback" not in err and "interrupted" in err
    summary = json.loads((tmp_path / "c" / "compare.json").read_text())
    ran = set(summary["variants"])
    assert len(ran) == 2 and all(summary["variants"][v]["complete"] is False for v in ran)
    assert set(summary["stopped_early"]) == ran
    assert summary["missing"] and not ran & set(summary["missing"])


# ---- sweeps: an interrupt or a failed write keeps the finished cases -------------------------


def _small_sweep(tmp_path: Path) -> Path:
    s = tmp_path / "s.toml"
    s.write_text(
        f'base = "{PAPER["B"]}"\nname = "small"\nduration = 0.05\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0, 7.0]\n'
    )
    return s


def test_an_interrupted_sweep_writes_its_finished_cases(tmp_path, capsys, monkeypatch):
    """Ctrl-C, SIGTERM or SIGHUP during a sweep (here raised after the first finished case): the
    table holds the finished cases, the message says how to resume, the status is the signal's."""
    from armbound.studies import sweep as sweep_mod

    real = sweep_mod.run_sweep

    def interrupted_after_one(*a, **k):
        def on_row(row):
            raise KeyboardInterrupt

        return real(*a, **{**k, "on_row": on_row})

    monkeypatch.setattr(sweep_mod, "run_sweep", interrupted_after_one)
    out = tmp_path / "o"
    assert (
        main(["sweep", str(_small_sweep(tmp_path)), "--no-progress", "--no-figures", "--workers", "1", "-o", str(out)])
        == 130
    )
    err = capsys.readouterr().err
    assert "interrupted; 1 of 3 cases finished" in err and "resumes" in err and "Traceback" not in err
    lines = (out / "sweep.csv").read_text().splitlines()
    assert len(lines) == 2 and ",ok," in lines[1]
    monkeypatch.setattr(sweep_mod, "run_sweep", real)
    assert (
        main(["sweep", str(_small_sweep(tmp_path)), "--no-progress", "--no-figures", "--workers", "1", "-o", str(out)])
        == 0
    )
    assert "1 already done, 2 to run" in capsys.readouterr().out
    assert len((out / "sweep.csv").read_text().splitlines()) == 4


def test_a_sweep_table_that_cannot_be_written_goes_to_a_fallback(tmp_path, capsys, monkeypatch):
    from armbound.studies import sweep as sweep_mod

    real = sweep_mod.write_table
    calls = []

    def flaky(s, rows, folder, figures=True, **kw):
        calls.append(folder)
        if len(calls) == 1:
            raise OSError(28, "No space left on device")
        return real(s, rows, folder, figures, **kw)

    monkeypatch.setattr(sweep_mod, "write_table", flaky)
    out = tmp_path / "o"
    assert (
        main(["sweep", str(_small_sweep(tmp_path)), "--no-progress", "--no-figures", "--workers", "1", "-o", str(out)])
        == 0
    )
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "cannot write the sweep" in x)
    spare = Path(line.rsplit("cases in ", 1)[1])
    assert "No space left on device" in line and "saved its 3 finished cases" in line
    assert len((spare / "sweep.csv").read_text().splitlines()) == 4
    assert len((spare / "cases.jsonl").read_text().splitlines()) == 3


def test_a_compare_that_cannot_write_its_table_goes_to_a_fallback(tmp_path, capsys, monkeypatch):
    from armbound.io import results

    real = results._atomic_write

    def flaky(path, data):
        if Path(path).name == "compare.json" and Path(path).parent == tmp_path / "c":
            raise OSError(28, "No space left on device")
        return real(path, data)

    monkeypatch.setattr(results, "_atomic_write", flaky)
    assert (
        main(
            [
                "compare",
                str(PAPER["B"]),
                "--duration",
                "0.2",
                "--window",
                "0.1",
                "0.2",
                "--no-figures",
                "-o",
                str(tmp_path / "c"),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "cannot write the comparison" in x)
    spare = Path(line.rsplit("saved it in ", 1)[1])
    assert set(json.loads((spare / "compare.json").read_text())["variants"]) >= {"nn", "off"}
