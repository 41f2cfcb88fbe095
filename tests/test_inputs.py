"""Inputs read once, inside their roots and within their caps; folders armbound owns.

Each test first builds the fault it is about (a mesh named ``package:///etc/passwd``, a gains
file that is ``/dev/zero`` or a FIFO, a run folder that holds the user's files, a lock of a
reused pid, a gains file deleted during a run, a signal while saving) and then checks what
armbound does with it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER, URDF, bad_input, example_text, gains_file, one_error_line, one_joint_robot, run_cli

from armbound.cli import main
from armbound.errors import MeshError, Terminated
from armbound.io import outdir
from armbound.sim.meshes import resolve

_RUN = ["--no-progress", "--no-figures", "--no-motion", "--duration", "0.01"]


# ---- roots --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, why",
    [
        ("package:///etc/passwd", "'' is not a package name"),
        ("package:///any/absolute/path.stl", "'' is not a package name"),
        ("package://../etc/passwd", "'..' is not a package name"),
        ("package://./x.stl", "'.' is not a package name"),
        ("package://pkg", "no path inside package 'pkg'"),
        ("http://example.com/x.stl", "a http:// name"),
        ("", "not a file name"),
        ("a\nb.stl", "not a file name"),
    ],
)
def test_mesh_names_that_name_no_file_inside_a_root_are_refused(tmp_path, name, why):
    """``package:///abs``: the empty package name must not match the root folder "/" (which
    would make every absolute path a package file)."""
    urdf = tmp_path / "robot" / "arm.urdf"
    urdf.parent.mkdir()
    urdf.write_text("<robot/>")
    with pytest.raises(MeshError, match=".*") as info:
        resolve(name, urdf, [Path("/")])
    assert why in str(info.value)


def test_package_with_an_empty_name_is_refused_in_run_before_pinocchio_opens_it(tmp_path, capsys):
    gains = one_joint_robot(tmp_path / "robot", "package:///etc/passwd")
    for extra in ([], ["--no-motion"]):
        out = tmp_path / f"out{len(extra)}"
        assert run_cli(gains, out=out, motion=True, extra=extra) == 2
        line = one_error_line(capsys)
        assert "'package:///etc/passwd'" in line and "is not a package name" in line
        assert not out.exists()


_TETRA = "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def _run_folder(tmp_path: Path) -> tuple[Path, Path]:
    robot = tmp_path / "robot"
    robot.mkdir()
    (robot / "tetra.obj").write_text(_TETRA)
    gains = one_joint_robot(robot, "tetra.obj")
    out = tmp_path / "run"
    assert run_cli(gains, out=out) == 0
    return out, robot / "arm.urdf"


def test_view_does_not_trust_package_dirs_from_metrics(tmp_path, capsys):
    """A run folder's metrics.json that adds "/" to package_dirs and names a mesh by
    ``package://etc/passwd``: view refuses the mesh (its roots are the URDF's own)."""
    from armbound.viz.viewer import Motion, robot_models

    out, urdf = _run_folder(tmp_path)
    m = json.loads((out / "metrics.json").read_text())
    m["robot_model"]["package_dirs"] = ["/"]
    (out / "metrics.json").write_text(json.dumps(m))
    motion = Motion.from_folder(out)
    assert motion.robot["package_dirs"] == []
    text = urdf.read_text().replace('filename="tetra.obj"', 'filename="package://etc/passwd"')
    urdf.write_text(text)
    m["inputs"] = []  # the hash check is the next test's; here only the roots
    (out / "metrics.json").write_text(json.dumps(m))
    with pytest.raises(Exception, match="package://etc/passwd"):
        robot_models(Motion.from_folder(out).robot)


def test_view_refuses_a_urdf_changed_since_the_run(tmp_path, capsys):
    out, urdf = _run_folder(tmp_path)
    urdf.write_text(urdf.read_text().replace('effort="20"', 'effort="21"'))
    assert main(["view", str(out)]) == 2
    assert "has changed since the run" in one_error_line(capsys)


