"""The rate rule (armbound.sim.rates): each joint's z2 loop against the control period and the
observer, from the lightest joint-space inertia along the reference, checked before a run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER, gains_file, run_argv

from armbound.cli import main
from armbound.io.build import load
from armbound.sim.rates import check_rates, lightest_inertia


def test_lightest_inertia_of_the_rrp_arm():
    """Eq. (56) along the paper's reference: M11 >= p1 = m3 l2^2 + m2 l1^2 + I1 = 1.0125,
    M22 = m3 q3^2 + I2 falls to I2 = 1e-4 where q3 = 0.7 sin t crosses 0, M33 = m3 = 0.3."""
    s = load(PAPER["B"])
    m = lightest_inertia(s.plant, s.controller.reference, 20.0)
    np.testing.assert_allclose(m, [1.0125, 1e-4, 0.3], rtol=1e-9)


def test_observer_rule_on_iv_c():
    """IV-C: rho K1 / M22 = 7e-4 x 10 / 1e-4 = 70 > lambda1 / 2 = 0.5 on joint 2 only
    (joint 1: 7e-4 x 10 / 1.0125 = 6.9e-3; joint 3: 7e-4 x 10 / 0.3 = 2.3e-2); it would hold with
    rho <= 0.5 x 1e-4 / 10 = 5e-6 s or K1_2 <= 0.5 x 1e-4 / 7e-4 = 0.0714 N m."""
    v = [x for x in check_rates(load(PAPER["C"])) if x.ratio != "f_d / budget"]  # the budget: below
    assert [(x.joint, x.ratio) for x in v] == [("joint_2", "rho K1 / M_ii")]
    assert v[0].value == pytest.approx(70.0, rel=1e-9) and v[0].limit == 0.5
    assert "observer.rho <= 5e-06 s" in v[0].message and "controller.K1[1] <= 0.0714" in v[0].message


@pytest.mark.parametrize("rate, joints", [(1000.0, ["joint_2"]), (1e6, []), (9.0, ["joint_1", "joint_2", "joint_3"])])
def test_sampled_rule(rate, joints):
    """IV-B sampled with the measured velocity: joint 2 (1 / (M^-1)_22 = 1e-4 kg m^2 against
    K1 = 10 N m: dt K1 / m = 100 at 1 kHz) breaks the rule on its own at 1 kHz and holds at
    1 MHz; at 9 Hz every joint breaks it. The joints its coupled mode moves are warned about too
    ("coupled loop"). Each warning's rate satisfies the rule when applied."""
    from armbound.sim.rates import ZETA_MIN, along_reference, joint_loop, sampled_loop, seen_inertia

    s = load(PAPER["B"])
    s.simulation = s.simulation.model_copy(update={"mode": "sampled", "control_rate": rate})
    v = [x for x in check_rates(s) if x.ratio != "f_d / budget"]  # IV-B's joint 3: test above
    alone = [x for x in v if x.ratio == "dt K1 / m"]
    assert [x.joint for x in alone] == joints
    assert {x.ratio for x in v} <= {"dt K1 / m", "coupled loop"}
    assert bool(joints) == bool(v)
    along = along_reference(s.plant, s.controller.reference, 20.0)
    m = seen_inertia(along)
    loop = sampled_loop(s.simulation, s.controller.kind)
    g = s.controller.gains
    for x in alone:
        i = x.index
        assert x.value == pytest.approx(g.K1[i] / rate / m[i], rel=1e-9)
        assert f"controller.K1[{i}] <=" in x.message
        faster = float(x.message.split("simulation.control_rate >= ")[1].split()[0])
        a = joint_loop(loop.at_rate(faster * 1.001), m[i], g.K0[i], g.K1[i], g.K[i], 1.0, None)
        assert a.radius < 1.0 and a.zeta >= ZETA_MIN, (x.message, a)


def test_continuous_state_feedback_has_no_rule():
    """IV-B breaks no rate rule; its prismatic joint 3's f_d (the weight along its axis, 2.43 N
    at t = 0, and its acceleration) leaves the paper's budget mu^+ = 2 N: the budget check names it."""
    v = check_rates(load(PAPER["B"]))
    assert [(x.joint, x.ratio) for x in v] == [("joint_3", "f_d / budget")]
    assert "cannot learn: f_d up to 3.23 N against a budget of 2 N" in v[0].message


