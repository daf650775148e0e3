"""Chua's circuit in Lur'e form, with a delayed (Pyragas-type) feedback term.

Lur'e form of the double-scroll circuit as in Suykens, Curran, Vandewalle and
Chua, "Robust nonlinear H-infinity synchronization of chaotic Lur'e systems",
IEEE TCAS-I 44(10):891-904, 1997, and Yalcin, Suykens and Vandewalle,
"Master-slave synchronization of Lur'e systems with time-delay", Int. J.
Bifurcation and Chaos 11(6):1707-1722, 2001::

    x1' = alpha (x2 - h(x1)),   x2' = x1 - x2 + x3,   x3' = -beta x2
    h(x1) = m1 x1 + (m0 - m1) phi(x1),   phi(s) = (|s + 1| - |s - 1|) / 2

with alpha = 9, beta = 14.28, m0 = -1/7, m1 = 2/7 (the values of that
literature; ``h`` is ``x1 + f(x1)`` of the dimensionless circuit
``x1' = alpha (x2 - x1 - f(x1))`` with slopes -8/7, -5/7).  Checked here by
simulation: the uncontrolled circuit is chaotic, x1 in about [-2.3, 2.3].

Delayed term (our addition, so the plant exercises ``Ad``): a fixed
delayed-feedback loop of Pyragas type, ``kp (x1(t - tau) - x1(t))``
(Pyragas, Phys. Lett. A 170(6):421-428, 1992), in the x1 equation; with the
default kp = 0.5 the circuit stays chaotic.  Control ``u`` and process noise
``w1`` enter the x1 equation, ``w2, w3`` the other two.

Unified form (sign handling)
----------------------------
``h`` itself is not in a sector [0, h] (``h(s)/s`` ranges over
[m0, m1] = [-1/7, 2/7]).  Its linear part ``m1 x1`` goes into ``A`` and the
remainder ``-alpha (m0 - m1) phi(x1) = alpha (m1 - m0) phi(x1)`` has a
positive coefficient, with ``phi = sat`` in the sector [0, 1] *globally*::

    A  = [-alpha m1 - kp, alpha, 0; 1, -1, 1; 0, -beta, 0]   Ad = kp e1 e1'
    Bp = [alpha (m1 - m0); 0; 0]   Bu = e1   Bw = I3   Cq = Cy = e1'   H = 1

Delay defaults: tau(t) = 0.1 + 0.1 sin t (d = 0.2, mu = 0.1).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from fmu_controller import paper
from plant_fmus.definition import DelayProfile, Kernel, Parameter, PlantDefinition, SectorRegion, Signal

__all__ = ["CHUA", "demo_reference"]


# Kernel: scalar code copied verbatim into the plant FMU (math only).
def chua_constants(p):
    return (p["alpha"], p["beta"], p["m0"], p["m1"], p["kp"])


def chua_rhs(t, x, xd, u, w, c, dx):
    alpha, beta, m0, m1, kp = c
    x1 = x[0]
    sat = x1 if -1.0 <= x1 <= 1.0 else (1.0 if x1 > 1.0 else -1.0)
    dx[0] = alpha * (x[1] - m1 * x1 - (m0 - m1) * sat) + kp * (xd[0] - x1) + u[0] + w[0]
    dx[1] = x1 - x[1] + x[2] + w[1]
    dx[2] = -beta * x[1] + w[2]


def chua_output(x, c, y):
    y[0] = x[0]


def chua_nonlinearity(t, x, xd, u, w, c, xi, phi):
    x1 = x[0]
    xi[0] = x1
    # (|s+1| - |s-1|)/2 written as a clip: exact in floating point, so phi/xi never exceeds 1
    phi[0] = x1 if -1.0 <= x1 <= 1.0 else (1.0 if x1 > 1.0 else -1.0)


def chua_unified(p: Mapping[str, float]) -> dict[str, Any]:
    """Lur'e form (module docstring) from the kernel's parameters."""
    alpha, beta, m0, m1, kp = p["alpha"], p["beta"], p["m0"], p["m1"], p["kp"]
    return {
        "A": [[-alpha * m1 - kp, alpha, 0.0], [1.0, -1.0, 1.0], [0.0, -beta, 0.0]],
        "Ad": [[kp, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        "Bp": [[alpha * (m1 - m0)], [0.0], [0.0]],
        "Bu": [[1.0], [0.0], [0.0]],
        "Bw": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "Cq": [[1.0, 0.0, 0.0]],
        "Cy": [[1.0, 0.0, 0.0]],
        "H": [1.0],
    }


def demo_reference() -> dict[str, Any]:
    """Scenario of ``hinf-cosim demo --plant chua``: x1 tracks r = 1 + sin(0.5 t) (shape of (33)), 40 s.

    Noise amplitude 0.01 on all three states; zero initial state (the H-infinity bound assumes
    it; the origin is an unstable equilibrium of the uncontrolled, chaotic circuit).

    Keys: see :mod:`plant_fmus.plants` (the demo-scenario contract).
    """
    return {
        "tracking": paper.tracking(),  # the paper's reference model (32), T and k = 8
        "nonlinearity": "sat(x1), global sector [0, 1]",
        "reference": {"kind": "sine", "params": {"offset": 1.0, "amplitude": 1.0, "omega": 0.5, "phase": 0.0}},
        "noise": {"amplitude": 0.01, "period": 0.01},
        "stop": 40.0,
        "step": 0.01,
        "transient": 5.0,
        "plant_start": {},
        "region": {},
    }


CHUA = PlantDefinition(
    name="chua",
    title="Chua's circuit (double scroll) in Lur'e form with delayed feedback",
    description=("x1' = alpha (x2 - m1 x1 - (m0-m1) sat x1) + kp (x1(t-tau) - x1) + u; "
                 "x2' = x1 - x2 + x3; x3' = -beta x2"),
    source=("Suykens, Curran, Vandewalle, Chua, IEEE TCAS-I 44(10):891-904, 1997; Yalcin, Suykens, Vandewalle, "
            "IJBC 11(6):1707-1722, 2001 (Lur'e form, alpha=9, beta=14.28, m0=-1/7, m1=2/7); "
            "delayed feedback term after Pyragas, Phys. Lett. A 170:421-428, 1992"),
    states=(
        Signal("x1", "voltage across C1 (dimensionless)"),
        Signal("x2", "voltage across C2 (dimensionless)"),
        Signal("x3", "current through the inductor (dimensionless)"),
    ),
    inputs=(Signal("u", "control input, enters x1'"),),
    disturbances=(
        Signal("w1", "process noise on x1'"),
        Signal("w2", "process noise on x2'"),
        Signal("w3", "process noise on x3'"),
    ),
    outputs=(Signal("y", "measured output y = x1"),),
    parameters=(
        Parameter("alpha", 9.0, "1", "circuit parameter alpha", lower=0.0, strict=True),
        Parameter("beta", 14.28, "1", "circuit parameter beta", lower=0.0, strict=True),
        Parameter("m0", -1.0 / 7.0, "1", "inner slope of h (|x1| < 1)"),
        Parameter("m1", 2.0 / 7.0, "1", "outer slope of h (|x1| > 1); m1 > m0 keeps the sector [0, 1]"),
        Parameter("kp", 0.5, "1", "gain of the delayed feedback kp (x1(t-tau) - x1)", lower=0.0),
    ),
    kernel=Kernel(chua_constants, chua_rhs, chua_output, chua_nonlinearity),
    unified=chua_unified,
    region=SectorRegion(
        bounds=(),
        note="global: 0 <= sat(s)/s <= 1 for all s != 0; Bp = alpha (m1 - m0) > 0 needs m1 > m0",
        sample_box=((-5.0, 5.0), (-1.0, 1.0), (-5.0, 5.0)),
    ),
    delay=DelayProfile(tau0=0.1, tau1=0.1, omega=1.0),
    internal_step=0.001,
)
