"""The SDP in structured form: per LMI block and matrix variable ``V``, the terms of ``F(V) = sum_t U_t V W_t'``.

:func:`formulation_structured` runs the builder once on
:class:`~fmu_controller.sdp.affine.Affine` variables and keeps, for every
block and variable, the (merged, rank-compressed: typically 1-5) terms
instead of one dense ``p x p`` coefficient per scalar unknown.
:class:`StructuredData` holds them (:class:`StructuredBlock`,
:class:`TermGroup`); the operators of
:class:`fmu_controller.sdp.operators.StructuredOps` use them.  The unknowns,
their order, ``b``, ``c``, ``Alp``, ``C`` and the block names are those of
:func:`fmu_controller.sdp.data.formulation_data` (tests/fmu_controller/test_sdp.py).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from fmu_controller.lmi import Formulation, VarKind
from fmu_controller.sdp.affine import Affine, ScalarUnknown, assemble_affine
from fmu_controller.sdp.data import linear_part

__all__ = ["StructuredData", "StructuredBlock", "TermGroup", "formulation_structured", "merge_terms",
           "RANK_RTOL", "SYMMETRY_RTOL"]

#: Term compression drops singular values of the term map below this times the largest
#: (the map changes by no more than that, relative).
RANK_RTOL = 1e-13
#: A built block whose asymmetry ``||S - S'||`` exceeds this times ``1 + ||S||`` (at a random point) is
#: replaced by its symmetric part, as :func:`fmu_controller.lmi.evaluate` does.
SYMMETRY_RTOL = 1e-13
#: Seed of the random point at which the symmetry of a built block is tested (any point would do).
_PROBE_SEED = 12345


def merge_terms(pairs: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Fewer terms, same map: ``U V W1' + U V W2' = U V (W1 + W2)'`` (and likewise for equal ``W``)."""
    pairs = [(U, W) for U, W in pairs if np.any(U) and np.any(W)]
    for side in (0, 1):
        out: list[list[np.ndarray]] = []
        for pr in pairs:
            for q in out:
                if q[side].shape == pr[side].shape and np.array_equal(q[side], pr[side]):
                    q[1 - side] = q[1 - side] + pr[1 - side]
                    break
            else:
                out.append([pr[0], pr[1]])
        pairs = [(U, W) for U, W in out if np.any(U) and np.any(W)]
    return _compress(pairs)


