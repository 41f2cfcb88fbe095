"""A gains file's [plant]: each key against Pinocchio computed by hand (a payload against RNEA on
a URDF with the payload written in, link masses against RNEA's linearity in them, friction and
actuator gain against their formulas, armature against CRBA), the implicit engine's Jacobian
with them against finite differences, the engines against each other, the nominal model that
the controllers keep, the errors and what metrics.json records."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
import tomllib
from conftest import EXAMPLES, PAPER, fd_jacobian
from oracles import jacobian_matrix

from armbound.errors import ConfigError, ConfigErrors
from armbound.io.build import build
from armbound.io.config import validate_scenario
from armbound.sim.implicit import RosenbrockNN
from armbound.sim.robots import robot_urdf
from armbound.sim.simulation import ClosedLoop, simulate


def _setup(tmp_path, example, plant: dict, **changes):
    """The example gains file with ``[plant]`` = ``plant`` (and top-level sections replaced),
    written to ``tmp_path`` so that errors name it."""
    raw = tomllib.loads(example.read_text())
    raw.update(changes)
    raw["plant"] = plant
    path = tmp_path / example.name
    raw.setdefault("robot", {})
    if "urdf" in raw["robot"]:
        raw["robot"]["urdf"] = str((example.parent / raw["robot"]["urdf"]).resolve())
    return build(validate_scenario(raw, path), path, meshes_required=False)


def _rnea(model: pin.Model, q, dq, ddq):
    return pin.rnea(model, model.createData(), q, dq, ddq)


UR5 = EXAMPLES / "ur5.toml"


def test_payload_equals_rnea_on_a_urdf_with_the_payload_written_in(tmp_path):
    """A payload of 1.2 kg with an inertia, off the flange: the simulated plant's inverse
    dynamics equals RNEA on the UR5's URDF with a link of that mass fixed to tool0, to 1e-10;
    the controller's model is the URDF's."""
    offset, inertia = [0.01, -0.02, 0.05], [0.004, 0.0002, -0.0001, 0.005, 0.0003, 0.006]
    s = _setup(tmp_path, UR5, {"payload": {"mass": 1.2, "frame": "tool0", "offset": offset, "inertia": inertia}})
    urdf, _ = robot_urdf("ur5")
    root = ET.parse(urdf).getroot()
    link = ET.SubElement(root, "link", name="payload_by_hand")
    inertial = ET.SubElement(link, "inertial")
    ET.SubElement(inertial, "origin", xyz=" ".join(map(str, offset)), rpy="0 0 0")
    ET.SubElement(inertial, "mass", value="1.2")
    ET.SubElement(inertial, "inertia", **dict(zip(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"), map(str, inertia))))
    joint = ET.SubElement(root, "joint", name="payload_fix", type="fixed")
    ET.SubElement(joint, "parent", link="tool0")
    ET.SubElement(joint, "child", link="payload_by_hand")
    by_hand = pin.buildModelFromXML(ET.tostring(root, encoding="unicode"))
    rng = np.random.default_rng(4)
    for _ in range(3):
        q, dq, ddq = rng.uniform(-2, 2, 6), rng.uniform(-1, 1, 6), rng.uniform(-3, 3, 6)
        np.testing.assert_allclose(s.plant.inverse_dynamics(q, dq, ddq), _rnea(by_hand, q, dq, ddq), atol=1e-10)
        nominal = _rnea(pin.buildModelFromUrdf(str(urdf)), q, dq, ddq)
        np.testing.assert_allclose(s.nominal.inverse_dynamics(q, dq, ddq), nominal, atol=1e-10)
        assert np.abs(s.plant.inverse_dynamics(q, dq, ddq) - nominal).max() > 0.1  # 1.2 kg moved it
    from armbound.studies.compare import variant

    mb = variant(s, "model_based")
    assert mb is not None and mb.controller.model is s.nominal  # compare's model-based: the URDF's
    assert s.plant.mismatch["payload"]["frame"] == "tool0"


def test_mass_and_inertia_scales_per_link_follow_rnea_linearity(tmp_path):
    """RNEA is linear in each link's inertial parameters: scaling the forearm's mass by 1.3 adds
    0.3 x RNEA of the forearm alone, and inertia_scale 2 on wrist_2_link adds RNEA of its
    rotational inertia alone (about its centre of mass); one number scales M and G."""
    s = _setup(tmp_path, UR5, {"mass_scale": {"forearm_link": 1.3}, "inertia_scale": {"wrist_2_link": 2.0}})
    nom = s.nominal.model
    fore, wrist = nom.getJointId("elbow_joint"), nom.getJointId("wrist_2_joint")
    only_fore, only_wrist = pin.Model(nom), pin.Model(nom)
    for j in range(1, nom.njoints):
        if j != fore:
            only_fore.inertias[j] = pin.Inertia.Zero()
        if j != wrist:
            only_wrist.inertias[j] = pin.Inertia.Zero()
    old = nom.inertias[wrist]
    only_wrist.inertias[wrist] = pin.Inertia(0.0, old.lever, old.inertia)
    only_wrist.gravity = pin.Motion.Zero()  # a massless body feels no gravity (RNEA would give 0 anyway)
    rng = np.random.default_rng(5)
    for _ in range(3):
        q, dq, ddq = rng.uniform(-2, 2, 6), rng.uniform(-1, 1, 6), rng.uniform(-3, 3, 6)
        expected = (
            s.nominal.inverse_dynamics(q, dq, ddq) + 0.3 * _rnea(only_fore, q, dq, ddq) + _rnea(only_wrist, q, dq, ddq)
        )
        np.testing.assert_allclose(s.plant.inverse_dynamics(q, dq, ddq), expected, atol=1e-10)
    uniform = _setup(tmp_path, UR5, {"mass_scale": 0.9})
    q = rng.uniform(-2, 2, 6)
    np.testing.assert_allclose(uniform.plant.mass_matrix(q), 0.9 * uniform.nominal.mass_matrix(q), rtol=1e-12)
    np.testing.assert_allclose(uniform.plant.gravity(q), 0.9 * uniform.nominal.gravity(q), rtol=1e-12, atol=1e-12)


def test_friction_damping_armature_and_actuator_gain_against_their_formulas(tmp_path):
    """q'' = M_a^-1 (s tau - (b + d) q' - c tanh(q' / v_s) - C q' - G) with M_a = M + diag(armature),
    every term from its own key."""
    b, c, d, a, s_ = [0.3, 0.1], [0.8, 0.5], 0.05, [0.02, 0.01], [0.9, 1.1]
    plant = {
        "friction": {"viscous": b, "coulomb": c, "smoothing": 0.02},
        "damping": d,
        "armature": a,
        "torque_scale": s_,
    }
    st = _setup(tmp_path, EXAMPLES / "double_pendulum.toml", plant)
    nom = st.nominal
    rng = np.random.default_rng(6)
    for _ in range(4):
        q, dq, tau = rng.uniform(-2, 2, 2), rng.uniform(-0.1, 0.1, 2), rng.uniform(-5, 5, 2)
        joint = np.array(s_) * tau - (np.array(b) + d) * dq - np.array(c) * np.tanh(dq / 0.02)
        M = nom.mass_matrix(q) + np.diag(a)
        expected = np.linalg.solve(M, joint - nom.coriolis_matrix(q, dq) @ dq - nom.gravity(q))
        np.testing.assert_allclose(st.plant.forward_dynamics(q, dq, tau), expected, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(st.plant.joint_torque(dq, tau), joint, rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(
            st.plant.inverse_dynamics(q, dq, expected), tau, rtol=1e-9, atol=1e-10
        )  # the inverse of forward_dynamics
    rec = st.plant.mismatch["per_joint"]
    assert rec["viscous"] == pytest.approx([0.35, 0.15]) and rec["coulomb"] == pytest.approx(c)
    assert rec["armature"] == pytest.approx(a) and rec["torque_scale"] == pytest.approx(s_)


def test_implicit_jacobian_includes_the_plants_terms(tmp_path):
    """RODAS4's Jacobian on IV-B with friction (Coulomb near its steep part), an actuator gain,
    armature and a payload equals central differences of the closed loop to 1e-6 of its
    largest entry."""
    plant = {
        "payload": {"mass": 0.4},
        "friction": {"viscous": [0.5, 0.2, 1.0], "coulomb": [1.0, 0.5, 2.0], "smoothing": 0.1},
        "armature": [0.05, 0.02, 0.1],
        "torque_scale": [0.9, 1.1, 0.95],
    }
    s = _setup(tmp_path, PAPER["B"], plant)
    loop = ClosedLoop(s.plant, s.controller)
    q0, dq0 = np.array([0.1, 0.5, 0.3]), np.array([0.05, -0.08, 0.02])  # |q'| ~ v_s: tanh's slope varies
    st = RosenbrockNN(s.plant, s.controller, q0, dq0)
    y = st.state()
    t = 0.7
    J, ft = jacobian_matrix(st, t)
    Jfd, _ = fd_jacobian(loop, t, y)
    scale = np.abs(Jfd).max()
    assert np.abs(J - Jfd).max() <= 1e-6 * scale, (np.abs(J - Jfd).max(), scale)
    # the friction's slope is there: without it the velocity block would differ by M^-1 diag(f')
    minv = np.linalg.inv(s.plant.mass_matrix(q0))
    slope = np.abs(minv * s.plant.joint_damping(dq0)[None, :]).max()
    assert slope > 1e3 * np.abs(J - Jfd).max()


@pytest.mark.parametrize("kind", ["state_feedback", "model_based"])
def test_every_engine_runs_the_same_plant(tmp_path, kind):
    """The double pendulum with every [plant] key, 1.5 s at rtol 1e-10: scipy's RK45, the
    compiled Dormand-Prince and RODAS4 end within 1e-6 rad of each other, and away from the
    nominal plant's run."""
    plant = {
        "payload": {"mass": 0.5, "offset": [0.0, 0.0, -0.5]},
        "mass_scale": {"link_1": 1.1},
        "friction": {"viscous": [0.2, 0.1], "coulomb": 0.4},
        "armature": [0.01, 0.02],
        "torque_scale": [0.95, 1.05],
    }
    raw = tomllib.loads((EXAMPLES / "double_pendulum.toml").read_text())
    ends = {}
    for engine in ("scipy", "fast", "implicit"):
        given = {k: v for k, v in raw["simulation"].items() if k != "accuracy"}  # the tolerances below instead
        sim = {**given, "duration": 1.5, "engine": engine, "rtol": 1e-10, "atol": 1e-12}
        ctrl = {**raw["controller"], "kind": kind}
        extra = {"simulation": sim, "controller": ctrl}
        if kind == "model_based":
            raw_mb = {k: v for k, v in raw.items() if k != "network"}
            path = tmp_path / "mb.toml"
            raw_mb.update(extra, plant=plant)
            raw_mb["robot"] = {"urdf": str((EXAMPLES.parent / "urdf" / "double_pendulum.urdf").resolve())}
            s = build(validate_scenario(raw_mb, path), path, meshes_required=False)
        else:
            s = _setup(tmp_path, EXAMPLES / "double_pendulum.toml", plant, **extra)
        r = simulate(s)
        assert r.complete, r.message
        ends[engine] = r.trajectory.q[-1]
    assert np.abs(ends["fast"] - ends["scipy"]).max() < 1e-6, ends
    assert np.abs(ends["implicit"] - ends["scipy"]).max() < 1e-6, ends
    nominal = _setup(tmp_path, EXAMPLES / "double_pendulum.toml", {}, simulation={**raw["simulation"], "duration": 1.5})
    if kind == "state_feedback":
        assert np.abs(simulate(nominal).trajectory.q[-1] - ends["scipy"]).max() > 1e-4


