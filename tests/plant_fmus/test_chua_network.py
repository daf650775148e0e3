"""Ring of N Chua circuits with delayed coupling (plant_fmus/chua_network.py): size, Kronecker structure, kernel.

The checks every gallery plant shares (problem files N = 3 and N = 2, FMU accuracy, sector report at every
node, closed loop, ...) are in test_gallery_plants.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from fmu_controller.errors import InputError
from plant_fmus.chua import CHUA
from plant_fmus.chua_network import CHUA_NETWORK, make_chua_network, ring_coupling
from plant_fmus.plants import get_plant


def test_registered_network_has_three_nodes():
    assert get_plant("chua_network") is CHUA_NETWORK
    assert (CHUA_NETWORK.n, CHUA_NETWORK.m, CHUA_NETWORK.l) == (9, 3, 3)


@pytest.mark.parametrize("N", [1, 2, 3, 5])
def test_kronecker_structure(N):
    m = make_chua_network(N).unified_model()
    node = CHUA.unified_model({"kp": 0.0})
    assert m.n == 3 * N and m.L == N
    np.testing.assert_array_equal(m.A, np.kron(np.eye(N), node.A))
    np.testing.assert_array_equal(m.Bp, np.kron(np.eye(N), node.Bp))
    np.testing.assert_array_equal(m.Ad, 0.5 * np.kron(ring_coupling(N), np.diag([1.0, 0.0, 0.0])))
    G = ring_coupling(N)
    np.testing.assert_array_equal(G.sum(axis=1), np.zeros(N))  # diffusive: zero row sums
    np.testing.assert_array_equal(G, G.T)


def test_kernel_coupling_is_the_unified_Ad():
    # the scalar kernel derives N from len(x); its ring must be the same G as unified()
    for N in (1, 2, 3, 4):
        D = make_chua_network(N)
        m = D.unified_model()
        c = D.constants()
        rng = np.random.default_rng(N)
        x, xd = rng.uniform(-3, 3, 3 * N), rng.uniform(-3, 3, 3 * N)
        u, w = rng.normal(size=N), rng.normal(size=N)
        _, phi = D.nonlinearity(0.0, x, xd, u, w, c, N)
        np.testing.assert_allclose(D.rhs(0.0, x, xd, u, w, c), m.A @ x + m.Ad @ xd + m.Bp @ phi + m.Bu @ u + m.Bw @ w,
                                   rtol=0, atol=1e-12)


def test_bad_node_count_is_refused():
    with pytest.raises(InputError, match="N >= 1"):
        make_chua_network(0)
