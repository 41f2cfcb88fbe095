"""Starting on a robot that does not ship: `armbound --version`, `robots`, `inspect` and `init`,
and loading example-robot-data robots by name (the right file, fixed-base arms flagged
otherwise, grippers and mimic joints locked)."""

from __future__ import annotations

import json
import re
from importlib.metadata import version

import numpy as np
import pytest
from conftest import ROOT, run_argv, run_cli

from armbound.cli import main
from armbound.sim.robots import describe, robot_urdf


def test_version(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"armbound {version('armbound')}"


def test_ur3_by_name_is_the_ur3():
    """example-robot-data 5.0.0's loader gives the UR5's file for "ur3": armbound loads the
    UR3's, whose <robot name> is ur3 and whose efforts differ from the UR5's."""
    from armbound.sim.plant import PinocchioPlant

    urdf, package = robot_urdf("ur3")
    assert urdf.name == "ur3_robot.urdf"
    assert '<robot name="ur3"' in urdf.read_text()
    ur3 = PinocchioPlant.from_urdf(urdf, package_dirs=[package])
    ur5 = PinocchioPlant.from_urdf(*robot_urdf("ur5")[:1], package_dirs=[robot_urdf("ur5")[1]])
    assert ur3.joint_names == ur5.joint_names
    assert not np.allclose(ur3.effort_limit, ur5.effort_limit)
    assert "ur5_robot.urdf" in describe("ur3").note


@pytest.mark.parametrize(
    "name, locked, n",
    [
        ("so101", ["gripper"], 5),  # flagged floating in example-robot-data; its URDF is fixed-base
        ("talos_arm", ["gripper_left_joint"], 6),  # its mimic joints follow the locked gripper
        ("tiago_no_hand", ["wheel_right_joint", "wheel_left_joint", "head_1_joint", "head_2_joint"], 8),
        ("kinova", [], 6),  # three continuous joints
        ("panda", ["panda_finger_joint1", "panda_finger_joint2"], 7),
    ],
)
def test_robots_that_load_by_name(name, locked, n):
    from armbound.sim.plant import PinocchioPlant

    info = describe(name)
    assert info.problem is None and info.lock == locked and len(info.controlled) == n
    plant = PinocchioPlant.from_urdf(info.urdf, locked_joints=info.lock, package_dirs=[info.package_dir])
    assert plant.n == n


@pytest.mark.parametrize("name, why", [("a1", "legged robot"), ("talos", "humanoid"), ("hector", "no revolute")])
def test_robots_that_cannot_be_driven_say_why(name, why):
    assert why in describe(name).problem
    with pytest.raises(ValueError, match=why):
        robot_urdf(name)


def test_robots_lists_what_to_lock(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    so101 = next(line for line in out.splitlines() if line.startswith("so101 "))
    assert re.search(r"so101\s+5\s+gripper", so101), so101
    assert "cannot be driven:" in out
    a1 = next(line for line in out.splitlines() if line.startswith("a1 "))
    assert "legged robot" in a1


def test_inspect_shows_joints_limits_masses_and_default_bounds(capsys):
    assert main(["inspect", "z1"]) == 0
    out = capsys.readouterr().out
    from armbound.sim.plant import PinocchioPlant

    info = describe("z1")
    plant = PinocchioPlant.from_urdf(info.urdf, locked_joints=info.lock, package_dirs=[info.package_dir])
    for i, name in enumerate(plant.joint_names):
        row = next(line for line in out.splitlines() if line.startswith(name + " ") and "revolute" in line)
        fields = row.split()
        assert float(fields[2]) == pytest.approx(plant.lower[i], rel=1e-3)
        assert float(fields[3]) == pytest.approx(plant.upper[i], rel=1e-3)
        assert float(fields[5]) == pytest.approx(plant.effort_limit[i], rel=1e-3)
        jid = plant.model.getJointId(name)
        assert float(fields[6]) == pytest.approx(plant.model.inertias[jid].mass, rel=1e-3)
    assert "locked by default: jointGripper" in out
    # the bounds of the default file equal the efforts
    bounds = [line.split() for line in out.split("gives:")[1].splitlines()[2:] if line.strip()]
    for i, row in enumerate(bounds):
        assert float(row[-1]) == pytest.approx(plant.effort_limit[i], rel=1e-3)
        assert float(row[-2]) == pytest.approx(-plant.effort_limit[i], rel=1e-3)


@pytest.mark.parametrize(
    "robot, controller",
    [
        ("so101", "state_feedback"),
        ("kinova", "state_feedback"),
        ("talos_arm", "output_feedback"),
        ("ur3", "model_based"),
        ("z1", "computed_torque"),
        ("xarm7", "pd_gravity"),
    ],
)
def test_init_then_run(tmp_path, capsys, robot, controller):
    """init writes a file that runs as is on robots that do not ship: inside the limits, with
    the bounds from the efforts, and the run stays inside them."""
    gains = tmp_path / f"{robot}.toml"
    assert main(["init", robot, "-o", str(gains), "--controller", controller]) == 0
    text = gains.read_text()
    assert text.startswith("# Gains file for") and f'kind = "{controller}"' in text
    out = tmp_path / "run"
    assert run_cli(gains, duration=2, out=out) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"]
    for j in metrics["joints"]:
        assert j["bound_lower"] <= j["torque_min"] and j["torque_max"] <= j["bound_upper"]
        if j["effort_limit"]:
            assert j["bound_upper"] == pytest.approx(j["effort_limit"], rel=1e-9)
        assert j["max_abs_z1"] < 0.1


def test_init_never_replaces_a_file_and_writes_urdf_paths_relative(tmp_path, capsys):
    gains = tmp_path / "g.toml"
    gains.write_text("keep me")
    assert main(["init", "z1", "-o", str(gains)]) == 2
    assert "already exists" in capsys.readouterr().err and gains.read_text() == "keep me"
    urdf = ROOT / "urdf" / "double_pendulum.urdf"
    out = tmp_path / "sub" / "pendulum.toml"
    out.parent.mkdir()
    assert main(["init", str(urdf), "-o", str(out)]) == 0
    line = next(ln for ln in out.read_text().splitlines() if ln.startswith("urdf = "))
    assert (out.parent / line.split('"')[1]).resolve() == urdf.resolve()
    assert main(run_argv(out, duration=0.5, out=tmp_path / "r")) == 0


def test_init_of_an_arm_too_weak_for_the_bound_is_one_error_per_joint(tmp_path, capsys):
    """hextilt's arm has 1 N m efforts: the bound 1 + K1 + mu cannot fit, and init says so."""
    assert main(["init", "hextilt", "-o", str(tmp_path / "h.toml")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err and all(
        line.startswith("armbound: error: hextilt: no gains file runs on it") or line.startswith("armbound: error: ")
        for line in err
    )
    assert "leaves no budget" in "\n".join(err)
    assert not (tmp_path / "h.toml").exists()


def test_init_leaves_the_network_room_where_the_effort_allows(tmp_path, capsys):
    """The TALOS arm: the gain rule's K1 leaves joints 2 and 4 (arm_left_2_joint, 16.5 N m of
    a 22.3 N m effort, against an f_d up to 13.3 N m; arm_left_4_joint) a budget too small for
    f_d along init's reference, so that they could not learn it. init lowers each K1 until f_d
    fills 80 % of its budget; the default design's feedback inside the network's term then holds
    the arm against gravity with that budget (K0 + K1 + mu^+ >= max |G|), and neither the budget
    check nor the hold rule has anything to say."""
    from armbound.io.starter import starter_file
    from armbound.sim.rates import BUDGET_FILL, along_reference, check_budgets, check_rates, desired_term

    out = tmp_path / "talos.toml"
    text, setup = starter_file("talos_arm", out=out)
    g, plant, ref = setup.controller.gains, setup.plant, setup.controller.reference
    f_d = desired_term(plant, ref, setup.simulation.duration)
    grav = along_reference(plant, ref, setup.simulation.duration).g_max
    peak = np.abs(f_d).max(axis=0)
    names = plant.joint_names
    for j in ("arm_left_2_joint", "arm_left_4_joint"):
        i = names.index(j)
        assert f"{j} network budget" in text
        assert peak[i] / g.mu_plus[i] == pytest.approx(BUDGET_FILL, rel=1e-3)  # to the file's 4 digits
        assert g.K0[i] + g.K1[i] + g.mu_plus[i] >= grav[i]
    j2 = names.index("arm_left_2_joint")
    assert g.K0[j2] + g.K1[j2] < grav[j2]  # K1 alone no longer holds it: the network's term does
    assert check_budgets(setup) == [] and check_rates(setup) == []
    assert main(["init", "talos_arm", "-o", str(tmp_path / "cli.toml")]) == 0
    assert capsys.readouterr().err.strip() == ""
