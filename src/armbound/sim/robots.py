"""Standard robots by name, from example-robot-data (its URDFs, loaded into Pinocchio here).

**Which file.** example-robot-data's loader gives the URDF of each name. armbound checks the
file's identity against the name: the model in the name (``ur3`` in ``ur3`` or ``ur3_limited``)
must appear in the URDF's ``<robot name>`` or in its file name. When it does not and the
loader's folder holds ``<name>_robot.urdf`` or ``<name>.urdf`` whose robot is that model, that
file is loaded instead (example-robot-data 5.0.0 maps ``ur3`` to the UR5's file).

**Which robots.** A robot can be driven when its URDF has a revolute, prismatic or continuous
joint and:

- its loader gives it a fixed base, or
- its loader gives it a floating base but its movable joints form one serial chain (an arm on a
  free-flying or mobile body, such as the SO-100 and SO-101): armbound then drives the chain with
  the body held fixed. Legged robots and humanoids, whose joints branch into limbs, cannot be.

**What to lock** (:func:`joints_to_lock`): joints of end effectors and accessories (names with
finger, gripper, hand, jaw, wheel, caster, head or antenna, unless every joint has such a name),
mimic joints, and every movable joint off the longest chain of the rest. The chain left is what
armbound controls.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from os.path import join
from pathlib import Path

#: Joint names that belong to end effectors and accessories, locked by default.
ACCESSORY = re.compile(r"finger|gripper|hand|jaw|wheel|caster|head|antenna|suction", re.I)
MOVABLE = ("revolute", "prismatic", "continuous")


def _loaders() -> dict:
    import example_robot_data as erd

    return erd.ROBOTS


@dataclass
class Joint:
    """A URDF joint: its name, type, parent and child links."""

    name: str
    type: str
    parent: str
    child: str
    mimic: str | None


@dataclass
class RobotInfo:
    """What armbound makes of an example-robot-data robot.

    Attributes:
        name: the name in example-robot-data.
        urdf: its URDF (``None`` when it has none).
        package_dir: the folder that holds its package (for ``package://`` meshes).
        controlled: the joints armbound drives once ``lock`` is locked.
        lock: the joints a gains file must lock.
        problem: why armbound cannot drive it, or ``None``.
        note: a remark for the listing (a base held fixed, a file other than the loader's).
    """

    name: str
    urdf: Path | None
    package_dir: Path | None
    controlled: list[str] = field(default_factory=list)
    lock: list[str] = field(default_factory=list)
    problem: str | None = None
    note: str = ""


def urdf_joints(urdf: Path) -> tuple[str, list[Joint]]:
    """``(robot name, joints)`` of a URDF, as written."""
    root = ET.parse(urdf).getroot()
    joints = []
    for j in root.iter("joint"):
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            continue
        mimic = j.find("mimic")
        joints.append(
            Joint(
                j.get("name", ""),
                j.get("type", ""),
                parent.get("link", ""),
                child.get("link", ""),
                None if mimic is None else mimic.get("joint"),
            )
        )
    return root.get("name", ""), joints


def _chains(joints: list[Joint]) -> list[list[Joint]]:
    """Every root-to-leaf path of the kinematic tree, as the list of its movable joints."""
    by_parent: dict[str, list[Joint]] = {}
    for j in joints:
        by_parent.setdefault(j.parent, []).append(j)
    children = {j.child for j in joints}
    roots = [p for p in by_parent if p not in children]
    paths: list[list[Joint]] = []

    def walk(link: str, path: list[Joint]) -> None:
        below = by_parent.get(link, [])
        if not below:
            paths.append(path)
        for j in below:
            walk(j.child, path + [j] if j.type in MOVABLE else path)

    for r in roots:
        walk(r, [])
    return paths


def _accessory_filter(joints: list[Joint]):
    """Whether a joint is armbound's to drive: movable, not a mimic joint, and not an accessory
    (unless every joint is named as one: a robot that is itself a finger or a hand)."""

    def movable(j: Joint) -> bool:
        return j.type in MOVABLE and j.mimic is None

    if not any(movable(j) and not ACCESSORY.search(j.name) for j in joints):
        return movable
    return lambda j: movable(j) and not ACCESSORY.search(j.name)


def joints_to_lock(joints: list[Joint]) -> tuple[list[str], list[str]]:
    """``(controlled, lock)``: the longest chain of movable joints that are not accessories or
    mimic joints, and every other movable joint (see the module docstring)."""
    drivable = _accessory_filter(joints)

    best: list[Joint] = []
    for path in _chains(joints):
        chain = [j for j in path if drivable(j)]
        if len(chain) > len(best):
            best = chain
    keep = {j.name for j in best}
    order = [j.name for j in joints if j.name in keep]
    return order, [j.name for j in joints if j.type in MOVABLE and j.name not in keep]


def is_serial(joints: list[Joint]) -> bool:
    """Whether the movable joints that are not accessories or mimic joints lie on one chain."""
    keep = _accessory_filter(joints)
    drivable = {j.name for j in joints if keep(j)}
    return any(drivable <= {j.name for j in path} for path in _chains(joints))


def _model_token(name: str) -> str:
    return name.split("_", 1)[0].lower()


def _identify(name: str, urdf: Path) -> tuple[Path, str]:
    """The URDF whose robot is ``name``'s model, and a note when it is not the loader's file."""
    token = _model_token(name)
    robot_name, _ = urdf_joints(urdf)
    if token in robot_name.lower() or token in urdf.stem.lower():
        return urdf, ""
    for candidate in (urdf.parent / f"{name}_robot.urdf", urdf.parent / f"{name}.urdf"):
        try:
            other, joints = urdf_joints(candidate)
        except (OSError, ET.ParseError):
            continue
        if joints and token in other.lower():
            return candidate, (
                f"example-robot-data's loader gives {urdf.name} (robot {robot_name!r}); armbound loads {candidate.name}"
            )
    return urdf, ""


def describe(name: str) -> RobotInfo:
    """What armbound makes of example-robot-data's ``name`` (see :class:`RobotInfo`).

    Raises:
        ValueError: unknown name (the message suggests the close known ones).
    """
    loaders = _loaders()
    if name not in loaders:
        raise ValueError(f"example-robot-data has no robot {name!r}; {suggest(name)}")
    loader = loaders[name]
    if not getattr(loader, "urdf_filename", None):
        return RobotInfo(name, None, None, problem="it comes as SDF only; armbound reads URDF")
    from example_robot_data import getModelPath

    sub = join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    try:
        model_path = Path(getModelPath(sub))
    except Exception as exc:  # noqa: BLE001 - example-robot-data raises IOError and others
        return RobotInfo(name, None, None, problem=f"example-robot-data cannot find its files ({exc})")
    package_dir = (model_path / ".." / "..").resolve()
    urdf, note = _identify(name, (model_path / sub).resolve())
    try:
        _, joints = urdf_joints(urdf)
    except (OSError, ET.ParseError) as exc:
        return RobotInfo(name, urdf, package_dir, problem=f"cannot read {urdf.name}: {exc}")
    if any(j.type == "floating" for j in joints):
        return RobotInfo(name, urdf, package_dir, problem="its URDF has a floating joint")
    controlled, lock = joints_to_lock(joints)
    info = RobotInfo(name, urdf, package_dir, controlled, lock, note=note)
    if not controlled:
        info.problem = "it has no revolute, prismatic or continuous joint to drive"
    elif getattr(loader, "free_flyer", False):
        if is_serial(joints):
            info.note = "; ".join(filter(None, [note, "a floating base in example-robot-data, held fixed here"]))
        else:
            info.problem = (
                "a floating base whose joints branch into limbs (a legged robot or a humanoid), "
                "which armbound does not support (fixed-base arms only)"
            )
    return info


def suggest(name: str) -> str:
    """What to say of an unknown robot ``name``: the close known names (difflib), or where the
    known ones are listed."""
    import difflib

    close = difflib.get_close_matches(name, known_robots(), n=3, cutoff=0.5)
    ratio = [difflib.SequenceMatcher(None, name, c).ratio() for c in close]
    close = [c for c, r in zip(close, ratio) if r >= ratio[0] - 0.1]  # the best and those as close
    if close:
        return "did you mean " + " or ".join(repr(c) for c in close) + "? (`armbound robots` lists them all)"
    return "`armbound robots` lists the robots it has"


def known_robots() -> list[str]:
    """Names of the robots with a URDF in example-robot-data."""
    return sorted(name for name, loader in _loaders().items() if getattr(loader, "urdf_filename", None))


def robot_urdf(name: str) -> tuple[Path, Path]:
    """``(urdf_path, package_dir)`` of an example-robot-data robot armbound can drive.

    Raises:
        ValueError: unknown name (the message suggests the close known ones), or a robot armbound cannot
        drive (the message says why).
    """
    info = describe(name)
    if info.problem is not None:
        raise ValueError(f"{name!r}: {info.problem}")
    assert info.urdf is not None and info.package_dir is not None  # describe() sets both when there is no problem
    return info.urdf, info.package_dir


def package_dirs_of(urdf: Path) -> list[Path]:
    """The package folders armbound gives ``urdf`` when it is one of example-robot-data's (the
    folder that holds its packages), else none: what a run folder's ``package_dirs`` may say."""
    try:
        from example_robot_data import getModelPath

        robots = Path(getModelPath("")).resolve()
    except Exception:  # noqa: BLE001 - example-robot-data not installed, or without its robots
        return []
    real = Path(urdf).resolve()
    return [(robots / ".." / "..").resolve()] if real.is_relative_to(robots) else []
