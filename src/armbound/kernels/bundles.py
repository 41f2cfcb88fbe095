"""The kernels' arguments, bundled: a controller's law (:class:`Law`) and its network
(:class:`Net`), each a numba StructRef with named fields.

A kernel takes one of these instead of a dozen arrays, reads its fields by name (no row of a
stacked matrix is addressed by index), and a call from Python passes one pointer. The fields are
typed when the bundle is made, so :func:`law` and :func:`net` fix every dtype and shape class:
bundles of any size share one compiled kernel.

Each bundle is made by a compiled constructor cached on disk like the kernels (numba's own
constructor for a StructRef is compiled afresh in every process, about a second each).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.core import types
from numba.experimental import structref


class _Fields(types.StructRef):
    """A StructRef type whose fields are typed by value (no literal types: bundles of any size
    and of any flag share one compiled kernel)."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


#: A controller's gains and reference, and its network's law (zeros for the model-based one).
LAW_FIELDS = (
    "K",  # (n,) virtual-control gains k_i [1/s]
    "K1",  # (n,) gains of the tanh(z2) term [N m] or [N]
    "K0",  # (n,) gains of the tanh(z1) term [N m] or [N] (the paper's 1)
    "Z1S",  # (n,) the tanh(z1) term's scale [rad] or [m]: tanh(z1 / Z1S) (the paper's 1)
    "mu_plus",  # (n,) budgets mu_i^+ > 0 [N m] or [N]
    "mu_minus",  # (n,) budgets mu_i^- < 0 [N m] or [N]
    "gamma",  # (n,) adaptation gains gamma_i of eq. (32)
    "varsigma",  # sigma-modification leakage
    "tanh_law",  # the law integrates tanh z2 instead of z2
    "amplitude",  # (n,) sinusoid: amplitude [rad] or [m]
    "omega",  # (n,) sinusoid: frequency [rad/s]
    "phase",  # (n,) sinusoid: phase [rad]
    "offset",  # (n,) sinusoid: offset [rad] or [m]
    "knots",  # (m + 1,) piecewise reference: knot times [s]; empty for the sinusoid
    "coeffs",  # (m, n, 6) piecewise reference: quintic coefficients, highest power first
    "cycle",  # the piecewise reference's period [s], 0 when it does not repeat
    "feedback",  # (n,) gains k_f inside the network's bounded term, B tanh((psi - k_f z2) / B) [N m s/rad]
)


@structref.register
class _LawType(_Fields):
    pass


class Law(structref.StructRefProxy):
    """A controller's gains, reference and adaptation law, as the kernels read them (fields:
    :data:`LAW_FIELDS`; made by :func:`law`)."""

    def __new__(cls, *args):
        """Build it with the constructor compiled once and cached on disk (positional fields)."""
        return _new_law(*args)  # the cached constructor below


structref.define_proxy(Law, _LawType, list(LAW_FIELDS))


@njit(cache=True)
def _new_law(*args):
    return Law(*args)


#: A network's layout and the buffers its evaluation uses.
NET_FIELDS = (
    "inputs",  # (d,) int64: the entries of Z the network reads
    "shift",  # (d,) subtracted from them
    "inv_scale",  # (d,) then multiplied by this
    "levels",  # (d, L) grid levels, or (1, 1) unused
    "centres",  # (l, d) centres, or (1, 1) unused on a grid
    "inv_eta2",  # (l,) 1 / eta_j^2 (one value on a grid)
    "grid",  # the centres are the tensor grid of levels: phi is a Kronecker product
    "normalize",  # phi is divided by its sum
    "zz",  # (6 n,) buffer: Z = [q, v, z1, z2, q_d, q_d']
    "zs",  # (d,) buffer: the network's scaled inputs
    "factors",  # (d, L) or (1, 1) buffer: the grid's one-dimensional factors
    "work",  # (l + 1,) buffer: the Kronecker halves
    "phi",  # (l,) buffer: the activations
)


@structref.register
class _NetType(_Fields):
    pass


class Net(structref.StructRefProxy):
    """A network's layout and evaluation buffers, as the kernels read them (fields:
    :data:`NET_FIELDS`; made by :func:`net`)."""

    def __new__(cls, *args):
        """Build it with the constructor compiled once and cached on disk (positional fields)."""
        return _new_net(*args)  # the cached constructor below


structref.define_proxy(Net, _NetType, list(NET_FIELDS))


@njit(cache=True)
def _new_net(*args):
    return Net(*args)


