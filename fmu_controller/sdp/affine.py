"""The builders' own algebra: :class:`Affine` matrix expressions in the LMI variables.

Running a builder of :mod:`fmu_controller.lmi` on :class:`Affine` variables
(and ``g`` as a :class:`ScalarUnknown`) reads every LMI off the builder as a
sum of terms ``U_t V W_t'`` per variable ``V`` -- one builder call, no
probing.  :func:`assemble_affine` turns a block matrix of such expressions
into one ``p x p`` expression.  Only the operations the builders use are
defined: sums and differences, products with constant matrices on either
side, real scalar multiples, negation and ``.T``.  Anything else (a product
of two unknown expressions, an elementwise product, a numpy function) raises
``TypeError`` or ``AttributeError``: the builder is outside the algebra, and
that is a bug to fix, not something the solver works around.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any

import numpy as np

from fmu_controller.lmi import block_sizes

__all__ = ["Affine", "ScalarUnknown", "assemble_affine"]


class ScalarUnknown:
    """What ``g`` (a scalar unknown) becomes inside a builder: ``sum coef * unknown + const``."""

    __array_ufunc__ = None  # ndarray * ScalarUnknown -> ScalarUnknown.__rmul__

    def __init__(self, coef: Mapping[str, float], const: float = 0.0):
        self.coef, self.const = dict(coef), float(const)

    def __neg__(self) -> ScalarUnknown:
        return ScalarUnknown({k: -v for k, v in self.coef.items()}, -self.const)

    def __mul__(self, other: Any) -> ScalarUnknown | Affine:
        if isinstance(other, numbers.Real):
            return ScalarUnknown({k: float(other) * v for k, v in self.coef.items()}, float(other) * self.const)
        M = np.asarray(other, dtype=float)
        if M.ndim != 2:
            raise TypeError("a scalar unknown may only multiply a matrix")
        return Affine(M.shape, [], {k: v * M for k, v in self.coef.items()}, self.const * M)

    __rmul__ = __mul__


class Affine:
    """An affine matrix expression ``sum_t U_t V_t W_t' + sum_a y_a G_a + C`` in the LMI variables.

    Each term is ``(name, sym, transposed, U, W)``: ``V_t`` is the variable
    ``name`` (its transpose when ``transposed``; ``sym`` variables equal their
    transpose).  Running a builder of :mod:`fmu_controller.lmi` on these
    objects reads the structure of every LMI off the builder itself (the way
    cvxpy does), with no probing: the Schur complement of the interior-point
    method is then formed per pair of variables
    (:class:`fmu_controller.sdp.operators.StructuredOps`).
    Only the operations the builders use are defined (sums, products with
    constant matrices, scalar multiples, ``.T``); anything else raises
    ``TypeError`` (or ``AttributeError``), which propagates: no fallback.
    """

    __array_ufunc__ = None  # ndarray @ Affine -> Affine.__rmatmul__

    def __init__(self, shape, terms, scal, const):
        self.shape = (int(shape[0]), int(shape[1]))
        self.terms = list(terms)
        self.scal = dict(scal)
        self.const = const

    @classmethod
    def variable(cls, name: str, shape: tuple[int, int], sym: bool) -> Affine:
        return cls(shape, [(name, sym, False, np.eye(shape[0]), np.eye(shape[1]))], {}, None)

    # -- linear algebra ----------------------------------------------------------------------
    def _other(self, other: Any) -> Affine:
        if isinstance(other, Affine):
            if other.shape != self.shape:
                raise ValueError(f"shape mismatch {self.shape} vs {other.shape}")
            return other
        if isinstance(other, numbers.Real):
            return Affine(self.shape, [], {}, None if other == 0 else np.full(self.shape, float(other)))
        M = np.asarray(other, dtype=float)
        if M.shape != self.shape:
            raise ValueError(f"shape mismatch {self.shape} vs {M.shape}")
        return Affine(self.shape, [], {}, M)

    def __add__(self, other: Any) -> Affine:
        o = self._other(other)
        scal = dict(self.scal)
        for k, G in o.scal.items():
            scal[k] = scal[k] + G if k in scal else G
        const = o.const if self.const is None else (self.const if o.const is None else self.const + o.const)
        return Affine(self.shape, self.terms + o.terms, scal, const)

    __radd__ = __add__

    def __mul__(self, a: Any) -> Affine:
        if not isinstance(a, numbers.Real):
            return NotImplemented
        a = float(a)
        return Affine(self.shape, [(n, s, t, a * U, W) for n, s, t, U, W in self.terms],
                      {k: a * G for k, G in self.scal.items()}, None if self.const is None else a * self.const)

    __rmul__ = __mul__

    def __neg__(self) -> Affine:
        return self * -1.0

    def __sub__(self, other: Any) -> Affine:
        return self + (-self._other(other))

    def __rsub__(self, other: Any) -> Affine:
        return (-self) + other

    def __matmul__(self, B: Any) -> Affine:
        if isinstance(B, Affine):
            raise TypeError("product of two decision-variable expressions is not affine")
        B = np.asarray(B, dtype=float)
        return Affine((self.shape[0], B.shape[1]), [(n, s, t, U, B.T @ W) for n, s, t, U, W in self.terms],
                      {k: G @ B for k, G in self.scal.items()}, None if self.const is None else self.const @ B)

    def __rmatmul__(self, A: Any) -> Affine:
        A = np.asarray(A, dtype=float)
        return Affine((A.shape[0], self.shape[1]), [(n, s, t, A @ U, W) for n, s, t, U, W in self.terms],
                      {k: A @ G for k, G in self.scal.items()}, None if self.const is None else A @ self.const)

    @property
    def T(self) -> Affine:
        terms = [(n, s, (t if s else not t), W, U) for n, s, t, U, W in self.terms]
        return Affine((self.shape[1], self.shape[0]), terms,
                      {k: G.T for k, G in self.scal.items()}, None if self.const is None else self.const.T)

    # -- numbers -----------------------------------------------------------------------------
    def value(self, values: Mapping[str, np.ndarray], scalars: Mapping[str, float]) -> np.ndarray:
        """The numeric matrix at ``values`` (variables) and ``scalars`` (e.g. ``g``)."""
        out = np.zeros(self.shape) if self.const is None else np.array(self.const, dtype=float)
        for n, _s, t, U, W in self.terms:
            V = values[n]
            out += U @ (V.T if t else V) @ W.T
        for k, G in self.scal.items():
            out += scalars[k] * G
        return out

    def embed(self, p: int, r0: int, c0: int) -> Affine:
        """This expression as the block at rows ``r0:``, columns ``c0:`` of a ``p x p`` matrix."""
        rows, cols = self.shape

        def pad(M, off):
            P = np.zeros((p, M.shape[1]))
            P[off:off + M.shape[0]] = M
            return P

        def pad2(M):
            P = np.zeros((p, p))
            P[r0:r0 + rows, c0:c0 + cols] = M
            return P

        return Affine((p, p), [(n, s, t, pad(U, r0), pad(W, c0)) for n, s, t, U, W in self.terms],
                      {k: pad2(G) for k, G in self.scal.items()}, None if self.const is None else pad2(self.const))


def assemble_affine(blocks: list[list[Any]]) -> Affine:
    """A block matrix of Affine / ndarray / None entries as one ``p x p`` :class:`Affine`."""
    rows, cols = block_sizes(blocks)
    p = sum(rows)
    ro, co = np.cumsum([0, *rows]), np.cumsum([0, *cols])
    total = Affine((p, p), [], {}, np.zeros((p, p)))
    for i, row in enumerate(blocks):
        for j, b in enumerate(row):
            if b is None:
                continue
            if not isinstance(b, Affine):
                b = Affine(np.shape(b), [], {}, np.asarray(b, dtype=float))
            total = total + b.embed(p, int(ro[i]), int(co[j]))
    return total