def test_errors_name_the_file_the_key_and_the_value(tmp_path):
    """Bad [plant] keys are reported with the file's other errors, one line each."""
    with pytest.raises(ConfigErrors) as exc:
        _setup(
            tmp_path,
            UR5,
            {
                "payload": {"mass": 1.0, "frame": "no_such_frame"},
                "mass_scale": {"forarm_link": 1.1},
            },
            initial={"q": [9.0, 0, 0, 0, 0, 0]},
        )
    text = str(exc.value)
    assert "plant.payload.frame = 'no_such_frame': no such frame" in text
    assert "plant.mass_scale.forarm_link = 1.1: no such link" in text
    assert "initial.q[0] = 9.0: outside joint" in text
    with pytest.raises(ConfigError, match=r"plant.friction.viscous = \[0.1, 0.2\]: has 2 entries, the robot has 6"):
        _setup(tmp_path, UR5, {"friction": {"viscous": [0.1, 0.2]}})
    for bad, key in (
        ({"torque_scale": -1.0}, "plant.torque_scale"),
        ({"friction": {"coulomb": -0.5}}, "plant.friction.coulomb"),
        ({"payload": {"mass": 1.0, "offset": [0.0, 0.0]}}, "plant.payload.offset"),
        ({"payload": {"mass": 1.0, "inertia": [1.0, 0, 0, 0.1, 0, 0.1]}}, "plant.payload.inertia"),
        ({"payload": {"mass": 1.0, "frame": "base_link"}}, "plant.payload.frame"),
        ({"gravity": 1.0}, "plant.gravity"),
    ):
        with pytest.raises((ConfigError, ConfigErrors)) as one:
            _setup(tmp_path, UR5, bad)
        assert str(tmp_path / "ur5.toml") in str(one.value) and key in str(one.value), str(one.value)