def _vec(v, n: int | None = None) -> np.ndarray:
    a = np.ascontiguousarray(v, dtype=np.float64).reshape(-1)
    if n is not None and a.shape[0] != n:
        raise ValueError(f"expected {n} entries, got {a.shape[0]}")
    return a


def law(
    K,
    K1,
    mu_plus,
    mu_minus,
    reference: tuple,
    gamma=None,
    varsigma: float = 0.0,
    tanh_law: bool = False,
    K0=None,
    z1_scale=None,
    feedback=None,
):
    """A :class:`Law` from per-joint arrays and the reference's kernel arguments ``(amplitude,
    omega, phase, offset, knots, coeffs, cycle)`` (knots and coeffs None or empty: the sinusoid)."""
    K = _vec(K)
    n = K.shape[0]
    amp, omega, phase, offset, knots, coeffs, cycle = reference
    knots = np.zeros(0) if knots is None else _vec(knots)
    coeffs = np.zeros((0, n, 6)) if coeffs is None else np.ascontiguousarray(coeffs, dtype=np.float64)
    return Law(
        K,
        _vec(K1, n),
        np.ones(n) if K0 is None else _vec(K0, n),
        np.ones(n) if z1_scale is None else _vec(z1_scale, n),
        _vec(mu_plus, n),
        _vec(mu_minus, n),
        np.zeros(n) if gamma is None else _vec(gamma, n),
        float(varsigma),
        bool(tanh_law),
        _vec(amp, n),
        _vec(omega, n),
        _vec(phase, n),
        _vec(offset, n),
        knots,
        coeffs.reshape(-1, n, 6),
        float(cycle),
        np.zeros(n) if feedback is None else _vec(feedback, n),
    )


def NO_REFERENCE(n: int) -> tuple:
    """The reference arguments of a law whose kernels take the reference sample as arguments
    (the ``*_at`` kernels): q_d = 0, never read by them."""
    z = np.zeros(n)
    return z, z, z, z, None, None, 0.0


def net(inputs, shift, inv_scale, levels, centres, inv_eta2, grid: bool, normalize: bool, n: int):
    """A :class:`Net` (with fresh buffers) for ``n`` joints' Z = [q, v, z1, z2, q_d, q_d']."""
    inputs = np.ascontiguousarray(inputs, dtype=np.int64).reshape(-1)
    d = inputs.shape[0]
    levels = np.ascontiguousarray(levels, dtype=np.float64)
    centres = np.ascontiguousarray(centres, dtype=np.float64)
    inv_eta2 = _vec(inv_eta2)
    ell = levels.shape[1] ** d if grid else centres.shape[0]
    return Net(
        inputs,
        _vec(shift, d),
        _vec(inv_scale, d),
        levels,
        centres,
        inv_eta2,
        bool(grid),
        bool(normalize),
        np.zeros(6 * n),
        np.zeros(d),
        np.zeros(levels.shape if grid else (1, 1)),
        np.zeros(ell + 1),  # m^h + m^(d-h) <= l + 1
        np.zeros(ell),
    )


#: What a compiled recorder writes, row by row: one (samples, n) array per output.
COLUMN_FIELDS = ("q", "dq", "q_d", "dq_d", "z1", "z2", "mu", "theta_norm", "dq_hat")


@structref.register
class _ColumnsType(_Fields):
    pass


class Columns(structref.StructRefProxy):
    """A recorder's output arrays (fields: :data:`COLUMN_FIELDS`; ``dq_hat`` is written only with
    an observer)."""

    def __new__(cls, *args):
        """Build it with the constructor compiled once and cached on disk (positional fields)."""
        return _new_columns(*args)  # the cached constructor below


structref.define_proxy(Columns, _ColumnsType, list(COLUMN_FIELDS))


@njit(cache=True)
def _new_columns(*args):
    return Columns(*args)


