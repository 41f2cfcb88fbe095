"""The rate rule (armbound.rates): each joint's z2 loop against the control period and the
observer, from the lightest joint-space inertia along the reference, checked before a run."""

from __future__ import annotations

import numpy as np
import pytest

from armbound.build import load
from armbound.cli import main
from armbound.rates import check_rates, lightest_inertia

from conftest import PAPER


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
    v = check_rates(load(PAPER["C"]))
    assert [(x.joint, x.ratio) for x in v] == [("joint_2", "rho K1 / M_ii")]
    assert v[0].value == pytest.approx(70.0, rel=1e-9) and v[0].limit == 0.5
    assert "observer.rho <= 5e-06 s" in v[0].message and "controller.K1[1] <= 0.0714" in v[0].message


@pytest.mark.parametrize("rate, joints", [(1000.0, ["joint_2"]), (1e6, []), (9.0, ["joint_1", "joint_2", "joint_3"])])
def test_sampled_rule(rate, joints):
    """IV-B sampled: dt K1 / M_ii against 1 (joint 2: 10 / 1e-4 = 1e5 /s needs 100 kHz; joint 3:
    10 / 0.3 = 33 /s; joint 1: 10 / 1.0125 = 9.9 /s)."""
    s = load(PAPER["B"])
    s.simulation = s.simulation.model_copy(update={"mode": "sampled", "control_rate": rate})
    v = check_rates(s)
    assert [x.joint for x in v] == joints
    for x in v:
        assert x.value == pytest.approx(10.0 / rate / [1.0125, 1e-4, 0.3][x.index], rel=1e-9)
        assert "simulation.control_rate >=" in x.message


def test_continuous_state_feedback_has_no_rule():
    assert check_rates(load(PAPER["B"])) == []


def test_warning_and_strict(tmp_path, capsys):
    args = ["run", str(PAPER["C"]), "--duration", "0.01", "--no-progress", "--no-figures", "--no-motion"]
    assert main(args + ["-o", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err.strip().splitlines()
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

    text = (EXAMPLES / "double_pendulum.toml").read_text().replace("K1 = [10.0, 10.0]", "K1 = [1.0, 1.0]")
    text = text.replace('"../urdf/', f'"{(EXAMPLES.parent / "urdf").as_posix()}/')
    f = tmp_path / "weak.toml"
    f.write_text(text)
    s = load(f)
    ref, plant = s.controller.reference, s.plant
    t = np.linspace(0.0, ref.period(), 400)
    g = np.abs([pin.rnea(plant.model, plant.data, ref(tk).q, np.zeros(2), np.zeros(2)) for tk in t]).max(axis=0)
    v = check_rates(s)
    assert [x.joint for x in v] == ["joint_1", "joint_2"]
    for x in v:
        assert x.value == pytest.approx(2.0 / g[x.index], rel=1e-9)
        assert f"controller.K1[{x.index}] >= {g[x.index] - 1:.3g}" in x.message
    assert check_rates(load(EXAMPLES / "double_pendulum.toml")) == []
