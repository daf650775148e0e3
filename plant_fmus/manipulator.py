"""One-link robotic manipulator with delayed viscous damping.

True dynamics (the rigid one-link arm / pendulum, e.g. Slotine and Li,
*Applied Nonlinear Control*, Prentice Hall 1991; the same arm is the standard
example of the unified-model papers the source paper cites, Liu et al. 2015,
section 1)::

    J q'' = -M g l sin q - (1 - rho) D q'(t) - rho D q'(t - tau(t)) + u + w
    y     = q

A fraction ``rho`` of the viscous damping acts through the delay ``tau(t)``
(e.g. a damping loop closed through a delayed velocity measurement). This
split is *our* construction, chosen so the plant exercises ``Ad``; with
``rho = 0`` it is the textbook arm. It follows the way Cao and Frank (2000)
make a delayed benchmark from a delay-free one (a fraction of a term moved to
the delayed state). Parameter values are chosen here, not taken from a
paper: M = 1 kg, l = 1 m, g = 9.81 m/s^2, D = 2 N m s/rad, J = M l^2.

Unified form (loop transformation)
----------------------------------
``phi = sin`` is *not* a sector nonlinearity globally: ``sin(q)/q`` ranges over
``[cos(q0), 1] = [-0.21723, 1]`` (``q0 = 4.49341``, the first positive root of
``tan q = q``); on ``|q| <= pi`` it lies in ``[0, 1]``.  Instead of restricting
the region we write ``-M g l sin q = -M g l q + M g l (q - sin q)`` and take

    psi(q) = q - sin q,    0 <= psi(q)/q = 1 - sin(q)/q <= 1 - cos(q0) = 1.21723

for every ``q != 0`` (a *global* sector, no region needed).  With
``x = [q, q']``::

    A  = [0, 1; -M g l/J, -(1 - rho) D/J]     Ad = [0, 0; 0, -rho D/J]
    Bp = [0; M g l/J]   Bu = Bw = [0; 1/J]    Cq = [1, 0]   Cy = [1, 0]
    H  = 1 - cos(q0) = 1.2172336282...

Delay defaults: tau(t) = 0.1 + 0.1 sin t (d = 0.2, mu = 0.1), as the CSTR.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from fmu_controller import paper
from plant_fmus.definition import DelayProfile, Kernel, Parameter, PlantDefinition, SectorRegion, Signal

__all__ = ["MANIPULATOR", "sector_bound", "demo_reference"]


def sector_bound() -> float:
    """``sup_q (q - sin q)/q = 1 - cos(q0)``, ``q0`` the root of ``tan q = q`` in (pi, 3 pi/2).

    Newton on ``g(q) = q cos q - sin q`` (``g' = -q sin q``); closed form up to
    the root, so the bound does not depend on a sampling grid.  Rounded up by
    1e-12 so that a float evaluation at the maximiser never exceeds it.
    """
    q = 4.5
    for _ in range(50):
        step = (q * math.cos(q) - math.sin(q)) / (-q * math.sin(q))
        q -= step
        if abs(step) < 1e-15:
            break
    return 1.0 - math.cos(q) + 1e-12


# Kernel: scalar code copied verbatim into the plant FMU (math only).
def manipulator_constants(p):
    inv_j = 1.0 / p["J"]
    return (
        p["M"] * p["g"] * p["l"] * inv_j,      # a = M g l / J
        (1.0 - p["rho"]) * p["D"] * inv_j,     # b0 = (1 - rho) D / J
        p["rho"] * p["D"] * inv_j,             # bd = rho D / J
        inv_j,
    )


def manipulator_rhs(t, x, xd, u, w, c, dx):
    a, b0, bd, inv_j = c
    dx[0] = x[1]
    dx[1] = -a * math.sin(x[0]) - b0 * x[1] - bd * xd[1] + inv_j * (u[0] + w[0])


def manipulator_output(x, c, y):
    y[0] = x[0]


def manipulator_nonlinearity(t, x, xd, u, w, c, xi, phi):
    q = x[0]
    xi[0] = q
    if abs(q) < 1e-3:
        # q - sin q by its series: the difference cancels for small q (relative error < 1e-19 here)
        q2 = q * q
        phi[0] = q * q2 / 6.0 * (1.0 - q2 / 20.0 * (1.0 - q2 / 42.0))
    else:
        phi[0] = q - math.sin(q)


def manipulator_unified(p: Mapping[str, float]) -> dict[str, Any]:
    """Loop-transformed unified form (module docstring) from the kernel's parameters."""
    a = p["M"] * p["g"] * p["l"] / p["J"]
    return {
        "A": [[0.0, 1.0], [-a, -(1.0 - p["rho"]) * p["D"] / p["J"]]],
        "Ad": [[0.0, 0.0], [0.0, -p["rho"] * p["D"] / p["J"]]],
        "Bp": [[0.0], [a]],
        "Bu": [[0.0], [1.0 / p["J"]]],
        "Bw": [[0.0], [1.0 / p["J"]]],
        "Cq": [[1.0, 0.0]],
        "Cy": [[1.0, 0.0]],
        "H": [sector_bound()],
    }


def demo_reference() -> dict[str, Any]:
    """Scenario of ``hinf-cosim demo --plant manipulator``: a staircase of arm angles, 40 s.

    r steps 1, 2, -1, 0.5 rad at t = 0, 10, 20, 30 s (the shape of the paper's (34)), noise
    amplitude 0.01 N m; zero initial state (the H-infinity bound assumes it).  The region box
    |q| <= pi is reported for information only: the loop-transformed sector is global.

    Keys: see :mod:`plant_fmus.plants` (the demo-scenario contract).
    """
    return {
        "tracking": paper.tracking(),  # the paper's reference model (32), T and k = 8
        "nonlinearity": "q - sin q (loop-transformed sin), global sector [0, 1.2172]",
        "reference": {"kind": "table", "params": {"times": [0.0, 10.0, 20.0, 30.0], "values": [1.0, 2.0, -1.0, 0.5]}},
        "noise": {"amplitude": 0.01, "period": 0.01},
        "stop": 40.0,
        "step": 0.01,
        "transient": 5.0,
        "plant_start": {},
        "region": {"plant.x[1]": [-math.pi, math.pi]},
    }


MANIPULATOR = PlantDefinition(
    name="manipulator",
    title="One-link robotic manipulator with delayed damping",
    description="J q'' = -M g l sin q - (1-rho) D q' - rho D q'(t-tau) + u + w; y = q",
    source=("Slotine and Li, Applied Nonlinear Control, 1991 (one-link arm); delayed damping split "
            "rho as in Cao and Frank, IEEE TFS 8(2):200-211, 2000; parameter values chosen here"),
    states=(
        Signal("q", "arm angle", "rad"),
        Signal("qdot", "arm angular velocity", "rad/s"),
    ),
    inputs=(Signal("u", "joint torque", "N.m"),),
    disturbances=(Signal("w", "torque disturbance, enters as u does", "N.m"),),
    outputs=(Signal("y", "measured arm angle y = q", "rad"),),
    parameters=(
        Parameter("M", 1.0, "kg", "link mass", lower=0.0, strict=True),
        Parameter("l", 1.0, "m", "distance joint to centre of mass", lower=0.0, strict=True),
        Parameter("g", 9.81, "m/s2", "gravitational acceleration", lower=0.0),
        Parameter("D", 2.0, "N.m.s/rad", "viscous damping coefficient", lower=0.0),
        Parameter("J", 1.0, "kg.m2", "moment of inertia about the joint (M l^2 for a point mass)",
                  lower=0.0, strict=True),
        Parameter("rho", 0.5, "1", "fraction of the damping acting through the delay", lower=0.0, upper=1.0),
    ),
    kernel=Kernel(manipulator_constants, manipulator_rhs, manipulator_output, manipulator_nonlinearity),
    unified=manipulator_unified,
    region=SectorRegion(
        bounds=(),
        note="global: 0 <= (q - sin q)/q <= 1 - cos(q0) = 1.21723 for all q != 0 (loop transformation)",
        sample_box=((-4.0 * math.pi, 4.0 * math.pi), (-10.0, 10.0)),
    ),
    delay=DelayProfile(tau0=0.1, tau1=0.1, omega=1.0),
    internal_step=0.01,
)