def test_warning_and_strict(tmp_path, capsys):
    args = run_argv(PAPER["C"], duration=0.01)
    assert main(args + ["-o", str(tmp_path / "a")]) == 0
    err = [x for x in capsys.readouterr().err.strip().splitlines() if "cannot learn" not in x]
    assert len(err) == 1 and err[0].startswith(f"armbound: warning: {PAPER['C']}: joint 'joint_2'"), err
    assert main(args + ["-o", str(tmp_path / "b"), "--strict"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("armbound: error:") and err[0].endswith("(--strict)"), err
    assert not (tmp_path / "b").exists()


def test_hold_rule(tmp_path):
    """A learning controller whose feedback cannot hold the arm against gravity before it has
    learned it: 1 + K1_i < max |G_i(q_d)| along the reference (Pinocchio's RNEA at zero velocity
    and acceleration). The double pendulum with K1 = 1 N m breaks it on both joints; the shipped
    K1 = 10 N m holds it."""
    import pinocchio as pin
    from conftest import EXAMPLES

    s = load(
        gains_file(
            tmp_path, EXAMPLES / "double_pendulum.toml", ("K1 = [10.0, 10.0]", "K1 = [1.0, 1.0]"), name="weak.toml"
        )
    )
    ref, plant = s.controller.reference, s.plant
    t = np.linspace(0.0, ref.period(), 400)
    g = np.abs([pin.rnea(plant.model, plant.data, ref(tk).q, np.zeros(2), np.zeros(2)) for tk in t]).max(axis=0)
    v = check_rates(s)
    assert [x.joint for x in v] == ["joint_1", "joint_2"]
    for x in v:
        assert x.value == pytest.approx(2.0 / g[x.index], rel=1e-9)
        assert f"controller.K1[{x.index}] >= {g[x.index] - 1:.3g}" in x.message
    assert check_rates(load(EXAMPLES / "double_pendulum.toml")) == []


def _ur3_file(tmp_path, controller: str, sim: str = "") -> Path:
    """The UR3 of example-robot-data (not shipped; loaded from its URDF: its name loads the UR5
    in example-robot-data 5.0), each joint its own frequency and phase, starting on the
    reference."""
    from example_robot_data import getModelPath

    sub = "ur_description/urdf/ur3_robot.urdf"
    urdf = (Path(getModelPath(sub)) / sub).as_posix()
    off = [0.0, -1.5, 1.5, -1.5, -1.5, 0.0]
    phase = [0.5 * i for i in range(6)]
    q0 = [float(o + 0.3 * np.sin(p)) for o, p in zip(off, phase)]
    f = tmp_path / "ur3.toml"
    f.write_text(f"""
[robot]
urdf = "{urdf}"
[initial]
q = {q0}
[reference]
kind = "sinusoid"
amplitude = [0.3, 0.3, 0.3, 0.3, 0.3, 0.3]
omega = [0.6, 0.8, 1.0, 1.2, 1.4, 1.6]
phase = {phase}
offset = {off}
[controller]
kind = "state_feedback"
{controller}
[network]
[simulation]
duration = 20.0
{sim}
""")
    return f


def _pin_along(s, what):
    """``what(M, G)`` at 400 points of the reference's span, from Pinocchio directly."""
    import pinocchio as pin

    from armbound.control.layouts import reference_span

    p, ref = s.plant, s.controller.reference
    out = []
    for t in np.linspace(0.0, reference_span(ref, s.simulation.duration), 400):
        q = ref(float(t)).q
        m = pin.crba(p.model, p.data, q)
        m = np.triu(m) + np.triu(m, 1).T
        out.append(what(m, pin.computeGeneralizedGravity(p.model, p.data, q)))
    return np.array(out)


@pytest.mark.parametrize("rate", [None])
def test_rule_gains_on_a_light_wrist(tmp_path, rate):
    """Without K and K1 the rule chooses, per joint, K1 = max(min(0.5 effort, 0.25 M_ii / dt),
    1.25 max |G| - 1) with dt = 1 ms in continuous time, and K = min(50, 3 K1 / max M_ii), with M
    and G from Pinocchio along the reference; the bounds stay the URDF efforts exactly, and the
    file keeps every rule (no warning)."""
    sim = "" if rate is None else f'mode = "sampled"\ncontrol_rate = {rate}\nvelocity = "difference"'
    s = load(_ur3_file(tmp_path, "", sim))
    dt = 1e-3 if rate is None else 1.0 / rate
    m_min = _pin_along(s, lambda m, g: np.diag(m)).min(axis=0)
    m_max = _pin_along(s, lambda m, g: np.diag(m)).max(axis=0)
    g_max = np.abs(_pin_along(s, lambda m, g: g)).max(axis=0)
    effort = s.plant.effort_limit
    k1 = np.maximum(np.minimum(0.5 * effort, 0.25 * m_min / dt), 1.25 * g_max - 1.0)
    np.testing.assert_allclose(s.controller.gains.K1, k1, rtol=1e-9)
    np.testing.assert_allclose(s.controller.gains.K, np.minimum(50.0, 3.0 * k1 / m_max), rtol=1e-9)
    assert k1[-1] == pytest.approx(0.25 * m_min[-1] / dt) and k1[-1] < 0.1 * effort[-1]  # the wrist
    np.testing.assert_allclose(s.controller.torque_upper, effort, rtol=1e-12)
    np.testing.assert_allclose(s.controller.torque_lower, -effort, rtol=1e-12)
    # the budgets from the efforts, gamma from the rate, and (continuous time) the tracking design's k_f
    chosen = ["K", "K1", "mu_plus", "mu_minus", "gamma"] + (["feedback_gain"] if rate is None else [])
    assert s.chosen == chosen
    assert check_rates(s) == []


def test_effective_inertia_against_the_inverse(tmp_path):
    """``lightest_inertia(effective=True)`` is min 1 / (M^-1)_ii along the reference: never above
    M_ii (a Schur complement), and on the UR3's elbow 2.5 times lighter (0.052 against 0.129)."""
    from armbound.sim.rates import lightest_inertia

    s = load(_ur3_file(tmp_path, ""))
    eff = lightest_inertia(s.plant, s.controller.reference, 20.0, effective=True)
    expected = _pin_along(s, lambda m, g: 1.0 / np.diag(np.linalg.inv(m))).min(axis=0)
    np.testing.assert_allclose(eff, expected, rtol=1e-9)
    diag = lightest_inertia(s.plant, s.controller.reference, 20.0)
    assert np.all(eff <= diag * (1 + 1e-12)) and diag[2] / eff[2] == pytest.approx(2.5, rel=0.02)


def test_sampled_observer_rho_is_at_least_the_period(tmp_path):
    """Sampled output feedback without rho: rho_i = lambda1 M_eff / (4 K1_i), at least dt; and
    K1 fits that rho on the effective inertia, so no rule is broken."""
    text = _ur3_file(tmp_path, "", 'mode = "sampled"\ncontrol_rate = 1000.0').read_text()
    text = text.replace('kind = "state_feedback"', 'kind = "output_feedback"').replace(
        "[simulation]", "[observer]\nlambda1 = 1.0\n[simulation]"
    )
    f = tmp_path / "of.toml"
    f.write_text(text)
    s = load(f)
    rho = s.controller.observer.rho_per_joint(6)
    assert np.all(rho >= 1e-3 - 1e-15) and np.all(rho <= 1e-2)
    assert check_rates(s) == []


def test_light_wrist_at_1khz_held_by_the_rule(tmp_path):
    """The UR3 sampled at 1 kHz with filtered encoder differences and noise, 1 s. With K1 = 30 %
    of each effort (wrist_3: 16.2 N m against M_ii = 9e-4 kg m^2, dt K1 / M = 18) the rule warns
    and the wrist chatters: its torque jumps by 0.67 K1 per sample on average (measured) and
    max |z1| after 0.2 s is 2e-2 rad. With the gains the rule chooses (K1 = 0.23 N m) the
    jumps are 0.05 K1 and max |z1| is 1.8e-4 rad."""
    sim = 'mode = "sampled"\ncontrol_rate = 1000.0\nvelocity = "difference"\nnoise_q = 1e-4'
    eff = load(_ur3_file(tmp_path, "", sim)).plant.effort_limit
    fixed = f"K = [10.0, 10.0, 10.0, 10.0, 10.0, 10.0]\nK1 = {[round(0.3 * float(e), 3) for e in eff]}"
    before = load(_ur3_file(tmp_path, fixed, sim))
    assert "wrist_3_joint" in [v.joint for v in check_rates(before)]
    after = load(_ur3_file(tmp_path, "", sim))
    got = {}
    for name, s in (("before", before), ("after", after)):
        r = simulate_for(s, 1.0)
        tr = r.trajectory
        late = tr.t >= 0.2
        mu = tr.mu[late, 5]
        jump = np.abs(np.diff(mu)).mean() / s.controller.gains.K1[5]
        got[name] = (jump, np.abs(tr.z1[late, 5]).max())
        assert np.all(tr.mu >= r.torque_lower) and np.all(tr.mu <= r.torque_upper)
    assert got["before"][0] > 0.3 and got["before"][1] > 1e-2, got
    assert got["after"][0] < 0.1 and got["after"][1] < 1e-3, got


def simulate_for(s, duration):
    from armbound.sim.simulation import simulate

    r = simulate(s, duration)
    assert r.complete, r.message
    return r


def test_a_file_without_gains_runs_and_says_so(tmp_path, capsys):
    """`armbound run` on a file without K and K1: one line names the chosen gains, and
    metrics.json records them with ``chosen_by_rule``."""
    import json

    f = _ur3_file(tmp_path, "")
    assert main(run_argv(f, duration=0.05, out=tmp_path / "run")) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "chosen by rule: K = [" in err[0] and "K1 = [" in err[0], err
    g = json.loads((tmp_path / "run" / "metrics.json").read_text())["gains"]
    assert g["chosen_by_rule"][:2] == ["K", "K1"] and len(g["K1"]) == 6 and g["rho"] is None


def _pendulum_f_d(q, dq, ddq):
    """f = M(q) q'' + C(q, q') q' + G(q) of the bundled double pendulum by hand: two 0.5 m links
    of 1 kg, mass at mid-length, rod inertia I = m l^2 / 12 about the joint axis, hanging at
    q = 0, g = 9.81 m/s^2."""
    m, l1, lc, inertia, grav = 1.0, 0.5, 0.25, 0.0208333, 9.81  # the URDF's inertia, m l^2 / 12 to 6 digits
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    m11 = 2 * inertia + m * lc**2 + m * (l1**2 + lc**2 + 2 * l1 * lc * c2)
    m12 = inertia + m * (lc**2 + l1 * lc * c2)
    m22 = inertia + m * lc**2
    h = m * l1 * lc * s2
    g1 = (m * lc + m * l1) * grav * np.sin(q[0]) + m * lc * grav * np.sin(q[0] + q[1])
    g2 = m * lc * grav * np.sin(q[0] + q[1])
    f1 = m11 * ddq[0] + m12 * ddq[1] - h * (2 * dq[0] * dq[1] + dq[1] ** 2) + g1
    f2 = m12 * ddq[0] + m22 * ddq[1] + h * dq[0] ** 2 + g2
    return np.array([f1, f2])


def _pendulum_file(tmp_path, k1: str, extra: str = "") -> Path:
    from conftest import EXAMPLES

    return gains_file(
        tmp_path, EXAMPLES / "double_pendulum.toml", ("K1 = [10.0, 10.0]", f"K1 = {k1}\n{extra}"), name="pendulum.toml"
    )


def test_budget_check_against_the_closed_form(tmp_path, capsys):
    """f_d along the reference from the URDF equals the double pendulum's closed form (1e-9
    relative); with K1 = 25 N m the budget 30 - 1 - 25 = 4 N m is below joint 1's f_d (about
    9.8 N m at its peak) and above joint 2's (under 3 N m): joint 1 alone is named, with its f_d
    peak and its budget; --strict refuses the file; the shipped K1 = 10 N m leaves room."""
    from armbound.sim.rates import check_budgets, desired_term

    f = _pendulum_file(tmp_path, "[25.0, 25.0]")
    s = load(f)
    ref = s.controller.reference
    t = np.linspace(0.0, ref.period(), 400)
    hand = np.array([_pendulum_f_d(ref(tk).q, ref(tk).dq, ref(tk).ddq) for tk in t])
    np.testing.assert_allclose(desired_term(s.nominal, ref, s.simulation.duration), hand, rtol=1e-9, atol=1e-9)
    hi = hand.max(axis=0)
    assert hi[0] > 4.0 > np.abs(hand[:, 1]).max()  # the case is what the test says it is
    v = check_budgets(s)
    assert [x.joint for x in v] == ["joint_1"]
    msg = v[0].message
    assert msg.startswith(f"joint 'joint_1' cannot learn: f_d up to {hi[0]:.3g} N m against a budget of 4 N m"), msg
    # the largest K1 that leaves room: effort - K0 - max f_d
    assert f"controller.K1[0] < {30.0 - 1.0 - hi[0]:.3g} N m" in msg
    args = run_argv(f, duration=0.01)
    assert main(args + ["-o", str(tmp_path / "a")]) == 0
    err = [x for x in capsys.readouterr().err.splitlines() if "cannot learn" in x]
    assert len(err) == 1 and err[0].startswith(f"armbound: warning: {f}: joint 'joint_1' cannot learn"), err
    assert main(args + ["-o", str(tmp_path / "b"), "--strict"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("armbound: error:") and "cannot learn" in err[-1] and err[-1].endswith("(--strict)")
    assert check_budgets(load(_pendulum_file(tmp_path, "[10.0, 10.0]"))) == []


def test_budget_check_with_given_budgets(tmp_path):
    """Budgets given in the file: the check names the key to raise, and a negative f_d below
    mu^- is named as such."""
    from armbound.sim.rates import check_budgets, desired_term

    f = _pendulum_file(tmp_path, "[10.0, 10.0]", "mu_plus = [19.0, 19.0]\nmu_minus = [-19.0, -1.0]")
    s = load(f)
    f_d = desired_term(s.nominal, s.controller.reference, s.simulation.duration)
    lo = f_d[:, 1].min()
    assert lo < -1.0  # joint 2's f_d goes below -1 N m along this reference
    v = check_budgets(s)
    assert [x.joint for x in v] == ["joint_2"]
    assert f"f_d down to {lo:.3g} N m against a budget of -1 N m" in v[0].message
    assert "controller.mu_minus[1]" in v[0].message
