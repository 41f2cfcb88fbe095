"""Standard robots by name (example-robot-data), locked joints, and bounds from effort limits."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import bad_input_lines, gains_file, run_argv, run_cli, run_error

from armbound.io.build import load
from armbound.sim.simulation import simulate

UR5 = """
name = "ur5_model_based"
[robot]
name = "ur5"
[initial]
q = [0.1, -1.4, 1.4, -1.5, -1.5, 0.1]
[reference]
kind = "sinusoid"
amplitude = [0.4, 0.3, 0.3, 0.3, 0.3, 0.3]
omega = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
offset = [0.0, -1.5, 1.5, -1.5, -1.5, 0.0]
[controller]
kind = "model_based"
K = [20.0, 20.0, 20.0, 20.0, 20.0, 20.0]
K1 = [10.0, 10.0, 10.0, 5.0, 5.0, 5.0]
[simulation]
duration = 2.0
"""

PANDA = """
[robot]
name = "panda"
locked_joints = ["panda_finger_joint1", "panda_finger_joint2"]
[initial]
q = [0.0, -0.5, 0.0, -2.0, 0.0, 1.6, 0.8]
[reference]
kind = "sinusoid"
amplitude = [0.3, 0.2, 0.3, 0.3, 0.3, 0.3, 0.3]
omega = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
offset = [0.0, -0.4, 0.0, -2.0, 0.0, 1.6, 0.8]
[controller]
kind = "model_based"
K = [20.0, 20.0, 20.0, 20.0, 20.0, 20.0, 20.0]
K1 = [10.0, 10.0, 10.0, 10.0, 5.0, 5.0, 5.0]
[simulation]
duration = 1.0
"""


def test_ur5_identity_and_bounds_from_efforts(tmp_path):
    """UR5 by name: its six named joints, and mu^+- = +-(effort - 1 - k1), so that the guaranteed
    bounds equal the URDF efforts (150 N m x 3, 28 N m x 3)."""
    setup = load(gains_file(tmp_path, UR5))
    p = setup.plant
    assert p.joint_names == [
        "shoulder_pan_joint",
        "shoulder_lift_joint",
        "elbow_joint",
        "wrist_1_joint",
        "wrist_2_joint",
        "wrist_3_joint",
    ]
    assert p.joint_units == ["rad"] * 6
    effort = np.array([150.0, 150.0, 150.0, 28.0, 28.0, 28.0])
    np.testing.assert_array_equal(p.effort_limit, effort)
    np.testing.assert_allclose(setup.controller.gains.mu_plus, effort - 1 - np.array([10, 10, 10, 5, 5, 5]))
    np.testing.assert_allclose(setup.controller.torque_upper, effort, rtol=1e-15)
    np.testing.assert_allclose(setup.controller.torque_lower, -effort, rtol=1e-15)


def test_ur5_model_based_tracks_within_efforts(tmp_path):
    setup = load(gains_file(tmp_path, UR5))
    res = simulate(setup)
    tr = res.trajectory
    assert res.complete
    assert np.abs(tr.z1[-1]).max() < 1e-3 < np.abs(tr.z1[0]).max()
    assert np.all(np.abs(tr.mu) <= setup.plant.effort_limit)


def test_panda_with_locked_fingers(tmp_path):
    """The fingers locked by name leave the seven arm joints, with the Panda's efforts."""
    setup = load(gains_file(tmp_path, PANDA))
    p = setup.plant
    assert p.joint_names == [f"panda_joint{i}" for i in range(1, 8)]
    np.testing.assert_array_equal(p.effort_limit, [87.0] * 4 + [12.0] * 3)
    res = simulate(setup)
    assert res.complete and np.all(np.abs(res.trajectory.mu) <= p.effort_limit)


@pytest.mark.parametrize(
    "old,new,fragments",
    [
        ('name = "ur5"', 'name = "ur42"', ["robot.name = 'ur42'", "did you mean", "'ur5'"]),
        ('name = "ur5"', 'name = "solo12"', ["robot.name = 'solo12'", "floating base"]),
        (
            'name = "ur5"',
            'name = "ur5"\nlocked_joints = ["gripper"]',
            ["robot.locked_joints[0] = 'gripper'", "no such joint", "elbow_joint"],
        ),
        ('name = "ur5"', 'name = "ur5"\nurdf = "x.urdf"', ["robot", "exactly one"]),
        (
            "K1 = [10.0, 10.0, 10.0, 5.0, 5.0, 5.0]",
            "K1 = [10.0, 10.0, 10.0, 5.0, 5.0, 30.0]",
            ["controller.K1[5] = 30.0", "wrist_3_joint", "effort limit 28"],
        ),
    ],
)
def test_bad_robot_input(tmp_path, capsys, old, new, fragments):
    line = run_error(gains_file(tmp_path, UR5, (old, new)), capsys)
    for frag in fragments:
        assert frag in line, line


def test_urdf_without_effort_needs_explicit_budgets(tmp_path, capsys):
    """example-robot-data's double pendulum has no effort limits: the budgets must be given."""
    text = UR5.replace('name = "ur5"', 'name = "double_pendulum"')
    for key, vec in (
        ("q", "[0.1, 0.2]"),
        ("amplitude", "[0.3, 0.3]"),
        ("omega", "[1.0, 1.0]"),
        ("offset", "[0.0, 0.0]"),
        ("K", "[10.0, 10.0]"),
        ("K1", "[2.0, 2.0]"),
    ):
        lines = text.splitlines()
        text = "\n".join(f"{key} = {vec}" if ln.startswith(f"{key} = ") else ln for ln in lines)
    path = gains_file(tmp_path, text)
    err = bad_input_lines(run_argv(path, out=tmp_path / "out", motion=True), capsys)
    assert len(err) == 2, err  # one line per joint
    for line, joint in zip(err, ("joint1", "joint2")):
        assert "controller.mu_plus" in line and "no effort limit" in line and repr(joint) in line, line


def test_metrics_report_torque_against_effort(tmp_path, capsys):
    out = tmp_path / "run"
    assert run_cli(gains_file(tmp_path, UR5), duration=0.2, out=out, motion=True) == 0
    m = json.loads((out / "metrics.json").read_text())
    j = m["joints"][1]
    assert j["effort_limit"] == 150.0 and j["bound_upper"] == 150.0
    assert j["peak_over_effort"] == pytest.approx(j["peak_abs_torque"] / 150.0)
