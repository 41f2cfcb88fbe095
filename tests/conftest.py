"""Shared fixtures and helpers: the bundled paper scenarios, the Hypothesis profiles, and the
bad-input harness (:func:`bad_input`)."""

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
    """A bundled gains file's text with its URDF path made absolute, so that a copy runs from
    any folder."""
    return path.read_text().replace('urdf = "../urdf/rrp.urdf"', f'urdf = "{(URDF / "rrp.urdf").as_posix()}"')


def falling_slider(tmp_path: Path, duration: float = 5.0, extra: str = "", name: str = "falls.toml") -> Path:
    """IV-A with budgets too small to hold the slider (m3 g cos q2 = 2.4 N against 1.6 N): it
    falls through its lower limit, -1 m. ``extra``: lines appended to [simulation]."""
    text = example_text(PAPER["A"])
    text = text.replace("K1 = [10.0, 10.0, 10.0]", "K1 = [0.5, 0.5, 0.5]")
    text = text.replace("mu_plus = [1.0, 2.0, 2.0]", "mu_plus = [0.1, 0.1, 0.1]")
    text = text.replace("mu_minus = [-2.0, -1.0, -2.0]", "mu_minus = [-0.1, -0.1, -0.1]")
    text = text.replace("duration = 20.0", f"duration = {duration!r}" + extra)
    p = tmp_path / name
    p.write_text(text)
    return p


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
