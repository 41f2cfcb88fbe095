"""Shared fixtures and helpers: the bundled paper scenarios, the Hypothesis profiles, the
gains-file builder (:func:`gains_file`), the command line's argv (:func:`run_argv`), one run
folder for the tests that read one (:func:`run_folder`), and the bad-input harness
(:func:`bad_input`, :func:`run_error`, :func:`one_error_line`)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# Property tests: the same examples on every run (derandomized), no deadline (the first call of a
# compiled kernel compiles it). Two profiles, chosen by the environment variable
# HYPOTHESIS_PROFILE: "dev" (the default: few examples, for a quick local run) and "ci" (the full
# count; .ci/run selects it). Tests take their example count from the loaded profile.
CI_EXAMPLES = 1000
DEV_EXAMPLES = 25
_COMMON = {"derandomize": True, "deadline": None, "print_blob": True, "suppress_health_check": [HealthCheck.too_slow]}
settings.register_profile("ci", max_examples=CI_EXAMPLES, **_COMMON)
settings.register_profile("dev", max_examples=DEV_EXAMPLES, **_COMMON)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "dev"))


def examples(full: int) -> int:
    """A test's example count: ``full`` under the "ci" profile, at most the profile's count
    otherwise (for tests whose examples are expensive, with a ``full`` below the profile's)."""
    return min(full, settings.default.max_examples)


ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
URDF = ROOT / "urdf"
PAPER = {
    "A": EXAMPLES / "paper_model_based.toml",
    "B": EXAMPLES / "paper_state_feedback.toml",
    "C": EXAMPLES / "paper_output_feedback.toml",
}


def example_text(path: Path) -> str:
    """A bundled gains file's text with its URDF path (``"../urdf/..."``) made absolute, so that
    a copy runs from any folder."""
    return path.read_text().replace('urdf = "../urdf/', f'urdf = "{URDF.as_posix()}/')


def gains_file(folder: Path, source: Path | str = PAPER["B"], *edits: tuple[str, str], name: str = "g.toml") -> Path:
    """Write ``folder / name``: the bundled gains file ``source`` (a path: :func:`example_text`,
    so it runs from any folder; or a gains file's text) with each ``(old, new)`` of ``edits``
    applied in order. Each ``old`` must occur exactly once in the text: an edit that matches
    nothing would let a test pass on the unedited file, and one that matches twice (a comment
    and the key) would edit the wrong place. The one builder of the tests' gains files."""
    text = example_text(source) if isinstance(source, Path) else source
    for old, new in edits:
        assert text.count(old) == 1, (old, text.count(old), source if isinstance(source, Path) else "text")
        text = text.replace(old, new)
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / name
    p.write_text(text)
    return p


def falling_slider(tmp_path: Path, duration: float = 5.0, extra: str = "", name: str = "falls.toml") -> Path:
    """IV-A with budgets too small to hold the slider (m3 g cos q2 = 2.4 N against 1.6 N): it
    falls through its lower limit, -1 m. ``extra``: lines appended to [simulation]."""
    return gains_file(
        tmp_path,
        PAPER["A"],
        ("K1 = [10.0, 10.0, 10.0]", "K1 = [0.5, 0.5, 0.5]"),
        ("mu_plus = [1.0, 2.0, 2.0]", "mu_plus = [0.1, 0.1, 0.1]"),
        ("mu_minus = [-2.0, -1.0, -2.0]", "mu_minus = [-0.1, -0.1, -0.1]"),
        ("duration = 20.0", f"duration = {duration!r}" + extra),
        name=name,
    )


def one_joint_robot(folder: Path, mesh_filename: str) -> Path:
    """``folder/g.toml``: a one-joint arm (``folder/arm.urdf``, written here) whose link is drawn
    by ``mesh_filename`` (as written in the URDF), model-based, 0.05 s."""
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


def run_argv(
    *files: str | Path,
    out: str | Path | None = None,
    duration: float | str | None = None,
    progress: bool = False,
    figures: bool = False,
    motion: bool = False,
    extra: tuple[str, ...] | list[str] = (),
) -> list[str]:
    """The argv of ``armbound run files...``: without the progress bar, the figures and
    motion.html unless asked for, with ``--duration`` [s] and ``-o out`` when given, then
    ``extra``. The one spelling of the tests' run command lines."""
    argv = ["run", *map(str, files)]
    if duration is not None:
        argv += ["--duration", str(duration)]
    argv += [
        flag for flag, on in (("--no-progress", progress), ("--no-figures", figures), ("--no-motion", motion)) if not on
    ]
    if out is not None:
        argv += ["-o", str(out)]
    return [*argv, *extra]


def run_cli(*files: str | Path, **options) -> int:
    """``armbound run`` (:func:`run_argv`) in this process: its exit status."""
    from armbound.cli import main

    return main(run_argv(*files, **options))


@pytest.fixture(scope="session")
def rrp_urdf() -> Path:
    return URDF / "rrp.urdf"


def as_in_a_terminal() -> None:
    """``preexec_fn`` for a child that a test interrupts with SIGINT: the default handler, as in
    a terminal's foreground job. A shell that starts the suite in the background hands its
    children SIGINT ignored, and Python then never raises KeyboardInterrupt."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


def with_engine(setup, engine: str):
    """``setup`` with ``simulation.engine`` set (``"implicit"``, ``"fast"`` or ``"scipy"``), and
    with the tolerances that engine's rule gives the file's ``simulation.accuracy`` (a file that
    gives rtol and atol keeps them)."""
    from armbound.io.config import tolerances

    sim = setup.simulation
    update: dict[str, object] = {"engine": engine}
    if sim.accuracy is not None:
        update["rtol"], update["atol"] = tolerances(sim.accuracy, engine, sim.mode)
    setup.simulation = sim.model_copy(update=update)
    return setup


def bad_input_lines(argv: list[str], capsys, *fragments: str) -> list[str]:
    """Run ``armbound.cli.main(argv)`` on bad input and check how it fails: exit status 2, one or
    more lines on stderr, each an ``armbound: error:`` line (a gains file reports all its errors
    at once, one line each), no traceback, and every fragment in the message. Returns the lines."""
    from armbound.cli import main

    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert lines, "no message on stderr"
    assert all(line.startswith("armbound: error:") for line in lines), err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    return lines


def bad_input(argv: list[str], capsys, *fragments: str) -> str:
    """:func:`bad_input_lines`, and the first line. A test about a single error asserts that
    there is one line with :func:`bad_input_lines` itself."""
    return bad_input_lines(argv, capsys, *fragments)[0]


def run_error(path: Path, capsys, *extra: str, motion: bool = True) -> str:
    """The one error line of ``armbound run path -o path.parent/out`` on a bad gains file
    (:func:`bad_input_lines`), which names the file."""
    argv = run_argv(path, out=path.parent / "out", motion=motion, extra=extra)
    lines = bad_input_lines(argv, capsys, str(path))
    assert len(lines) == 1, lines
    return lines[0]


def one_error_line(capsys) -> str:
    """The one ``armbound: error:`` line on stderr so far, with no traceback (other lines, such
    as warnings, may come with it)."""
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("armbound: error:")]
    assert len(errors) == 1 and "Traceback" not in "\n".join(err), err
    return errors[0]


@pytest.fixture(scope="session")
def run_folder(tmp_path_factory) -> Path:
    """A 2 s run of the paper's Section IV-B scenario, with its motion.html and no figures: the
    folder the viewer's tests and the damaged-folder tests read (copy it to change it)."""
    out = tmp_path_factory.mktemp("viewer") / "run"
    assert run_cli(PAPER["B"], duration=2, out=out, motion=True) == 0
    return out


def fd_jacobian(f, t: float, y):
    """Central differences of a vector field ``f(t, y)`` in y (step 1e-6 max(1, |y_c|)) and in t
    (step 1e-6 s): the oracle the engines' Jacobians are checked against."""
    J = np.empty((y.size, y.size))
    for c in range(y.size):
        e = 1e-6 * max(1.0, abs(y[c]))
        yp, ym = y.copy(), y.copy()
        yp[c] += e
        ym[c] -= e
        J[:, c] = (f(t, yp) - f(t, ym)) / (2 * e)
    e = 1e-6
    return J, (f(t + e, y) - f(t - e, y)) / (2 * e)


@pytest.fixture
def disk_full_once(monkeypatch) -> list:
    """``results.write_run`` fails once with ENOSPC (the disk filled during the run), then
    writes; the folders it was called with, in order."""
    from armbound.io import results

    real = results.write_run
    calls: list = []

    def flaky(folder, *a, **k):
        calls.append(folder)
        if len(calls) == 1:
            raise OSError(28, "No space left on device")
        return real(folder, *a, **k)

    monkeypatch.setattr(results, "write_run", flaky)
    return calls


@pytest.fixture(autouse=True)
def _alone_when_marked(request, tmp_path_factory):
    """Under pytest-xdist, a test marked ``alone`` (a browser, a time limit, a signal sent at a
    set time) runs with no other test beside it; the others run side by side. A lock file shared
    by the workers, taken exclusively by an ``alone`` test and shared by the rest, behind a
    turnstile so that a waiting ``alone`` test is not starved by the others."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        yield
        return
    import fcntl

    folder = tmp_path_factory.getbasetemp().parent  # the workers' basetemps share it
    alone = request.node.get_closest_marker("alone") is not None
    with open(folder / "alone.turnstile", "a") as gate, open(folder / "alone.lock", "a") as lock:
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            if not alone:
                fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(gate, fcntl.LOCK_UN)


def pytest_configure(config) -> None:
    """Before a pytest-xdist run starts its workers, compile the kernels once
    (:mod:`warm_kernels`), two groups side by side; otherwise each worker would compile them
    again on meeting them, and a browser or timed test that met them first could run out of time.
    Skipped when the disk cache already holds this source's kernels (a marker file written
    beside them), in a worker, and in a run on one process. ``ARMBOUND_LOG_COMPILES=FILE``: each
    process appends the armbound kernels numba compiles to FILE (what the warm-up missed)."""
    log = os.environ.get("ARMBOUND_LOG_COMPILES")
    if log:
        _log_compiles(log)
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    _warm_kernels()


def _kernel_marker() -> Path | None:
    """The file that says the disk cache holds the kernels of this source and numba version:
    in ``NUMBA_CACHE_DIR`` if set, else in the kernels' ``__pycache__`` (None: not writable)."""
    import hashlib

    import numba

    import armbound.kernels as kernels

    where = Path(kernels.__file__).parent
    digest = hashlib.sha256(numba.__version__.encode())
    for p in sorted(where.glob("*.py")):  # numba's cache goes stale with a source's mtime, so does this
        digest.update(p.read_bytes() + str(p.stat().st_mtime_ns).encode())
    folder = Path(os.environ["NUMBA_CACHE_DIR"]) if os.environ.get("NUMBA_CACHE_DIR") else where / "__pycache__"
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return folder / f"armbound-warm-{digest.hexdigest()[:16]}" if os.access(folder, os.W_OK) else None


