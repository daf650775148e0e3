"""The SDP in dense form and the unknowns of a :class:`~fmu_controller.lmi.Formulation`.

:class:`SDPData` is the problem :func:`~fmu_controller.sdp.solve_sdp` solves,
with every coefficient matrix stored densely; :func:`formulation_data` builds
it by probing the numpy builder of a formulation once per scalar unknown
(``m`` builder calls).  The scalar unknowns (:func:`unknowns`) are ordered
variable by variable as in ``form.variables``: the upper triangle column by
column of a symmetric variable, the diagonal of a diagonal one, the entries
row by row of a full one; :func:`unpack` maps them back.  The structured data
of :mod:`fmu_controller.sdp.structured` uses the same unknowns in the same
order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fmu_controller.errors import DimensionError
from fmu_controller.lmi import Formulation, VarKind, evaluate

__all__ = ["SDPData", "unknowns", "unpack", "linear_part", "formulation_data"]


@dataclass
class SDPData:
    """``max b'y  s.t.  C_k - sum_i y_i A_ki >= 0`` (each block ``k``), ``c - Alp y >= 0``.

    Preconditions (:meth:`validate` checks the shapes): ``b`` has ``m``
    entries; ``A[k]`` has shape ``(m, p_k, p_k)`` and every ``A[k][i]`` and
    ``C[k]`` is symmetric ``p_k x p_k``; ``Alp`` is ``(l, m)`` and ``c`` has
    ``l`` entries (``l = 0``: no linear block).  ``names`` labels the blocks.
    """

    C: list[np.ndarray]
    A: list[np.ndarray]
    c: np.ndarray
    Alp: np.ndarray
    b: np.ndarray
    names: list[str]

    def validate(self) -> SDPData:
        """Raise :class:`~fmu_controller.errors.DimensionError` unless the shapes fit; return self."""
        m = np.shape(self.b)[0] if np.ndim(self.b) == 1 else -1
        if m < 0:
            raise DimensionError(f"SDPData.b: expected a vector, got shape {np.shape(self.b)}")
        if len(self.A) != len(self.C) or len(self.names) != len(self.C):
            raise DimensionError(f"SDPData: expected as many A, C and names as blocks, got {len(self.A)}, "
                                 f"{len(self.C)}, {len(self.names)}")
        for k, (Ck, Ak) in enumerate(zip(self.C, self.A)):
            p = np.shape(Ck)[0] if np.ndim(Ck) == 2 else -1
            if p < 1 or np.shape(Ck) != (p, p):
                raise DimensionError(f"SDPData.C[{k}]: expected a square matrix, got shape {np.shape(Ck)}")
            if np.shape(Ak) != (m, p, p):
                raise DimensionError(f"SDPData.A[{k}]: expected shape {(m, p, p)}, got {np.shape(Ak)}")
        l = np.shape(self.c)[0] if np.ndim(self.c) == 1 else -1
        if l < 0 or np.shape(self.Alp) != (l, m):
            raise DimensionError(f"SDPData.Alp: expected shape {(max(l, 0), m)} (c has shape {np.shape(self.c)}), "
                                 f"got {np.shape(self.Alp)}")
        return self


def unknowns(form: Formulation) -> list[tuple[str, tuple[int, int]]]:
    """The scalar unknowns of ``form`` in solver order: (variable name, entry ``(i, j)``)."""
    out = []
    for spec in form.variables:
        r, c = spec.shape
        if spec.kind in (VarKind.SYM_PD, VarKind.SYM):
            out += [(spec.name, (i, j)) for j in range(c) for i in range(j + 1)]
        elif spec.kind is VarKind.DIAG_PD:
            out += [(spec.name, (i, i)) for i in range(r)]
        else:
            out += [(spec.name, (i, j)) for i in range(r) for j in range(c)]
    return out


def zero_values(form: Formulation) -> dict[str, np.ndarray]:
    """Every variable of ``form`` at zero (full ``shape`` arrays)."""
    return {s.name: np.zeros(s.shape) for s in form.variables}


def unpack(form: Formulation, y: np.ndarray) -> dict[str, np.ndarray]:
    """Variable values from the vector of scalar unknowns (the first ``len(unknowns(form))`` entries of ``y``).

    Diagonal variables come back as the vector of their diagonal.
    """
    vals = zero_values(form)
    kinds = {s.name: s.kind for s in form.variables}
    for v, (name, (i, j)) in zip(y, unknowns(form)):
        vals[name][i, j] = v
        if kinds[name] in (VarKind.SYM_PD, VarKind.SYM):
            vals[name][j, i] = v
    for s in form.variables:
        if s.kind is VarKind.DIAG_PD:
            vals[s.name] = np.diag(vals[s.name]).copy()
    return vals


def linear_part(nx: int, *, evp: bool, evp_bound: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Objective ``b``, linear constraints ``c - Alp y >= 0`` shared by the dense and structured forms: ``(b, Alp, c)``.

    EVP: unknowns ``[x; g]``, maximise ``-g``, box ``|x_i| <= evp_bound`` (none if infinite).
    Feasibility: unknowns ``[x; tau; s]``, maximise ``s``, ``|x_i| <= 1``, ``0 <= tau <= 1``, ``s <= 1``.
    """
    if evp:
        m = nx + 1
        b = np.zeros(m)
        b[-1] = -1.0
        if np.isfinite(evp_bound):
            return b, np.vstack([np.eye(nx, m), -np.eye(nx, m)]), np.full(2 * nx, float(evp_bound))
        return b, np.zeros((0, m)), np.zeros(0)
    m = nx + 2
    b = np.zeros(m)
    b[-1] = 1.0
    Alp = np.vstack([np.eye(nx, m), -np.eye(nx, m), -np.eye(1, m, nx), np.eye(1, m, nx), np.eye(1, m, nx + 1)])
    return b, Alp, np.concatenate([np.ones(2 * nx), [0.0, 1.0, 1.0]])


