"""An independent reference solver for the plants' delay differential equations.

Used by the accuracy tests of the plant FMUs; it shares nothing with the FMU
runtime but the plant's right-hand side (the kernel, checked separately against
the unified form):

* integrator: scipy's DOP853 (``solve_ivp``), adaptive, with its 7th-order dense
  output, at ``rtol``/``atol`` (defaults 1e-11 / 1e-13);
* inputs are held over communication intervals ``[t_k, t_k+1)``, exactly what
  a plant FMU sees from a master;
* breaking points: the initial function meets the solution at ``t0`` with a
  jump in ``x'``, and each input jump at ``t_k`` is a jump in ``x'``; both
  propagate to ``xi - tau(xi) = b``.  All of them (two levels deep from every
  ``t_k``, three from ``t0``) are integration boundaries, so DOP853 never steps
  across a low-order kink;
* delays: between boundaries ``[p, q]`` the delayed argument ``s = t - tau(t)``
  either stays at or before ``p`` (method of steps: the delayed value comes
  from the stored dense output or the initial function) or, where ``tau``
  becomes shorter than the interval (the paper's ``tau(t) = 0.1 + 0.1 sin t``
  vanishes at ``t = 3 pi/2 + 2 k pi``), reaches into ``[p, q]`` itself; there
  the interval is solved by fixed-point (waveform) iteration, the delayed values
  inside ``[p, q]`` coming from the previous iterate, until two iterates agree
  to ``iteration_tol``.  The iteration contracts by about ``|Ad| (q - p)``.

Requires ``tau'(t) <= mu < 1`` (so ``t - tau(t)`` increases).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.integrate import solve_ivp

from plant_fmus.definition import DelayProfile, PlantDefinition, fmi_name
from fmu_controller.errors import HinfCosimError, InputError

__all__ = ["ReferenceSolution", "ReferenceSolverError", "solve_reference", "held_inputs"]


class ReferenceSolverError(HinfCosimError, RuntimeError):
    """The reference integration or its fixed-point iteration failed."""


@dataclass(frozen=True)
class ReferenceSolution:
    """``x`` at the communication points ``t`` (rows), with the solver settings used."""

    t: np.ndarray
    x: np.ndarray
    rtol: float
    atol: float
    segments: int
    iterated_segments: int


def _next_breaking_point(delay: DelayProfile, b: float) -> float:
    """xi with xi - tau(xi) = b (fixed point of xi = b + tau(xi), a contraction for mu < 1)."""
    xi = b + float(delay.tau(b))
    for _ in range(500):
        nxt = b + float(delay.tau(xi))
        if abs(nxt - xi) <= 1e-15 * max(1.0, abs(xi)):
            return nxt
        xi = nxt
    return xi


def solve_reference(
    definition: PlantDefinition,
    params: Mapping[str, float] | None,
    t: Sequence[float],
    u: np.ndarray,
    w: np.ndarray,
    *,
    rtol: float = 1e-11,
    atol: float = 1e-13,
    iteration_tol: float = 1e-13,
    max_iterations: int = 60,
    max_step: float = math.inf,
) -> ReferenceSolution:
    """Solve the plant's DDE with inputs held on ``[t[k], t[k+1])``.

    Parameters
    ----------
    definition, params
        The plant and its parameter values (defaults where not given); the
        initial function is ``x0 + x0_slope (s - t[0])``.
    t
        Communication points, increasing (``t[0]`` is the start time).
    u, w
        Held inputs, shape ``(len(t) - 1, m)`` and ``(len(t) - 1, s)``.
    rtol, atol, max_step
        DOP853's tolerances and largest step (a smaller ``max_step`` gives an
        independent discretisation to cross-check the reference itself).

    Returns
    -------
    ReferenceSolution
        The state at every ``t[k]``.
    """
    values = definition.parameter_values(params)
    delay = DelayProfile.from_params(values)
    if delay.mu >= 1.0:
        raise InputError(f"reference solver: expected mu = |tau1 omega| < 1, got {delay.mu:g}")
    c = definition.constants(values)
    t = np.asarray(t, dtype=float)
    K = len(t) - 1
    u = np.asarray(u, dtype=float).reshape(K, definition.m)
    w = np.asarray(w, dtype=float).reshape(K, definition.s)
    n = definition.n
    t0 = float(t[0])
    history0 = definition.initial_function(values, t0)
    kernel_rhs = definition.kernel.rhs
    t_end = float(t[-1])

    # Breaking points: t0 (3 levels) and every input jump (2 levels).
    bps: set[float] = set(float(v) for v in t)
    for level_src, depth in ((t0, 3),) + tuple((float(tk), 2) for tk in t[1:-1]):
        b = level_src
        for _ in range(depth):
            nb = _next_breaking_point(delay, b)
            if nb - b <= 1e-12 or nb >= t_end:
                break
            bps.add(nb)
            b = nb
    points = sorted(p for p in bps if t0 <= p <= t_end)
    # merge points closer than 1e-10 (keep the communication points exact)
    comm = set(float(v) for v in t)
    merged: list[float] = []
    for p in points:
        if merged and p - merged[-1] < 1e-10:
            if p in comm:
                merged[-1] = p
            continue
        merged.append(p)

    seg_start: list[float] = []
    seg_sol: list[Callable[[float], np.ndarray]] = []

    def past(s: float) -> np.ndarray:
        if s <= t0:
            return history0(s)
        i = bisect.bisect_right(seg_start, s) - 1
        return seg_sol[i](s)

    x_now = history0(t0)
    out = np.empty((K + 1, n))
    out[0] = x_now
    k_comm = 0
    iterated = 0
    dx = [0.0] * n
    for p, q in zip(merged[:-1], merged[1:]):
        while k_comm + 1 < K and t[k_comm + 1] <= p:
            k_comm += 1
        uk = [float(v) for v in u[k_comm]]
        wk = [float(v) for v in w[k_comm]]
        reaches_in = q - float(delay.tau(q)) > p

        def make_rhs(inside: Callable[[float], np.ndarray] | None):
            def f(tt: float, x: np.ndarray) -> np.ndarray:
                s = tt - float(delay.tau(tt))
                xd = past(s) if (inside is None or s <= p) else inside(s)
                kernel_rhs(tt, x.tolist(), [float(v) for v in xd], uk, wk, c, dx)
                return np.array(dx)
            return f

        if not reaches_in:
            sol = solve_ivp(make_rhs(None), (p, q), x_now, method="DOP853", rtol=rtol, atol=atol, max_step=max_step,
                            dense_output=True)
            if not sol.success:
                raise ReferenceSolverError(f"reference solver failed on [{p}, {q}]: {sol.message}")
            dense = sol.sol
        else:
            iterated += 1
            x_p = x_now.copy()
            guess: Callable[[float], np.ndarray] = lambda s, x_p=x_p: x_p  # noqa: E731
            probe = np.linspace(p, q, 9)
            prev_vals = None
            for _ in range(max_iterations):
                sol = solve_ivp(make_rhs(guess), (p, q), x_now, method="DOP853", rtol=rtol, atol=atol, max_step=max_step,
                                dense_output=True)
                if not sol.success:
                    raise ReferenceSolverError(f"reference solver failed on [{p}, {q}]: {sol.message}")
                vals = sol.sol(probe)
                guess = sol.sol
                if prev_vals is not None and np.max(np.abs(vals - prev_vals)) <= iteration_tol:
                    break
                prev_vals = vals
            else:
                raise ReferenceSolverError(f"reference solver: fixed-point iteration did not converge on [{p}, {q}]")
            dense = sol.sol
        seg_start.append(p)
        seg_sol.append(dense)
        x_now = np.asarray(dense(q), dtype=float)
        # record at communication points
        idx = np.searchsorted(t, q)
        if idx <= K and t[idx] == q:
            out[idx] = x_now
    return ReferenceSolution(t=t, x=out, rtol=rtol, atol=atol, segments=len(seg_start), iterated_segments=iterated)


def held_inputs(t: Sequence[float], u_of_t: Callable[[float], Sequence[float]]) -> np.ndarray:
    """``u_of_t(t[k])`` for every interval start: the held input a master applies."""
    return np.array([np.atleast_1d(u_of_t(float(tk))) for tk in np.asarray(t)[:-1]], dtype=float)


def initial_state(definition: PlantDefinition, params: Mapping[str, float] | None = None) -> np.ndarray:
    v = definition.parameter_values(params)
    return np.array([v[fmi_name("x0", i + 1)] for i in range(definition.n)])
