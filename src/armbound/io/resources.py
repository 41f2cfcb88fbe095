"""Files shipped with armbound: the bundled URDFs and the example gains files.

In a wheel they live in ``armbound/_data/{urdf,examples}``; in a source checkout (editable
install) they are the repository's top-level ``urdf/`` and ``examples/``.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError

#: The scenario ``armbound run`` runs without argument: the paper's Section IV-B.
DEFAULT_SCENARIO = "paper_state_feedback"


def data_root() -> Path:
    """Folder holding ``urdf/`` and ``examples/``."""
    here = Path(__file__).resolve().parents[1]  # the armbound package (this module is in armbound/io)
    for root in (here / "_data", here.parents[1]):
        if (root / "examples").is_dir() and (root / "urdf").is_dir():
            return root
    raise InputError(f"the bundled examples are missing from {here}: reinstall armbound")


def example_path(name: str) -> Path:
    """Path of a bundled gains file, by name (``paper_state_feedback``) or file name."""
    stem = name[:-5] if name.endswith(".toml") else name
    path = data_root() / "examples" / f"{stem}.toml"
    if not path.is_file():
        known = sorted(p.stem for p in (data_root() / "examples").glob("*.toml"))
        raise InputError(f"no bundled example {name!r}; known: {', '.join(known)}")
    return path


def urdf_path(name: str) -> Path:
    """Path of a bundled URDF (``rrp``)."""
    path = data_root() / "urdf" / f"{name}.urdf"
    if not path.is_file():
        raise InputError(f"no bundled URDF {name!r}")
    return path
