"""Shared fixtures: the bundled paper scenarios."""

from __future__ import annotations

from pathlib import Path

import pytest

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
