"""URDF checks before a run: unsupported joints, bad inertias and missing meshes are one-line
errors (exit 2); missing effort or velocity limits and massless links are warnings."""

from __future__ import annotations

from pathlib import Path

import pytest

from armbound.cli import main
from armbound.urdf_checks import check_urdf

from conftest import ROOT

DATA = Path(__file__).parent / "data" / "urdf"

ONE_JOINT = """
[robot]
urdf = "{urdf}"
[initial]
q = {q}
[reference]
kind = "sinusoid"
amplitude = {v}
omega = {v}
[controller]
kind = "model_based"
K = {v}
K1 = {v}
mu_plus = {v}
mu_minus = {m}
[simulation]
duration = 0.05
"""


def gains(tmp_path: Path, urdf: Path, n: int = 1, budgets: bool = True) -> Path:
    text = ONE_JOINT.format(urdf=urdf, q=[0.0] * n, v=[1.0] * n, m=[-1.0] * n)
    if not budgets:
        text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("mu_"))
    p = tmp_path / "g.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("name,fragment", [
    ("floating_base.urdf", "floating base"),
    ("continuous_joint.urdf", "continuous joint"),
    ("mimic_joint.urdf", "mimics 'j1'"),
    ("negative_mass.urdf", "mass -1.0"),
    ("non_psd_inertia.urdf", "not positive semi-definite"),
    ("no_joints.urdf", "no revolute or prismatic joint"),
    ("no_inertias.urdf", "inertia matrix is singular"),
    ("missing_mesh.urdf", "link 'a': mesh 'meshes/nothere.stl' not found"),
])
def test_unsupported_or_invalid_urdf(tmp_path, capsys, name, fragment):
    path = gains(tmp_path, DATA / name, n=2 if name == "no_inertias.urdf" else 1)
    assert main(["run", str(path), "--no-progress", "--no-figures", "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "robot.urdf" in err[0] and name in err[0], err
    assert fragment in err[0], err


@pytest.mark.parametrize("name,n,fragment", [
    ("massless_link.urdf", 2, "link 'a' is moved by a joint but has neither mass nor inertia"),
])
def test_warnings_do_not_stop_the_run(tmp_path, capsys, name, n, fragment):
    path = gains(tmp_path, DATA / name, n=n)
    assert main(["run", str(path), "--no-progress", "--no-figures", "-o", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert f"armbound: warning: {DATA / name}: {fragment}" in err


def test_missing_effort_warns_and_blocks_derived_budgets(tmp_path, capsys):
    path = gains(tmp_path, DATA / "no_effort.urdf", budgets=False)
    assert main(["run", str(path), "--no-progress", "--no-figures", "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "joint 'j1' has no effort limit" in err
    assert "controller.mu_plus: is needed: joint 'j1' has no effort limit in the URDF" in err


def test_bundled_and_standard_robots_pass_cleanly():
    """The bundled URDFs have no errors and no warnings (the RRP arm's degenerate but positive
    semi-definite inertias are allowed)."""
    for urdf in (ROOT / "urdf").glob("*.urdf"):
        assert check_urdf(urdf) == ([], []), urdf
