"""Inverse kinematics on the Pinocchio model, for Cartesian references: damped least squares
(closed-loop IK, as in Pinocchio's own example), each iterate clipped into the joint limits.

Where the arm has more joints than the pose asks for (a position only on a 6-joint arm, a full
pose on a 7-joint one), the joints left free move in the null space of the task Jacobian
towards a *posture* q_p: each step adds (I - J^+ J) k (q_p - q). The solution is then the pose's
configuration nearest q_p (the first-order condition of min |q - q_p|^2 with the pose met),
which depends on the pose alone, not on the path taken to it, so a closed path returns to the
configuration it started from."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..errors import ConfigError

#: The IK's tolerance on the pose error [m] (and [rad] for an orientation), and its limits.
TOLERANCE, ITERATIONS, DAMPING = 1e-4, 400, 1e-6
#: The posture term's gain per iteration (dimensionless; 1: the whole null-space step at once,
#: which the linearised iteration converges fastest with) and its stopping tolerance on the
#: null-space step [rad] or [m].
POSTURE_GAIN, POSTURE_TOLERANCE = 1.0, 1e-9


def frame_id(plant, name: str, path) -> int:
    """The id of URDF frame ``name``; an unknown name is a ConfigError that lists the frames."""
    model = plant.model
    if not model.existFrame(name):
        frames = [f.name for f in model.frames if f.name not in ("universe", "root_joint")]
        raise ConfigError(
            path, "reference.frame", f"is not a frame of the robot; its frames: {', '.join(frames)}", name
        )
    return model.getFrameId(name)


def rpy_matrix(rpy) -> np.ndarray:
    """The rotation of roll-pitch-yaw angles [rad] (Pinocchio's convention: R = Rz(y) Ry(p) Rx(r))."""
    return pin.rpy.rpyToMatrix(*map(float, rpy))


def slerp(r0: np.ndarray, r1: np.ndarray, s: float) -> np.ndarray:
    """The rotation a fraction ``s`` of the way from ``r0`` to ``r1``, on the shortest arc."""
    return r0 @ pin.exp3(s * pin.log3(r0.T @ r1))


def solve(
    plant,
    fid: int,
    position: np.ndarray,
    rotation: np.ndarray | None,
    q0: np.ndarray,
    posture: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """``(q, error)``: joints within the URDF limits that put frame ``fid`` at ``position`` [m]
    (and ``rotation``, if given), from ``q0``; ``error`` is the remaining pose error (the norm of
    the position error [m], with the rotation error [rad] where one is asked). ``posture``
    [rad] / [m]: the configuration the joints the pose leaves free are pulled to (module
    docstring); ``None``: no pull, the free joints stay where the iteration leaves them."""
    model, data = plant.model, plant.data
    lo, hi = plant.lower, plant.upper
    q = np.clip(np.asarray(q0, dtype=float).copy(), lo, hi)
    target = pin.SE3(np.eye(3) if rotation is None else rotation, np.asarray(position, dtype=float))
    err = np.inf
    for _ in range(ITERATIONS):
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacement(model, data, fid)
        cur = data.oMf[fid]
        if rotation is None:
            e = cur.translation - target.translation
            J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
        else:
            e = pin.log6(target.actInv(cur)).vector  # in the frame
            J = pin.Jlog6(target.actInv(cur)) @ pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        err = float(np.linalg.norm(e))
        inv = np.linalg.solve(J @ J.T + DAMPING * np.eye(J.shape[0]), np.eye(J.shape[0]))
        dq = -J.T @ (inv @ e)
        pull = 0.0
        if posture is not None:
            free = np.eye(len(q)) - J.T @ inv @ J  # the damped null-space projector
            step = free @ (POSTURE_GAIN * (posture - q))
            pull = float(np.abs(step).max())
            dq = dq + step
        if err < 0.1 * TOLERANCE and pull < POSTURE_TOLERANCE:
            break
        q_new = np.clip(pin.integrate(model, q, dq), lo, hi)
        if np.allclose(q_new, q, atol=1e-13, rtol=0.0):
            break  # stuck on a limit
        q = q_new
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacement(model, data, fid)
    cur = data.oMf[fid]
    e = cur.translation - target.translation if rotation is None else pin.log6(target.actInv(cur)).vector
    return q, float(np.linalg.norm(e))


def frame_positions(plant, fid: int, q: np.ndarray) -> np.ndarray:
    """The frame's world positions [m] along joint samples ``q`` ``(N, n)``, ``(N, 3)``."""
    model, data = plant.model, plant.data
    out = np.empty((len(q), 3))
    for k, qk in enumerate(q):
        pin.forwardKinematics(model, data, qk)
        pin.updateFramePlacement(model, data, fid)
        out[k] = data.oMf[fid].translation
    return out
