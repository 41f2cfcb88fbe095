"""Output folders: names that stay names, folders armbound may write or delete, a lock against
two runs into one folder, and a fallback when a finished run cannot be written where it was asked.

Every folder armbound creates for a run, a comparison or a sweep holds a marker file,
``.armbound`` (JSON: what wrote it), written before anything else. ``--overwrite`` removes only a
folder with that marker; a sweep resumes only in a folder whose marker says sweep. While a run
writes, ``.armbound.lock`` holds its process id; a second run into the same folder is refused
while that process lives.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import unicodedata
from pathlib import Path

from ..errors import InputError

MARKER = ".armbound"
LOCK = ".armbound.lock"


def check_name(name: str) -> str | None:
    """Why ``name`` cannot name a folder (``None``: it can). A name is one path component: no
    separator, not "." or "..", not absolute, no control character, at most 200 characters."""
    if not isinstance(name, str) or not name.strip():
        return "must be a non-empty string"
    if len(name) > 200:
        return f"is {len(name)} characters long; at most 200"
    if "/" in name or "\\" in name:
        return "must be a name, not a path: no '/' or '\\'"
    if name in (".", "..") or name.startswith(".."):
        return "must be a name, not '.' or '..'"
    if any(unicodedata.category(c).startswith("C") for c in name):
        return "must not contain control characters"
    return None


def _marker(folder: Path) -> dict | None:
    try:
        data = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _locked_by(folder: Path) -> int | None:
    try:
        pid = int((folder / LOCK).read_text().strip())
    except (OSError, ValueError):
        return None
    return pid if pid != os.getpid() and _pid_alive(pid) else None


def prepare(folder: Path, kind: str, overwrite: bool, flag: str = "--out", resume: bool = False) -> None:
    """Make ``folder`` ready for a ``kind`` ("run", "compare", "sweep") to write into, or raise
    :class:`InputError` (one line) without touching anything that is not armbound's.

    A new or empty folder is taken. A non-empty one is taken only with ``overwrite`` (then
    emptied) or, with ``resume``, when it is an earlier folder of the same kind; either way it
    must carry armbound's marker, and no live process may hold its lock. The folder is created
    and the marker written at once, so that a folder that cannot be written fails here, before
    the run."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{flag} {folder}: exists and is not a folder")
    if folder.is_dir():
        pid = _locked_by(folder)
        if pid is not None:
            raise InputError(f"{flag} {folder}: in use by another armbound process (pid {pid}, {LOCK})")
        try:
            entries = [p for p in folder.iterdir()]
        except OSError as exc:
            raise InputError(f"{flag} {folder}: cannot read the folder: {exc.strerror or exc}") from None
        if entries:
            mark = _marker(folder)
            if mark is None:
                raise InputError(
                    f"{flag} {folder}: folder is not empty and armbound did not create it (no {MARKER} "
                    "marker); armbound writes only into a new or empty folder or one of its own"
                )
            if resume and mark.get("kind") == kind:
                pass
            elif overwrite:
                for p in entries:
                    if p.is_dir() and not p.is_symlink():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
            else:
                hint = "(use --overwrite)" if not resume else f"(it holds a {mark.get('kind')}; use --overwrite)"
                raise InputError(f"{flag} {folder}: folder exists and is not empty {hint}")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if _marker(folder) is None:
            (folder / MARKER).write_text(json.dumps({"kind": kind, "writer": "armbound"}) + "\n")
        probe = folder / ".armbound.probe"
        probe.write_bytes(b"armbound")
        probe.unlink()
    except OSError as exc:
        raise InputError(
            f"{flag} {folder}: cannot create or write the folder: {exc.strerror or exc.__class__.__name__}"
        ) from None


def lock(folder: Path) -> None:
    """Hold ``folder`` for this process (see :func:`prepare`); a compare variant's folder is made
    here, inside the comparison's prepared folder."""
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
        (Path(folder) / LOCK).write_text(f"{os.getpid()}\n")
    except OSError:
        pass  # prepare() has checked the folder is writable; a lost lock only weakens the guard


def unlock(folder: Path) -> None:
    p = Path(folder) / LOCK
    try:
        if p.read_text().strip() == str(os.getpid()):
            p.unlink()
    except OSError:
        pass


def fallback_folder(name: str) -> Path:
    """A new folder in the system's temporary directory for a run that could not be written where
    it was asked."""
    safe = name if check_name(name) is None else "run"
    return Path(tempfile.mkdtemp(prefix=f"armbound-{safe}-"))
