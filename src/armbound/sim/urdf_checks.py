"""Checks of a URDF before a run, with yourdfpy (Pinocchio stays the dynamics).

Errors (the run does not start): floating and planar joints (armbound needs one coordinate per
joint; a continuous joint is one angle, see :mod:`armbound.sim.plant`), mimic joints whose leader is
not locked, revolute or prismatic joints without a <limit>, negative or non-finite masses, a zero
mass with a non-zero inertia, inertia matrices that are not positive semi-definite (links that no
joint moves are not checked: they never enter the dynamics), meshes outside the URDF's folder and
the known package roots (see
:mod:`armbound.sim.meshes`), mesh files that do not exist (the replay draws them; a warning when
nothing will draw them). Warnings: movable links without mass or inertia, joints whose <limit>
gives no effort or velocity.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

_UNSUPPORTED = {
    "floating": "a floating base, which armbound does not support (fixed-base arms only)",
    "planar": "a planar joint, which armbound does not support",
}
_MOVABLE = ("revolute", "prismatic", "continuous")


def check_urdf(
    path: Path,
    package_dirs: Sequence[Path] = (),
    locked: tuple[str, ...] = (),
    meshes_required: bool = True,
    data: bytes | None = None,
    records: list | None = None,
) -> tuple[list[str], list[str]]:
    """``(errors, warnings)`` for the URDF at ``path``, each a short sentence. Joints in
    ``locked`` are fixed by the caller and not checked. ``meshes_required=False`` (nothing will
    draw the robot) makes a missing mesh a warning; a mesh outside the known roots stays an error.

    ``data``: the URDF's bytes, already read (else the file is read). ``records``: a list that
    gets an :class:`armbound.io.inputs.InputRecord` per mesh file read; with ``meshes_required``
    each mesh is also decoded now, so that a damaged mesh is an error before the run."""
    from ..io.inputs import read_input, record, why
    from .meshes import DECODED_TYPES, MeshError, decode, resolve

    robot, failure = _robot(path, data)
    if robot is None:
        return [failure], []
    errors: list[str] = []
    warnings: list[str] = []
    for kind, items in (("joint", robot["joints"]), ("link", robot["links"])):
        for item in items:
            name = item["name"] or ""
            if any(ord(c) < 32 or ord(c) == 127 for c in name) or len(name) > 200:
                errors.append(
                    f"{kind} {name[:60]!r} has a name armbound cannot write in one line "
                    "(a control character, or more than 200 characters)"
                )
    movable_children = _check_joints(robot["joints"], locked, errors, warnings)
    if not movable_children and not errors:
        errors.append("it has no revolute, prismatic or continuous joint to control")
    moved = _moved_links(robot["joints"], movable_children)
    seen: set[Path] = set()
    for link in robot["links"]:
        mass = link["mass"]
        inertia = np.asarray(link["inertia"], dtype=float)
        name = link["name"]
        if name not in moved:
            pass  # fixed to the base: its inertia never enters the dynamics
        elif not np.isfinite(mass) or mass < 0:
            errors.append(f"link {name!r} has mass {mass!r} kg")
        elif mass == 0 and np.all(np.isfinite(inertia)) and np.any(inertia):
            errors.append(f"link {name!r} has mass 0 kg but a non-zero inertia")
        finite = bool(np.all(np.isfinite(inertia)))
        if name in moved and not finite:
            errors.append(f"link {name!r} has a non-finite inertia")
        eig = np.linalg.eigvalsh(0.5 * (inertia + inertia.T)) if finite else np.zeros(3)
        if name in moved and eig.min() < -1e-9 * max(1.0, abs(eig).max()):
            errors.append(
                f"link {name!r} has an inertia that is not positive semi-definite "
                f"(principal moments {', '.join(f'{e:.3g}' for e in eig)} kg m^2)"
            )
        if name in movable_children and mass == 0 and not np.any(inertia):
            warnings.append(f"link {name!r} is moved by a joint but has neither mass nor inertia")
        for filename in link["meshes"]:
            try:
                real = resolve(filename, path, package_dirs)
                if real not in seen:
                    seen.add(real)
                    try:
                        blob = read_input(real, "mesh")
                    except OSError as exc:
                        raise MeshError(f"mesh {filename!r}: {why(exc)}") from None
                    if records is not None:
                        records.append(record("mesh", real, blob))
                    if meshes_required and real.suffix.lower().lstrip(".") in DECODED_TYPES:
                        decode(real, blob)
            except MeshError as exc:
                missing = " not found" in str(exc)
                (warnings if missing and not meshes_required else errors).append(
                    f"link {name!r}: {exc}" + (" (nothing will draw it)" if missing and not meshes_required else "")
                )
    return errors, warnings


def _check_joints(joints: list[dict], locked: tuple[str, ...], errors: list[str], warnings: list[str]) -> set[str]:
    """The joints' errors and warnings (appended), and the links that a joint not in ``locked``
    moves."""
    movable_children: set[str] = set()
    for j in joints:
        if j["name"] in locked:
            continue
        if j["type"] in _UNSUPPORTED:
            errors.append(f"joint {j['name']!r} is {_UNSUPPORTED[j['type']]}")
        if j["mimic"] is not None and j["type"] in _MOVABLE:
            if j["mimic"] in locked:
                continue  # locked with its leader
            errors.append(
                f"joint {j['name']!r} mimics {j['mimic']!r}; mimic joints are not supported "
                f"(lock {j['mimic']!r}, and armbound locks its followers with it)"
            )
        effort, velocity = j["effort"], j["velocity"]
        if j["type"] == "continuous":
            movable_children.add(j["child"])
            if not j["limit"] or effort is None or not effort > 0:
                warnings.append(f"joint {j['name']!r} has no effort limit")
            continue
        if j["type"] in ("revolute", "prismatic"):
            movable_children.add(j["child"])
            if not j["limit"]:
                errors.append(
                    f"joint {j['name']!r} is {j['type']} but has no <limit> (lower, upper, effort and velocity)"
                )
                continue
            if effort is None or not effort > 0:
                warnings.append(f"joint {j['name']!r} has no effort limit")
            if velocity is None or not velocity > 0:
                warnings.append(f"joint {j['name']!r} has no velocity limit")
    return movable_children


def _moved_links(joints: list[dict], movable_children: set[str]) -> set[str]:
    """Links below a joint that moves (not locked): the ones whose mass enters the dynamics."""
    below: dict[str, list[str]] = {}
    for j in joints:
        below.setdefault(j["parent"], []).append(j["child"])
    moved, stack = set(), list(movable_children)
    while stack:
        link = stack.pop()
        if link not in moved:
            moved.add(link)
            stack.extend(below.get(link, []))
    return moved


#: The version of what :func:`_summary` keeps, part of a cached summary's name.
SUMMARY_FORMAT = 1


def _summary(urdf) -> dict:
    """What the checks read of a URDF yourdfpy parsed, as plain JSON values: per joint its name,
    type, mimicked leader, whether it has a ``<limit>`` and its effort and velocity, child and
    parent; per link its name, mass [kg] (0 without one), inertia [kg m^2] (zeros without one)
    and the file names of its visual then collision meshes."""
    robot = urdf.robot

    def number(x):
        return None if x is None else float(x)

    joints = [
        {
            "name": j.name,
            "type": j.type,
            "mimic": None if j.mimic is None else j.mimic.joint,
            "limit": j.limit is not None,
            "effort": None if j.limit is None else number(j.limit.effort),
            "velocity": None if j.limit is None else number(j.limit.velocity),
            "child": j.child,
            "parent": j.parent,
        }
        for j in robot.joints
    ]
    links = []
    for link in robot.links:
        inertial = link.inertial
        mass = inertial.mass if inertial is not None and inertial.mass is not None else 0.0
        inertia = (
            np.asarray(inertial.inertia, dtype=float)
            if inertial is not None and inertial.inertia is not None
            else np.zeros((3, 3))
        )
        meshes = []
        for geom in [*link.visuals, *link.collisions]:
            mesh = getattr(geom.geometry, "mesh", None) if geom.geometry is not None else None
            if mesh is not None and mesh.filename:
                meshes.append(mesh.filename)
        links.append({"name": link.name, "mass": float(mass), "inertia": inertia.tolist(), "meshes": meshes})
    return {"joints": joints, "links": links}


def _robot(path: Path, data: bytes | None) -> tuple[dict | None, str]:
    """``(summary, "")`` of the URDF (:func:`_summary`), or ``(None, why yourdfpy cannot read
    it)``. With ``data`` (the URDF's bytes) the summary is cached on disk beside the decoded
    meshes (:func:`armbound.sim.meshes.cache_dir`), named by the bytes' SHA-256, so a later run
    of the same URDF does not import yourdfpy (nor trimesh, which it imports)."""
    import io
    import json

    where = None if data is None else _summary_file(data)
    if where is not None:
        try:
            robot = json.loads(where.read_text(encoding="utf-8"))
            if (
                isinstance(robot, dict)
                and isinstance(robot.get("joints"), list)
                and isinstance(robot.get("links"), list)
            ):
                return robot, ""
        except (OSError, ValueError):
            pass  # none kept, or unreadable: parse the URDF
    import yourdfpy

    try:
        urdf = yourdfpy.URDF.load(
            io.BytesIO(data) if data is not None else str(path),
            build_scene_graph=False,
            load_meshes=False,
            build_collision_scene_graph=False,
            load_collision_meshes=False,
        )
    except Exception as exc:  # yourdfpy raises plain KeyError/ValueError on malformed robots
        return None, f"yourdfpy cannot read it: {type(exc).__name__}: {exc}"
    robot = _summary(urdf)
    if where is not None:  # a read-only or full cache: the run goes on without it
        from .meshes import cache_write

        cache_write(where, lambda out: out.write(json.dumps(robot).encode("utf-8")))
    return robot, ""


def _summary_file(data: bytes) -> Path | None:
    """Where the summary of the URDF whose bytes are ``data`` is kept (``None``: no cache),
    named by their SHA-256, :data:`SUMMARY_FORMAT` and yourdfpy's version."""
    import hashlib

    from .meshes import cache_dir, installed_version

    folder = cache_dir("urdf")
    if folder is None:
        return None
    parser = installed_version("yourdfpy")
    return folder / f"{hashlib.sha256(data).hexdigest()}.v{SUMMARY_FORMAT}.yourdfpy-{parser}.json"
