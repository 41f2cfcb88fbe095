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
from conftest import PAPER, gains_file, one_error_line, run_argv, run_cli

from armbound.cli import main
from armbound.io import outdir


@pytest.mark.parametrize("name", ["../escape", "/tmp/abs", "a/b", "..", "tab\tname", "x" * 201])
def test_scenario_name_is_a_name(tmp_path, capsys, name):
    """A scenario name that is a path (separator, '..', absolute), has a control character or is
    too long is refused before anything is written."""
    p = gains_file(tmp_path, PAPER["B"], ('name = "paper_state_feedback"', f"name = {json.dumps(name)}"))
    before = set(tmp_path.iterdir())
    assert run_cli(p, duration=0.01, figures=True, motion=True) == 2
    line = one_error_line(capsys)
    assert "name" in line
    assert set(tmp_path.iterdir()) == before
    assert not (Path("runs") / "escape").exists()


def test_sweep_name_is_a_name(tmp_path, capsys):
    s = tmp_path / "s.toml"
    s.write_text(
        f'base = "{PAPER["B"]}"\nname = "../../evil"\nduration = 0.01\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0]\n'
    )
    assert main(["sweep", str(s), "--no-progress", "-o", str(tmp_path / "o")]) == 2
    assert "name" in one_error_line(capsys)
    assert not (tmp_path / "o").exists()


def test_overwrite_never_deletes_a_foreign_folder(tmp_path, capsys):
    """--overwrite empties only a folder that armbound created (it holds the marker)."""
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    p = gains_file(tmp_path)
    for cmd in (run_argv(p, duration=0.01, figures=True, motion=True), ["compare", str(p), "--duration", "0.01"]):
        assert main([*cmd, "--no-figures", "-o", str(foreign), "--overwrite"]) == 2
        assert "did not create it" in one_error_line(capsys)
        assert (foreign / "thesis.tex").read_text() == "precious"
    s = tmp_path / "s.toml"
    s.write_text(f'base = "{p}"\nduration = 0.01\n[grid]\n"controller.K1[0:3]" = [5.0, 6.0]\n')
    for extra in ([], ["--overwrite"]):
        assert main(["sweep", str(s), "--no-progress", "-o", str(foreign), *extra]) == 2
        assert "did not create it" in one_error_line(capsys)
        assert sorted(x.name for x in foreign.iterdir()) == ["thesis.tex"]


def test_overwrite_replaces_armbounds_own_folder(tmp_path, capsys):
    p = gains_file(tmp_path)
    out = tmp_path / "run"
    args = run_argv(p, duration=0.01, out=out)
    assert main(args) == 0
    (out / "stale.txt").write_text("from before")
    assert main(args) == 2  # not empty, no --overwrite
    assert "not empty" in one_error_line(capsys)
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
    p = gains_file(tmp_path)
    for out in (blocker / "run", Path("/proc/armbound-cannot-be-here")):
        assert run_cli(p, duration=0.01, out=out, figures=True, motion=True) == 2
        line = one_error_line(capsys)
        assert str(out) in line and "cannot create or write" in line


def test_a_folder_in_use_is_refused(tmp_path, capsys):
    """A live process's lock in the folder: even --overwrite is refused, and nothing is touched."""
    p = gains_file(tmp_path)
    out = tmp_path / "run"
    args = run_argv(p, duration=0.01, out=out)
    assert main(args) == 0
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / outdir.LOCK).write_text(f"{holder.pid}\n")
        assert main([*args, "--overwrite"]) == 2
        line = one_error_line(capsys)
        assert "in use by another armbound process" in line and str(holder.pid) in line
        assert (out / "metrics.json").exists()
    finally:
        holder.kill()
        holder.wait()
    # a lock whose process is gone does not block
    assert main([*args, "--overwrite"]) == 0


def test_a_failed_write_after_the_run_keeps_the_results(tmp_path, capsys, disk_full_once):
    """The folder was writable before the run and is not after: the run is saved in a fallback
    folder, named in one line."""
    p = gains_file(tmp_path)
    out = tmp_path / "run"
    assert run_cli(p, duration=0.02, out=out) == 0
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "cannot write the run" in x)
    spare = Path(line.rsplit("saved it in ", 1)[1])
    assert "No space left on device" in line and "Traceback" not in err
    assert json.loads((spare / "metrics.json").read_text())["complete"]
    assert spare != out and spare.parent == Path(tempfile.gettempdir())
    assert [Path(f) for f in disk_full_once] == [out, spare]
