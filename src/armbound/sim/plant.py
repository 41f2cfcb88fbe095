"""The plant: a rigid-body model loaded into Pinocchio.

Pinocchio is the ground truth for ``M(q)``, ``C(q, q')`` and ``G(q)`` and integrates the motion
through its articulated-body algorithm. Only the simulator and the model-based controller (through
:class:`armbound.control.RigidBodyDynamics`) use it; the model-free controllers never do.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import ConfigError


def _reduce(model: pin.Model, names: Sequence[str], where, key: str) -> pin.Model:
    """The model with the named joints locked (at neutral, clipped to their limits)."""
    ids = []
    for k, name in enumerate(names):
        if not model.existJointName(name):
            known = ", ".join(model.names[i] for i in range(1, model.njoints))
            raise ConfigError(where, f"{key}[{k}]", f"no such joint; the model has: {known}", name)
        ids.append(model.getJointId(name))
    q_ref = np.clip(pin.neutral(model), model.lowerPositionLimit, model.upperPositionLimit)
    return pin.buildReducedModel(model, ids, q_ref)


#: The position limit a continuous joint is written with for Pinocchio [rad]; the model then gets
#: -inf and +inf (no position limit).
_UNBOUNDED = 1e10


def pinocchio_urdf(root: ET.Element) -> tuple[str, list[str]]:
    """The URDF text Pinocchio is given, and the names of its continuous joints.

    A continuous joint becomes a revolute joint without position limits: one angle [rad] that
    counts turns, instead of Pinocchio's (cos, sin) pair, so that every joint has one coordinate
    and its velocity is that coordinate's derivative. The dynamics are the same. A link named as
    a joint is renamed ``<name>_link`` (Pinocchio cannot lock a joint whose name a link shares).
    ``root`` is changed in place.
    """
    joint_names = {j.get("name") for j in root.iter("joint")}
    link_names = {ln.get("name") for ln in root.iter("link")}
    renamed: dict[str | None, str] = {}
    # every joint and link has a name once check_urdf passed (yourdfpy refuses a nameless one)
    for name in sorted(n for n in joint_names & link_names if n is not None):
        new = f"{name}_link"
        while new in link_names or new in joint_names:
            new += "_"
        renamed[name] = new
    if renamed:
        for ln in root.iter("link"):
            if ln.get("name") in renamed:
                ln.set("name", renamed[ln.get("name")])
        for j in root.iter("joint"):
            for end in ("parent", "child"):
                e = j.find(end)
                if e is not None and e.get("link") in renamed:
                    e.set("link", renamed[e.get("link")])
    continuous = []
    for j in root.iter("joint"):
        if j.get("type") != "continuous":
            continue
        continuous.append(j.get("name", ""))
        j.set("type", "revolute")
        lim = j.find("limit")
        if lim is None:
            lim = ET.SubElement(j, "limit", effort="0", velocity="0")
        lim.set("lower", f"{-_UNBOUNDED:g}")
        lim.set("upper", f"{_UNBOUNDED:g}")
    return ET.tostring(root, encoding="unicode"), continuous


def unbound_continuous(model: pin.Model, names: Sequence[str]) -> None:
    """Set the position limits of the named joints of ``model`` to -inf and +inf."""
    lower, upper = model.lowerPositionLimit.copy(), model.upperPositionLimit.copy()
    for name in names:
        if model.existJointName(name):
            i = model.joints[model.getJointId(name)].idx_q
            lower[i], upper[i] = -np.inf, np.inf
    model.lowerPositionLimit, model.upperPositionLimit = lower, upper


def mimic_followers(root: ET.Element, locked: Sequence[str]) -> list[str]:
    """Movable joints that mimic a joint in ``locked`` (they are locked with it)."""
    out = []
    for j in root.iter("joint"):
        m = j.find("mimic")
        if (
            m is not None
            and m.get("joint") in locked
            and j.get("type") in ("revolute", "prismatic", "continuous")
            and j.get("name") not in locked
        ):
            out.append(j.get("name", ""))
    return out


@contextlib.contextmanager
def _captured_stderr():
    """Capture what C++ code writes on file descriptor 2; yields a function returning the lines."""
    lines: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield lambda: lines
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            lines.extend(tmp.read().decode(errors="replace").splitlines())


def _unit(shortname: str) -> str:
    """'m' for prismatic joints, 'rad' for revolute ones."""
    if shortname.startswith("JointModelP") or "Prismatic" in shortname:
        return "m"
    return "rad"


class PinocchioPlant:
    """``M(q) q'' + C(q, q') q' + G(q) = tau`` for a fixed-base model with ``nq == nv``.

    Attributes:
        model: the Pinocchio model.
        joint_names: names of the actuated joints, in ``q`` order.
        effort_limit: URDF effort limits [N m] or [N].
        lower, upper: position limits [rad] or [m].
        velocity_limit: URDF velocity limits [rad/s] or [m/s].
        joint_units: ``"rad"`` or ``"m"`` per joint.
        source: where the model came from (a path), for messages and results.
    """

    def __init__(self, model: pin.Model, source: str = "<model>"):
        if model.nq != model.nv:
            raise ValueError(
                f"{source}: nq = {model.nq} differs from nv = {model.nv} (continuous or floating joints "
                "are not supported)"
            )
        if model.nv == 0:
            raise ValueError(f"{source}: the model has no movable joint")
        self.model = model
        self.data = model.createData()
        self.source = source
        #: Where the model came from, for drawing it (``None`` for a model built in code).
        self.urdf_path: Path | None = None
        self.package_dirs: list[str] = []
        self.locked_joints: list[str] = []
        #: Viscous joint friction b [N m s/rad] / [N s/m]: the joints feel -b q' (``None``: none).
        self.friction: np.ndarray | None = None
        #: Coulomb friction c [N m] / [N], smoothed: the joints feel -c tanh(q' / v_s) with v_s =
        #: :attr:`coulomb_smoothing` [rad/s] / [m/s] (``None``: none).
        self.coulomb: np.ndarray | None = None
        self.coulomb_smoothing = 0.05
        #: Actuator gain s per joint: the joints receive s tau of the commanded tau (``None``: 1).
        self.torque_scale: np.ndarray | None = None
        #: What makes this plant differ from its URDF (the resolved ``[plant]`` section; empty:
        #: the URDF's own dynamics), for the results.
        self.mismatch: dict = {}
        # the URDF text given to Pinocchio and what from_urdf did after it, to rebuild the model
        # with other link inertias (armbound.sim.mismatch)
        self._xml: str | None = None
        self._unbounded: list[str] = []
        self._reduced: list[str] = []
        self.joint_names = [model.names[i] for i in range(1, model.njoints)]
        self.effort_limit = np.array(model.effortLimit, dtype=float)
        self.lower = np.array(model.lowerPositionLimit, dtype=float)
        self.upper = np.array(model.upperPositionLimit, dtype=float)
        self.velocity_limit = np.array(model.velocityLimit, dtype=float)
        self._lower = np.tril_indices(model.nv, -1)
        self.warnings: list[str] = []  # from the URDF checks, for the user
        #: The files the model was read from (URDF, meshes), as read (armbound.io.inputs).
        self.inputs: list = []
        #: Continuous joints (one angle [rad] that counts turns, no position limit), per joint.
        self.continuous = np.zeros(model.nv, dtype=bool)
        self.joint_units = [_unit(model.joints[i].shortname()) for i in range(1, model.njoints)]

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        origin: str | Path | None = None,
        key: str = "robot.urdf",
        written: str | None = None,
        locked_joints: Sequence[str] = (),
        locked_key: str = "robot.locked_joints",
        package_dirs: Sequence[Path] = (),
        meshes_required: bool = True,
    ) -> PinocchioPlant:
        """Load a URDF; ``locked_joints`` (names) are fixed at their neutral position, clipped to
        their limits, in a reduced model. ``package_dirs``: package folders for its meshes (see
        :mod:`armbound.sim.meshes`); ``meshes_required=False``: a missing mesh is a warning (nothing
        will draw the robot).

        Errors name ``origin`` (the gains file), ``key`` and ``written`` (the value as written
        there) when given, else the URDF path itself.
        """
        path = Path(path)
        where, value = (origin, written if written is not None else str(path)) if origin else (path, None)

        def fail(reason: str) -> ConfigError:
            if value is None:
                return ConfigError(where, None, reason)
            return ConfigError(where, key, reason, value)

        from ..io.inputs import InputFileError, read_input, record

        if not path.exists():
            raise fail(f"no such file ({path})")
        if not path.is_file():
            raise fail(f"is not a file ({path})")
        try:
            data = read_input(path, "urdf")  # read once: parsed, checked and hashed from these bytes
            root = ET.fromstring(data)
        except ET.ParseError as exc:
            raise fail(f"malformed XML: {exc}") from None
        except InputFileError as exc:
            raise fail(f"{path.name}: {exc}") from None
        except OSError as exc:
            raise fail(f"cannot read: {exc}") from None
        if root.tag != "robot":
            raise fail(f"{path.name}: not a URDF: its root element is <{root.tag}>, not <robot>")
        from .urdf_checks import check_urdf

        records = [record("urdf", path, data)]
        errors, warnings = check_urdf(path, package_dirs, tuple(locked_joints), meshes_required, data, records)
        if errors:
            raise fail(f"{path.name}: {errors[0]}" + (f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""))
        followers = mimic_followers(root, locked_joints)
        xml, continuous = pinocchio_urdf(root)
        with _captured_stderr() as log:
            try:
                model = pin.buildModelFromXML(xml)
            except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError
                model, error = None, " ".join(str(exc).split()) or type(exc).__name__
        if model is None:
            # urdfdom explains itself on the C-level stderr; keep its first "Error:" line.
            why = next((ln.split("Error:", 1)[1].strip() for ln in log() if "Error:" in ln), "")
            raise fail(f"not a valid URDF: {why or error}") from None
        unbound_continuous(model, continuous)
        # lower = upper on a revolute joint: the URDF's way of saying "no limit" in some files
        # (example-robot-data's double pendulums); a joint that could not move is no use either
        degenerate = []
        for j in range(1, model.njoints):
            i = model.joints[j].idx_q
            if (
                model.joints[j].nq == 1
                and model.lowerPositionLimit[i] == model.upperPositionLimit[i]
                and model.joints[j].shortname().startswith("JointModelR")
            ):
                degenerate.append(model.names[j])
        if degenerate:
            unbound_continuous(model, degenerate)
            warnings = [
                *warnings,
                *(
                    f"joint {nm!r} has lower = upper limit: taken as no position limit"
                    for nm in degenerate
                    if nm not in locked_joints
                ),
            ]
        if locked_joints:
            model = _reduce(model, [*locked_joints, *followers], origin or path, locked_key)
        try:
            plant = cls(model, source=str(path))
        except ValueError as exc:
            raise fail(str(exc)) from None
        q_ref = np.clip(pin.neutral(model), model.lowerPositionLimit, model.upperPositionLimit)
        eig = np.linalg.eigvalsh(plant.mass_matrix(q_ref))
        if not eig.min() > 1e-12 * max(1.0, eig.max()):
            raise fail(
                f"{path.name}: the joint-space inertia matrix is singular at the neutral "
                f"configuration (smallest eigenvalue {eig.min():.3g}): links without mass or inertia"
            )
        plant.warnings = [f"{path}: {w}" for w in warnings]
        plant.urdf_path = path.resolve()
        plant.package_dirs = [str(Path(d).resolve()) for d in package_dirs]
        plant.locked_joints = [*locked_joints, *followers]
        plant.continuous = np.array([name in continuous for name in plant.joint_names], dtype=bool)
        plant.inputs = records
        plant._xml, plant._unbounded, plant._reduced = xml, [*continuous, *degenerate], plant.locked_joints
        return plant

    def model_from_xml(self, xml: str) -> pin.Model:
        """The model of another URDF text of this robot (the same joints; other inertias), built
        the way :meth:`from_urdf` built this one's: continuous joints unbounded, the same joints
        locked."""
        model = pin.buildModelFromXML(xml)
        unbound_continuous(model, self._unbounded)
        if self._reduced:
            model = _reduce(model, self._reduced, self.source, "robot.locked_joints")
        return model

    @property
    def n(self) -> int:
        """Number of joints."""
        return self.model.nv

    @property
    def has_joint_terms(self) -> bool:
        """Whether the joints feel more than the commanded torque: friction or an actuator gain."""
        return self.friction is not None or self.coulomb is not None or self.torque_scale is not None

    def joint_torque(self, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """What the joints receive for the commanded ``tau`` [N m] / [N] at velocity ``dq``:
        ``s tau - b q' - c tanh(q' / v_s)`` (:attr:`torque_scale`, :attr:`friction`,
        :attr:`coulomb`, :attr:`coulomb_smoothing`; each absent term is left out)."""
        if self.torque_scale is not None:
            tau = self.torque_scale * tau
        if self.friction is not None:
            tau = tau - self.friction * dq
        if self.coulomb is not None:
            tau = tau - self.coulomb * np.tanh(dq / self.coulomb_smoothing)
        return tau

    def joint_damping(self, dq: np.ndarray) -> np.ndarray:
        """``-d joint_torque / d q'`` per joint, ``b + (c / v_s) (1 - tanh^2(q' / v_s))``
        [N m s/rad] / [N s/m] (zeros without friction)."""
        out = np.zeros(self.n) if self.friction is None else np.array(self.friction, dtype=float)
        if self.coulomb is not None:
            out = out + self.coulomb / self.coulomb_smoothing * (1.0 - np.tanh(dq / self.coulomb_smoothing) ** 2)
        return out

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """``q'' = M^-1 (joint_torque(q', tau) - C q' - G)`` by the articulated-body algorithm
        (:meth:`joint_torque`: the commanded torque itself unless friction or an actuator gain
        is set; M includes the model's armature)."""
        if self.has_joint_terms:
            tau = self.joint_torque(dq, tau)
        return pin.aba(self.model, self.data, q, dq, tau)

    def inverse_dynamics(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """The commanded torque [N m] / [N] that gives ``ddq`` at ``(q, dq)``: the inverse of
        :meth:`forward_dynamics`."""
        tau = self.mass_matrix(q) @ ddq + self.coriolis_matrix(q, dq) @ dq + self.gravity(q)
        if self.friction is not None:
            tau = tau + self.friction * dq
        if self.coulomb is not None:
            tau = tau + self.coulomb * np.tanh(dq / self.coulomb_smoothing)
        if self.torque_scale is not None:
            tau = tau / self.torque_scale
        return tau

    def perturbed(
        self, mass_scale: float = 1.0, inertia_scale: float = 1.0, payload: float = 0.0, friction=None
    ) -> PinocchioPlant:
        """A copy with other dynamics, for robustness studies (the controller keeps its model):
        every link's mass and inertia times ``mass_scale``, the rotational inertias also times
        ``inertia_scale``, a point mass ``payload`` [kg] at the last frame of the chain (the end
        effector), and viscous joint friction ``friction`` (a scalar or one value per joint)."""
        model = pin.Model(self.model)
        for j in range(1, model.njoints):
            old = model.inertias[j]
            model.inertias[j] = pin.Inertia(old.mass * mass_scale, old.lever, old.inertia * mass_scale * inertia_scale)
        if payload > 0:
            tip = model.frames[model.nframes - 1]
            j = tip.parentJoint
            model.inertias[j] = model.inertias[j] + pin.Inertia(payload, tip.placement.translation, np.zeros((3, 3)))
        plant = type(self)(model, source=self.source)
        plant.urdf_path, plant.package_dirs, plant.locked_joints = self.urdf_path, self.package_dirs, self.locked_joints
        plant.continuous = self.continuous.copy()
        plant._xml, plant._unbounded, plant._reduced = self._xml, self._unbounded, self._reduced
        plant.warnings = list(getattr(self, "warnings", []))
        plant.inputs = list(getattr(self, "inputs", []))
        if friction is not None:
            b = np.broadcast_to(np.asarray(friction, dtype=float), (plant.n,)).copy()
            plant.friction = b if np.any(b) else None
        plant.mismatch = {
            "mass_scale": float(mass_scale),
            "inertia_scale": float(inertia_scale),
            "payload_kg": float(payload),
            "viscous": None if plant.friction is None else plant.friction.tolist(),
        }
        return plant

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """``M(q)``, full symmetric matrix."""
        m = pin.crba(self.model, self.data, q).copy()  # Pinocchio fills the upper triangle
        m[self._lower] = m.T[self._lower]
        return m

    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """``C(q, q')`` (Pinocchio's, with ``M' - 2C`` skew-symmetric)."""
        return np.array(pin.computeCoriolisMatrix(self.model, self.data, q, dq))

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """``G(q)`` [N m] or [N]."""
        return np.array(pin.computeGeneralizedGravity(self.model, self.data, q))
