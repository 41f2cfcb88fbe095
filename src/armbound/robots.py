"""Standard robots by name, from example-robot-data (its URDFs, loaded into Pinocchio here)."""

from __future__ import annotations

from os.path import join
from pathlib import Path


def _loaders() -> dict:
    import example_robot_data as erd

    return erd.ROBOTS


def known_robots() -> list[str]:
    """Names of the fixed-base robots with a URDF in example-robot-data."""
    return sorted(name for name, loader in _loaders().items()
                  if getattr(loader, "urdf_filename", None) and not getattr(loader, "free_flyer", False))


def robot_urdf(name: str) -> tuple[Path, Path]:
    """``(urdf_path, package_dir)`` of an example-robot-data robot.

    Raises:
        ValueError: unknown name (the message lists the known ones), a floating-base robot, or one
        described by SDF only.
    """
    loaders = _loaders()
    if name not in loaders:
        raise ValueError(f"example-robot-data has no robot {name!r}; known: {', '.join(known_robots())}")
    loader = loaders[name]
    if getattr(loader, "free_flyer", False):
        raise ValueError(f"{name!r} has a floating base, which armbound does not support (fixed-base arms only)")
    if not getattr(loader, "urdf_filename", None):
        raise ValueError(f"{name!r} comes as SDF only; armbound reads URDF")
    from example_robot_data import getModelPath

    sub = join(loader.path, loader.urdf_subpath, loader.urdf_filename)
    model_path = Path(getModelPath(sub))
    return model_path / sub, (model_path / ".." / "..").resolve()