def _compress(pairs: list[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The fewest terms with the same map ``V -> sum_t U_t V W_t'``, exactly (up to round-off).

    The map is the rank-``T`` tensor ``sum_t vec(U_t) vec(W_t)'``; QR of both
    factor stacks and an SVD of the ``T x T`` core give its true rank
    (e.g. ``-2 I`` and ``I`` on the same block row are one term).  Singular
    values below :data:`RANK_RTOL` of the largest are dropped; the map changes by
    no more than that, relative (checked by the callers' tests).
    """
    if len(pairs) <= 1:
        return pairs
    p, r = pairs[0][0].shape
    c = pairs[0][1].shape[1]
    Au = np.stack([U.ravel() for U, _ in pairs], axis=1)  # (p r) x T
    Aw = np.stack([W.ravel() for _, W in pairs], axis=1)  # (p c) x T
    Qu, Ru = np.linalg.qr(Au)
    Qw, Rw = np.linalg.qr(Aw)
    Us, sv, Vt = np.linalg.svd(Ru @ Rw.T)
    k = int(np.sum(sv > RANK_RTOL * sv[0])) if sv.size and sv[0] > 0 else 0
    if k >= len(pairs):
        return pairs
    Un = Qu @ (Us[:, :k] * sv[:k])
    Wn = Qw @ Vt[:k].T
    return [(Un[:, t].reshape(p, r), Wn[:, t].reshape(p, c)) for t in range(k)]


@dataclass
class TermGroup:
    """The terms of one variable (or its transpose) in one LMI block: ``sum_t U_t V W_t'``, ``V`` r x c."""

    off: int            # first scalar unknown of the variable
    n: int              # number of its scalar unknowns
    r: int
    c: int
    T: int
    U: np.ndarray       # p x (T r), term-major
    W: np.ndarray       # p x (T c)
    pos1: np.ndarray    # unknown -> position in vec(V) (row-major)
    pos2: np.ndarray    # second position (symmetric pair), weight w2
    w2: np.ndarray


@dataclass
class StructuredBlock:
    """One LMI block ``C - A(y) >= 0`` of size ``p``: term groups of the matrix variables, dense scalar coefficients.

    ``scalars`` holds ``(index, G)``: unknown ``index`` (``g``, ``tau``, ``s``) enters as ``y_index G``.
    """

    p: int
    C: np.ndarray
    groups: list[TermGroup]
    scalars: list[tuple[int, np.ndarray]]  # (unknown index, dense coefficient)


@dataclass
class StructuredData:
    """``max b'y  s.t.  C_k - A_k(y) >= 0, c - Alp y >= 0`` with ``A_k`` given by terms ``U V W'`` per variable.

    Preconditions (what :func:`formulation_structured` produces): every
    block's ``C`` and its coefficients ``A_k(e_i)`` are symmetric; a
    variable's groups cover only its own unknowns ``off .. off + n``;
    ``b``, ``c``, ``Alp`` as in :class:`fmu_controller.sdp.data.SDPData`.
    """

    blocks: list[StructuredBlock]
    c: np.ndarray
    Alp: np.ndarray
    b: np.ndarray
    names: list[str]

    @property
    def C(self) -> list[np.ndarray]:
        """The constant matrix of every block."""
        return [bk.C for bk in self.blocks]

    def scalar_coefficient(self, index: int) -> list[np.ndarray]:
        """The dense coefficient of scalar unknown ``index`` in every block (zeros where absent)."""
        out = []
        for bk in self.blocks:
            G = [G for i, G in bk.scalars if i == index]
            out.append(G[0] if G else np.zeros((bk.p, bk.p)))
        return out


def _positions(spec, transposed: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per scalar unknown of ``spec`` (in :func:`~fmu_controller.sdp.data.unknowns` order): its places in ``vec(V)``.

    ``transposed``: the places in ``vec(V')``.
    """
    r, c = spec.shape
    if spec.kind in (VarKind.SYM_PD, VarKind.SYM):
        ij = [(i, j) for j in range(c) for i in range(j + 1)]
        p1 = [(i, j) for i, j in ij]
        p2 = [(j, i) for i, j in ij]
        w2 = [0.0 if i == j else 1.0 for i, j in ij]
    elif spec.kind is VarKind.DIAG_PD:
        p1 = p2 = [(i, i) for i in range(r)]
        w2 = [0.0] * r
    else:
        p1 = p2 = [(i, j) for i in range(r) for j in range(c)]
        w2 = [0.0] * (r * c)
    def lin(ij: tuple[int, int]) -> int:  # row-major position; in V' (c x r) entry (i, j) of V sits at (j, i)
        return ij[1] * r + ij[0] if transposed else ij[0] * c + ij[1]

    return (np.array([lin(q) for q in p1], dtype=np.intp), np.array([lin(q) for q in p2], dtype=np.intp),
            np.array(w2))


def _structured_block(F: Affine, C: np.ndarray, specs: Mapping[str, Any], offsets: Mapping[str, int],
                      scal_index: Mapping[str, int], extra: list[tuple[int, np.ndarray]]) -> StructuredBlock:
    """Group and merge the terms of one LMI block ``F`` (made symmetric first if the builder was not)."""
    p = F.shape[0]
    rng = np.random.default_rng(_PROBE_SEED)
    probe = {}
    for name, spec in specs.items():
        R = rng.standard_normal(spec.shape)
        probe[name] = (R + R.T if spec.kind in (VarKind.SYM_PD, VarKind.SYM)
                       else np.diag(np.diag(R)) if spec.kind is VarKind.DIAG_PD else R)
    S = F.value(probe, {k: 1.0 for k in F.scal})
    if np.linalg.norm(S - S.T) > SYMMETRY_RTOL * (1 + np.linalg.norm(S)):
        F = 0.5 * (F + F.T)  # evaluate() uses the symmetric part
    groups: dict[tuple[str, bool], list] = {}
    for name, _sym, tr, U, W in F.terms:
        groups.setdefault((name, tr), []).append((U, W))
    out = []
    for (name, tr), pairs in groups.items():
        pairs = merge_terms(pairs)
        if not pairs:
            continue
        spec = specs[name]
        r, c = spec.shape[::-1] if tr else spec.shape
        pos1, pos2, w2 = _positions(spec, tr)
        out.append(TermGroup(off=offsets[name], n=pos1.size, r=r, c=c, T=len(pairs),
                          U=np.hstack([U for U, _ in pairs]), W=np.hstack([W for _, W in pairs]),
                          pos1=pos1, pos2=pos2, w2=w2))
    scalars = [(scal_index[k], G) for k, G in F.scal.items() if np.any(G)] + [(i, G) for i, G in extra if np.any(G)]
    return StructuredBlock(p=p, C=C, groups=out, scalars=scalars)


def formulation_structured(form: Formulation, g_fixed: float | None, eps: float, evp_bound: float,
                           skip_redundant: bool = True) -> tuple[StructuredData, int]:
    """The data of :func:`~fmu_controller.sdp.data.formulation_data` (same unknowns and order) from the builder's terms.

    One builder call on :class:`Affine` variables instead of one call per
    scalar unknown.  Precondition: the builder uses only the operations
    :class:`Affine` defines; anything else raises ``TypeError`` or
    ``AttributeError``, which propagates (there is no silent fallback to the
    probed data: pose with ``structured=False`` to ask for it).
    """
    specs = {s.name: s for s in form.variables}
    offsets, nx = {}, 0
    for s in form.variables:
        offsets[s.name] = nx
        nx += len(_positions(s, False)[0])
    exprs = {s.name: Affine.variable(s.name, s.shape, s.kind is not VarKind.FULL) for s in form.variables}
    evp = g_fixed is None
    g: ScalarUnknown | float = ScalarUnknown({"g": 1.0}) if g_fixed is None else float(g_fixed)
    built = [(name, assemble_affine(blocks)) for name, blocks in form.build(exprs, g)]
    skip = set(form.redundant) if skip_redundant else set()
    for s in form.variables:
        if s.kind in (VarKind.SYM_PD, VarKind.DIAG_PD) and s.name not in skip:
            built.append((f"{s.name} > 0", -exprs[s.name]))
    blocks, names = [], []
    for name, F in built:
        p = F.shape[0]
        F0 = np.zeros((p, p)) if F.const is None else 0.5 * (F.const + F.const.T)
        F = Affine(F.shape, F.terms, F.scal, None)
        if evp:
            C, extra = -F0 - eps * np.eye(p), []
        else:
            C, extra = np.zeros((p, p)), [(nx, F0), (nx + 1, np.eye(p))]
        blocks.append(_structured_block(F, C, specs, offsets, {"g": nx}, extra))
        names.append(name)
    b, Alp, c = linear_part(nx, evp=evp, evp_bound=evp_bound)
    return StructuredData(blocks=blocks, c=c, Alp=Alp, b=b, names=names), nx
