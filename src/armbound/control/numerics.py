"""Finite-everywhere numerics for the backstepping design.

The virtual control of the paper uses ``A(z) = k ln(cosh z) / tanh(z)`` and its derivative.
Both have a removable singularity at ``z = 0`` and ``cosh`` overflows for ``|z| > 710``; the
functions here use a series near zero and an overflow-free log-cosh elsewhere, so they are finite
and accurate to a few ulp for every finite input.
"""

from __future__ import annotations

import numpy as np

from ..kernels.constants import SERIES_THRESHOLD  # one value for the NumPy path and the kernels

_LOG2 = float(np.log(2.0))


def logcosh(z: np.ndarray | float) -> np.ndarray:
    """``ln(cosh(z))`` without overflow and without cancellation near 0.

    For ``|z| < 1``: ``log1p(2 sinh^2(z/2))`` (since ``cosh z - 1 = 2 sinh^2(z/2)``);
    otherwise ``|z| + log1p(exp(-2|z|)) - ln 2``.
    """
    z = np.asarray(z, dtype=float)
    a = np.abs(z)
    small = a < 1.0
    with np.errstate(over="ignore"):
        s = np.sinh(0.5 * np.where(small, z, 0.0))
    near = np.log1p(2.0 * s * s)
    far = a + np.log1p(np.exp(-2.0 * a)) - _LOG2
    return np.where(small, near, far)


def sech2(z: np.ndarray | float) -> np.ndarray:
    """``1 - tanh^2(z) = 4 e^{-2|z|} / (1 + e^{-2|z|})^2``, without overflow."""
    a = np.abs(np.asarray(z, dtype=float))
    e = np.exp(-2.0 * a)
    return 4.0 * e / (1.0 + e) ** 2


def a_function(z: np.ndarray, k: np.ndarray) -> np.ndarray:
    """``A_i = k_i ln(cosh z_i) / tanh(z_i)`` (paper eq. 18), finite for all finite ``z``.

    ``A_i ~ k_i (z/2 + z^3/12 - z^5/60)`` near 0 and ``A_i ~ k_i (|z| - ln 2) sign(z)`` for large
    ``|z|``. Units follow ``k`` ([1/s]) times ``z`` ([rad] or [m]).
    """
    z = np.asarray(z, dtype=float)
    small = np.abs(z) < SERIES_THRESHOLD
    safe = np.where(small, 1.0, z)
    direct = logcosh(safe) / np.tanh(safe)
    zs = np.where(small, z, 0.0)
    z2 = zs * zs
    series = zs * (0.5 + z2 * (1.0 / 12.0 - z2 / 60.0))
    return np.asarray(k, dtype=float) * np.where(small, series, direct)


def a_derivative(z: np.ndarray, k: np.ndarray) -> np.ndarray:
    """``dA_i/dz_i = k_i [1 - ln(cosh z) (1 - tanh^2 z) / tanh^2 z]``; equals ``k_i / 2`` at 0.

    Series near 0: ``k (1/2 + z^2/4 - z^4/12)``. Tends to ``k`` for large ``|z|``.
    """
    z = np.asarray(z, dtype=float)
    small = np.abs(z) < SERIES_THRESHOLD
    safe = np.where(small, 1.0, z)
    t = np.tanh(safe)
    direct = 1.0 - logcosh(safe) * sech2(safe) / (t * t)
    zs = np.where(small, z, 0.0)
    z2 = zs * zs
    series = 0.5 + z2 * (0.25 - z2 / 12.0)
    return np.asarray(k, dtype=float) * np.where(small, series, direct)
