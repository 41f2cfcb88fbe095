"""The bundled RRP arm against the paper's eq. (56), and Pinocchio's C and G for it."""

from __future__ import annotations

import numpy as np
import pytest

from armbound.sim.plant import PinocchioPlant

M1, M2, M3 = 2.0, 1.0, 0.3  # [kg]
L1, L2 = 1.0, 0.2  # [m]
I1, I2 = 0.5e-3, 0.1e-3  # [kg m^2]
P1 = M3 * L2**2 + M2 * L1**2 + I1
P2 = M3 * L2
G0 = 9.81  # [m/s^2], Pinocchio's default gravity magnitude


def paper_mass_matrix(q: np.ndarray) -> np.ndarray:
    """Eq. (56) with the "D12" typo read as M12."""
    _, q2, q3 = q
    s, c = np.sin(q2), np.cos(q2)
    return np.array(
        [
            [M3 * q3**2 * s**2 + P1, P2 * q3 * c, P2 * s],
            [P2 * q3 * c, M3 * q3**2 + I2, 0.0],
            [P2 * s, 0.0, M3],
        ]
    )


@pytest.fixture(scope="module")
def plant(rrp_urdf):
    return PinocchioPlant.from_urdf(rrp_urdf)


def test_identity(plant):
    """The loaded model is the RRP arm: three named joints, revolute, revolute, prismatic."""
    assert plant.joint_names == ["joint_1", "joint_2", "joint_3"]
    assert plant.joint_units == ["rad", "rad", "m"]
    np.testing.assert_array_equal(plant.effort_limit, [13.0, 13.0, 13.0])
    assert plant.lower[2] <= -0.75 and plant.upper[2] >= 0.75  # q3_d spans +-0.7 m


def test_mass_matrix_equals_eq56(plant):
    """Pinocchio's M(q) equals eq. (56) to 1e-12 at 200 random configurations."""
    rng = np.random.default_rng(56)
    for _ in range(200):
        q = rng.uniform([-np.pi, -np.pi, -1.0], [np.pi, np.pi, 1.0])
        np.testing.assert_allclose(plant.mass_matrix(q), paper_mass_matrix(q), rtol=0, atol=1e-12)


def test_gravity_closed_form(plant):
    """G = [0, -m3 g q3 sin q2, m3 g cos q2] (q2 from the vertical, gravity along -z)."""
    rng = np.random.default_rng(57)
    for _ in range(50):
        q = rng.uniform(-1, 1, 3)
        expected = [0.0, -M3 * G0 * q[2] * np.sin(q[1]), M3 * G0 * np.cos(q[1])]
        np.testing.assert_allclose(plant.gravity(q), expected, rtol=0, atol=1e-12)


def test_coriolis_skew_symmetry(plant):
    """M'(q, q') - 2 C(q, q') is skew-symmetric; M' by central differences along q' (tol 1e-7)."""
    rng = np.random.default_rng(58)
    h = 1e-6
    for _ in range(30):
        q, dq = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
        mdot = (paper_mass_matrix(q + h * dq) - paper_mass_matrix(q - h * dq)) / (2 * h)
        n = mdot - 2 * plant.coriolis_matrix(q, dq)
        np.testing.assert_allclose(n + n.T, 0.0, atol=1e-7)


def test_forward_dynamics_inverts_the_model(plant):
    """ABA's q'' satisfies M q'' + C q' + G = tau to 1e-10."""
    rng = np.random.default_rng(59)
    for _ in range(30):
        q, dq, tau = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3), rng.uniform(-13, 13, 3)
        q[2] = 0.5  # keep M22 away from its tiny minimum to keep the residual well scaled
        ddq = plant.forward_dynamics(q, dq, tau)
        res = plant.mass_matrix(q) @ ddq + plant.coriolis_matrix(q, dq) @ dq + plant.gravity(q) - tau
        np.testing.assert_allclose(res, 0.0, atol=1e-10)
