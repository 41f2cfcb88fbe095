"""Compiled kernels (numba): the method's equations, each written once (:mod:`.equations`), and
the loops around them: the closed loop's right-hand sides and the sampled-data step
(:mod:`.loop`), the RODAS4 stages of the implicit engine (:mod:`.rosenbrock`) and the ufuncs the
NumPy-facing code calls (:mod:`.arrays`). They are the production path of every engine and
controller; they never import pinocchio (the plant's dynamics are passed in as arrays).

numba keys its cache of a kernel on the kernel's own source file, but the kernels inline the
functions of equations.py and constants.py and read the bundles' types: an edit there would
leave stale compiled code. :func:`_drop_stale_cache` therefore drops this folder's cache index
whenever those files change (a hash kept beside the cache), so the kernels recompile.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

_SHARED = ("equations.py", "constants.py", "bundles.py")


def _drop_stale_cache(here: Path | None = None) -> None:
    """Delete the numba cache index of the kernels in ``here`` (this folder) when the shared
    sources changed since the last call; does nothing on a read-only install."""
    here = Path(__file__).parent if here is None else here
    try:
        digest = hashlib.sha256(b"".join((here / name).read_bytes() for name in _SHARED)).hexdigest()
        cache = here / "__pycache__"
        stamp = cache / "kernels.shared-sources"
        if stamp.is_file() and stamp.read_text() == digest:
            return
        for index in cache.glob("*.nbi"):
            index.unlink()
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:  # a read-only install: numba caches elsewhere, and nobody edits the sources
        pass


_drop_stale_cache()
