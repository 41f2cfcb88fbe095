"""A(z) = k ln(cosh z)/tanh z and dA/dz: accurate near the removable singularity, finite far out."""

from __future__ import annotations

import mpmath
import numpy as np
import pytest

from armbound.kernels import arrays
from armbound.kernels.constants import SERIES_THRESHOLD

mpmath.mp.dps = 50


def logcosh(z):
    """``ln(cosh(z))`` over an array, as the package computes it (:mod:`armbound.kernels.arrays`)."""
    return np.asarray(arrays.logcosh(np.asarray(z, dtype=float)))


def a_function(z, k):
    """``A_i = k_i ln(cosh z_i) / tanh(z_i)`` (eq. 18) over arrays, as the package computes it."""
    return np.asarray(k, dtype=float) * arrays.a_over_k(np.asarray(z, dtype=float))


def a_derivative(z, k):
    """``dA_i/dz_i`` over arrays, as the package computes it."""
    return np.asarray(k, dtype=float) * arrays.da_over_k(np.asarray(z, dtype=float))


def a_exact(z: float) -> float:
    z = mpmath.mpf(z)
    return float(mpmath.log(mpmath.cosh(z)) / mpmath.tanh(z))


def da_exact(z: float) -> float:
    z = mpmath.mpf(z)
    t = mpmath.tanh(z)
    return float(1 - mpmath.log(mpmath.cosh(z)) * (1 - t**2) / t**2)


ZS = np.concatenate([np.logspace(-12, 2.8, 120), [SERIES_THRESHOLD * (1 - 1e-12), SERIES_THRESHOLD]])
ZS = np.concatenate([ZS, -ZS])


def test_a_function_matches_closed_form():
    """Relative error below 1e-13 against 50-digit arithmetic for |z| in [1e-12, 630]."""
    got = a_function(ZS, np.ones_like(ZS))
    exp = np.array([a_exact(z) for z in ZS])
    np.testing.assert_allclose(got, exp, rtol=1e-13, atol=0)


def test_a_derivative_matches_closed_form():
    """dA/dz to 1e-13 (relative) against 50-digit arithmetic; k/2 at z = 0."""
    got = a_derivative(ZS, np.ones_like(ZS))
    exp = np.array([da_exact(z) for z in ZS])
    np.testing.assert_allclose(got, exp, rtol=1e-13, atol=0)
    assert a_derivative(np.array([0.0]), np.array([3.0]))[0] == 1.5
    assert a_function(np.array([0.0]), np.array([3.0]))[0] == 0.0


def test_derivative_is_the_derivative():
    """dA/dz agrees with a central difference of A (step 1e-6, tol 1e-8) across the threshold."""
    z = np.array([-3.0, -0.2, -2e-4, -1e-4, -5e-5, 0.0, 5e-5, 1e-4, 2e-4, 0.7, 4.0])
    k = np.full_like(z, 7.0)
    h = 1e-6
    fd = (a_function(z + h, k) - a_function(z - h, k)) / (2 * h)
    np.testing.assert_allclose(a_derivative(z, k), fd, rtol=0, atol=1e-8 * 7)


@pytest.mark.parametrize("z", [1e3, 1e6, 1e12, 1e300, -1e6, -1e300])
def test_finite_for_huge_arguments(z):
    """No overflow: A ~ k (|z| - ln 2) sign z, dA/dz -> k."""
    k = np.array([2.0])
    a = a_function(np.array([z]), k)[0]
    assert np.isfinite(a)
    np.testing.assert_allclose(a, 2.0 * np.sign(z) * (abs(z) - np.log(2.0)), rtol=1e-15)
    assert a_derivative(np.array([z]), k)[0] == pytest.approx(2.0, rel=1e-15)


def test_logcosh_closed_form():
    z = np.array([1e-8, 1e-3, 0.5, 0.999999, 1.0, 3.0, 40.0, 800.0])
    exp = [float(mpmath.log(mpmath.cosh(mpmath.mpf(x)))) for x in z]
    np.testing.assert_allclose(logcosh(z), exp, rtol=1e-14)
    np.testing.assert_allclose(logcosh(-z), exp, rtol=1e-14)


def test_compiled_errors_match_closed_forms():
    """The compiled backstepping errors (eq. 16-18) against their closed forms in 50-digit
    arithmetic: z1 = q - q_d, alpha = q_d' - k ln(cosh z1) / tanh z1, z2 = q' - alpha and
    alpha' = -k dA/dz1 (q' - q_d') + q_d'', for the paper's reference written out
    (0.5 sin t, 0.6 cos t, 0.7 sin t)."""
    from armbound.kernels.loop import backstep_errors

    k = np.array([100.0, 3.0, 0.5])
    rng = np.random.default_rng(12)
    for scale in (1e-7, 1e-3, 0.3, 50.0):
        for _ in range(20):
            t = rng.uniform(0, 20)
            qd = np.array([0.5 * np.sin(t), 0.6 * np.cos(t), 0.7 * np.sin(t)])
            dqd = np.array([0.5 * np.cos(t), -0.6 * np.sin(t), 0.7 * np.cos(t)])
            ddqd = -qd
            q = qd + rng.normal(scale=scale, size=3)
            dq = rng.normal(size=3)
            z1, z2, alpha, dalpha = (np.empty(3) for _ in range(4))
            backstep_errors(q, dq, qd, dqd, ddqd, k, z1, z2, alpha, dalpha)
            e = q - qd
            want_alpha = dqd - k * np.array([a_exact(x) for x in e])
            want_dalpha = -k * np.array([da_exact(x) for x in e]) * (dq - dqd) + ddqd
            np.testing.assert_allclose(z1, e, rtol=1e-15, atol=1e-15)
            np.testing.assert_allclose(alpha, want_alpha, rtol=1e-13, atol=1e-14)
            np.testing.assert_allclose(z2, dq - want_alpha, rtol=1e-13, atol=1e-13)
            np.testing.assert_allclose(dalpha, want_dalpha, rtol=1e-13, atol=1e-13)


def test_an_edit_of_the_shared_equations_drops_the_kernels_cache(tmp_path):
    """numba keys a kernel's cache on its own file only; the kernels inline equations.py, so an
    edit there must drop the cache index (else the old compiled code would run): the index goes
    when a shared file changes, and stays while none does."""
    from armbound.kernels import _SHARED, _drop_stale_cache

    for name in _SHARED:
        (tmp_path / name).write_text(f"# {name}\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    index = cache / "loop.ref_at-1.py311.nbi"
    _drop_stale_cache(tmp_path)  # first sight: no stamp yet, so the index cannot be trusted
    index.write_bytes(b"index")
    _drop_stale_cache(tmp_path)
    assert index.exists()
    (tmp_path / "equations.py").write_text("# an edited equation\n")
    _drop_stale_cache(tmp_path)
    assert not index.exists()