def _warm_kernels() -> None:
    import subprocess
    import sys
    import time

    from warm_kernels import GROUPS

    marker = _kernel_marker()
    if marker is not None and marker.exists():
        return
    start = time.perf_counter()
    script = Path(__file__).with_name("warm_kernels.py")
    procs = [
        subprocess.Popen([sys.executable, str(script), g], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        for g in GROUPS
    ]
    failed = []
    for g, p in zip(GROUPS, procs, strict=True):
        _, err = p.communicate(timeout=1800)
        if p.returncode != 0:
            failed.append(f"{g} (exit {p.returncode}: {err.decode(errors='replace').strip().splitlines()[-1:]})")
    took = time.perf_counter() - start
    text = f"kernels compiled before the workers started: {took:.0f} s"
    if failed:
        text += "; failed, left to the tests: " + ", ".join(failed)
    elif marker is not None:
        marker.write_text(text + "\n")
    _WARMED.append(text)


#: What the warm-up did, for the report's header.
_WARMED: list[str] = []


def pytest_report_header(config) -> list[str]:
    """The warm-up's line (how long the kernels took to compile), when it ran."""
    return list(_WARMED)


def _log_compiles(path: str) -> None:
    """Append ``pid module.function`` to ``path`` for each armbound kernel numba compiles."""
    from numba.core import event

    class _Log(event.Listener):
        def on_start(self, ev) -> None:
            d = ev.data.get("dispatcher")
            f = getattr(d, "py_func", None)
            module = getattr(f, "__module__", "") or ""
            if module.startswith("armbound."):
                with open(path, "a") as out:
                    out.write(f"{os.getpid()} {module}.{f.__qualname__} {os.environ.get('PYTEST_CURRENT_TEST', '')}\n")

        def on_end(self, ev) -> None:
            pass

    event.register("numba:compile", _Log())