def test_metrics_record_the_plant_that_ran(tmp_path):
    from armbound.io.results import compute_metrics

    s = _setup(tmp_path, EXAMPLES / "double_pendulum.toml", {"payload": {"mass": 0.3}, "damping": 0.1})
    s.simulation = s.simulation.model_copy(update={"duration": 0.05})
    m = json.loads(json.dumps(compute_metrics(s, simulate(s))))
    assert m["plant"]["as_urdf"] is False and m["plant"]["payload"]["mass"] == 0.3
    assert m["plant"]["per_joint"]["viscous"] == [0.1, 0.1]
    assert m["plant"]["total_mass_kg"] == pytest.approx(2.3)
    plain = _setup(tmp_path, EXAMPLES / "double_pendulum.toml", {})
    assert plain.nominal_plant is not None  # an empty [plant] still makes a copy, as the URDF
    plain.simulation = plain.simulation.model_copy(update={"duration": 0.05})
    assert compute_metrics(plain, simulate(plain))["plant"]["per_joint"]["viscous"] is None


def test_model_based_jacobian_with_the_plants_terms(tmp_path):
    """The model-based loop's Jacobian (the plant's ABA derivatives with its friction slope and
    actuator gain, the torque's differences) agrees with central differences of the loop to 1e-5
    of its largest entry, on IV-A with a mismatched plant; it evaluates the plant once."""
    from armbound.sim.implicit import RosenbrockGeneric, make_implicit_stepper

    plant = {
        "payload": {"mass": 0.4},
        "friction": {"viscous": [0.5, 0.2, 1.0], "coulomb": [1.0, 0.5, 2.0], "smoothing": 0.1},
        "armature": [0.05, 0.02, 0.1],
        "torque_scale": [0.9, 1.1, 0.95],
    }
    s = _setup(tmp_path, PAPER["A"], plant)
    loop = ClosedLoop(s.plant, s.controller)
    st = make_implicit_stepper(loop, s.q0, s.dq0)
    assert isinstance(st, RosenbrockGeneric)
    st.y[:] = np.array([0.1, 0.4, 0.3, 0.05, -0.1, 0.08])
    st.jacobian(0.4)
    assert st.nfev == 1
    f = st.loop
    y = st.y.copy()
    Jfd, ftfd = fd_jacobian(f, 0.4, y)
    np.testing.assert_allclose(st.f0, f(0.4, y), rtol=1e-12, atol=1e-12)
    assert np.abs(st.J - Jfd).max() <= 1e-5 * np.abs(Jfd).max()
    assert np.abs(st.ft - ftfd).max() <= 1e-5 * max(np.abs(ftfd).max(), 1.0)


