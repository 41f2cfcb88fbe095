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

import warnings
from dataclasses import dataclass

import numpy as np
from scipy import signal

#: The moving-average window [s] that separates high-frequency torque from the rest (21 ms: a
#: loop's chatter against the motion of an arm, whose references stay below about 10 Hz).
HF_WINDOW = 0.021
#: :func:`analyse_coupled` integrates the noise over this many frequencies in (0, pi] [rad/sample].
FREQUENCIES = 2048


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


def least_damped(poles: np.ndarray, dt: float, fast: float) -> tuple[float, int | None]:
    """The smallest damping ratio ``zeta = -Re(s) / |s|`` (``s = ln(z) / dt``) among the discrete
    ``poles`` faster than ``fast`` [rad/s], and that pole's index (1 and None when there is none).
    A pole at 0 is a pure delay: it never rings."""
    live = np.flatnonzero(np.abs(poles) > 1e-12)
    s = np.log(poles[live].astype(complex)) / dt
    mag = np.abs(s)
    keep = mag > fast
    if not np.any(keep):
        return 1.0, None
    damping = np.where(keep, -s.real / np.where(mag > 0, mag, 1.0), np.inf)
    least = int(np.argmin(damping))
    return float(damping[least]), int(live[least])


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
    zeta, _ = least_damped(poles, dt, fast)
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


# --- the coupled loop: every joint at once ----------------------------------------------------


@dataclass(frozen=True)
class CoupledAnalysis:
    """What :func:`analyse_coupled` finds for the joints of one arm at one pose.

    Attributes:
        radius: the largest pole magnitude of the coupled loop (stable below 1).
        zeta: the smallest damping ratio among its poles faster than ``fast``.
        hf_torque: per joint, the RMS [N m] or [N] of the torque's high-frequency part that the
            noise on every joint drives (inf when unstable).
        unstable: per joint, its share of the motion of the mode that is worst: the least stable
            one when the loop is unstable, else the least damped fast one (sums to 1).
    """

    radius: float
    zeta: float
    hf_torque: np.ndarray
    unstable: np.ndarray


def _controller_ss(dt, k0, k1, k, delay, velocity, tau, lambda1, rho, z1_scale):
    """One joint's law as a state-space block ``xc+ = A xc + B w, -mu = C xc + D w`` with
    ``w = [y, e']`` (the measured error and, for ``velocity = "measured"``, the true rate)."""
    kp = k0 / z1_scale + 0.5 * k1 * k
    if velocity == "measured":
        num_y = _delay(np.array([kp]), delay)
        num_v = _delay(np.array([k1]), delay)
        den = np.array([1.0])
    else:
        v_num, v_den = _velocity_filter(velocity, dt, tau if tau is not None else 2.0 * dt, lambda1, rho or dt)
        num_y = _delay(_polyadd(kp * v_den, k1 * v_num), delay)
        num_v = np.zeros(1)
        den = v_den
    size = max(len(num_y), len(num_v), len(den))
    # polynomials in z^-1 of one length are the same ratios as polynomials in z
    ny, nv, dd = (np.pad(p, (0, size - len(p))) for p in (num_y, num_v, den))
    if size == 1:
        return np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), np.array([[ny[0] / dd[0], nv[0] / dd[0]]])
    with warnings.catch_warnings():  # a strictly proper law's leading zero is no ill-conditioning
        warnings.simplefilter("ignore", signal.BadCoefficients)
        A, B, C, D = signal.tf2ss(np.vstack((ny, nv)), dd)
    # tf2ss: one input, two outputs; we need two inputs, one output: the transpose (dual) block
    return A.T, C.T, B.T, D.T


#: The modal form of :func:`_frequency_response` is used while the eigenvectors' condition
#: number stays below this (its relative error is about this times machine precision).
MODAL_CONDITION = 1e6


def _frequency_response(F, G, H, J, z, poles, modes) -> np.ndarray:
    """T(z) = H (z I - F)^-1 G + J at each of the points ``z``, shape ``(z.size, outputs,
    inputs)``. Through the eigenvectors of F (``poles``, ``modes`` from :func:`numpy.linalg.eig`)
    it costs O(points x outputs x states x inputs), against a dense solve per point; a nearly
    defective F (the condition number of ``modes`` above :data:`MODAL_CONDITION`) takes the
    solve."""
    if np.linalg.cond(modes) < MODAL_CONDITION:
        hv = H @ modes
        vg = np.linalg.solve(modes, G)
        r = 1.0 / (z[:, None] - poles[None, :])
        return (hv[None, :, :] * r[:, None, :]) @ vg + J
    zinv = z[:, None, None] * np.eye(F.shape[0]) - F
    return H @ np.linalg.solve(zinv, np.broadcast_to(G, (z.size, *G.shape))) + J


