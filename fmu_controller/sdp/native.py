"""A :class:`~fmu_controller.lmi.Formulation` posed and solved with :func:`~fmu_controller.sdp.solve_sdp`.

:func:`solve_formulation_native` is what :mod:`fmu_controller.solver` calls
for ``Solver.NATIVE``: it builds the data (structured unless asked
otherwise), solves the EVP or the normalised maximum-margin feasibility
problem of :func:`fmu_controller.solver._pose`, and maps the answer back to
the formulation's variables.  There is no fallback here: a failure to build
the structured data is an exception, a failure to solve is a status.
The solve runs under a BLAS thread limit (:mod:`fmu_controller.sdp.threads`):
one thread for small Schur systems, restored on return.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from fmu_controller.lmi import Formulation
from fmu_controller.sdp.data import SDPData, formulation_data, unpack
from fmu_controller.sdp.ipm import solve_sdp
from fmu_controller.sdp.status import DEFAULT_TOLERANCES, SDPStatus, Tolerances
from fmu_controller.sdp.structured import StructuredData, formulation_structured
from fmu_controller.sdp.threads import solver_threads

__all__ = ["NativeSolution", "problem_data", "solve_formulation_native", "EVP_TOLERANCES", "EVP_MAX_ITER",
           "GOOD_ENOUGH_MARGIN"]

log = logging.getLogger(__name__)

#: The EVP only estimates gamma_min (a well-centred feasibility problem follows), so a 1e-4 gap will do.
EVP_TOLERANCES: Tolerances = replace(DEFAULT_TOLERANCES, optimal=1e-4)
#: Iteration limit of the EVP.
EVP_MAX_ITER = 50
#: Maximum-margin problem: any margin within this factor of the largest certifies (the ``good_enough`` stop).
GOOD_ENOUGH_MARGIN = 0.5


@dataclass(frozen=True)
class NativeSolution:
    """One native solve of a formulation.

    ``values`` / ``g`` (``gamma^2``) are set only when ``status.has_point``.
    ``structured``: which data the solve used (the structured terms, or the
    probed dense coefficients when ``structured=False`` was asked for).
    ``margin``: the normalised margin ``s`` of a feasibility problem.
    ``message`` says why there is no point when the SDP status alone does not.
    """

    status: SDPStatus
    values: Mapping[str, np.ndarray] | None
    g: float | None
    structured: bool
    build_time: float
    solve_time: float
    iterations: int
    gap: float
    margin: float | None = None
    message: str = ""


def problem_data(form: Formulation, g_fixed: float | None, eps: float, evp_bound: float,
                 skip_redundant: bool = True, structured: bool = True) -> tuple[SDPData | StructuredData, int]:
    """The SDP data of ``form``: structured (the builder's terms) or, with ``structured=False``, probed coefficients.

    No fallback: a builder outside the :class:`~fmu_controller.sdp.affine.Affine`
    algebra raises (``TypeError`` / ``AttributeError``) with ``structured=True``.
    """
    if structured:
        return formulation_structured(form, g_fixed, eps, evp_bound, skip_redundant)
    return formulation_data(form, g_fixed, eps, evp_bound, skip_redundant)


def solve_formulation_native(form: Formulation, g_fixed: float | None, eps: float, evp_bound: float,
                             skip_redundant: bool = True, structured: bool = True,
                             threads: int | None = None) -> NativeSolution:
    """Pose ``form`` (EVP when ``g_fixed`` is None, else normalised feasibility at ``g = g_fixed``) and solve it.

    Parameters
    ----------
    form
        The LMIs (``F_i < 0`` posed as ``-F_i - eps I >= 0`` in the EVP).
    g_fixed
        ``gamma^2`` of a feasibility problem, or None for the EVP ``min g``.
    eps
        Strictness margin of the EVP; in a feasibility problem a normalised
        margin below ``-eps`` at an optimal point means ``INFEASIBLE``.
    evp_bound
        EVP only: bound on every scalar unknown (``inf``: none).
    skip_redundant
        Leave out positivity constraints implied by the others.
    structured
        Build the structured data (default); False: the probed dense data.
    threads
        BLAS threads of the solve; None (default): ``HINF_COSIM_SOLVER_THREADS``
        if set, else chosen by the number of unknowns, never above the limit
        already in effect (:func:`fmu_controller.sdp.threads.solver_threads`).
        The pools are restored on return.

    Returns
    -------
    NativeSolution
        The point for ``OPTIMAL`` / ``INACCURATE``, else a status and no point.
    """
    t0 = time.perf_counter()
    data, nx = problem_data(form, g_fixed, eps, evp_bound, skip_redundant, structured)
    t1 = time.perf_counter()
    with solver_threads(data.b.size, threads):
        if g_fixed is None:
            res = solve_sdp(data, tolerances=EVP_TOLERANCES, max_iter=EVP_MAX_ITER)
        else:
            # Strictly feasible start: x = 0, tau = 1/2, s below every eigenvalue of -F^0 / 2.
            F0 = data.scalar_coefficient(nx) if isinstance(data, StructuredData) else [Ak[-2] for Ak in data.A]
            lam = min(float(np.linalg.eigvalsh(-0.5 * G)[0]) for G in F0)
            y0 = np.zeros(data.b.size)
            y0[nx], y0[nx + 1] = 0.5, min(lam, 0.0) - 1.0
            res = solve_sdp(data, good_enough=GOOD_ENOUGH_MARGIN, y0=y0)
    t2 = time.perf_counter()
    bare = NativeSolution(res.status, None, None, structured=isinstance(data, StructuredData), build_time=t1 - t0,
                          solve_time=t2 - t1, iterations=res.iterations, gap=res.gap)
    if res.y is None:
        return bare
    y = res.y
    if g_fixed is None:
        return replace(bare, values=unpack(form, y[:nx]), g=float(y[nx]))
    tau, s = float(y[nx]), float(y[nx + 1])
    if not tau > 0:
        return replace(bare, status=SDPStatus.NUMERICAL, margin=s,
                       message=f"normalisation tau = {tau:.3g}: expected > 0, no point to rescale")
    if s < -eps and res.status is SDPStatus.OPTIMAL:
        return replace(bare, status=SDPStatus.INFEASIBLE, margin=s, message=f"normalised maximum margin {s:.3g} < 0")
    return replace(bare, values=unpack(form, y[:nx] / tau), g=float(g_fixed), margin=s)
