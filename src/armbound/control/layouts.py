"""RBF network layouts from a gains file's ``[network]`` section.

Centres live in scaled inputs: each selected block of Z = [q, q', z1, z2, q_d, q_d'] (six blocks
of n entries; the paper's Z is the first four) is shifted and scaled (``scaling = "reference"``:
q and q_d by the reference's centre and amplitude, q' and q_d' by the amplitude of the reference
velocity, z1 by 0.1 rad, z2 by 1 rad/s; ``"none"``: raw, as in the paper). Then:

* ``grid``: the tensor grid of ``levels`` over the selected inputs (the paper: [-1, 1] over all
  of Z, l = 2^{4n});
* ``halton``: ``nodes`` scrambled Halton points in [-1, 1]^d, spacing 2 / l^{1/d};
* ``reference``: ``nodes`` points of the reference trajectory (q_d, q_d', z1 = 0, z2 = 0) over
  one period of a periodic reference, else over the run; spacing the median distance between
  consecutive centres.

Without ``eta2``, the width is eta = width x spacing.
"""

from __future__ import annotations

import numpy as np

from .rbf import RBFNetwork
from .reference import Reference, Sinusoid, sample, scaling_of, slowest_period

#: halton: the default number of centres.
HALTON_NODES = 600

#: The blocks of Z = [q, q', z1, z2, q_d, q_d'] (n entries each); the paper's Z is the first four.
_GROUPS = ("q", "dq", "z1", "z2", "qd", "dqd")
#: Scales of the error inputs under ``scaling = "reference"``: z1 [rad], z2 [rad/s].
Z1_SCALE, Z2_SCALE = 0.1, 1.0
#: Floors of the q and q' scales [rad], [rad/s], for joints the reference barely moves.
Q_FLOOR, DQ_FLOOR = 0.05, 0.05

#: The default ("learning") design (docs/learning.md): without gamma, each joint's
#: gamma_i = LEARNING_RATE * K1_i / s, where s is the mean of ||phi||^2 along the reference, so
#: that the network's error along the path decays through the z2 feedback at LEARNING_RATE
#: [1/s]; no sigma-modification leak, so what is learned is kept; the reference layout puts
#: NODES_PER_PERIOD centres per period of the slowest joint.
LEARNING_RATE, LEARNING_VARSIGMA, NODES_PER_PERIOD = 1.25, 0.0, 150
#: The "high_gain" design (the first default, before "learning" and then "tracking"): gamma =
#: 1e4, varsigma = 1e-2 (the weights leak at gamma varsigma = 100 [1/s], they forget in about
#: 10 ms) and 600 centres over the run. It is a bounded high-gain feedback on z2: its one-node
#: twin tracks as well.
HIGH_GAIN_GAMMA, HIGH_GAIN_VARSIGMA, HIGH_GAIN_NODES = 1.0e4, 1.0e-2, 600
#: The "tracking" design (docs/learning.md): the learning design plus the feedback -k_f z2 inside
#: the network's bounded term, k_f,i = max(0, TRACKING_RATE m_i - K1_i) [N m s/rad], so that the
#: z2 loop runs at TRACKING_RATE [1/s] on the joint's lightest inertia m_i along the reference;
#: gamma follows K1 + k_f, the z2 loop's gain (continuous time only; 0 in sampled mode).
TRACKING_RATE = 4000.0


def input_map(inputs: list[str], n: int, reference: Reference, scaling: str, span: float = 20.0):
    """(indices into Z, shift, scale) of the selected inputs; a reference other than a sinusoid
    is measured over ``[0, span]`` [s] (:func:`armbound.control.reference.scaling_of`)."""
    sel: list[int] = []
    shift: list[float] = []
    scale: list[float] = []
    centre, amp, speed = scaling_of(reference, span)
    for name in inputs:
        g = _GROUPS.index(name)
        sel.extend(range(g * n, (g + 1) * n))
        if scaling == "none":
            shift.extend([0.0] * n)
            scale.extend([1.0] * n)
        elif name in ("q", "qd"):
            shift.extend(centre)
            scale.extend(np.maximum(amp, Q_FLOOR))
        elif name in ("dq", "dqd"):
            shift.extend([0.0] * n)
            scale.extend(np.maximum(speed, DQ_FLOOR))
        else:
            shift.extend([0.0] * n)
            scale.extend([Z1_SCALE if name == "z1" else Z2_SCALE] * n)
    return np.array(sel), np.array(shift, dtype=float), np.array(scale, dtype=float)


def reference_span(reference, duration: float) -> float:
    """The time span [s] the ``reference`` layout lays its centres over: one period of a
    periodic reference (the path then repeats: more passes only revisit the same centres), else
    the whole run of ``duration`` [s]."""
    period = reference.period() if hasattr(reference, "period") else None
    return period if period is not None and period < duration else duration


def default_nodes(reference, span: float) -> int:
    """NODES_PER_PERIOD centres per period of the slowest moving joint (2 pi s for a reference
    that is not a sinusoid), over ``span`` [s]."""
    slowest = slowest_period(reference, span)
    return max(NODES_PER_PERIOD, int(np.ceil(NODES_PER_PERIOD * span / slowest - 1e-9)))


