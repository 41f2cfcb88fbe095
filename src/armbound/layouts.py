"""RBF network layouts from a gains file's ``[network]`` section.

Centres live in scaled inputs: each selected input of Z = [q, q', z1, z2] is shifted and scaled
(``scaling = "reference"``: q by the reference's centre and amplitude, q' by the amplitude of
the reference velocity, z1 by 0.1 rad, z2 by 1 rad/s; ``"none"``: raw, as in the paper). Then:

* ``grid``: the tensor grid of ``levels`` over the selected inputs (the paper: [-1, 1] over all
  of Z, l = 2^{4n});
* ``halton``: ``nodes`` scrambled Halton points in [-1, 1]^d, spacing 2 / l^{1/d};
* ``reference``: ``nodes`` points of the reference trajectory (q_d, q_d', z1 = 0, z2 = 0) over
  the run, spacing the median distance between consecutive centres.

Without ``eta2``, the width is eta = width x spacing.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import qmc

from .config import DEFAULT_GAMMA
from .rbf import RBFNetwork
from .reference import Sinusoid

#: The blocks of Z = [q, q', z1, z2, q_d, q_d'] (n entries each); the paper's Z is the first four.
_GROUPS = ("q", "dq", "z1", "z2", "qd", "dqd")
#: Scales of the error inputs under ``scaling = "reference"``: z1 [rad], z2 [rad/s].
Z1_SCALE, Z2_SCALE = 0.1, 1.0
#: Floors of the q and q' scales [rad], [rad/s], for joints the reference barely moves.
Q_FLOOR, DQ_FLOOR = 0.05, 0.05


def input_map(inputs: list[str], n: int, reference: Sinusoid, scaling: str):
    """(indices into Z, shift, scale) of the selected inputs."""
    sel, shift, scale = [], [], []
    amp = np.abs(reference.amplitude)
    for name in inputs:
        g = _GROUPS.index(name)
        sel.extend(range(g * n, (g + 1) * n))
        if scaling == "none":
            shift.extend([0.0] * n)
            scale.extend([1.0] * n)
        elif name in ("q", "qd"):
            shift.extend(reference.offset)
            scale.extend(np.maximum(amp, Q_FLOOR))
        elif name in ("dq", "dqd"):
            shift.extend([0.0] * n)
            scale.extend(np.maximum(amp * np.abs(reference.omega), DQ_FLOOR))
        else:
            shift.extend([0.0] * n)
            scale.extend([Z1_SCALE if name == "z1" else Z2_SCALE] * n)
    return np.array(sel), np.array(shift, dtype=float), np.array(scale, dtype=float)


def build_network(net, n: int, reference: Sinusoid, duration: float) -> RBFNetwork:
    """The :class:`RBFNetwork` a ``[network]`` section describes."""
    net = net.resolved()
    sel, shift, scale = input_map(list(net.inputs), n, reference, net.scaling)
    d = len(sel)
    gamma = np.full(n, DEFAULT_GAMMA) if net.gamma is None else np.asarray(net.gamma, dtype=float)
    common = dict(inputs=sel, shift=shift, scale=scale, z_dim=6 * n, normalize=net.normalize)
    if net.layout == "grid":
        base = RBFNetwork.grid([np.asarray(net.levels, float)] * d, net.eta2, gamma, net.varsigma)
        return RBFNetwork(base.centres, base.eta2, gamma, net.varsigma, base.grid_levels, **common)
    if net.layout == "halton":
        centres = 2.0 * qmc.Halton(d, scramble=True, seed=net.seed).random(net.nodes) - 1.0
        spacing = 2.0 / net.nodes ** (1.0 / d)
    else:
        t = np.linspace(0.0, duration, net.nodes, endpoint=False)
        rows = [reference(tk) for tk in t]
        full = np.array([np.concatenate((r.q, r.dq, np.zeros(n), np.zeros(n), r.q, r.dq)) for r in rows])
        centres = (full[:, sel] - shift) / scale
        gaps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
        spacing = float(np.median(gaps)) if len(gaps) and np.median(gaps) > 0 else 1.0
    eta2 = net.eta2 if net.eta2 is not None else (net.width * spacing) ** 2
    return RBFNetwork(centres, np.full(len(centres), eta2), gamma, net.varsigma, **common)
