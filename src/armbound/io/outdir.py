"""Output folders: names that stay names, folders armbound may write or delete, a lock against
two runs into one folder, and a fallback when a finished run cannot be written where it was asked.

Every folder armbound creates for a run, a comparison or a sweep holds a marker file,
``.armbound`` (JSON: what wrote it, and ``files``, the names armbound wrote there), written before
anything else. ``--overwrite`` works only in a folder with that marker, and removes only the files
the marker lists (a listed sub-folder only through its own marker), never an input of the
current run; a file armbound did not write stays, and if the run would write over it, the run is
refused. A sweep resumes only in a folder whose marker says sweep. While a run, a comparison or a
sweep writes, ``.armbound.lock`` holds its process id and the process's start time; a second
one into the same folder (or into a folder of a running comparison) is refused while that
process lives. A lock whose process is gone, or whose process id now belongs to another process
(a different start time), or that holds no valid process id, is stale and ignored.
"""

from __future__ import annotations

import json
import os
import tempfile
import unicodedata
from pathlib import Path

from ..errors import InputError

MARKER = ".armbound"
LOCK = ".armbound.lock"

#: What armbound writes into a folder, by name: a marker without ``files`` (written by an
#: older armbound) owns these.
KNOWN_OUTPUTS = frozenset(
    {
        "timeseries.npz",
        "timeseries.csv",
        "metrics.json",
        "network.npz",
        "gains.toml",
        "motion.html",
        "compare.json",
        "compare.csv",
        "sweep.json",
        "cases.jsonl",
        "sweep.csv",
        "sweep.parquet",
        *(
            f"{stem}.{ext}"
            for stem in (
                "tracking",
                "z1",
                "mu",
                "theta_norm",
                "velocity_estimate",
                "ee_path",
                "compare",
                "learned",
                "sweep",
                "sweep_heatmap",
            )
            for ext in ("png", "svg", "pdf")
        ),
    }
)
#: Sub-folders armbound writes (a comparison's variants), owned when they carry a marker.
KNOWN_FOLDERS = frozenset({"nn", "off", "twin", "model_based", "frozen", "zero"})


def check_name(name: str) -> str | None:
    """Why ``name`` cannot name a folder (``None``: it can). A name is one path component: no
    separator, not "." or "..", not absolute, no control character, at most 200 characters and
    200 bytes in UTF-8 (with armbound's date suffix it stays within a file system's 255)."""
    if not isinstance(name, str) or not name.strip():
        return "must be a non-empty string"
    if len(name) > 200:
        return f"is {len(name)} characters long; at most 200"
    if len(name.encode("utf-8", errors="replace")) > 200:  # a file system's name holds 255 bytes
        return f"is {len(name.encode('utf-8', errors='replace'))} bytes long in UTF-8; at most 200"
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
    if not 0 < pid < 2**22:  # above Linux's pid_max: no such process (os.kill would overflow)
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, OSError) as exc:
        return isinstance(exc, PermissionError)
    return True


def _start_time(pid: int) -> str | None:
    """The start time of process ``pid`` (clock ticks since boot, Linux's /proc), or ``None``
    where the system does not say."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2 :].split()
    return fields[19] if len(fields) > 19 else None


def _locked_by(folder: Path) -> int | None:
    """The live process that holds ``folder``'s lock, or ``None`` (no lock, or a stale one)."""
    try:
        text = (folder / LOCK).read_text(errors="replace")[:100].split()
        pid = int(text[0])
    except (OSError, ValueError, IndexError):
        return None
    if pid == os.getpid() or not _pid_alive(pid):
        return None
    started = text[1] if len(text) > 1 else None
    now = _start_time(pid)
    if started is not None and now is not None and started != now:
        return None  # the pid was reused by another process since the lock was taken
    return pid


def _holder(folder: Path) -> tuple[Path, int] | None:
    """A live lock on ``folder`` or on one of its sub-folders (a comparison's variants)."""
    pid = _locked_by(folder)
    if pid is not None:
        return folder, pid
    try:
        subs = [p for p in folder.iterdir() if p.is_dir() and not p.is_symlink()]
    except OSError:
        return None
    for sub in subs:
        pid = _locked_by(sub)
        if pid is not None:
            return sub, pid
    return None


def _owned(mark: dict) -> set[str]:
    files = mark.get("files")
    if isinstance(files, list):
        return {f for f in files if isinstance(f, str) and check_name(f) is None}
    return set(KNOWN_OUTPUTS | KNOWN_FOLDERS)  # a marker of an older armbound


def _is_input(p: Path, inputs: list[Path]) -> bool:
    try:
        real = p.resolve()
    except OSError:
        return True
    return any(i == real or i.is_relative_to(real) for i in inputs)


