"""A ring of N Chua circuits with delayed diffusive coupling (a Lur'e network).

Network model of Li and Chen, "Synchronization in general complex dynamical
networks with coupling delays", Physica A 343:263-278, 2004 (coupling
``c sum_j G_ij Gamma x_j(t - tau)``), with Lur'e nodes as in Feng et al.,
IET Control Theory Appl. 7(18):2117-2127, 2013 (cited by the source paper)::

    x_i' = A0 x_i + b0 phi(x_i1) + c sum_j G_ij Gamma x_j(t - tau(t)) + e1 (u_i + w_i)
    y_i  = x_i1,      i = 1..N

Each node is the Chua circuit of :mod:`plant_fmus.chua` without its own
delayed feedback: ``A0 = [-alpha m1, alpha, 0; 1, -1, 1; 0, -beta, 0]``,
``b0 = alpha (m1 - m0) e1``, ``phi = sat`` in the sector [0, 1] globally.
``G`` is the Laplacian-type coupling matrix of an undirected ring (``G_ij = 1``
for the two ring neighbours, ``G_ii = -(number of neighbours)``; a single edge
for N = 2, no coupling for N = 1), ``Gamma = diag(1, 0, 0)`` couples the first
state, ``c`` is the coupling strength (our choice: c = 0.5).  Every node has
its own input ``u_i`` and noise ``w_i`` on its first state, and every output
``y_i`` tracks the same reference.

Unified form (Kronecker structure), n = 3N, m = s = l = L = N::

    A  = I_N kron A0            Ad = c (G kron Gamma)
    Bp = I_N kron b0            Bu = Bw = I_N kron e1
    Cq = Cy = I_N kron e1'      H  = 1 (N times)

``N`` changes the sizes, so it is a build-time choice: :func:`make_chua_network`
returns the definition for any N; the registered ``chua_network`` has N = 3.
The kernel takes N from the state length, so the same source serves every N.

Delay defaults: tau(t) = 0.1 + 0.1 sin t (d = 0.2, mu = 0.1).
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache
from typing import Any

import numpy as np

from fmu_controller.errors import InputError
from plant_fmus import chua
from plant_fmus.definition import DelayProfile, Kernel, Parameter, PlantDefinition, SectorRegion, Signal

__all__ = ["CHUA_NETWORK", "DEFAULT_N", "make_chua_network", "ring_coupling", "demo_reference"]

#: Number of nodes of the registered ``chua_network``.
DEFAULT_N = 3


def ring_coupling(N: int) -> np.ndarray:
    """Coupling matrix G of an undirected ring of N nodes (zero row sums)."""
    G = np.zeros((N, N))
    for i in range(N):
        for j in {(i + 1) % N, (i - 1) % N} - {i}:
            G[i, j] = 1.0
        G[i, i] = -np.sum(G[i])
    return G


# Kernel: scalar code copied verbatim into the plant FMU (math only).
def chua_network_constants(p):
    return (p["alpha"], p["beta"], p["m0"], p["m1"], p["c"])


def chua_network_rhs(t, x, xd, u, w, c, dx):
    alpha, beta, m0, m1, cc = c
    N = len(x) // 3
    for i in range(N):
        k = 3 * i
        x1 = x[k]
        sat = x1 if -1.0 <= x1 <= 1.0 else (1.0 if x1 > 1.0 else -1.0)
        # ring neighbours (one for N = 2, none for N = 1); Gamma = diag(1, 0, 0)
        if N >= 3:
            coupling = xd[3 * ((i + 1) % N)] + xd[3 * ((i - 1) % N)] - 2.0 * xd[k]
        elif N == 2:
            coupling = xd[3 * (1 - i)] - xd[k]
        else:
            coupling = 0.0
        dx[k] = alpha * (x[k + 1] - m1 * x1 - (m0 - m1) * sat) + cc * coupling + u[i] + w[i]
        dx[k + 1] = x1 - x[k + 1] + x[k + 2]
        dx[k + 2] = -beta * x[k + 1]


def chua_network_output(x, c, y):
    for i in range(len(y)):
        y[i] = x[3 * i]


def chua_network_nonlinearity(t, x, xd, u, w, c, xi, phi):
    for i in range(len(xi)):
        x1 = x[3 * i]
        xi[i] = x1
        # (|s+1| - |s-1|)/2 written as a clip: exact in floating point
        phi[i] = x1 if -1.0 <= x1 <= 1.0 else (1.0 if x1 > 1.0 else -1.0)


def _unified_for(N: int):
    def chua_network_unified(p: Mapping[str, float]) -> dict[str, Any]:
        """Kronecker-structured unified form (module docstring) for N nodes."""
        alpha, beta, m0, m1, c = p["alpha"], p["beta"], p["m0"], p["m1"], p["c"]
        A0 = np.array([[-alpha * m1, alpha, 0.0], [1.0, -1.0, 1.0], [0.0, -beta, 0.0]])
        e1 = np.array([[1.0], [0.0], [0.0]])
        I = np.eye(N)
        return {
            "A": np.kron(I, A0),
            "Ad": c * np.kron(ring_coupling(N), np.diag([1.0, 0.0, 0.0])),
            "Bp": np.kron(I, alpha * (m1 - m0) * e1),
            "Bu": np.kron(I, e1),
            "Bw": np.kron(I, e1),
            "Cq": np.kron(I, e1.T),
            "Cy": np.kron(I, e1.T),
            "H": [1.0] * N,
        }

    return chua_network_unified


#: The largest network :func:`make_chua_network` builds.  The unified form holds dense n x n matrices
#: (n = 3N): at N = 500 each is 18 MB; N = 100000 would need 720 GB each.  (A synthesis is already
#: many minutes beyond n of about 30, see docs/performance.md.)
MAX_NODES = 500


def _dense_mb(N: int) -> float:
    return (3 * N) ** 2 * 8 / 1e6


@cache
def make_chua_network(N: int = DEFAULT_N) -> PlantDefinition:
    """The network definition for ``N`` nodes (``n = 3N`` states).

    Raises
    ------
    InputError
        If ``N`` is not an integer >= 1.
    """
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)) or N < 1:
        raise InputError(f"chua_network: expected a number of nodes N >= 1 (an integer), got {N!r}")
    if N > MAX_NODES:
        raise InputError(f"chua_network: expected at most {MAX_NODES} nodes (n = 3N <= {3 * MAX_NODES} states: the "
                         f"unified form's dense n x n matrices stay within {_dense_mb(MAX_NODES):.0f} MB each), "
                         f"got {N}")
    N = int(N)
    states = tuple(
        Signal(f"x{i + 1}_{j + 1}", f"node {i + 1}: {what}")
        for i in range(N)
        for j, what in enumerate(("voltage across C1", "voltage across C2", "inductor current"))
    )
    return PlantDefinition(
        name="chua_network",
        title=f"Ring of {N} Chua circuits with delayed diffusive coupling",
        description=f"x_i' = A0 x_i + b0 sat(x_i1) + c sum_j G_ij Gamma x_j(t-tau) + e1 (u_i + w_i), N = {N}",
        source=("Li and Chen, Physica A 343:263-278, 2004 (delayed coupling); Feng et al., IET CTA "
                "7(18):2117-2127, 2013 (Lur'e networks); nodes as plant_fmus.chua"),
        states=states,
        inputs=tuple(Signal(f"u{i + 1}", f"control input of node {i + 1}, enters x{i + 1}_1'") for i in range(N)),
        disturbances=tuple(Signal(f"w{i + 1}", f"process noise on x{i + 1}_1'") for i in range(N)),
        outputs=tuple(Signal(f"y{i + 1}", f"y{i + 1} = x{i + 1}_1") for i in range(N)),
        parameters=(
            Parameter("alpha", 9.0, "1", "node circuit parameter alpha", lower=0.0, strict=True),
            Parameter("beta", 14.28, "1", "node circuit parameter beta", lower=0.0, strict=True),
            Parameter("m0", -1.0 / 7.0, "1", "inner slope of h"),
            Parameter("m1", 2.0 / 7.0, "1", "outer slope of h (m1 > m0)"),
            Parameter("c", 0.5, "1", "coupling strength of the delayed ring coupling", lower=0.0),
        ),
        kernel=Kernel(chua_network_constants, chua_network_rhs, chua_network_output, chua_network_nonlinearity),
        unified=_unified_for(N),
        region=SectorRegion(
            bounds=(),
            note="global: 0 <= sat(s)/s <= 1 for all s != 0, at every node",
            sample_box=tuple(((-5.0, 5.0), (-1.0, 1.0), (-5.0, 5.0))[j] for _ in range(N) for j in range(3)),
        ),
        delay=DelayProfile(tau0=0.1, tau1=0.1, omega=1.0),
        internal_step=0.001,
    )


def demo_reference() -> dict[str, Any]:
    """Scenario of ``hinf-cosim demo --plant chua_network``: every node's x_i1 tracks r = 1 + sin(0.5 t), 40 s.

    Independent noise (amplitude 0.01, one seed per node) on each node; zero initial state.

    Keys: see :mod:`plant_fmus.plants` (the demo-scenario contract).
    """
    # The single circuit's scenario, applied to every node; only the description differs.
    return {**chua.demo_reference(), "nonlinearity": "sat(x_i1) per node, global sector [0, 1]"}


#: The registered network: N = 3 nodes, n = 9 states.
CHUA_NETWORK = make_chua_network(DEFAULT_N)