def formulation_data(form: Formulation, g_fixed: float | None, eps: float, evp_bound: float,
                     skip_redundant: bool = True) -> tuple[SDPData, int]:
    """The LMIs of ``form`` as :class:`SDPData`, by probing the numpy builder once per scalar unknown.

    EVP (``g_fixed`` None): unknowns ``[x; g]``, ``-F_k(x, g) - eps I >= 0``,
    ``|x_i| <= evp_bound``, maximise ``-g``.  Feasibility: unknowns
    ``[x; tau; s]``, ``-(F_k^lin(x) + tau F_k^0) - s I >= 0``, ``0 <= tau <= 1``,
    ``s <= 1``, ``|x_i| <= 1``, maximise ``s`` (the normalisation of
    :func:`fmu_controller.solver._pose`).  Returns the data and the number of
    LMI unknowns ``len(x)``.

    Precondition: ``form.build`` is affine in the variables (and in ``g``),
    which every builder of :mod:`fmu_controller.lmi` is; this function works
    for any such builder, whatever numpy operations it uses.
    """
    basis = unknowns(form)
    nx = len(basis)
    zeros = zero_values(form)
    g0 = 0.0 if g_fixed is None else float(g_fixed)
    skip = {f"{n} > 0" for n in form.redundant} if skip_redundant else set()

    def mats(values, g):
        return [(name, F) for name, F in evaluate(form, values, g) if name not in skip]

    base = mats(zeros, g0)
    names = [n for n, _ in base]
    F0 = [F for _, F in base]
    coeffs = [np.empty((nx, F.shape[0], F.shape[0])) for F in F0]
    kinds = {s.name: s.kind for s in form.variables}
    for i, (name, (r, col)) in enumerate(basis):
        vals = {k: v.copy() for k, v in zeros.items()}
        vals[name][r, col] = 1.0
        if kinds[name] in (VarKind.SYM_PD, VarKind.SYM):
            vals[name][col, r] = 1.0
        for k, (_n, F) in enumerate(mats(vals, g0)):
            coeffs[k][i] = F - F0[k]
    if g_fixed is None:
        Fg = [F - F0[k] for k, (_n, F) in enumerate(mats(zeros, 1.0))]
        A = [np.concatenate([coeffs[k], Fg[k][None]], axis=0) for k in range(len(F0))]
        C = [-F - eps * np.eye(F.shape[0]) for F in F0]
        b, Alp, c = linear_part(nx, evp=True, evp_bound=evp_bound)
    else:
        A = [np.concatenate([coeffs[k], F0[k][None], np.eye(F0[k].shape[0])[None]], axis=0) for k in range(len(F0))]
        C = [np.zeros_like(F) for F in F0]
        b, Alp, c = linear_part(nx, evp=False, evp_bound=evp_bound)
    return SDPData(C=C, A=A, c=c, Alp=Alp, b=b, names=names), nx
