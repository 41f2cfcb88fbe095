"""Faults around the output folder: names that would leave it, folders armbound did not create,
folders that cannot be written, a folder in use by another run, a write that fails after the
run. Each is one line on stderr, status 2 (or the run's own status, with the results kept), no
traceback, and nothing outside the folder written or deleted."""

from __future__ import annotations

import json
import subprocess
import tempfile
import sys
from pathlib import Path

import pytest

from armbound import outdir
from armbound.cli import main

from conftest import PAPER


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("armbound: error:")]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err), err
    return errors[0]


def _gains(tmp_path: Path, name_line: str = "") -> Path:
    text = PAPER["B"].read_text().replace('urdf = "../urdf/rrp.urdf"',
                                          f'urdf = "{PAPER["B"].parent.parent / "urdf" / "rrp.urdf"}"')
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
    s.write_text(f'base = "{PAPER["B"]}"\nname = "../../evil"\nduration = 0.01\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0]\n')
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
    assert main([*args, "--overwrite"]) == 0
    assert not (out / "stale.txt").exists() and (out / "metrics.json").exists() and (out / outdir.MARKER).exists()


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
    from armbound import results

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
    assert main(["run", str(p), "--duration", "0.02", "--no-progress", "--no-figures", "--no-motion", "-o",
                 str(out)]) == 0
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "cannot write the run" in x)
    spare = Path(line.rsplit("saved it in ", 1)[1])
    assert "No space left on device" in line and "Traceback" not in err
    assert json.loads((spare / "metrics.json").read_text())["complete"]
    assert spare != out and spare.parent == Path(tempfile.gettempdir())


def test_compare_table_reports_a_variant_that_stopped_early():
    """A variant that stopped before its window (no samples there: every value None) is printed
    as stopped early, with the other variants' numbers, instead of crashing the table."""
    from armbound import compare

    def variant(values, complete=True, message=""):
        joints = [{"name": "joint_1", "rms_z1": values, "max_abs_z1": values, "torque_min": values,
                   "torque_max": values}]
        return {"window_s": [10.0, 20.0], "joints": joints, "complete": complete, "message": message}

    summary = {"variants": {"nn": variant(1e-3), "off": variant(None, False, "left the envelope at t = 0.5 s")},
               "learning_gain": None, "frozen_gain": None, "twin_gain": None, "model_gap": None,
               "approximation": {"joints": [{"name": "joint_1", "error": None, "saturated": False}]}}
    text = compare.table(summary)
    assert "off          STOPPED EARLY: left the envelope at t = 0.5 s" in text
    assert "1.000e-03" in text and "learned term" in text


@pytest.mark.parametrize("address", ["tcp//nohost:8786", "tcp://host:99999", "http://host:8786", "tcp://:8786",
                                     "nonsense"])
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
        code = main(["sweep", str(s), "--no-progress", "-o", str(tmp_path / "o"), "--scheduler",
                     f"tcp://127.0.0.1:{srv.getsockname()[1]}", "--scheduler-timeout", "2"])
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
    from armbound import compare
    from armbound.build import load
    from armbound.sweep import run_case

    text = PAPER["A"].read_text().replace('urdf = "../urdf/rrp.urdf"', f'urdf = "{PAPER["A"].parent.parent / "urdf" / "rrp.urdf"}"')
    text = text.replace("K1 = [10.0, 10.0, 10.0]", "K1 = [0.5, 0.5, 0.5]")
    text = text.replace("mu_plus = [1.0, 2.0, 2.0]", "mu_plus = [0.1, 0.1, 0.1]")
    text = text.replace("mu_minus = [-2.0, -1.0, -2.0]", "mu_minus = [-0.1, -0.1, -0.1]")
    text = text.replace("duration = 20.0", "duration = 3.0")
    falls = tmp_path / "falls.toml"
    falls.write_text(text)
    monkeypatch.setattr(compare, "variant", lambda setup, name, *a, **k: load(falls))
    row = run_case(str(PAPER["B"]), {}, duration=0.2, window=(0.1, 0.2), learning_gain=True)
    assert row["runs"]["nn"]["complete"] and not row["runs"]["off"]["complete"]
    assert row["status"] == "incomplete"
    assert row["error"].startswith("the learning-off run: left the envelope")


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "run"
    assert main(["run", str(PAPER["B"]), "--duration", "0.02", "--no-progress", "--no-figures", "--no-motion",
                 "-o", str(out)]) == 0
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


@pytest.mark.parametrize("how", ["metrics_garbage", "metrics_list", "npz_truncated", "npz_missing_q",
                                 "npz_wrong_shape", "robot_not_a_dict"])
def test_view_of_a_damaged_folder_is_one_line(run_folder, tmp_path, capsys, how):
    d = _damaged(run_folder, tmp_path, how)
    assert main(["view", str(d)]) == 2
    line = _one_line_error(capsys)
    assert str(d) in line


def test_view_with_a_host_that_is_not_here_is_one_line(run_folder, capsys):
    assert main(["view", str(run_folder), "--host", "no-such-host.invalid"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--host no-such-host.invalid" in err[0], err
