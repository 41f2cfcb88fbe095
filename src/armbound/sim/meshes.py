"""Where a URDF's meshes may come from, and what of them a shared page may carry.

**Containment.** A mesh named in a URDF is read only from a root armbound knows:

- the URDF's folder, and the package that holds it (the nearest folder above it with a
  ``package.xml``);
- the package folders given with the robot (example-robot-data's, for a robot loaded by name);
- the folders in ``ROS_PACKAGE_PATH``, when it is set.

``package://pkg/rest`` is looked up as ``root/pkg/rest`` under each root folder, as ``root/rest``
under a root named ``pkg``, in the URDF's own package when that is ``pkg`` (its folder's or its
``package.xml``'s name), and in the nearest folder above the URDF named ``pkg``; it must stay
inside the folder it was found in. No other folder is searched. A plain, ``file://`` or absolute
name is taken relative to the URDF and must end inside one of the roots. Symbolic links are followed
before the check, and ``..`` cannot leave a root. Anything else is a :class:`MeshError` that names
the mesh.

**Decoding.** :func:`decode` reads a mesh file (DAE, OBJ, STL, PLY, GLB) with trimesh and keeps
its vertices, faces, vertex normals and colours, and nothing else: no comments, names, paths or
textures of the file reach ``motion.html``. What it keeps is cached on disk (:func:`cache_dir`),
named by the SHA-256 of the file's bytes, so a later run reads the arrays instead of decoding
the file again, and an edited file is decoded afresh.
"""

from __future__ import annotations

import functools
import io
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..errors import MeshError

#: File types :func:`decode` reads (trimesh's names).
DECODED_TYPES = ("dae", "obj", "stl", "ply", "glb")


#: A ROS package name (REP 144, and the names found in practice: letters, digits, ``_``, ``-``, ``.``),
#: never empty, ``.`` or ``..``.
_PACKAGE_NAME = re.compile(r"(?!\.\.?$)[A-Za-z0-9_][A-Za-z0-9_.-]*")


def _package_root(urdf: Path) -> Path | None:
    """The nearest folder at or above the URDF's that holds a ``package.xml``."""
    here = urdf.parent.resolve()
    for folder in [here, *here.parents]:
        if (folder / "package.xml").is_file():
            return folder
    return None


def _package_name(root: Path) -> str:
    try:
        m = re.search(r"<name>\s*([^<\s]+)\s*</name>", (root / "package.xml").read_text(errors="replace"))
    except OSError:
        m = None
    return m.group(1) if m else root.name


def _ros_package_path() -> list[Path]:
    return [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]


def roots(urdf: Path, package_dirs: Sequence[str | Path] = ()) -> list[Path]:
    """The folders a mesh of ``urdf`` may be read from, resolved (see the module's docstring);
    a ``package://`` name may also resolve inside the nearest folder above the URDF named as its
    package."""
    out = [urdf.parent.resolve()]
    pkg = _package_root(urdf)
    if pkg is not None:
        out.append(pkg)
    out += [Path(d).resolve() for d in [*package_dirs, *_ros_package_path()]]
    return list(dict.fromkeys(out))


def installed_package_root(pkg: str) -> Path | None:
    """The folder of an installed Python package that holds the ROS package ``pkg``: example-robot-data's
    ``share`` folder for ``package://example-robot-data/...`` (a URDF copied out of its package
    finds its meshes there through ROS_PACKAGE_PATH); ``None`` when none holds it."""
    try:
        from example_robot_data import getModelPath

        robots = Path(getModelPath(".")).resolve()
    except Exception:  # noqa: BLE001 - not installed, or its files not found
        return None
    for root in (robots, *robots.parents[:3]):
        if (root / pkg).is_dir():
            return root
    return None


def _inside(path: Path, folders: Sequence[Path]) -> bool:
    return any(path == f or path.is_relative_to(f) for f in folders)