@pytest.mark.parametrize(
    "key, value, fragment",
    [
        ("robot_model", {"urdf": "relative.urdf"}, "not the absolute path of a URDF"),
        ("robot_model", {"urdf": "/x.urdf", "locked_joints": "j1"}, "not a list of joint names"),
        ("robot_model", {"urdf": "/x.urdf", "package_dirs": [1]}, "not a list of folders"),
        ("scenario", ["a"], "not a scenario's name"),
        ("inputs", "all", "not a list of the run's input files"),
    ],
)
def test_view_checks_metrics_json_like_a_gains_file(tmp_path, capsys, key, value, fragment):
    out, _ = _run_folder(tmp_path)
    m = json.loads((out / "metrics.json").read_text())
    m[key] = value
    (out / "metrics.json").write_text(json.dumps(m))
    assert main(["view", str(out)]) == 2
    line = one_error_line(capsys)
    assert fragment in line and str(out / "metrics.json") in line, line


@pytest.mark.parametrize(
    "how, fragment",
    [
        ("text_t", "dtype"),
        ("object_q", "dtype"),
        ("nan_q", "q: not finite"),
        ("decreasing_t", "t: does not increase"),
        ("huge_span", "frames"),
        ("bounds_2d", "torque_lower"),
    ],
)
def test_view_checks_the_time_series(tmp_path, capsys, how, fragment):
    out, _ = _run_folder(tmp_path)
    with np.load(out / "timeseries.npz") as z:
        a = {k: z[k] for k in z.files}
    if how == "text_t":
        a["t"] = np.array(["0"] * len(a["t"]))
    elif how == "object_q":
        a["q"] = np.array([[None]] * len(a["t"]), dtype=object)
    elif how == "nan_q":
        a["q"][1, 0] = np.nan
    elif how == "decreasing_t":
        a["t"] = a["t"][::-1].copy()
    elif how == "huge_span":
        a["t"] = a["t"].copy()
        a["t"][-1] = 1e300
    elif how == "bounds_2d":
        a["torque_lower"] = a["torque_lower"][None, :]
    np.savez(out / "timeseries.npz", **a, allow_pickle=True) if how == "object_q" else np.savez(
        out / "timeseries.npz", **a
    )
    assert main(["view", str(out)]) == 2
    assert fragment in one_error_line(capsys)


# ---- files that are not files, or too large -------------------------------------------------------


def test_dev_zero_as_gains_file_is_refused(capsys):
    bad_input(["run", "/dev/zero", *_RUN], capsys, "/dev/zero", "is a device, not a regular file")


