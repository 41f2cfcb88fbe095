"""Reading an input file once: a regular file within a size cap, its bytes and their SHA-256.

Every file a run reads (the gains file, its URDF and meshes, a trajectory file, a network file,
a sweep file) goes through :func:`read_input`: a FIFO, a device (``/dev/zero``) or a directory
is refused before it is opened for reading, and a file above its cap is refused before it is
read. The bytes read are the ones parsed, copied into the run folder and hashed into
``metrics.json`` (:class:`InputRecord`), so that what a run folder says it ran is what it ran,
whatever happens to the files on disk later.
"""

from __future__ import annotations

import hashlib
import os
import stat
from dataclasses import dataclass
from pathlib import Path

#: Size caps [bytes] per kind of input.
CAPS = {
    "gains": 4 * 2**20,
    "sweep": 4 * 2**20,
    "urdf": 64 * 2**20,
    "mesh": 256 * 2**20,
    "reference": 512 * 2**20,
    "network": 512 * 2**20,
    "metrics": 16 * 2**20,
    "timeseries": 2 * 2**30,
}


class InputFileError(OSError):
    """A file that is not a regular file, or is above its cap (the message says which)."""


@dataclass(frozen=True)
class InputRecord:
    """One input of a run, as read.

    Attributes:
        role: what it is (``gains``, ``urdf``, ``mesh``, ``reference``, ``network``).
        path: where it was read from (resolved).
        sha256: the hash of the bytes read (hex).
        size: their length [bytes].
    """

    role: str
    path: str
    sha256: str
    size: int

    def as_dict(self) -> dict:
        """The record as ``metrics.json`` stores it (the size under ``bytes``)."""
        return {"role": self.role, "path": self.path, "sha256": self.sha256, "bytes": self.size}


def _human(n: int) -> str:
    return f"{n / 2**20:.0f} MiB" if n >= 2**20 else f"{n} bytes"


def read_input(path: str | Path, role: str, cap: int | None = None) -> bytes:
    """The bytes of the regular file ``path``, at most ``cap`` (default :data:`CAPS` [role]).

    Raises:
        FileNotFoundError: no such file.
        InputFileError: a directory, FIFO, device or socket, or a file above the cap; the
            message is one short sentence without the path.
        OSError: the file cannot be read.
    """
    limit = CAPS.get(role, 64 * 2**20) if cap is None else cap
    st = os.stat(path)  # follows symbolic links; does not open (a FIFO does not block here)
    if stat.S_ISDIR(st.st_mode):
        raise InputFileError("is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        kind = (
            "a FIFO"
            if stat.S_ISFIFO(st.st_mode)
            else "a device"
            if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
            else "not a regular file"
        )
        raise InputFileError(f"is {kind}, not a regular file")
    if st.st_size > limit:
        raise InputFileError(f"is {_human(st.st_size)}, above the {_human(limit)} armbound reads for a {role} file")
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # replaced between the stat and the open
            raise InputFileError("is not a regular file")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(limit + 1)
    finally:
        os.close(fd)
    if len(data) > limit:
        raise InputFileError(f"is above the {_human(limit)} armbound reads for a {role} file")
    return data


def record(role: str, path: str | Path, data: bytes) -> InputRecord:
    """The :class:`InputRecord` of ``data`` read from ``path``."""
    return InputRecord(role, str(Path(path).resolve()), hashlib.sha256(data).hexdigest(), len(data))


def why(exc: OSError) -> str:
    """A short reason for an error of :func:`read_input`."""
    if isinstance(exc, InputFileError):
        return str(exc)
    if isinstance(exc, FileNotFoundError):
        return "no such file"
    if isinstance(exc, IsADirectoryError):
        return "is a directory, not a file"
    return f"cannot read: {exc.strerror or exc.__class__.__name__}"
