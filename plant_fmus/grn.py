"""A delayed genetic regulatory network (three-gene repressilator, SUM logic).

Model class of Chen and Aihara, "Stability of genetic regulatory networks
with time delay", IEEE TCAS-I 49(5):602-608, 2002, and its Lur'e form with
SUM regulatory logic of Li, Chen and Aihara, "Stability of genetic networks
with SUM regulatory logic: Lur'e system and LMI approach", IEEE TCAS-I
53(11):2451-2458, 2006::

    m_i'(t) = -a m_i(t) + sum_j b_ij f(p_j(t - tau(t))) + l_i + [i = 1] u + w_i
    p_i'(t) = -c p_i(t) + b m_i(t - tau(t)),             f(p) = p^2 / (1 + p^2)

m_i are mRNA and p_i protein concentrations.  The network is the
repressilator ring of Elowitz and Leibler (Nature 403:335-338, 2000): gene 1 is
repressed by protein 3, gene 2 by protein 1, gene 3 by protein 2, each with
the Hill repression ``alpha / (1 + p^2) = alpha - alpha f(p)``, so
``b_ij = -alpha`` on the ring and ``l_i = alpha + alpha0``.  Differences from
the cited models, stated plainly: the paper's unified model has one delay, so
the transcription delay (sigma in Li et al.) and the translation delay (tau)
are the same tau(t) here; the parameter values (a = c = 1, b = 0.8, alpha = 2,
alpha0 = 0, tau(t) = 0.5 + 0.3 sin t) are our choice, not a paper's; the
control input ``u`` (an inducer adding to the transcription rate of gene 1)
and the noise ``w_i`` are our additions.

Unified form (exact shift to the equilibrium)
---------------------------------------------
With the (unique, symmetric) equilibrium ``p* = (b/c) m*``,
``a m* = alpha0 + alpha (1 - f(p*))`` and the state
``x = [m - m*; p - p*]`` the model is, without approximation::

    x' = A x + Ad x(t - tau) + Bp g(xi) + Bu u + Bw w,   xi = Cqd x(t - tau)
    g_k(xi_k) = f(p* + xi_k) - f(p*)

    A  = diag(-a I3, -c I3)      Ad  = [0, 0; b I3, 0]
    Bp = [-alpha P; 0]           Cq  = 0,  Cqd = [0, I3]   (the delayed protein)
    Bu = e1   Bw = [I3; 0]       Cy  = e4' (y = p1 - p1*)

with ``P`` the ring permutation (``P_13 = P_21 = P_32 = 1``).  The
nonlinearity acts on the *delayed* state only (``Cq = 0, Cqd != 0``).

Sector: ``g_k(xi)/xi`` is the chord slope of ``f`` between ``p*`` and
``p = p* + xi``.  ``f`` is increasing on ``p >= 0`` with largest slope
``f'(1/sqrt 3) = 3 sqrt(3)/8 = 0.6495``, so ``0 <= g_k(xi)/xi <= 3 sqrt(3)/8``
whenever ``p = p* + xi >= 0`` (non-negative protein concentrations), for any
p*.  For ``p < 0`` the bound can fail (f is even): the region is p >= 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from plant_fmus.definition import DelayProfile, Kernel, Parameter, PlantDefinition, SectorRegion, Signal

__all__ = ["GRN", "H_HILL", "equilibrium", "demo_reference"]

#: Largest slope of f(p) = p^2/(1+p^2) on p >= 0, at p = 1/sqrt(3).
H_HILL = 3.0 * math.sqrt(3.0) / 8.0


# Kernel: scalar code copied verbatim into the plant FMU (math only).
def grn_constants(p):
    a, c, b, alpha, alpha0 = p["a"], p["c"], p["b"], p["alpha"], p["alpha0"]
    # symmetric equilibrium: p = (b/(a c)) (alpha0 + alpha/(1 + p^2)), unique (lhs up, rhs down)
    lo, hi = 0.0, b / (a * c) * (alpha0 + alpha) + 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid - b / (a * c) * (alpha0 + alpha / (1.0 + mid * mid)) > 0.0:
            hi = mid
        else:
            lo = mid
    ps = 0.5 * (lo + hi)
    ms = c * ps / b
    fs = ps * ps / (1.0 + ps * ps)
    return (a, c, b, alpha, alpha0, ms, ps, fs)


def grn_rhs(t, x, xd, u, w, c, dx):
    a, cc, b, alpha, alpha0, ms, ps, _fs = c
    # concentrations (true model); x holds deviations from the equilibrium
    pd1 = xd[3] + ps
    pd2 = xd[4] + ps
    pd3 = xd[5] + ps
    dx[0] = -a * (x[0] + ms) + alpha / (1.0 + pd3 * pd3) + alpha0 + u[0] + w[0]
    dx[1] = -a * (x[1] + ms) + alpha / (1.0 + pd1 * pd1) + alpha0 + w[1]
    dx[2] = -a * (x[2] + ms) + alpha / (1.0 + pd2 * pd2) + alpha0 + w[2]
    dx[3] = -cc * (x[3] + ps) + b * (xd[0] + ms)
    dx[4] = -cc * (x[4] + ps) + b * (xd[1] + ms)
    dx[5] = -cc * (x[5] + ps) + b * (xd[2] + ms)


def grn_output(x, c, y):
    y[0] = x[3]


def grn_nonlinearity(t, x, xd, u, w, c, xi, phi):
    ps = c[6]
    for k in range(3):
        z = xd[3 + k]
        pk = ps + z
        xi[k] = z
        # f(p* + z) - f(p*) = z (2 p* + z) / ((1 + p^2)(1 + p*^2)): no cancellation for small z, so the
        # FMU's pointwise sector check sees the true ratio near the equilibrium
        phi[k] = z * (2.0 * ps + z) / ((1.0 + pk * pk) * (1.0 + ps * ps))


def equilibrium(p: Mapping[str, float]) -> tuple[float, float]:
    """``(m*, p*)`` of the symmetric equilibrium for these parameters (as the kernel computes it)."""
    c = grn_constants(p)
    return c[5], c[6]


def grn_unified(p: Mapping[str, float]) -> dict[str, Any]:
    """Unified form in deviation coordinates (module docstring) from the kernel's parameters."""
    a, c, b, alpha = p["a"], p["c"], p["b"], p["alpha"]
    Z = np.zeros((3, 3))
    I = np.eye(3)
    P = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    e1 = np.zeros((6, 1))
    e1[0, 0] = 1.0
    cy = np.zeros((1, 6))
    cy[0, 3] = 1.0
    return {
        "A": np.block([[-a * I, Z], [Z, -c * I]]),
        "Ad": np.block([[Z, Z], [b * I, Z]]),
        "Bp": np.vstack([-alpha * P, Z]),
        "Bu": e1,
        "Bw": np.vstack([I, Z]),
        "Cq": np.zeros((3, 6)),
        "Cqd": np.hstack([Z, I]),
        "Cy": cy,
        "H": [H_HILL] * 3,
    }