def test_sweeps_vary_the_plant_keys_of_the_gains_file():
    """A sweep's plant.* keys are the gains file's [plant] keys: a payload mass and one link's
    mass scale reach the simulated plant, and the controller keeps the URDF's model."""
    from armbound.studies.sweep import build_case

    s = build_case(EXAMPLES / "double_pendulum.toml", {"plant.payload.mass": 0.7, "plant.mass_scale.link_1": 1.2})
    assert s.plant.mismatch["payload"]["mass"] == 0.7 and s.plant.mismatch["mass_scale"] == {"link_1": 1.2}
    assert s.plant.model.inertias[1].mass == pytest.approx(1.2)
    assert s.plant.model.inertias[2].mass == pytest.approx(1.7)
    assert s.nominal.model.inertias[1].mass == pytest.approx(1.0)


def test_robustness_summary_counts_the_cases():
    """robustness.json: the fractions within bounds and within the tolerance, counted by hand on
    four rows (one stopped early), and the worst case (a stopped case is the worst)."""
    from armbound.studies.robustness import summary

    def row(i, status, bounded, errors):
        return {
            "id": f"c{i}",
            "params": {"plant.payload.mass": float(i)},
            "status": status,
            "error": "" if status == "ok" else "left the envelope",
            "within_bounds": bounded,
            "joints": [{"max_abs_z1": e, "rms_z1": None if e is None else e / 2} for e in errors],
        }

    rows = [
        row(0, "ok", True, [1e-3, 5e-3]),
        row(1, "ok", True, [1e-3, 3e-2]),
        row(2, "ok", False, [1e-2, 1e-2]),
        row(3, "incomplete", False, [None, None]),
    ]
    s = summary(rows, 2e-2)
    assert s["cases"] == 4 and s["completed"] == 3
    assert s["fraction_within_bounds"] == 0.5 and s["fraction_within_tolerance"] == 0.5
    assert s["worst_case"]["id"] == "c3" and s["worst_case"]["max_abs_z1"] is None
    s = summary(rows[:3], 2e-2)
    assert s["worst_case"]["id"] == "c1" and s["worst_case"]["max_abs_z1"] == 3e-2
    assert s["worst_case"]["worst_rms_z1"] == 1.5e-2


