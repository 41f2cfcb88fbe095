"""Finite-everywhere numerics for the backstepping design, over arrays.

The virtual control of the paper uses ``A(z) = k ln(cosh z) / tanh(z)`` and its derivative.
Both have a removable singularity at ``z = 0`` and ``cosh`` overflows for ``|z| > 710``; they are
computed with a series near zero and an overflow-free log-cosh elsewhere, so they are finite and
accurate to a few ulp for every finite input. The equations themselves are written once, in
:mod:`armbound.kernels.equations`; these functions map them over arrays.
"""

from __future__ import annotations

import numpy as np

from ..kernels import arrays as _eq
from ..kernels.constants import SERIES_THRESHOLD  # noqa: F401 - re-exported: where the series takes over


def logcosh(z: np.ndarray | float) -> np.ndarray:
    """``ln(cosh(z))`` without overflow and without cancellation near 0.

    For ``|z| < 1``: ``log1p(2 sinh^2(z/2))`` (since ``cosh z - 1 = 2 sinh^2(z/2)``);
    otherwise ``|z| + log1p(exp(-2|z|)) - ln 2``.
    """
    return np.asarray(_eq.logcosh(np.asarray(z, dtype=float)))


def sech2(z: np.ndarray | float) -> np.ndarray:
    """``1 - tanh^2(z) = 4 e^{-2|z|} / (1 + e^{-2|z|})^2``, without overflow."""
    return np.asarray(_eq.sech2(np.asarray(z, dtype=float)))


def a_function(z: np.ndarray, k: np.ndarray) -> np.ndarray:
    """``A_i = k_i ln(cosh z_i) / tanh(z_i)`` (paper eq. 18), finite for all finite ``z``.

    ``A_i ~ k_i (z/2 + z^3/12 - z^5/60)`` near 0 and ``A_i ~ k_i (|z| - ln 2) sign(z)`` for large
    ``|z|``. Units follow ``k`` ([1/s]) times ``z`` ([rad] or [m]).
    """
    return np.asarray(k, dtype=float) * _eq.a_over_k(np.asarray(z, dtype=float))


def a_derivative(z: np.ndarray, k: np.ndarray) -> np.ndarray:
    """``dA_i/dz_i = k_i [1 - ln(cosh z) (1 - tanh^2 z) / tanh^2 z]``; equals ``k_i / 2`` at 0.

    Series near 0: ``k (1/2 + z^2/4 - z^4/12)``. Tends to ``k`` for large ``|z|``.
    """
    return np.asarray(k, dtype=float) * _eq.da_over_k(np.asarray(z, dtype=float))