def demo_reference() -> dict[str, Any]:
    """Scenario of ``hinf-cosim demo --plant grn``: protein-1 deviation steps +0.3, -0.3, 0, 60 s.

    Steps at t = 0, 20, 40 s around p1* = 0.891 (so p1 stays > 0), noise amplitude 0.01 on the
    three transcription rates; zero initial deviation (the equilibrium).  The region reported
    is p_i = p* + x[3+i] >= 0, where the sector bound holds.

    Keys: see :mod:`plant_fmus.plants` (the demo-scenario contract).
    """
    low = -_PS
    return {
        "tracking": {"Ar": [[-0.25]], "Br": [[0.25]], "Cr": [[1.0]], "T": 0.01, "k": 8.0},
        "nonlinearity": "Hill f(p(t-tau)) - f(p*), sector [0, 0.6495] for p >= 0",
        "reference": {"kind": "table", "params": {"times": [0.0, 20.0, 40.0], "values": [0.3, -0.3, 0.0]}},
        "noise": {"amplitude": 0.01, "period": 0.01},
        "stop": 60.0,
        "step": 0.01,
        "transient": 10.0,
        "plant_start": {},
        "region": {"plant.x[4]": [low, 1e6], "plant.x[5]": [low, 1e6], "plant.x[6]": [low, 1e6]},
    }


_DEFAULTS = {"a": 1.0, "c": 1.0, "b": 0.8, "alpha": 2.0, "alpha0": 0.0}
_MS, _PS = equilibrium(_DEFAULTS)

GRN = PlantDefinition(
    name="grn",
    title="Delayed genetic regulatory network (repressilator, SUM logic, Hill n = 2)",
    description=("m_i' = -a m_i + alpha/(1 + p_{i-1}(t-tau)^2) + alpha0 (+u on gene 1); p_i' = -c p_i + b m_i(t-tau); "
                 "states are deviations from the equilibrium"),
    source=("Chen and Aihara, IEEE TCAS-I 49(5):602-608, 2002; Li, Chen and Aihara, IEEE TCAS-I 53(11):2451-2458, "
            "2006 (Lur'e form); repressilator ring after Elowitz and Leibler, Nature 403:335-338, 2000; "
            "parameter values chosen here"),
    states=tuple(Signal(f"m{i}", f"mRNA {i} concentration minus its equilibrium m*") for i in (1, 2, 3))
    + tuple(Signal(f"p{i}", f"protein {i} concentration minus its equilibrium p*") for i in (1, 2, 3)),
    inputs=(Signal("u", "inducer: added transcription rate of gene 1"),),
    disturbances=tuple(Signal(f"w{i}", f"noise on the transcription rate of gene {i}") for i in (1, 2, 3)),
    outputs=(Signal("y", "y = p1 - p1* (protein 1 deviation from its equilibrium)"),),
    parameters=(
        Parameter("a", _DEFAULTS["a"], "1/s", "mRNA degradation rate", lower=0.0, strict=True),
        Parameter("c", _DEFAULTS["c"], "1/s", "protein degradation rate", lower=0.0, strict=True),
        Parameter("b", _DEFAULTS["b"], "1/s", "translation rate", lower=0.0, strict=True),
        Parameter("alpha", _DEFAULTS["alpha"], "1/s", "maximal repressible transcription rate", lower=0.0),
        Parameter("alpha0", _DEFAULTS["alpha0"], "1/s", "leaky (basal) transcription rate", lower=0.0),
    ),
    kernel=Kernel(grn_constants, grn_rhs, grn_output, grn_nonlinearity),
    unified=grn_unified,
    region=SectorRegion(
        bounds=(),
        note=("protein concentrations p = p* + x[4..6] >= 0 (then 0 <= g/xi <= 3 sqrt(3)/8); "
              "checked pointwise on the delayed protein state"),
        # deviations: mRNA from -m* (zero concentration) up, protein from just above -p*
        sample_box=((-_MS, 3.0), (-_MS, 3.0), (-_MS, 3.0), (-_PS, 3.0), (-_PS, 3.0), (-_PS, 3.0)),
    ),
    delay=DelayProfile(tau0=0.5, tau1=0.3, omega=1.0),
    internal_step=0.01,
)