def test_a_fifo_as_gains_file_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "g.toml"
    os.mkfifo(fifo)
    proc = subprocess.run(
        [sys.executable, "-m", "armbound", "run", str(fifo), *_RUN], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2 and "is a FIFO, not a regular file" in proc.stderr, proc.stderr
    assert proc.stderr.count("\n") == 1


def test_a_gains_file_above_its_cap_is_refused_before_it_is_read(tmp_path, capsys):
    big = tmp_path / "big.toml"
    with open(big, "wb") as f:
        f.truncate(5 * 2**20)  # sparse: 5 MiB of zeros, above the 4 MiB cap
    bad_input(["run", str(big), *_RUN], capsys, "above the 4 MiB armbound reads for a gains file")


def test_a_gains_file_with_a_byte_order_mark_reads(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + example_text(PAPER["B"]).encode())
    assert run_cli(p, duration=0.01, out=tmp_path / "out") == 0


# ---- one source of truth -------------------------------------------------------------------------


def test_metrics_record_the_hash_of_every_input(tmp_path):
    out, urdf = _run_folder(tmp_path)
    m = json.loads((out / "metrics.json").read_text())
    by_role = {r["role"]: r for r in m["inputs"]}
    assert set(by_role) == {"gains", "urdf", "mesh"}
    for r in m["inputs"]:
        data = Path(r["path"]).read_bytes()
        assert r["sha256"] == hashlib.sha256(data).hexdigest() and r["bytes"] == len(data)
    assert (out / "gains.toml").read_bytes() == Path(by_role["gains"]["path"]).read_bytes()


def test_a_gains_file_deleted_during_the_run_is_copied_as_it_was_read(tmp_path, capsys):
    """The run folder's gains.toml is what the run read, not the file on disk after it."""
    from armbound.cli import _simulate_and_save
    from armbound.io.build import load

    p = gains_file(tmp_path)
    original = p.read_bytes()
    setup = load(p, meshes_required=False)
    p.unlink()  # deleted (or renamed, or edited) while the run goes on
    result, metrics = _simulate_and_save(setup, tmp_path / "out", 0.01, False, motion=False)
    assert result.complete and (tmp_path / "out" / "gains.toml").read_bytes() == original
    assert metrics["inputs"][0]["sha256"] == hashlib.sha256(original).hexdigest()


def test_a_gains_file_edited_before_a_worker_reads_it_is_an_error(tmp_path, capsys):
    """Parallel runs build from the bytes the parent read, and refuse an input whose hash changed."""
    from armbound.cli import _worker
    from armbound.errors import InputError
    from armbound.io.build import load

    p = gains_file(tmp_path)
    setup = load(p, meshes_required=False)
    expected = {r.path: r.sha256 for r in setup.inputs}
    p.write_text(p.read_text().replace("K1 = [", "K1 = [1.0, "))  # the file on disk changes
    metrics = _worker(str(p), str(tmp_path / "a"), 0.01, False, None, None, False, None, setup.source_bytes, expected)[
        0
    ]
    assert metrics["complete"]
    assert (tmp_path / "a" / "gains.toml").read_bytes() == setup.source_bytes
    urdf = next(r.path for r in setup.inputs if r.role == "urdf")
    expected[urdf] = "0" * 64
    with pytest.raises(InputError, match="changed since the run started"):
        _worker(str(p), str(tmp_path / "b"), 0.01, False, None, None, False, None, setup.source_bytes, expected)


# ---- nothing lost ----------------------------------------------------------------------------


def test_sigterm_while_saving_never_leaves_complete_true_with_files_missing(tmp_path, monkeypatch):
    from armbound.cli import _simulate_and_save
    from armbound.io import results
    from armbound.io.build import load

    real = results._atomic_write

    def killed(path, data):
        if path.name == "timeseries.csv":
            raise Terminated(15)
        real(path, data)

    monkeypatch.setattr(results, "_atomic_write", killed)
    setup = load(gains_file(tmp_path), meshes_required=False)
    with pytest.raises(Terminated):
        _simulate_and_save(setup, tmp_path / "out", 0.01, False, motion=False)
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["complete"] is False and m["message"].startswith("interrupted while saving")
    assert not (tmp_path / "out" / "timeseries.csv").exists() and "timeseries.npz" in m["message"]


def test_after_a_full_disk_the_last_line_names_the_folder_that_holds_the_run(tmp_path, capsys, disk_full_once):
    calls = disk_full_once
    assert run_cli(gains_file(tmp_path), duration=0.01, out=tmp_path / "out") == 0
    last = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("run folder:")][-1]
    assert last == f"run folder: {calls[1]}" and calls[1] != tmp_path / "out"
    shutil.rmtree(calls[1])


# ---- never delete what armbound did not write ---------------------------------------------------


def test_overwrite_keeps_the_users_gains_file_and_urdf_in_the_folder(tmp_path, capsys):
    """A folder armbound made, that now holds the user's gains file and URDF: a run of that
    gains file into it with --overwrite keeps both, and replaces only armbound's files."""
    out = tmp_path / "run"
    assert run_cli(gains_file(tmp_path), duration=0.01, out=out) == 0
    shutil.copy(URDF / "rrp.urdf", out / "my_robot.urdf")
    mine = gains_file(out, PAPER["B"], (str(URDF / "rrp.urdf"), "my_robot.urdf"), name="my_gains.toml")
    keep = {p.name: p.read_bytes() for p in (mine, out / "my_robot.urdf")}
    assert run_cli(mine, duration=0.01, out=out, extra=["--overwrite"]) == 0
    assert {name: (out / name).read_bytes() for name in keep} == keep
    assert json.loads((out / "metrics.json").read_text())["complete"]


def test_overwrite_refuses_a_foreign_file_it_would_write_over(tmp_path, capsys):
    out = tmp_path / "run"
    assert run_cli(gains_file(tmp_path), duration=0.01, out=out) == 0
    m = json.loads((out / outdir.MARKER).read_text())
    m["files"].remove("timeseries.csv")  # as if the user had put their own timeseries.csv there
    (out / outdir.MARKER).write_text(json.dumps(m))
    (out / "timeseries.csv").write_text("mine")
    assert run_cli(gains_file(tmp_path), duration=0.01, out=out, extra=["--overwrite"]) == 2
    assert "holds 'timeseries.csv', which armbound did not write" in one_error_line(capsys)
    assert (out / "timeseries.csv").read_text() == "mine" and (out / "metrics.json").exists()