def resolve(filename: str, urdf: Path, package_dirs: Sequence[str | Path] = ()) -> Path:
    """The file a URDF's mesh ``filename`` names, resolved and inside a known root.

    Raises:
        MeshError: the file does not exist under any root ("not found"), or it lies outside every
        root ("outside ..."). The message names the mesh.
    """
    if not isinstance(filename, str) or not filename or any(ord(c) < 32 for c in filename):
        raise MeshError(f"mesh {filename!r}: not a file name")
    if filename.startswith("package://"):
        rest = filename[len("package://") :]
        pkg, _, tail = rest.partition("/")
        if not _PACKAGE_NAME.fullmatch(pkg):  # "package:///abs": an empty name would match "/"
            raise MeshError(
                f"mesh {filename!r}: {pkg!r} is not a package name (package://NAME/PATH, NAME a ROS package's name)"
            )
        if not tail or Path(tail).is_absolute():
            raise MeshError(f"mesh {filename!r}: no path inside package {pkg!r}")
        candidates: list[tuple[Path, Path]] = []  # (file, the root it must stay in)
        own = _package_root(urdf)
        if own is not None and pkg in (own.name, _package_name(own)):
            candidates.append((own / tail, own))
        here = urdf.parent.resolve()
        named = next((f for f in [here, *here.parents] if f.name and f.name == pkg), None)
        if named is not None:  # a description folder copied without its package.xml
            candidates.append((named / tail, named))
        for base in [Path(d).resolve() for d in [*package_dirs, *_ros_package_path()]]:
            candidates.append((base / pkg / tail, base))
            if base.name == pkg:
                candidates.append((base / tail, base))
        escaped = None
        for candidate, root in candidates:
            if candidate.is_file():
                real = candidate.resolve()
                if _inside(real, [root]):
                    return real
                escaped = real
        if escaped is not None:
            raise MeshError(f"mesh {filename!r} resolves to {escaped}, outside its package")
        where = (
            ", ".join(
                str(b)
                for b in [*([own] if own is not None else []), *[Path(d) for d in package_dirs], *_ros_package_path()]
            )
            or "no package folder"
        )
        installed = installed_package_root(pkg)
        hint = (
            f"it is installed in {installed}: set ROS_PACKAGE_PATH={installed}"
            if installed is not None
            else "set ROS_PACKAGE_PATH to the folder that holds it"
        )
        raise MeshError(f"mesh {filename!r} not found (package {pkg!r} looked up in {where}; {hint})")
    scheme = re.match(r"([A-Za-z][A-Za-z0-9+.-]*)://", filename)
    if scheme is not None and scheme.group(1).lower() != "file":
        raise MeshError(
            f"mesh {filename!r}: a {scheme.group(1)}:// name; only package://, file:// and file names are read"
        )
    name = filename[len("file://") :] if filename.startswith("file://") else filename
    candidate = Path(name) if Path(name).is_absolute() else urdf.parent / name
    if not candidate.is_file():
        raise MeshError(f"mesh {filename!r} not found")
    real = candidate.resolve()
    known = roots(urdf, package_dirs)
    if not _inside(real, known):
        raise MeshError(
            f"mesh {filename!r} is outside the URDF's folder and the known package roots "
            f"({', '.join(map(str, known))}); add its package to ROS_PACKAGE_PATH to allow it"
        )
    return real


@dataclass
class DecodedMesh:
    """A mesh's geometry and nothing else.

    Attributes:
        vertices: ``(V, 3)`` positions in the file's units scaled to metres (as in the file, before
            the URDF's ``scale``) [m].
        faces: ``(F, 3)`` vertex indices.
        normals: ``(V, 3)`` unit vertex normals.
        colors: ``(V, 3)`` RGB in [0, 1], or ``None`` when the mesh has one colour or none.
        color: the mesh's single colour (RGB in [0, 1]) when it has one, else ``None``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    colors: np.ndarray | None
    color: np.ndarray | None


#: Meshes decoded in this process, by (path, SHA-256 of the bytes): the pre-run check decodes
#: each mesh once, and the replay reuses it.
_DECODED: dict[tuple[Path, str], DecodedMesh] = {}


def decode(path: Path, data: bytes | None = None) -> DecodedMesh:
    """Read the mesh file at ``path`` (already resolved by :func:`resolve`); ``data``: its bytes,
    when already read.

    The file is handed to trimesh as bytes, so that nothing it references (textures, material
    libraries) is opened. Raises :class:`MeshError` for a type trimesh cannot read or a damaged file.
    """
    import hashlib

    from ..io.inputs import read_input, why

    kind = path.suffix.lower().lstrip(".")
    if kind not in DECODED_TYPES:
        raise MeshError(f"{path}: cannot draw a .{kind} mesh (known: {', '.join(DECODED_TYPES)})")
    if data is None:
        try:
            data = read_input(path, "mesh")
        except OSError as exc:
            raise MeshError(f"{path}: {why(exc)}") from None
    digest = hashlib.sha256(data).hexdigest()
    key = (path, digest)
    if key not in _DECODED:
        if len(_DECODED) > 256:
            _DECODED.clear()
        mesh = _read_cached(digest, kind)
        if mesh is None:
            mesh = _decode(path, kind, data)
            _write_cached(digest, kind, mesh)
        _DECODED[key] = mesh
    return _DECODED[key]


#: The version of what :func:`_decode` keeps, part of a cached mesh's name: a change to it makes
#: every older cached mesh unread.
CACHE_FORMAT = 1


def cache_dir(kind: str = "meshes") -> Path | None:
    """The folder of armbound's cache of ``kind`` (``meshes``: decoded meshes; ``urdf``: parsed
    URDFs): ``$ARMBOUND_CACHE_DIR/KIND``, else ``$XDG_CACHE_HOME/armbound/KIND``, else
    ``~/.cache/armbound/KIND``; ``None`` (no cache) when ``ARMBOUND_CACHE_DIR`` is set to the
    empty string."""
    own = os.environ.get("ARMBOUND_CACHE_DIR")
    if own is not None:
        return Path(own) / kind if own else None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "armbound" / kind


def _cache_file(digest: str, kind: str) -> Path | None:
    """Where the decoding of the mesh file whose bytes hash to ``digest`` is kept: named by the
    hash, the file type, :data:`CACHE_FORMAT` and trimesh's version (another trimesh may decode
    the same bytes otherwise), so an edited mesh file, whose bytes hash differently, is decoded
    afresh."""
    folder = cache_dir()
    if folder is None:
        return None
    return folder / f"{digest}.{kind}.v{CACHE_FORMAT}.trimesh-{installed_version('trimesh')}.npz"


@functools.cache
def installed_version(package: str) -> str:
    """The installed version of ``package`` (``"none"`` when it is not installed), looked up once
    per process."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return "none"


