"""The simulated robot's differences from its URDF: a gains file's ``[plant]`` section.

The URDF stays the nominal model: every controller, the gain and rate rules and ``armbound init``
see it alone. :func:`simulated_plant` makes the copy the simulation integrates:

* ``mass_scale``, ``inertia_scale``: each link's mass and inertia in the URDF text scaled (one
  factor, or per link by name) and the model rebuilt, so that links Pinocchio merges into one
  body (fixed joints) scale each by its own factor;
* ``payload``: a rigid body (a point mass without ``inertia``) added to the inertia of the
  joint that carries its frame;
* ``armature``: added to the model's armature (M's diagonal, in ABA, CRBA and their
  derivatives);
* ``friction``, ``damping``, ``torque_scale``: the joint torque
  ``s tau - (b + d) q' - c tanh(q' / v_s)`` of :meth:`PinocchioPlant.joint_torque`, which every
  engine's forward dynamics applies and whose derivative the implicit engine's Jacobian has.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import Collector, ConfigError
from .plant import PinocchioPlant

_INERTIA = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


def _per_joint(v, n: int) -> np.ndarray | None:
    if v is None:
        return None
    return np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()


def _link_names(plant: PinocchioPlant) -> list[str]:
    if plant._xml is not None:
        return [ln.get("name", "") for ln in ET.fromstring(plant._xml).iter("link")]
    return [f.name for f in plant.model.frames if f.type == pin.FrameType.BODY]


def _check_links(scale, key: str, names: list[str], path: Path, found: Collector, has_xml: bool) -> None:
    if not isinstance(scale, dict):
        return
    if not has_xml:
        found.add(ConfigError(path, key, "per link needs a robot read from a URDF; give one number", scale))
        return
    for link, value in scale.items():
        if link not in names:
            found.add(ConfigError(path, f"{key}.{link}", f"no such link; the URDF has: {', '.join(names)}", value))


def _scaled_xml(xml: str, mass_scale, inertia_scale) -> str:
    """The URDF text with each link's mass times its mass factor and its inertia times its
    mass and inertia factors."""
    root = ET.fromstring(xml)
    for ln in root.iter("link"):
        name = ln.get("name", "")
        ms = mass_scale.get(name, 1.0) if isinstance(mass_scale, dict) else float(mass_scale)
        js = inertia_scale.get(name, 1.0) if isinstance(inertia_scale, dict) else float(inertia_scale)
        inertial = ln.find("inertial")
        if inertial is None or (ms == 1.0 and js == 1.0):
            continue
        mass = inertial.find("mass")
        if mass is not None and mass.get("value") is not None:
            mass.set("value", repr(float(mass.get("value", "0")) * ms))
        tensor = inertial.find("inertia")
        if tensor is not None:
            for k in _INERTIA:
                if tensor.get(k) is not None:
                    tensor.set(k, repr(float(tensor.get(k, "0")) * ms * js))
    return ET.tostring(root, encoding="unicode")


def payload_inertia(model: pin.Model, frame_id: int, mass: float, offset, inertia) -> pin.Inertia:
    """The payload's spatial inertia in the frame of the joint that carries frame ``frame_id``:
    ``mass`` [kg] at ``offset`` [m] in the frame, ``inertia`` [kg m^2] ([ixx, ixy, ixz, iyy, iyz,
    izz] about its centre of mass in the frame's axes; ``None``: a point mass)."""
    i = np.zeros((3, 3))
    if inertia is not None:
        ixx, ixy, ixz, iyy, iyz, izz = (float(x) for x in inertia)
        i = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    local = pin.Inertia(float(mass), np.asarray(offset, dtype=float), i)
    return model.frames[frame_id].placement.act(local)


def simulated_plant(nominal: PinocchioPlant, spec, path: Path) -> PinocchioPlant:
    """The plant of ``spec`` (a :class:`armbound.io.config.PlantSection`): a copy of ``nominal``
    with its differences; ``nominal`` is left as it is. Errors (an unknown link or frame, a
    payload on the fixed base, an inertia that is not one) name ``path`` and the key, all at
    once."""
    n = nominal.n
    found = Collector()
    names = _link_names(nominal)
    has_xml = nominal._xml is not None
    _check_links(spec.mass_scale, "plant.mass_scale", names, path, found, has_xml)
    _check_links(spec.inertia_scale, "plant.inertia_scale", names, path, found, has_xml)
    pay = spec.payload
    frame_id = None
    if pay is not None:
        model = nominal.model
        if pay.frame is None:
            frame_id = model.nframes - 1
        elif not model.existFrame(pay.frame):
            known = ", ".join(f.name for f in model.frames if f.type in (pin.FrameType.BODY, pin.FrameType.JOINT))
            found.add(ConfigError(path, "plant.payload.frame", f"no such frame; the model has: {known}", pay.frame))
        else:
            frame_id = model.getFrameId(pay.frame)
        if frame_id is not None and model.frames[frame_id].parentJoint == 0:
            found.add(
                ConfigError(
                    path,
                    "plant.payload.frame",
                    "is fixed to the base (or to a locked joint's part): a payload there moves nothing",
                    model.frames[frame_id].name,
                )
            )
            frame_id = None
        if pay.inertia is not None:
            ixx, ixy, ixz, iyy, iyz, izz = pay.inertia
            eig = np.linalg.eigvalsh(np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]]))
            d = sorted(eig)
            if d[0] < -1e-12 * max(1.0, d[2]) or d[0] + d[1] < d[2] * (1 - 1e-9) - 1e-12:
                found.add(
                    ConfigError(
                        path,
                        "plant.payload.inertia",
                        "is not a rotational inertia (it must be positive semi-definite, each principal "
                        "moment at most the sum of the other two)",
                        list(pay.inertia),
                    )
                )
    found.raise_any()
    scaled = not (spec.mass_scale == 1.0 and spec.inertia_scale == 1.0)
    if scaled and has_xml:
        assert nominal._xml is not None
        model = nominal.model_from_xml(_scaled_xml(nominal._xml, spec.mass_scale, spec.inertia_scale))
    else:
        model = pin.Model(nominal.model)
        if scaled:  # one factor each (checked above): every joint's body, links merged alike
            ms, js = float(spec.mass_scale), float(spec.inertia_scale)
            for j in range(1, model.njoints):
                old = model.inertias[j]
                model.inertias[j] = pin.Inertia(old.mass * ms, old.lever, old.inertia * ms * js)
    model.armature = np.array(nominal.model.armature, dtype=float)
    if pay is not None and frame_id is not None and pay.mass > 0:
        j = model.frames[frame_id].parentJoint
        model.inertias[j] = model.inertias[j] + payload_inertia(model, frame_id, pay.mass, pay.offset, pay.inertia)
    armature = _per_joint(spec.armature, n)
    if armature is not None:
        model.armature = model.armature + armature
    plant = PinocchioPlant(model, source=nominal.source)
    for attr in ("urdf_path", "package_dirs", "locked_joints", "warnings", "_xml", "_unbounded", "_reduced"):
        setattr(plant, attr, getattr(nominal, attr))
    plant.continuous = nominal.continuous.copy()
    plant.effort_limit, plant.lower, plant.upper = nominal.effort_limit, nominal.lower, nominal.upper
    plant.velocity_limit = nominal.velocity_limit
    fr = spec.friction
    viscous = _per_joint(None if fr is None else fr.viscous, n)
    damping = _per_joint(spec.damping, n)
    if damping is not None:
        viscous = damping if viscous is None else viscous + damping
    plant.friction = viscous if viscous is not None and viscous.any() else None
    coulomb = _per_joint(None if fr is None else fr.coulomb, n)
    plant.coulomb = coulomb if coulomb is not None and coulomb.any() else None
    if fr is not None:
        plant.coulomb_smoothing = float(fr.smoothing)
    scale = _per_joint(spec.torque_scale, n)
    plant.torque_scale = scale if scale is not None and np.any(scale != 1.0) else None
    plant.mismatch = describe(spec, plant, frame_id)
    return plant


def describe(spec, plant: PinocchioPlant, frame_id: int | None) -> dict:
    """The plant that ran, for metrics.json: the section as given with the payload's frame
    resolved, and per joint the terms it gives."""
    out = spec.model_dump(exclude_none=True)
    if spec.payload is not None and frame_id is not None:
        out["payload"]["frame"] = plant.model.frames[frame_id].name
    n = plant.n

    def joint(v):
        return None if v is None else [float(x) for x in np.broadcast_to(v, (n,))]

    out["per_joint"] = {
        "viscous": joint(plant.friction),
        "coulomb": joint(plant.coulomb),
        "coulomb_smoothing": float(plant.coulomb_smoothing) if plant.coulomb is not None else None,
        "armature": [float(x) for x in plant.model.armature],
        "torque_scale": joint(plant.torque_scale),
    }
    out["total_mass_kg"] = float(sum(plant.model.inertias[j].mass for j in range(1, plant.model.njoints)))
    return out