#: The fast engine's Dormand-Prince state in coefficient form (armbound.sim.engine.NNStepper):
#: n joints, m fast states, l nodes; stages 0..6.
DOPRI_FIELDS = (
    "n",  # joints
    "observer",  # output feedback: the velocity is the observer's estimate
    "lambda1",  # observer damping
    "rho",  # (n,) observer time scale [s]
    "law",  # Law
    "net",  # Net
    "E",  # (7,) error weights of the embedded pair
    "pmat",  # (7, 4) dense-output polynomial
    "yf",  # (m,) fast state [q, q', (pi1, pi2)] at t_n
    "KF",  # (7, m) stage derivatives of the fast state
    "TH",  # (n, l) weights at t_n
    "TN",  # (n,) ||theta_n,i||^2
    "PHI",  # (7, l) stage activations
    "FS",  # (7, d, L) or (7, 1, 1) grid factors of the stage activations
    "FX",  # (d, L) or (1, 1) grid factors at an output point
    "U",  # (7, n) theta_n,i . phi_s
    "G",  # (7, 7) Gram matrix phi_k . phi_s
    "CC",  # (7, n) stage coefficients on theta_n
    "D",  # (7, 7, n) stage coefficients on phi_k
    "S",  # (7, n) the law's signal (z2 or tanh z2) at each stage
    "tau",  # (n,) torque [N m] or [N]
    "z1",  # (n,)
    "z2",  # (n,)
    "v",  # (n,) the velocity the controller used
    "norms",  # (n,) ||theta_i|| at an output point
    "phi_x",  # (l,) activations at an output point
    "cx",  # (n,) output point: coefficients on theta_n
    "dx",  # (7, n) output point: coefficients on phi_k
    "wbuf",  # (7,) dense-output weights
    "dk",  # (7,) scratch: coefficients on phi_k of one joint
    "yf_x",  # (m,) fast state at an output point
)


@structref.register
class _DopriType(_Fields):
    pass


class Dopri(structref.StructRefProxy):
    """The fast engine's stepper state (fields: :data:`DOPRI_FIELDS`)."""

    def __new__(cls, *args):
        """Build it with the constructor compiled once and cached on disk (positional fields)."""
        return _new_dopri(*args)  # the cached constructor below


structref.define_proxy(Dopri, _DopriType, list(DOPRI_FIELDS))


@njit(cache=True)
def _new_dopri(*args):
    return Dopri(*args)


#: The implicit engine's RODAS4 state (armbound.sim.implicit.RosenbrockNN), the one argument of
#: the kernels of armbound.kernels.rosenbrock. Sizes: n joints, m fast states, l nodes, d network
#: inputs, nc active columns, nb = 6 + nc basis rows, L grid levels per input.
WORK_FIELDS = (
    # problem
    "n",  # joints
    "observer",  # output feedback: the velocity is pi2 / rho
    "lambda1",  # observer damping
    "rho",  # (n,) observer time scale [s]
    "law",  # bundles.Law: gains, reference, adaptation law
    "net",  # bundles.Net: the network and its buffers
    "cols",  # (nc,) active columns of xi = [x, t] (m: time)
    "fric",  # (n,) viscous friction [N m s/rad]
    # state at t_n
    "yf",  # (m,) fast state
    "TH",  # (n, l) weights
    "TN",  # (n,) ||theta_n,j||^2
    # basis and products
    "BV",  # (nb, l) stage activations, then dphi/dxi_c (rows left implicit on a grid)
    "FS",  # (7, d, L) grid factors of the stage activations (row 6: the output point)
    "GC",  # (nc, d, L) grid: F_0[k] * E_c[k], the factors of dphi/dxi_c
    "MU",  # (nc,) grid, normalised: the mean subtracted from dphi/dxi_c
    "EK",  # (d, L) grid: -2 / eta^2 (zs_k - level_k,i), the log-derivative of the factors
    "TU",  # (nb, n) theta_n,j . BV[b]
    "GB",  # (nb, nb) Gram matrix of BV
    # controller at the start
    "DT",  # (n, m + 2) dtau_j/dxi_c, then dtau_j/dpsi_j in column m + 1
    "DSX",  # (n, m + 2) ds_j/dxi_c
    "SJ",  # (n,) s_j
    "ZX",  # (d, nc) d(network input)/dxi along the active columns
    # the step
    "JS",
    "piv",  # (m, m) LU of the Schur matrix, pivots
    "BJ",  # (m, n) df/dpsi_j
    "FTX",  # (m,) df/dt of the fast part
    "UX",
    "W",
    "WT",  # (6, m), (6, nb, n), (6, n): stage increments (fast; weights in coefficients)
    "YS",
    "AT",
    "BT",
    "S2",  # stage points: fast, weights' coefficients, law signal
    "ynew",  # (m,) fast state at t_n + h
    # scratch
    "z1",
    "z2",
    "v",
    "tau",
    "rhs",
    "cb",
    "phi_x",
    "yx",
    "ddq",
)


@structref.register
class _WorkType(_Fields):
    pass


class Work(structref.StructRefProxy):
    """The buffers and constants of one implicit NN stepper (fields: :data:`WORK_FIELDS`)."""

    def __new__(cls, *args):
        """Build it with the constructor compiled once and cached on disk (positional fields)."""
        return _new_work(*args)  # the cached constructor below


structref.define_proxy(Work, _WorkType, list(WORK_FIELDS))


@njit(cache=True)
def _new_work(*args):
    return Work(*args)
