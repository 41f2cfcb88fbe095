"""One joint's sampled closed loop, linearised about the reference: its poles and its torque noise.

Near the reference (z1, z2 small, ``A(z1) = k z1 / 2 + O(z1^3)``, ``tanh x = x + O(x^3)``) the
bounded law (23)/(30)/(43) acting on the tracking error ``e = q - q_d`` is a PD law::

    mu = -K0 tanh(z1 / s0) - K1 tanh(z2) + (psi term)  ~  -(K0 / s0 + K1 k / 2) e - K1 v

where ``v`` is the controller's estimate of ``e'`` (the measured velocity minus ``q_d'``). The
compensation term changes slowly (it is learned, or it is the model's torque) and drops out of
the loop's poles. The joint seen by the loop is a double integrator ``m e'' = mu`` with ``m``
the inertia the loop meets (:func:`armbound.sim.rates.seen_inertia`). In a loop of period ``dt``
with zero-order hold, measurements ``y_k = e(k dt) + n_k`` (``n`` the encoder noise and
quantisation) that reach the controller ``d`` periods late, and a velocity estimate ``V(z)``::

    P(z) = dt^2 (z + 1) / (2 m (z - 1)^2)            the ZOH plant, torque to e
    C(z) = z^-d (Kp + K1 V(z)),  Kp = K0 / s0 + K1 k / 2   the law, from y to -mu
    V(z) = a (1 - z^-1) / (dt (1 - (1 - a) z^-1))    "difference": backward difference, filtered,
                                                      a = dt / (tau + dt)
    V(z) = [0 1/rho] (z I - Ad)^-1 Bd                "observer": eq. (41)-(42), discretised exactly
                                                      with the measurement held (as sampled)

and with the true velocity ("measured") the law reads ``e'`` sampled, ``dt / (m (z - 1))`` from
the torque. The closed loop's poles are the roots of ``den(P) den(C) + num(P) num(C)``; the torque's
response to the measurement noise is ``C / (1 + C P)``. :func:`analyse` returns both: the spectral
radius, the smallest damping ratio among the poles (``zeta = -Re(s) / |s|``, ``s = ln(z) / dt``), and
the RMS of the high-frequency torque (the torque minus its centred moving average over ``window``
[s], as :func:`armbound.io.results.high_frequency_fraction` measures it) that
white noise of the given RMS produces. Every quantity is a polynomial or a linear filter: no
approximation beyond the linearisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

#: The moving-average window [s] that separates high-frequency torque from the rest (21 ms: a
#: loop's chatter against the motion of an arm, whose references stay below about 10 Hz).
HF_WINDOW = 0.021


@dataclass(frozen=True)
class LoopAnalysis:
    """What :func:`analyse` finds for one joint.

    Attributes:
        radius: the largest pole magnitude (stable below 1).
        zeta: the smallest damping ratio among the poles (1 for a loop with only real poles in
            (0, 1); <= 0 when unstable).
        hf_torque: the RMS [N m] or [N] of the torque's high-frequency part driven by the noise
            (inf when unstable).
    """

    radius: float
    zeta: float
    hf_torque: float


def _velocity_filter(velocity: str, dt: float, tau: float, lambda1: float, rho: float):
    """``V(z)`` as (num, den) in powers of ``z^-1``."""
    if velocity == "difference":
        a = dt / (tau + dt)
        return np.array([a / dt, -a / dt]), np.array([1.0, -(1.0 - a)])
    if velocity == "observer":
        from scipy.linalg import expm

        A = np.array([[0.0, 1.0 / rho], [-1.0 / rho, -lambda1 / rho]])
        B = np.array([0.0, 1.0 / rho])
        ad = expm(A * dt)
        bd = np.linalg.solve(A, (ad - np.eye(2)) @ B)
        num, den = signal.ss2tf(ad, bd.reshape(2, 1), np.array([[0.0, 1.0 / rho]]), np.zeros((1, 1)))
        # ss2tf gives polynomials in z; as ratios of z^-1 polynomials of the same degree
        return np.asarray(num[0], float), np.asarray(den, float)
    raise ValueError(f"velocity must be 'difference' or 'observer' here, got {velocity!r}")


def _delay(num: np.ndarray, d: int) -> np.ndarray:
    return np.concatenate((np.zeros(d), num)) if d else num


def _polyadd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    n = max(len(a), len(b))
    return np.pad(a, (0, n - len(a))) + np.pad(b, (0, n - len(b)))


def loop_polynomials(
    m: float,
    dt: float,
    k0: float,
    k1: float,
    k: float,
    delay: int = 0,
    velocity: str = "difference",
    tau: float | None = None,
    lambda1: float = 1.0,
    rho: float | None = None,
    z1_scale: float = 1.0,
):
    """The closed loop of the module docstring as polynomials in ``z^-1``.

    Returns ``(char, noise_num)``: the characteristic polynomial (its roots in ``z`` are the
    poles: ``np.roots`` of it read as a polynomial in ``z``) and the numerator of the torque's
    response to measurement noise over the same denominator.
    """
    kp = k0 / z1_scale + 0.5 * k1 * k
    # the ZOH plant from the torque to e, in z^-1: dt^2 (z^-1 + z^-2) / (2 m (1 - z^-1)^2)
    p_num = np.array([0.0, 1.0, 1.0]) * dt * dt / (2.0 * m)
    p_den = np.array([1.0, -2.0, 1.0])
    if velocity == "measured":
        # mu = -z^-d (Kp e + K1 e'): with e' from the torque dt z^-1 / (m (1 - z^-1))
        # Kp P + K1 Pv over the common denominator (1 - z^-1)^2
        pv_num = np.convolve(np.array([0.0, dt / m]), np.array([1.0, -1.0]))
        loop_num = _delay(_polyadd(kp * p_num, k1 * pv_num), delay)
        char = _polyadd(p_den, loop_num)
        noise_num = -kp * _delay(p_den, delay)  # only q is noisy; the velocity sensor is not
        return char, noise_num
    if tau is None:
        tau = 2.0 * dt
    if rho is None:
        rho = dt
    v_num, v_den = _velocity_filter(velocity, dt, tau, lambda1, rho)
    c_num = _delay(_polyadd(kp * v_den, k1 * v_num), delay)
    c_den = v_den
    char = _polyadd(np.convolve(p_den, c_den), np.convolve(p_num, c_num))
    noise_num = -np.convolve(c_num, p_den)
    return char, noise_num


def analyse(
    m: float,
    dt: float,
    k0: float,
    k1: float,
    k: float,
    delay: int = 0,
    velocity: str = "difference",
    tau: float | None = None,
    lambda1: float = 1.0,
    rho: float | None = None,
    noise: float = 0.0,
    window: float = HF_WINDOW,
    fast: float = 0.0,
    z1_scale: float = 1.0,
) -> LoopAnalysis:
    """Poles and noise-driven high-frequency torque of one joint's sampled loop (module
    docstring). ``m`` [kg m^2] or [kg], ``dt`` [s], gains as in the gains file (``k`` is K),
    ``noise`` the RMS [rad] or [m] of the white measurement noise (noise and quantisation); the
    damping ratio is the smallest among the poles faster than ``fast`` [rad/s]."""
    char, noise_num = loop_polynomials(m, dt, k0, k1, k, delay, velocity, tau, lambda1, rho, z1_scale)
    char = np.trim_zeros(char, "b")
    poles = np.roots(char)  # a polynomial in z^-1 read forwards is one in z
    radius = float(np.max(np.abs(poles))) if poles.size else 0.0
    if not np.isfinite(radius) or radius >= 1.0:
        return LoopAnalysis(radius, 0.0, np.inf)
    live = poles[np.abs(poles) > 1e-12]  # a pole at 0 is a pure delay: it never rings
    s = np.log(live.astype(complex)) / dt
    mag = np.abs(s)
    keep = mag > fast
    zeta = float(np.min(-s.real[keep] / mag[keep])) if np.any(keep) else 1.0
    hf = 0.0
    if noise > 0.0:
        steps = max(3, int(round(window / dt)) | 1)  # odd: the metric's centred average
        # the torque's response to unit white noise, then minus its centred moving average
        n_imp = int(min(2e4, max(50.0 * steps, 20.0 / max(1e-12, -np.log(radius)))))
        half = steps // 2
        imp = np.zeros(n_imp + half)
        imp[half] = 1.0  # the impulse late by half a window, so that the average can look ahead
        h = signal.lfilter(noise_num, char, imp)
        avg = signal.lfilter(np.full(steps, 1.0 / steps), [1.0], np.concatenate((h, np.zeros(half))))[half:]
        h_hf = h - avg
        hf = float(noise * np.sqrt(np.sum(h_hf * h_hf)))
    return LoopAnalysis(radius, zeta, hf)