def reference_inputs(reference, n: int, t: np.ndarray) -> np.ndarray:
    """Z along the reference, ``(len(t), 6n)``: ``[q_d, q_d', 0, 0, q_d, q_d']`` (the state on
    the reference: z1 = 0, and z2 = 0 since alpha = q_d' there)."""
    q, dq, _ = sample(reference, t)
    zero = np.zeros_like(q)
    return np.concatenate((q, dq, zero, zero, q, dq), axis=1)


def mean_phi_sq(network: RBFNetwork, reference, n: int, duration: float, samples: int = 4000) -> float:
    """``mean ||phi(Z_d(t))||^2`` over ``t`` in [0, duration] [s] along the reference."""
    z = reference_inputs(reference, n, np.linspace(0.0, duration, samples))
    return float(np.mean([np.dot(p, p) for p in (network.phi(zk) for zk in z)]))


def default_gamma(net, network: RBFNetwork, reference, n: int, duration: float, K1) -> np.ndarray:
    """gamma of a section that gives none: ``learning_rate * K1_i / mean ||phi||^2`` along the
    reference, over one period of a periodic one (the network's error along the path then
    decays through the z2 feedback, K1 z2, at learning_rate [1/s]); the high_gain design's 1e4."""
    if net.learning_rate is None:
        return np.full(n, HIGH_GAIN_GAMMA)
    if K1 is None:
        raise ValueError(
            "the default gamma (learning_rate x K1 / mean ||phi||^2) needs the gains' K1; pass K1 or give network.gamma"
        )
    s = mean_phi_sq(network, reference, n, reference_span(reference, duration))
    if not s > 1e-6:
        raise ValueError(
            f"the network is all but silent along the reference (mean ||phi||^2 = {s:.3g}), "
            "so no gamma follows from learning_rate; give network.gamma, or centres and "
            "widths that cover the reference"
        )
    return net.learning_rate * np.asarray(K1, dtype=float) / s


def _even_along_path(reference, n: int, span: float, nodes: int, sel, shift, scale) -> np.ndarray:
    """``nodes`` times in ``[0, span)`` [s] that split the reference's path in the scaled inputs
    into equal lengths (a sinusoid's time grid does nearly that; a path that rests does not)."""
    fine = np.linspace(0.0, span, 20 * nodes + 1)
    z = (reference_inputs(reference, n, fine)[:, sel] - shift) / scale
    arc = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(z, axis=0), axis=1))))
    if not arc[-1] > 0:
        return np.linspace(0.0, span, nodes, endpoint=False)
    return np.interp(np.linspace(0.0, arc[-1], nodes, endpoint=False), arc, fine)


def build_network(net, n: int, reference: Reference, duration: float, K1=None) -> RBFNetwork:
    """The :class:`RBFNetwork` a ``[network]`` section describes; ``K1`` [N m] / [N] sets the
    default gamma (see :func:`default_gamma`)."""
    import dataclasses

    net = net.resolved()
    sel, shift, scale = input_map(list(net.inputs), n, reference, net.scaling, reference_span(reference, duration))
    d = len(sel)
    gamma = np.zeros(n) if net.gamma is None else np.asarray(net.gamma, dtype=float)
    common = dict(inputs=sel, shift=shift, scale=scale, z_dim=6 * n, normalize=net.normalize, signal=net.signal)
    if net.layout == "grid":
        base = RBFNetwork.grid([np.asarray(net.levels, float)] * d, net.eta2, gamma, net.varsigma)
        network = RBFNetwork(base.centres, base.eta2, gamma, net.varsigma, base.grid_levels, **common)
    else:
        if net.layout == "halton":
            nodes = net.nodes if net.nodes is not None else HALTON_NODES
            from scipy.stats import qmc  # imported here: scipy.stats takes a second to import

            centres = 2.0 * qmc.Halton(d, scramble=True, seed=net.seed).random(nodes) - 1.0
            spacing = 2.0 / nodes ** (1.0 / d)
        else:
            span = duration if net.design == "high_gain" else reference_span(reference, duration)
            nodes = net.nodes if net.nodes is not None else default_nodes(reference, span)
            if isinstance(reference, Sinusoid):
                t = np.linspace(0.0, span, nodes, endpoint=False)
            else:  # evenly along the path's length in the scaled inputs (a rest adds no centres)
                t = _even_along_path(reference, n, span, nodes, sel, shift, scale)
            centres = (reference_inputs(reference, n, t)[:, sel] - shift) / scale
            gaps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
            spacing = float(np.median(gaps)) if len(gaps) and np.median(gaps) > 0 else 1.0
        eta2 = net.eta2 if net.eta2 is not None else (net.width * spacing) ** 2
        network = RBFNetwork(centres, np.full(len(centres), eta2), gamma, net.varsigma, **common)
    if net.gamma is None:
        network = dataclasses.replace(network, gamma=default_gamma(net, network, reference, n, duration, K1))
    return network
