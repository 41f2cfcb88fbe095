"""Shared fixtures: the bundled paper scenarios."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

# Property tests: the same examples on every run (derandomized), no deadline (the first call of a
# compiled kernel compiles it), and MAX_EXAMPLES in test_properties.py per test.
settings.register_profile("armbound", derandomize=True, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("armbound")

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
URDF = ROOT / "urdf"
PAPER = {
    "A": EXAMPLES / "paper_model_based.toml",
    "B": EXAMPLES / "paper_state_feedback.toml",
    "C": EXAMPLES / "paper_output_feedback.toml",
}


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
    """``setup`` with ``simulation.engine`` set (``"implicit"``, ``"fast"`` or ``"scipy"``)."""
    setup.simulation = setup.simulation.model_copy(update={"engine": engine})
    return setup
