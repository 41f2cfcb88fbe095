"""URDF checks before a run: unsupported joints, bad inertias and missing meshes are one-line
errors (exit 2); missing effort or velocity limits and massless links are warnings."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import ROOT, bad_input_lines, run_argv, run_cli

from armbound.sim.urdf_checks import check_urdf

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


@pytest.mark.parametrize(
    "name,fragment",
    [
        ("floating_base.urdf", "floating base"),
        ("planar_joint.urdf", "planar joint"),
        ("mimic_joint.urdf", "mimics 'j1'"),
        ("negative_mass.urdf", "mass -1.0"),
        ("non_psd_inertia.urdf", "not positive semi-definite"),
        ("no_joints.urdf", "no revolute, prismatic or continuous joint"),
        ("no_inertias.urdf", "inertia matrix is singular"),
        ("missing_mesh.urdf", "link 'a': mesh 'meshes/nothere.stl' not found"),
    ],
)
def test_unsupported_or_invalid_urdf(tmp_path, capsys, name, fragment):
    path = gains(tmp_path, DATA / name, n=2 if name == "no_inertias.urdf" else 1)
    lines = bad_input_lines(
        run_argv(path, out=tmp_path / "out", motion=True),
        capsys,
        str(path),
        "robot.urdf",
        name,
        fragment,
    )
    assert len(lines) == 1, lines


@pytest.mark.parametrize(
    "name,n,fragment",
    [
        ("massless_link.urdf", 2, "link 'a' is moved by a joint but has neither mass nor inertia"),
    ],
)
def test_warnings_do_not_stop_the_run(tmp_path, capsys, name, n, fragment):
    path = gains(tmp_path, DATA / name, n=n)
    assert run_cli(path, out=tmp_path / "out", motion=True) == 0
    err = capsys.readouterr().err
    assert f"armbound: warning: {DATA / name}: {fragment}" in err


def test_missing_effort_warns_and_blocks_derived_budgets(tmp_path, capsys):
    path = gains(tmp_path, DATA / "no_effort.urdf", budgets=False)
    assert run_cli(path, out=tmp_path / "out", motion=True) == 2
    err = capsys.readouterr().err
    assert "joint 'j1' has no effort limit" in err
    assert "controller.mu_plus: is needed: joint 'j1' has no effort limit in the URDF" in err


def test_bundled_urdfs_pass_cleanly():
    """The bundled URDFs (urdf/) have no errors and no warnings (the RRP arm's degenerate but
    positive semi-definite inertias are allowed)."""
    urdfs = sorted((ROOT / "urdf").glob("*.urdf"))
    assert urdfs
    for urdf in urdfs:
        assert check_urdf(urdf) == ([], []), urdf


@pytest.mark.parametrize("name", ["ur5", "panda", "z1", "ur10", "xarm7", "kinova", "so101"])
def test_standard_robots_pass_cleanly(name):
    """The standard robots armbound drives by name (example-robot-data), with their package folder
    for the meshes and the joints armbound locks: no errors and no warnings (each has every
    limit)."""
    from armbound.sim.robots import describe

    info = describe(name)
    assert info.problem is None, info.problem
    assert check_urdf(info.urdf, [info.package_dir], tuple(info.lock)) == ([], []), info.urdf


def test_a_mimic_joint_whose_leader_is_locked_passes_and_is_locked_with_it(tmp_path, capsys):
    """Locking finger_1 locks finger_2, which mimics it; without the lock the mimic joint is an
    error. The antenna, fixed to the base, has an inertia that is not positive semi-definite
    (principal moments -3.5e-8 .. 9e-8 kg m^2): it never moves, so it is not checked."""
    from armbound.sim.plant import PinocchioPlant

    urdf = DATA / "mimic_locked.urdf"
    errors, _ = check_urdf(urdf)
    assert any("'finger_2' mimics 'finger_1'" in e for e in errors) and not any("antenna" in e for e in errors)
    assert check_urdf(urdf, locked=("finger_1",)) == ([], [])
    plant = PinocchioPlant.from_urdf(urdf, locked_joints=["finger_1"])
    assert plant.joint_names == ["j1"] and plant.locked_joints == ["finger_1", "finger_2"]


def test_a_continuous_joint_is_one_angle_without_limits(tmp_path, capsys):
    """A continuous joint is driven as one angle [rad] with no position limit, with the dynamics
    of Pinocchio's own (cos, sin) model of it."""
    import numpy as np
    import pinocchio as pin

    from armbound.sim.plant import PinocchioPlant

    urdf = DATA / "continuous_joint.urdf"
    plant = PinocchioPlant.from_urdf(urdf)
    assert plant.n == 1 and plant.model.nq == 1 and plant.continuous.tolist() == [True]
    assert plant.lower[0] == -np.inf and plant.upper[0] == np.inf
    native = pin.buildModelFromUrdf(str(urdf))
    assert native.nq == 2 and native.nv == 1
    data = native.createData()
    for theta, dtheta, tau in [(0.3, -1.2, 0.7), (7.1, 2.0, -3.0), (-40.0, 0.5, 0.0)]:
        qn = np.array([np.cos(theta), np.sin(theta)])
        expected = pin.aba(native, data, qn, np.array([dtheta]), np.array([tau]))
        got = plant.forward_dynamics(np.array([theta]), np.array([dtheta]), np.array([tau]))
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    # it runs (a warning for the missing effort), far beyond one turn
    path = gains(tmp_path, urdf)
    text = path.read_text().replace("q = [0.0]", "q = [12.6]")  # two turns and 0.03 rad from q_d(0) = 0
    path.write_text(text)
    assert run_cli(path, out=tmp_path / "out", motion=True) == 0
    assert "joint 'wheel' has no effort limit" in capsys.readouterr().err
    with np.load(tmp_path / "out" / "timeseries.npz") as d:
        q, q_d = d["q"], d["q_d"]
    # the error is the shortest angle: the start is taken two turns back, 0.034 rad off q_d
    assert abs((q[0, 0] - q_d[0, 0]) - (12.6 - 4 * np.pi)) < 1e-9
