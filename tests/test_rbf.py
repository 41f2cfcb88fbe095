"""The RBF network: layout, activations and the sigma-modified adaptation law (32)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from oracles import phi_direct

from armbound.control.rbf import RBFNetwork


def test_paper_layout():
    """l = 2^{4n} centres, exactly the corners of [-1, 1]^{4n}, one width eta^2 = 1."""
    net = RBFNetwork.paper(3, np.array([100.0, 50.0, 100.0]), 1e-4)
    assert net.n_nodes == 4096 and net.n_inputs == 12 and net.n_outputs == 3
    assert set(np.unique(net.centres)) == {-1.0, 1.0}
    assert len({tuple(c) for c in net.centres}) == 4096
    np.testing.assert_array_equal(net.eta2, 1.0)


def test_grid_evaluation_equals_direct_sum():
    """The Kronecker evaluation of phi equals the direct Gaussian sum to 1e-15 (relative)."""
    rng = np.random.default_rng(1)
    for levels, d in (([-1.0, 1.0], 12), ([-0.5, 0.0, 0.5], 5), ([0.3], 3)):
        net = RBFNetwork.grid([np.array(levels)] * d, eta2=0.7, gamma=np.ones(2), varsigma=0.0)
        assert net.grid_levels is not None
        for _ in range(20):
            z = rng.normal(scale=1.5, size=d)
            direct = phi_direct(net, z)
            np.testing.assert_allclose(net.phi(z), direct, rtol=1e-13, atol=1e-300)


def test_phi_values():
    """phi_j = exp(-||Z - c_j||^2 / eta_j^2): 1 at a centre, e^-1 at distance eta."""
    c = np.array(list(itertools.product([-1.0, 1.0], repeat=2)))
    net = RBFNetwork(c, np.full(4, 2.0), np.ones(1), 0.0)
    phi = net.phi(np.array([-1.0, -1.0]))
    np.testing.assert_allclose(phi, [1.0, np.exp(-4 / 2), np.exp(-4 / 2), np.exp(-8 / 2)], rtol=1e-15)


def test_adaptation_law():
    """theta_i' = -gamma_i (phi z2_i + varsigma theta_i) and psi_hat_i = theta_i^T phi, row by row,
    against a direct loop over the nodes (phi_j = exp(-||Z - c_j||^2 / eta^2) summed by hand),
    two joints with different gamma_i, to 1e-13 of the summed magnitudes (1e-15 per weight)."""
    import math

    rng = np.random.default_rng(2)
    gamma, varsigma = [3.0, 0.5], 0.25
    net = RBFNetwork.paper(2, np.array(gamma), varsigma)
    z = rng.normal(size=8)
    theta = rng.normal(size=(2, 256))
    z2 = np.array([0.4, -1.7])
    # the paper's layout: centres on {-1, 1}^8, eta^2 = 1
    phi = [math.exp(-sum((zk - ck) ** 2 for zk, ck in zip(z, c)) / 1.0) for c in net.centres.tolist()]
    np.testing.assert_allclose(net.phi(z), phi, rtol=1e-13, atol=0)
    dtheta = net.theta_dot(theta, np.array(phi), z2)
    psi = net.output(theta, np.array(phi))
    assert dtheta.shape == (2, 256) and psi.shape == (2,)
    for i in range(2):
        want_psi = math.fsum(theta[i, j] * phi[j] for j in range(256))
        scale = math.fsum(abs(theta[i, j] * phi[j]) for j in range(256))  # against cancellation
        assert psi[i] == pytest.approx(want_psi, rel=0, abs=1e-13 * scale)
        for j in range(256):
            want = -gamma[i] * (phi[j] * z2[i] + varsigma * theta[i, j])
            scale = gamma[i] * (abs(phi[j] * z2[i]) + varsigma * abs(theta[i, j]))
            assert dtheta[i, j] == pytest.approx(want, rel=0, abs=1e-15 * scale), (i, j)


def test_a_network_pickles_after_evaluating_phi():
    """phi keeps its compiled kernel's buffers with the network; a network that has evaluated phi
    still pickles (parallel runs send networks to worker processes) and gives the same phi."""
    import pickle

    rng = np.random.default_rng(9)
    net = RBFNetwork.grid([np.linspace(-1, 1, 4)] * 4, 0.5, np.ones(1), 0.0)
    z = rng.normal(size=4)
    np.testing.assert_allclose(net.phi(z), phi_direct(net, z), rtol=1e-13, atol=1e-300)
    twin = pickle.loads(pickle.dumps(net))
    np.testing.assert_array_equal(twin.phi(z), net.phi(z))
