"""The baselines a control engineer would run instead, with the nominal model.

* :class:`ComputedTorqueController`: ``tau = M(q) (q_d'' - Kd e' - Kp e) + C(q, q') q' + G(q)``,
  ``e = q - q_d``: the model's inverse dynamics around a PD outer loop in acceleration
  (``Kp`` [1/s^2], ``Kd`` [1/s]);
* :class:`PDGravityController`: ``tau = G(q) - Kp e - Kd e'`` (``Kp`` [N m/rad] or [N/m],
  ``Kd`` [N m s/rad] or [N s/m]).

Both torques are **clamped** into the same bounds ``[mu_c^-, mu_c^+]`` as the bounded
controllers (Remark 1 of the gains K1, mu^+-): they hold because the torque is clipped, not by
construction, so that within the bounds these laws behave as written and beyond them they
saturate. The model (M, C, G) comes through :class:`armbound.control.RigidBodyDynamics`, as the
model-based controller's does; this module does not know where it comes from.

The gain rule (:func:`baseline_gains`) gives them the bandwidth of the bounded controllers when
``Kp`` and ``Kd`` are left out. About ``z = 0`` with the model term exact, the bounded law (23)
is ``M z1'' = -(1 + K1 K / 2) z1 - K1 z1'`` (``A(z1) ~ K z1 / 2``, ``tanh z ~ z``), so:

* PD plus gravity takes that very feedback: ``Kp = 1 + K1 K / 2``, ``Kd = K1``;
* computed torque takes it per unit inertia: ``Kp = (1 + K1 K / 2) / m``, ``Kd = K1 / m``,
  with ``m`` per joint the geometric mean of the smallest and largest ``M_ii`` of the nominal
  model along the reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import Controller, ControlOutput
from .model_based import RigidBodyDynamics

_EMPTY = np.zeros(0)


def baseline_gains(kind: str, K, K1, inertia) -> tuple[np.ndarray, np.ndarray]:
    """``(Kp, Kd)`` of the baseline ``kind`` (``"computed_torque"`` or ``"pd_gravity"``) with
    the bandwidth of the bounded controllers of gains ``K`` [1/s] and ``K1`` [N m] or [N];
    ``inertia`` [kg m^2] or [kg] per joint: ``m`` of the module docstring (computed torque
    only)."""
    K, K1 = np.asarray(K, dtype=float), np.asarray(K1, dtype=float)
    kp, kd = 1.0 + 0.5 * K1 * K, K1.copy()
    if kind == "pd_gravity":
        return kp, kd
    if kind != "computed_torque":
        raise ValueError(f"unknown baseline {kind!r}")
    m = np.asarray(inertia, dtype=float)
    return kp / m, kd / m


@dataclass
class _Clamped(Controller):
    """A baseline: the model, the PD gains, and the torque clipped into the bounds."""

    model: RigidBodyDynamics | None = None
    Kp: np.ndarray | None = None
    Kd: np.ndarray | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.model is None:
            raise ValueError(f"the {self.kind} controller needs a model (M, C, G)")
        for name in ("Kp", "Kd"):
            v = getattr(self, name)
            v = None if v is None else np.asarray(v, dtype=float).reshape(-1)
            if v is None or v.shape != (self.n,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"{name} must be {self.n} finite values >= 0, got {v}")
            setattr(self, name, v)

    def unclamped(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The law before the clamp [N m] or [N]."""
        raise NotImplementedError

    def evaluate(self, t, q, dq, xc) -> ControlOutput:
        q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
        z1, _, z2, _ = self.errors(t, q, dq)  # checks the inputs; z2 as the bounded laws define it
        tau = np.clip(self.unclamped(t, q, dq), self.torque_lower, self.torque_upper)
        return ControlOutput(tau, _EMPTY, z1, z2)


@dataclass
class ComputedTorqueController(_Clamped):
    """``M (q_d'' - Kd e' - Kp e) + C q' + G``, clamped into the bounds (module docstring)."""

    kind = "computed_torque"

    def unclamped(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The computed torque before the clamp [N m] or [N]."""
        ref = self.reference(t)
        m = self.model
        assert m is not None and self.Kp is not None and self.Kd is not None  # __post_init__
        a = ref.ddq - self.Kd * (dq - ref.dq) - self.Kp * (q - ref.q)
        return m.mass_matrix(q) @ a + m.coriolis_matrix(q, dq) @ dq + m.gravity(q)


@dataclass
class PDGravityController(_Clamped):
    """``G - Kp e - Kd e'``, clamped into the bounds (module docstring)."""

    kind = "pd_gravity"

    def unclamped(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """PD plus gravity before the clamp [N m] or [N]."""
        ref = self.reference(t)
        m = self.model
        assert m is not None and self.Kp is not None and self.Kd is not None  # __post_init__
        return m.gravity(q) - self.Kp * (q - ref.q) - self.Kd * (dq - ref.dq)


BASELINES = {"computed_torque": ComputedTorqueController, "pd_gravity": PDGravityController}