def _read_cached(digest: str, kind: str) -> DecodedMesh | None:
    """The cached decoding of the bytes hashing to ``digest``, or ``None`` (none kept, or a
    damaged one: the mesh is then decoded again)."""
    try:
        where = _cache_file(digest, kind)
        if where is None or not where.is_file():
            return None
        with np.load(where, allow_pickle=False) as z:
            arrays = {k: np.array(z[k]) for k in z.files}
        v, f, nrm = arrays["vertices"], arrays["faces"], arrays["normals"]
        colors, color = arrays.get("colors"), arrays.get("color")
        ok = (
            v.ndim == 2
            and v.shape[1] == 3
            and v.dtype == np.float32
            and f.ndim == 2
            and f.shape[1] == 3
            and f.dtype == np.uint32
            and len(f) > 0
            and nrm.shape == v.shape
            and nrm.dtype == np.float32
            and (colors is None or (colors.shape == v.shape and colors.dtype == np.float32))
            and (color is None or (color.shape == (3,) and color.dtype == np.float32))
            and bool(f.max() < len(v))
            and bool(np.all(np.isfinite(v)) and np.all(np.isfinite(nrm)))
        )
        return DecodedMesh(v, f, nrm, colors, color) if ok else None
    except (OSError, ValueError, KeyError, EOFError):  # unreadable: decode the mesh again
        return None


def _write_cached(digest: str, kind: str, mesh: DecodedMesh) -> None:
    """Keep ``mesh`` in the cache (atomically; nothing happens when the cache cannot be written)."""
    where = _cache_file(digest, kind)
    if where is None:
        return
    arrays = {"vertices": mesh.vertices, "faces": mesh.faces, "normals": mesh.normals}
    if mesh.colors is not None:
        arrays["colors"] = mesh.colors
    if mesh.color is not None:
        arrays["color"] = np.asarray(mesh.color, dtype=np.float32)
    # numpy's stub: the names could be allow_pickle
    cache_write(where, lambda out: np.savez(out, **arrays))  # type: ignore[arg-type]


def cache_write(where: Path, write: Callable[[BinaryIO], object]) -> bool:
    """Write a cache entry: ``write(out)`` fills a temporary file beside ``where`` (its folders
    made), which then replaces ``where`` at once, so a reader finds the old entry or the whole new
    one. A cache that cannot be written (read-only, full) is no error: the entry is not kept and
    the result is False."""
    import tempfile

    try:
        where.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=where.parent, prefix=".tmp-", suffix=where.suffix)
        try:
            with os.fdopen(fd, "wb") as out:
                write(out)
            os.replace(tmp, where)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        return False
    return True


def _decode(path: Path, kind: str, data: bytes) -> DecodedMesh:
    import trimesh

    try:
        mesh = trimesh.load(io.BytesIO(data), file_type=kind, force="mesh")
    except Exception as exc:  # noqa: BLE001 - trimesh and its readers raise many kinds
        raise MeshError(
            f"{path}: cannot decode the mesh ({type(exc).__name__}: {' '.join(str(exc).split())[:160]})"
        ) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise MeshError(f"{path}: the mesh has no triangles")
    vertices = np.asarray(mesh.vertices, dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.uint32)
    normals = np.asarray(mesh.vertex_normals, dtype=np.float32)
    colors = color = None
    visual = mesh.visual
    try:
        if isinstance(visual, trimesh.visual.TextureVisuals):  # a texture, sampled into colours
            rgba = np.asarray(visual.to_color().vertex_colors)
        elif visual is not None and visual.kind is not None:  # colours of its own (kind None: none given)
            rgba = np.asarray(visual.vertex_colors)
        else:
            rgba = np.zeros((0,))
    except Exception:  # noqa: BLE001 - a visual trimesh cannot turn into colours: draw it plain
        rgba = np.zeros((0,))
    if rgba.ndim == 1 and rgba.size >= 3:
        color = rgba[:3].astype(np.float32) / 255.0
    elif rgba.ndim == 2 and rgba.shape[0] == len(vertices):
        rgb = rgba[:, :3].astype(np.float32) / 255.0
        if np.all(rgb == rgb[0]):
            color = rgb[0]
        else:
            colors = rgb
    if not (np.all(np.isfinite(vertices)) and np.all(np.isfinite(normals))):
        raise MeshError(f"{path}: the mesh has non-finite vertices")
    return DecodedMesh(vertices, faces, normals, colors, color)
