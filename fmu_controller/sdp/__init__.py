"""The native SDP solver: a primal-dual interior-point method for the LMI problems of :mod:`fmu_controller.lmi`.

Why it exists: Clarabel factors a KKT system whose positive semidefinite
cones contribute dense blocks of size ``p (p + 1) / 2`` (``p`` = LMI size), so
its cost per iteration grows like ``p^6``; for Theorem 2 at n = 20 (p = 101)
that is minutes.  The LMIs here have few scalar unknowns ``m`` compared with
``p^2``, which is the case the Schur-complement method of SDPT3/SeDuMi is made
for: per iteration one ``m x m`` matrix ``M_ij = <A_i, X A_j Z^-1>`` (HKM
direction) is formed and factored.  Formed from dense coefficients that costs
``m^2 p^2`` flops (1.7e10 at n = 20); formed from the builders' own terms
``F(V) = sum_t U_t V W_t'`` (typically 1-5 per variable and block) it costs
one small matrix product per pair of variables.

Modules, by role (docs/solver.md):

* :mod:`~fmu_controller.sdp.data` -- the problem in dense form
  (:class:`SDPData`), the scalar unknowns of a formulation, and the dense data
  by probing the numpy builder (:func:`formulation_data`);
* :mod:`~fmu_controller.sdp.affine` -- :class:`Affine` expressions: the builders
  run on them to expose their terms;
* :mod:`~fmu_controller.sdp.structured` -- the problem in structured form
  (:class:`StructuredData`, :func:`formulation_structured`);
* :mod:`~fmu_controller.sdp.operators` -- ``A(X)``, ``A'(y)`` and the Schur
  complement, dense and structured (:func:`make_ops`);
* :mod:`~fmu_controller.sdp.ipm` -- the interior-point iteration (:func:`solve_sdp`);
* :mod:`~fmu_controller.sdp.status` -- :class:`SDPStatus`, :class:`Tolerances`, :class:`SDPResult`;
* :mod:`~fmu_controller.sdp.native` -- a formulation posed, solved and mapped
  back (:func:`solve_formulation_native`, what :mod:`fmu_controller.solver` calls).

No silent fallback inside: the structured path either works or raises; a
solve ends in a status.  Nothing here certifies anything: callers re-check
the returned point with :func:`fmu_controller.lmi.check_point`.
"""

from fmu_controller.sdp.affine import Affine, ScalarUnknown, assemble_affine
from fmu_controller.sdp.data import SDPData, formulation_data, linear_part, unknowns, unpack
from fmu_controller.sdp.ipm import solve_sdp
from fmu_controller.sdp.native import NativeSolution, problem_data, solve_formulation_native
from fmu_controller.sdp.operators import DenseOps, StructuredOps, make_ops
from fmu_controller.sdp.status import DEFAULT_TOLERANCES, SDPResult, SDPStatus, Tolerances
from fmu_controller.sdp.structured import StructuredData, formulation_structured

__all__ = [
    "Affine", "ScalarUnknown", "assemble_affine",
    "SDPData", "formulation_data", "linear_part", "unknowns", "unpack",
    "solve_sdp",
    "NativeSolution", "problem_data", "solve_formulation_native",
    "DenseOps", "StructuredOps", "make_ops",
    "DEFAULT_TOLERANCES", "SDPResult", "SDPStatus", "Tolerances",
    "StructuredData", "formulation_structured",
]
