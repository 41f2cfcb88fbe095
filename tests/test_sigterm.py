"""A signal to the parent of parallel runs (`armbound run A B`, `armbound compare`) reaches the
workers: each saves its partial run, and the parent exits with the signal's status."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import PAPER, gains_file

#: Browsers, time limits and signals sent at set times: with no other test beside them (conftest).
pytestmark = pytest.mark.alone


def _long_rrp(tmp_path: Path, name: str) -> Path:
    """The paper's IV-C file on the NumPy engine (no compilation; about 40 s for its 20 s)."""
    return gains_file(
        tmp_path,
        PAPER["C"],
        ('engine = "fast"', 'engine = "scipy"'),
        ('name = "paper_output_feedback"', f'name = "{name}"'),
        name=f"{name}.toml",
    )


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
    time.sleep(5.0)  # into the integration, past loading the URDF and compiling what the run compiles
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