def _sleeper():
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])


def test_a_running_compare_folder_is_held_as_a_whole(tmp_path, capsys):
    """A lock in a variant's folder (a compare that is running) protects the whole folder."""
    out = tmp_path / "cmp"
    outdir.prepare(out, "compare", False)
    for v in ("nn", "off"):
        outdir.prepare(out / v, "run", False)
    outdir.own(out, ["nn", "off"], "compare")
    holder = _sleeper()
    try:
        (out / "nn" / outdir.LOCK).write_text(f"{holder.pid} {outdir._start_time(holder.pid)}\n")
        assert run_cli(gains_file(tmp_path), duration=0.01, out=out, extra=["--overwrite"]) == 2
        line = one_error_line(capsys)
        assert "in use by another armbound process" in line and "nn/" in line
        assert (out / "nn").is_dir() and (out / "off").is_dir()
    finally:
        holder.kill()
        holder.wait()


@pytest.mark.parametrize("content", ["{pid} 1\n", "99999999999999999999999\n", "-5\n", "\x00\xff\n", ""])
def test_stale_locks_do_not_block_overwrite(tmp_path, capsys, content):
    """A lock whose pid now belongs to another process (another start time), a pid beyond any
    process id, a negative or unreadable one: stale, and --overwrite goes on."""
    out = tmp_path / "run"
    assert run_cli(gains_file(tmp_path), duration=0.01, out=out) == 0
    holder = _sleeper()
    try:
        (out / outdir.LOCK).write_text(content.format(pid=holder.pid))
        assert run_cli(gains_file(tmp_path), duration=0.01, out=out, extra=["--overwrite"]) == 0
        assert "Traceback" not in capsys.readouterr().err
    finally:
        holder.kill()
        holder.wait()


def test_view_listens_on_an_ipv6_loopback(tmp_path):
    """``--host ::1``: the page's URL puts the address in brackets, and meshcat's command socket
    binds it (meshcat alone writes tcp://::1:PORT, which zmq refuses)."""
    import socket

    try:
        with socket.socket(socket.AF_INET6) as s:
            s.bind(("::1", 0))
    except OSError:
        pytest.skip("this machine has no IPv6 loopback")
    out, _ = _run_folder(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "armbound", "view", str(out), "--host", "::1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()  # the server prints its URL once it listens
        assert line.startswith("viewer: open http://[::1]:"), (line, proc.stderr.read() if proc.poll() else "")
    finally:
        proc.terminate()
        try:
            proc.communicate(timeout=30)  # and close the pipes
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def test_a_bom_csv_trajectory_reads_and_every_input_is_hashed(tmp_path):
    """A CSV with a UTF-8 byte order mark (as spreadsheets save one) reads as without it; a run
    from a trajectory file and a stored network lists both, hashed, in metrics.json."""
    bad = Path(__file__).parent / "data" / "bad"
    shutil.copy(bad / "double_pendulum_network.npz", tmp_path / "net.npz")
    t = np.linspace(0.0, 1.0, 11)
    rows = "\n".join(f"{x:.17g},{0.1 * np.sin(x):.17g},{0.1 * np.cos(x):.17g}" for x in t)
    (tmp_path / "ref.csv").write_bytes(b"\xef\xbb\xbf" + f"t,joint_1,joint_2\n{rows}\n".encode())
    g = tmp_path / "g.toml"
    g.write_text(
        f'[robot]\nurdf = "{URDF / "double_pendulum.urdf"}"\n[reference]\nkind = "file"\npath = "ref.csv"\n'
        '[controller]\nkind = "state_feedback"\nK = [5.0, 5.0]\nK1 = [5.0, 5.0]\n[network]\nload = "net.npz"\n'
        "[simulation]\nduration = 0.01\n"
    )
    out = tmp_path / "out"
    assert run_cli(g, duration=0.01, out=out) == 0
    m = json.loads((out / "metrics.json").read_text())
    roles = {r["role"]: r for r in m["inputs"]}
    assert {"gains", "urdf", "reference", "network"} <= set(roles)
    for role in ("reference", "network"):
        r = roles[role]
        assert r["sha256"] == hashlib.sha256(Path(r["path"]).read_bytes()).hexdigest()