@pytest.mark.parametrize("kind", ["computed_torque", "pd_gravity"])
def test_baseline_jacobian_with_the_plants_terms(tmp_path, kind):
    """The baselines' closed-form Jacobian (RNEA or gravity derivatives of the nominal model,
    zero where the clamp holds, the plant's ABA derivatives with its friction and actuator gain)
    agrees with central differences of the loop to 1e-5 of its largest entry, with one joint
    clamped, and evaluates the plant once."""
    from armbound.sim.implicit import BaselineLoop, RosenbrockGeneric, make_implicit_stepper

    plant = {
        "payload": {"mass": 0.4},
        "friction": {"viscous": [0.5, 0.2, 1.0], "coulomb": [1.0, 0.5, 2.0], "smoothing": 0.1},
        "armature": [0.05, 0.02, 0.1],
        "torque_scale": [0.9, 1.1, 0.95],
    }
    raw = tomllib.loads(PAPER["A"].read_text())
    raw["controller"]["kind"] = kind
    s = _setup(tmp_path, PAPER["A"], plant, controller=raw["controller"])
    loop = ClosedLoop(s.plant, s.controller)
    st = make_implicit_stepper(loop, s.q0, s.dq0)
    assert isinstance(st, RosenbrockGeneric) and isinstance(st.loop, BaselineLoop)
    ref = s.controller.reference(0.4)
    near = np.concatenate((ref.q + [1e-5, -2e-5, 5e-6], ref.dq + [5e-5, -1e-4, 8e-5]))  # Kp up to 1e5 /s^2
    for y, clamped in ((near, False), (near + [0.0, 2.0, 0.0, 0.0, 0.0, 0.0], True)):
        st.y[:] = y
        before = st.nfev
        st.jacobian(0.4)
        assert st.nfev - before == 1
        raw_tau = s.controller.unclamped(0.4, y[:3], y[3:])
        held = (raw_tau <= s.controller.torque_lower) | (raw_tau >= s.controller.torque_upper)
        assert held.any() == clamped
        f = st.loop
        Jfd, ftfd = fd_jacobian(f, 0.4, y)
        np.testing.assert_allclose(st.f0, f(0.4, y), rtol=1e-12, atol=1e-12)
        assert np.abs(st.J - Jfd).max() <= 1e-5 * np.abs(Jfd).max()
        assert np.abs(st.ft - ftfd).max() <= 1e-5 * max(np.abs(ftfd).max(), 1.0)