def _clear(folder: Path, inputs: list[Path]) -> list[str]:
    """Remove what ``folder``'s marker lists as armbound's, except the current run's inputs;
    returns the names that stay (the user's files, kept inputs)."""
    mark = _marker(folder) or {}
    owned = _owned(mark)
    kept = []
    for p in sorted(folder.iterdir()):
        if p.name in (MARKER, LOCK):
            continue
        if p.name not in owned or _is_input(p, inputs):
            kept.append(p.name)
            continue
        if p.is_dir() and not p.is_symlink():
            if _marker(p) is None:
                kept.append(p.name)  # a folder armbound did not make (no marker): never removed
                continue
            if _clear(p, inputs):
                kept.append(p.name)
                continue
            for q in (p / MARKER, p / LOCK):
                q.unlink(missing_ok=True)
            p.rmdir()
        else:
            p.unlink()
    if isinstance(mark.get("files"), list):
        _write_marker(folder, {**mark, "files": [f for f in mark["files"] if f in kept]})
    return kept


def _write_marker(folder: Path, mark: dict) -> None:
    tmp = folder / f"{MARKER}.tmp"
    tmp.write_text(json.dumps(mark) + "\n")
    os.replace(tmp, folder / MARKER)


def own(folder: Path, names, kind: str = "run") -> None:
    """Record ``names`` (files or sub-folders of ``folder``) as armbound's in its marker (made,
    of ``kind``, when the folder has none), so that ``--overwrite`` may remove them later."""
    folder = Path(folder)
    mark = _marker(folder) or {"kind": kind, "writer": "armbound", "files": []}
    old = mark.get("files")
    files: list = old if isinstance(old, list) else []
    new = [Path(n).name for n in names]
    mark["files"] = list(dict.fromkeys([*files, *new]))
    try:
        _write_marker(folder, mark)
    except OSError:
        pass  # the files are written; only a later --overwrite will not remove them


def prepare(
    folder: Path,
    kind: str,
    overwrite: bool,
    flag: str = "--out",
    resume: bool = False,
    inputs=(),
    writes=(),
) -> None:
    """Make ``folder`` ready for a ``kind`` ("run", "compare", "sweep") to write into, or raise
    :class:`InputError` (one line) without touching anything that is not armbound's.

    A new or empty folder is taken. A non-empty one is taken only with ``overwrite`` (then what
    its marker lists as armbound's is removed, except the files in ``inputs``, the current run's
    inputs) or, with ``resume``, when it is an earlier folder of the same kind; either way it
    must carry armbound's marker, and no live process may hold its lock or a sub-folder's. A
    file armbound did not write that has the name of one it will write (``writes``, default
    :data:`KNOWN_OUTPUTS`) is refused, before anything is removed. The folder is created and the
    marker written at once, so that a folder that cannot be written fails here, before the run."""
    folder = Path(folder)
    inputs = [Path(i).resolve() for i in inputs]
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{flag} {folder}: exists and is not a folder")
    if folder.is_dir():
        held = _holder(folder)
        if held is not None:
            where = "" if held[0] == folder else f" ({held[0].name}/)"
            raise InputError(f"{flag} {folder}: in use by another armbound process (pid {held[1]}, {LOCK}{where})")
        try:
            entries = [p for p in folder.iterdir() if p.name != LOCK]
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
                owned = _owned(mark)
                names = set(writes) or set(KNOWN_OUTPUTS | KNOWN_FOLDERS)
                clash = sorted(
                    p.name
                    for p in entries
                    if p.name in names and (p.name not in owned or (p.is_dir() and _marker(p) is None))
                )
                if clash:
                    raise InputError(
                        f"{flag} {folder}: holds {clash[0]!r}, which armbound did not write (its {MARKER} "
                        "marker does not list it) and would write over; move it, or choose another folder"
                    )
                try:
                    _clear(folder, inputs)
                except OSError as exc:
                    raise InputError(
                        f"{flag} {folder}: cannot empty it: {exc.strerror or exc.__class__.__name__}"
                    ) from None
            else:
                hint = "(use --overwrite)" if not resume else f"(it holds a {mark.get('kind')}; use --overwrite)"
                raise InputError(f"{flag} {folder}: folder exists and is not empty {hint}")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        mark = _marker(folder)
        if mark is None or (overwrite and mark.get("kind") != kind):
            files = mark.get("files", []) if mark is not None and isinstance(mark.get("files"), list) else []
            _write_marker(folder, {"kind": kind, "writer": "armbound", "files": files})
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
        (Path(folder) / LOCK).write_text(f"{os.getpid()} {_start_time(os.getpid()) or ''}\n")
    except OSError:
        pass  # prepare() has checked the folder is writable; a lost lock only weakens the guard


def unlock(folder: Path) -> None:
    """Remove ``folder``'s lock if this process holds it (another's, or none, is left alone)."""
    p = Path(folder) / LOCK
    try:
        if p.read_text().split()[:1] == [str(os.getpid())]:
            p.unlink()
    except OSError:
        pass


def fallback_folder(name: str) -> Path:
    """A new folder in the system's temporary directory for a run that could not be written where
    it was asked."""
    safe = name if check_name(name) is None else "run"
    return Path(tempfile.mkdtemp(prefix=f"armbound-{safe}-"))