def coupled_law(n: int, dt: float, k0, k1, k, delay, velocity, tau, lambda1, rho, z1_scale=None):
    """Every joint's law as one block ``(Ac, Bc, Cc, Dc)`` (:func:`analyse_coupled`'s ``law``);
    it does not depend on the pose."""
    vec = [
        np.broadcast_to(np.asarray(v, float), (n,)) for v in (k0, k1, k, np.ones(n) if z1_scale is None else z1_scale)
    ]
    rhos = np.broadcast_to(np.asarray(dt if rho is None else rho, float), (n,))
    blocks = [
        _controller_ss(dt, vec[0][i], vec[1][i], vec[2][i], delay, velocity, tau, lambda1, rhos[i], vec[3][i])
        for i in range(n)
    ]
    sizes = [b[0].shape[0] for b in blocks]
    nc = sum(sizes)
    Ac, Bc, Cc, Dc = np.zeros((nc, nc)), np.zeros((nc, 2 * n)), np.zeros((n, nc)), np.zeros((n, 2 * n))
    o = 0
    for i, (A, B, C, D) in enumerate(blocks):
        s = sizes[i]
        Ac[o : o + s, o : o + s] = A
        Bc[o : o + s, [i, n + i]] = B
        Cc[i, o : o + s] = C
        Dc[i, [i, n + i]] = D
        o += s
    return Ac, Bc, Cc, Dc


def analyse_coupled(
    minv: np.ndarray,
    dt: float,
    k0,
    k1,
    k,
    delay: int = 0,
    velocity: str = "difference",
    tau: float | None = None,
    lambda1: float = 1.0,
    rho=None,
    noise: float = 0.0,
    window: float = HF_WINDOW,
    fast: float = 0.0,
    z1_scale=None,
    law=None,
) -> CoupledAnalysis:
    """The sampled loop of every joint at once, on the plant ``M e'' = mu`` with ``minv`` =
    M^-1 at one pose (the module docstring's loop per joint, coupled through M). Gains are per
    joint; ``rho`` one value or one per joint; ``noise`` the RMS on each joint's measurement,
    independent between joints."""
    n = minv.shape[0]
    if law is None:
        law = coupled_law(n, dt, k0, k1, k, delay, velocity, tau, lambda1, rho, z1_scale)
    Ac, Bc, Cc, Dc = law
    eye, zero = np.eye(n), np.zeros((n, n))
    Phi = np.block([[eye, dt * eye], [zero, eye]])
    Gam = np.vstack((0.5 * dt * dt * minv, dt * minv))
    # w = [e + noise, e'] = S x + [I; 0] noise;  mu = -(Cc xc + Dc w)
    S = np.eye(2 * n)
    Wn = np.vstack((eye, zero))
    H = np.hstack((-Dc @ S, -Cc))  # mu from z = [x, xc]
    J = -Dc @ Wn
    F = np.block([[Phi + Gam @ H[:, : 2 * n], Gam @ H[:, 2 * n :]], [Bc @ S, Ac]])
    G = np.vstack((Gam @ J, Bc @ Wn))
    poles, modes = np.linalg.eig(F)
    radius = float(np.max(np.abs(poles)))

    def share_of(k: int) -> np.ndarray:
        """Each joint's share of mode k's motion (sums to 1)."""
        w = np.abs(modes[:n, k]) ** 2
        return w / w.sum() if w.sum() > 0 else np.full(n, 1.0 / n)

    if not np.isfinite(radius) or radius >= 1.0:  # the least stable mode
        return CoupledAnalysis(radius, 0.0, np.full(n, np.inf), share_of(int(np.argmax(np.abs(poles)))))
    zeta, least = least_damped(poles, dt, fast)
    share = share_of(least if least is not None else int(np.argmax(np.abs(poles))))
    hf = np.zeros(n)
    if noise > 0.0:
        # the torque's response to white noise, integrated over frequency: |1 - MA(w)|^2 of the
        # centred moving average times |T(w)|^2 summed over the noise inputs (Parseval)
        steps = max(3, int(round(window / dt)) | 1)
        w = np.linspace(0.0, np.pi, FREQUENCIES + 1)[1:]
        ma = np.sin(0.5 * steps * w) / (steps * np.sin(0.5 * w))
        T = _frequency_response(F, G, H, J, np.exp(1j * w), poles, modes)
        power = np.sum(np.abs(T) ** 2, axis=2) * ((1.0 - ma) ** 2)[:, None]  # [frequency, joint]
        hf = noise * np.sqrt(np.mean(power, axis=0))
    return CoupledAnalysis(radius, zeta, hf, share)
