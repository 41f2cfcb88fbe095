"""Cartesian paths a new user can write: `armbound inspect ROBOT --frames` (every frame's pose,
against Pinocchio's forward kinematics by hand), `armbound init ROBOT --cartesian` (a closed path
that the IK reaches and a run follows, on arms that do not ship), and the IK's posture term
(a position-only cycle on a 6-joint arm closes; the solution meets the first-order condition of
the nearest configuration to the posture)."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest
from conftest import run_argv, run_cli

from armbound.cli import main
from armbound.io.build import load
from armbound.sim import ik
from armbound.sim.robots import robot_urdf

UR5_Q = [0.3, 1.2, -0.4, -1.0, 0.5, 0.2]  # [rad]


def _frame_rows(text: str) -> dict[str, list[float]]:
    rows = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 8:
            try:
                rows[parts[0]] = [float(x) for x in parts[2:8]]
            except ValueError:
                continue
    return rows


def test_inspect_frames_prints_each_frames_pose_at_q(capsys):
    """tool0's and wrist_3_link's world positions [m] and roll-pitch-yaw [rad] at --q, as
    Pinocchio gives them on the URDF loaded by hand (printed to 4 decimals: within 6e-5), and
    tool0 named as the end effector."""
    assert main(["inspect", "ur5", "--frames", "--q", *map(str, UR5_Q)]) == 0
    out = capsys.readouterr().out
    rows = _frame_rows(out)
    urdf, _ = robot_urdf("ur5")
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.array(UR5_Q))
    for name in ("tool0", "wrist_3_link", "forearm_link"):
        m = data.oMf[model.getFrameId(name)]
        want = [*m.translation, *pin.rpy.matrixToRpy(m.rotation)]
        assert rows[name] == pytest.approx(want, abs=6e-5), name
    tool = next(ln for ln in out.splitlines() if ln.startswith("tool0"))
    assert "tool0" in out.splitlines()[-1] and "<- end effector" in tool


def test_inspect_frames_defaults_to_inits_reference_start_and_names_the_tool_frame(capsys):
    """Without --q the pose is the start of init's reference (its offset), and the end effector
    is the frame carried farthest from the last joint: panda_hand_tcp on the Panda."""
    from armbound.io.starter import _reference, load_plant, resolve_target

    assert main(["inspect", "panda", "--frames"]) == 0
    out = capsys.readouterr().out
    plant = load_plant(resolve_target("panda"))
    offset = _reference(plant)[0]
    pin.framesForwardKinematics(plant.model, plant.data, offset)
    tcp = plant.data.oMf[plant.model.getFrameId("panda_hand_tcp")].translation
    assert _frame_rows(out)["panda_hand_tcp"][:3] == pytest.approx(list(tcp), abs=6e-5)
    assert "panda_hand_tcp" in out.splitlines()[-1]


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["inspect", "ur5", "--frames", "--q", "0", "0"], "--q: has 2 values, ur5 has 6 joints"),
        (["inspect", "ur5", "--q", *map(str, UR5_Q)], "--q: gives the pose of --frames"),
        (["inspect", "ur5", "--frames", "--q", "9", "0", "0", "0", "0", "0"], "outside its limits"),
    ],
)
def test_inspect_frames_bad_q_is_one_line(capsys, argv, fragment):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err


@pytest.mark.parametrize("robot", ["ur5", "kinova", "so101"])
def test_init_cartesian_writes_a_closed_path_a_run_follows(tmp_path, capsys, robot):
    """On a 6-joint arm (position only: 3 joints free), on an arm with continuous joints and on
    a 5-joint one, none of them shipped: a closed path of the end effector that the joint
    reference puts the frame on (within 1 mm between the IK's samples), that returns to its
    start (the posture term), and that a 3 s run follows within its bounds."""
    gains = tmp_path / f"{robot}.toml"
    assert main(["init", robot, "--cartesian", "-o", str(gains)]) == 0
    text = gains.read_text()
    assert 'kind = "cartesian"' in text and "repeat = true" in text and "posture = " in text
    setup = load(gains, meshes_required=False)
    ref, plant = setup.controller.reference, setup.plant
    fid = plant.model.getFrameId(ref.frame)
    t = np.linspace(0.0, ref.period(), 401)
    q = np.array([ref(tk).q for tk in t])
    err = np.linalg.norm(ik.frame_positions(plant, fid, q) - ref.ee_position(t), axis=1)
    assert err.max() < 1e-3, err.max()
    corners = ref.ee_position(np.array([0.0, 2.0, 4.0, 6.0]))
    sides = np.linalg.norm(np.diff(np.vstack([corners, corners[:1]]), axis=0), axis=1)
    assert np.all(sides > 5e-3), sides  # four real sides, not a back-and-forth
    out = tmp_path / "run"
    argv = run_argv(gains, duration=3, out=out)
    assert main(argv) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and m["within_bounds"]
    assert m["ee_position_error"]["frame"] == ref.frame and m["ee_position_error"]["max"] < 0.05
    printed = capsys.readouterr().out
    assert f"end effector {ref.frame}: position error RMS" in printed


def test_init_cartesian_refuses_a_frame_one_joint_moves(tmp_path, capsys):
    """The double pendulum's last frame sits on its last joint's axis: only joint1 moves it, so
    no closed path has two sides, and init says so in one line (no file written)."""
    out = tmp_path / "d.toml"
    assert main(["init", "double_pendulum", "--cartesian", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "only joint1 moves frame" in err[0]
    assert not out.exists()


UR5_CYCLE = """
name = "ur5_square"
[robot]
name = "ur5"
[initial]
q = [0.05, 1.621, 0.04389, -1.102, 0.05, 0.05]
[reference]
kind = "cartesian"
frame = "tool0"
positions = [[-0.11, 0.19, -0.8], [-0.2, 0.19, -0.8], [-0.2, 0.28, -0.75], [-0.11, 0.19, -0.8]]
durations = [1.5, 1.5, 1.5]
repeat = true
{posture}
[controller]
kind = "state_feedback"
[network]
[simulation]
duration = 9.0
"""


def _ur5_samples():
    """The IK's samples of the UR5 cycle above: (plant, frame id, positions (N, 3))."""
    setup = load(_write_cycle(), meshes_required=False)
    ref = setup.controller.reference
    return setup.plant, setup.plant.model.getFrameId("tool0"), ref._pose_positions


_CYCLE_DIR: list = []


def _write_cycle(posture: str = ""):
    import tempfile
    from pathlib import Path

    if not _CYCLE_DIR:
        _CYCLE_DIR.append(Path(tempfile.mkdtemp()))
    path = _CYCLE_DIR[0] / f"cycle{len(posture)}.toml"
    path.write_text(UR5_CYCLE.format(posture=posture))
    return path


def test_a_position_only_cycle_on_a_six_joint_arm_closes():
    """The cycle that ended 0.0175 rad away from its start without the posture term: walked
    sample by sample from initial.q, the IK without a posture drifts in the three free joints
    (its end more than 1e-3 rad from its start), and with the posture (initial.q) it ends where
    it started, to 1e-6 rad; the gains file loads."""
    plant, fid, samples = _ur5_samples()
    q0 = np.array([0.05, 1.621, 0.04389, -1.102, 0.05, 0.05])
    ends = {}
    for posture in (None, q0):
        q = q0
        path = []
        for p in samples:
            q, err = ik.solve(plant, fid, p, None, q, posture)
            assert err <= ik.TOLERANCE
            path.append(q)
        ends["none" if posture is None else "posture"] = float(np.abs(path[-1] - path[0]).max())
    assert ends["none"] > 1e-3 and ends["posture"] < 1e-6, ends


def test_the_ik_solution_is_the_poses_configuration_nearest_the_posture():
    """At the solution the pull towards the posture has no component left in the Jacobian's
    null space ((I - J^+ J)(q_p - q) = 0 to 1e-7, the first-order condition of
    min |q - q_p|^2 with the position met), the position is met to the tolerance, and from two
    starting guesses, the posture and that solution moved 0.05 rad in every joint, the IK ends on
    the same configuration (to 1e-6 rad): it depends on the position, not on where the
    iteration came from (from guesses far apart it
    may end on another branch of the arm, elbow up or down: the minimum is local)."""
    plant, fid, samples = _ur5_samples()
    posture = np.array([0.0, 1.571, -0.006112, -1.152, 0.0, 0.0])
    target = samples[len(samples) // 2]
    sols: list[np.ndarray] = []
    for k in range(2):
        start = posture if k == 0 else sols[0] + np.array([0.05, -0.05, 0.05, 0.05, -0.05, 0.05])
        q, err = ik.solve(plant, fid, target, None, start, posture)
        assert err < ik.TOLERANCE
        J = pin.computeFrameJacobian(plant.model, plant.data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        free = np.eye(6) - np.linalg.pinv(J) @ J
        assert np.linalg.norm(free @ (posture - q)) < 1e-7
        sols.append(q)
    assert np.abs(sols[0] - sols[1]).max() < 1e-6


def test_the_posture_key_is_checked_against_the_limits_and_the_joints(capsys):
    """reference.posture: one error line naming the key and the value, outside a limit or of
    the wrong length."""
    bad = _write_cycle("posture = [0.0, 1.571, -0.006112, -1.152, 0.0, 99.0]")
    assert run_cli(bad) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "reference.posture[5] = 99.0" in err[0] and "wrist_3_joint" in err[0]
    short = _write_cycle("posture = [0.0, 1.571]   # two")
    assert run_cli(short) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "reference.posture" in err[0] and "the robot has 6 joints" in err[0]


def test_a_cartesian_path_on_an_arm_with_continuous_joints_warns_nothing(tmp_path):
    """kinova has three continuous joints (no limits): a Cartesian file without [initial] seeds
    the IK at the middle of the limits, 0 for those joints, with no RuntimeWarning (the suite
    runs with warnings as errors), and the frame follows the path (down from the top of its
    reach, where the arm stands straight, and back)."""
    import warnings

    from armbound.io.starter import end_effector, load_plant, resolve_target

    plant = load_plant(resolve_target("kinova"))
    assert plant.continuous.sum() == 3
    frame = end_effector(plant)
    bounded = np.isfinite(plant.lower) & np.isfinite(plant.upper)
    seed = np.where(bounded, 0.5 * (np.where(bounded, plant.lower, 0) + np.where(bounded, plant.upper, 0)), 0.0)
    p = ik.frame_positions(plant, plant.model.getFrameId(frame), seed[None, :])[0]
    path = [[float(x) for x in c] for c in (p, p + [0.0, 0.0, -0.08], p + [0.02, 0.02, -0.08], p)]
    f = tmp_path / "k.toml"
    f.write_text(
        f'[robot]\nname = "kinova"\n[reference]\nkind = "cartesian"\nframe = "{frame}"\n'
        f"positions = {path}\ndurations = [3.0, 3.0, 3.0]\nrepeat = true\n"
        '[controller]\nkind = "state_feedback"\n[network]\n[simulation]\nduration = 3.0\n'
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        setup = load(f, meshes_required=False)
    ref = setup.controller.reference
    t = np.linspace(0.0, 9.0, 451)
    q = np.array([ref(tk).q for tk in t])
    err = np.linalg.norm(
        ik.frame_positions(setup.plant, setup.plant.model.getFrameId(frame), q) - ref.ee_position(t), axis=1
    )
    assert err.max() < 1e-3
