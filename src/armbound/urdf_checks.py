"""Checks of a URDF before a run, with yourdfpy (Pinocchio stays the dynamics).

Errors (the run does not start): floating, planar and continuous joints (armbound needs one
coordinate per joint: nq == nv), mimic joints, revolute or prismatic joints without a <limit>,
negative or non-finite masses, a zero mass with a non-zero inertia, inertia matrices that are not
positive semi-definite, mesh files that do not exist (the replay draws them). Warnings: movable
links without mass or inertia, joints whose <limit> gives no effort or velocity.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_UNSUPPORTED = {
    "floating": "a floating base, which armbound does not support (fixed-base arms only)",
    "planar": "a planar joint, which armbound does not support",
    "continuous": "a continuous joint (two coordinates in Pinocchio), which armbound does not "
                  "support: make it revolute with limits",
}


def check_urdf(path: Path, package_dirs: list[Path] = (), locked: tuple[str, ...] = ()) -> tuple[list[str], list[str]]:
    """``(errors, warnings)`` for the URDF at ``path``, each a short sentence. Joints in
    ``locked`` are fixed by the caller and not checked."""
    import yourdfpy

    try:
        urdf = yourdfpy.URDF.load(str(path), build_scene_graph=False, load_meshes=False,
                                  build_collision_scene_graph=False, load_collision_meshes=False)
    except Exception as exc:  # yourdfpy raises plain KeyError/ValueError on malformed robots
        return [f"yourdfpy cannot read it: {type(exc).__name__}: {exc}"], []
    robot = urdf.robot
    errors, warnings = [], []
    movable_children = set()
    for j in robot.joints:
        if j.name in locked:
            continue
        if j.type in _UNSUPPORTED:
            errors.append(f"joint {j.name!r} is {_UNSUPPORTED[j.type]}")
        if j.mimic is not None:
            errors.append(f"joint {j.name!r} mimics {j.mimic.joint!r}; mimic joints are not supported")
        if j.type in ("revolute", "prismatic"):
            movable_children.add(j.child)
            lim = j.limit
            if lim is None:
                errors.append(f"joint {j.name!r} is {j.type} but has no <limit> (lower, upper, effort "
                              "and velocity)")
                continue
            if lim.effort is None or not lim.effort > 0:
                warnings.append(f"joint {j.name!r} has no effort limit")
            if lim.velocity is None or not lim.velocity > 0:
                warnings.append(f"joint {j.name!r} has no velocity limit")
    if not movable_children and not errors:
        errors.append("it has no revolute or prismatic joint to control")
    for link in robot.links:
        inertial = link.inertial
        mass = inertial.mass if inertial is not None and inertial.mass is not None else 0.0
        inertia = (np.asarray(inertial.inertia, dtype=float) if inertial is not None and inertial.inertia is not None
                   else np.zeros((3, 3)))
        if not np.isfinite(mass) or mass < 0:
            errors.append(f"link {link.name!r} has mass {mass!r} kg")
        elif mass == 0 and np.all(np.isfinite(inertia)) and np.any(inertia):
            errors.append(f"link {link.name!r} has mass 0 kg but a non-zero inertia")
        if not np.all(np.isfinite(inertia)):
            errors.append(f"link {link.name!r} has a non-finite inertia")
            continue
        eig = np.linalg.eigvalsh(0.5 * (inertia + inertia.T))
        if eig.min() < -1e-9 * max(1.0, abs(eig).max()):
            errors.append(f"link {link.name!r} has an inertia that is not positive semi-definite "
                          f"(principal moments {', '.join(f'{e:.3g}' for e in eig)} kg m^2)")
        if link.name in movable_children and mass == 0 and not np.any(inertia):
            warnings.append(f"link {link.name!r} is moved by a joint but has neither mass nor inertia")
        for geom in [*link.visuals, *link.collisions]:
            mesh = getattr(geom.geometry, "mesh", None) if geom.geometry is not None else None
            if mesh is not None and mesh.filename and _resolve(mesh.filename, path, package_dirs) is None:
                errors.append(f"link {link.name!r}: mesh {mesh.filename!r} not found")
    return errors, warnings


def _resolve(filename: str, urdf: Path, package_dirs) -> Path | None:
    """The mesh file, or None. ``package://pkg/rest`` is looked up in ``package_dirs`` and in the
    URDF's parent folders; other names are relative to the URDF."""
    if filename.startswith("package://"):
        rest = filename[len("package://"):]
        for base in [*package_dirs, *urdf.resolve().parents]:
            candidate = Path(base) / rest
            if candidate.is_file():
                return candidate
        return None
    if filename.startswith("file://"):
        filename = filename[len("file://"):]
    candidate = Path(filename) if Path(filename).is_absolute() else urdf.parent / filename
    return candidate if candidate.is_file() else None
