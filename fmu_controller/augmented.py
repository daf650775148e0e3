"""The augmented tracking system of eq. (5).

State ``xt = [x; xr]`` (size ``N = n + r``), disturbance ``v = [w; r/k]``
(size ``s + p``), tracking error ``e = yr - y``::

    At   = [A + Bu K1, Bu K2; 0, Ar]      Adt  = [Ad, 0; 0, 0]
    Bpt  = [Bp; 0]                        Bwt  = [Bw, 0; 0, k Br]
    Cqt  = [Cq + Du K1, Du K2]            Cqdt = [Cqd, 0]
    Dwt  = [Dw, 0]
    Cyt  = [-Cy - Dyu K1, Cr - Dyu K2]    Dywt = [-Dyw, 0]

and the split used for synthesis, ``At = Abar + Bubar K``,
``Cqt = Cqbar + Du K``, ``Cyt = Cybar - Dyu K`` (SPEC.md section 3).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from fmu_controller.errors import DimensionError
from fmu_controller.model import UnifiedModel
from fmu_controller.problem import TrackingProblem

__all__ = ["AugmentedSystem", "augment", "fold_delays", "effective_plant", "closed_loop"]


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class AugmentedSystem:
    """The gain-independent parts of eq. (5) for one problem.

    Attributes use the paper's symbols: ``Abar = diag(A, Ar)``,
    ``Bubar = [Bu; 0]``, ``Cqbar = [Cq, 0]``, ``Cybar = [-Cy, Cr]`` and the
    gain-free matrices ``Adt``, ``Bpt``, ``Bwt``, ``Cqdt``, ``Dwt``, ``Dywt``;
    the plant's ``Du``, ``Dyu``, ``Dp``, ``H``, the weight ``T`` and the delay
    data ``d``, ``mu``.
    """

    Abar: np.ndarray
    Bubar: np.ndarray
    Adt: np.ndarray
    Bpt: np.ndarray
    Bwt: np.ndarray
    Cqbar: np.ndarray
    Cqdt: np.ndarray
    Dwt: np.ndarray
    Cybar: np.ndarray
    Dywt: np.ndarray
    Du: np.ndarray
    Dyu: np.ndarray
    Dp: np.ndarray
    H: np.ndarray
    T: np.ndarray
    d: float
    mu: float
    n: int
    nr: int

    @property
    def N(self) -> int:
        """Augmented state size ``n + r``."""
        return self.Abar.shape[0]

    @property
    def m(self) -> int:
        """Number of control inputs."""
        return self.Bubar.shape[1]

    @property
    def L(self) -> int:
        """Number of sector nonlinearities."""
        return self.Bpt.shape[1]

    @property
    def nv(self) -> int:
        """Size of ``v = [w; r/k]``, i.e. ``s + p``."""
        return self.Bwt.shape[1]

    @property
    def l(self) -> int:  # noqa: E743 - the paper's symbol
        """Number of tracked outputs."""
        return self.Cybar.shape[0]

    def check_gain(self, K: np.ndarray) -> np.ndarray:
        """Return ``K`` as an ``m x N`` float array, or raise :class:`DimensionError`."""
        K = np.asarray(K, dtype=float)
        if K.ndim == 1 and self.m == 1:
            K = K.reshape(1, -1)
        if K.shape != (self.m, self.N):
            raise DimensionError(
                f"K: expected shape {self.m}x{self.N} (m x (n + r) = [K1 K2] with n = {self.n}, r = {self.nr}), "
                f"got {'x'.join(str(s) for s in K.shape)}"
            )
        if not np.all(np.isfinite(K)):
            raise DimensionError(f"K: expected finite entries, got {K.tolist()}")
        return K

    # Closed loop for a given gain (eq. 5) --------------------------------
    def At(self, K: np.ndarray) -> np.ndarray:
        """``At = Abar + Bubar K``."""
        return self.Abar + self.Bubar @ K

    def Cqt(self, K: np.ndarray) -> np.ndarray:
        """``Cqt = Cqbar + Du K``."""
        return self.Cqbar + self.Du @ K

    def Cyt(self, K: np.ndarray) -> np.ndarray:
        """``Cyt = Cybar - Dyu K``."""
        return self.Cybar - self.Dyu @ K


def fold_delays(plant: UnifiedModel) -> UnifiedModel:
    """Fold the delayed terms into the current ones: ``A + Ad``, ``Cq + Cqd`` (SPEC.md section 9).

    Valid when ``tau = 0`` (``d = 0``): the delayed state is the current one.
    """
    return dataclasses.replace(
        plant,
        A=_ro(plant.A + plant.Ad),
        Ad=_ro(np.zeros_like(plant.Ad)),
        Cq=_ro(plant.Cq + plant.Cqd),
        Cqd=_ro(np.zeros_like(plant.Cqd)),
    )


def effective_plant(plant: UnifiedModel) -> UnifiedModel:
    """The plant the LMIs see: with ``d = 0`` the delayed terms are folded in (:func:`fold_delays`)."""
    if plant.d == 0 and (np.any(plant.Ad != 0) or np.any(plant.Cqd != 0)):
        return fold_delays(plant)
    return plant


def augment(problem: TrackingProblem, *, k: float | None = None) -> AugmentedSystem:
    """Build the gain-independent matrices of eq. (5) for ``problem``.

    Parameters
    ----------
    problem
        The tracking problem; its plant is passed through :func:`effective_plant`.
    k
        Scaling factor; defaults to ``problem.design.k``.
    """
    p = effective_plant(problem.plant)
    ref = problem.reference
    k = float(problem.design.k if k is None else k)
    n, nr, s, pin, L, l = p.n, ref.nr, p.s, ref.p, p.L, p.l
    Z = np.zeros
    return AugmentedSystem(
        Abar=_ro(np.block([[p.A, Z((n, nr))], [Z((nr, n)), ref.Ar]])),
        Bubar=_ro(np.vstack([p.Bu, Z((nr, p.m))])),
        Adt=_ro(np.block([[p.Ad, Z((n, nr))], [Z((nr, n)), Z((nr, nr))]])),
        Bpt=_ro(np.vstack([p.Bp, Z((nr, L))])),
        Bwt=_ro(np.block([[p.Bw, Z((n, pin))], [Z((nr, s)), k * ref.Br]])),
        Cqbar=_ro(np.hstack([p.Cq, Z((L, nr))])),
        Cqdt=_ro(np.hstack([p.Cqd, Z((L, nr))])),
        Dwt=_ro(np.hstack([p.Dw, Z((L, pin))])),
        Cybar=_ro(np.hstack([-p.Cy, ref.Cr])),
        Dywt=_ro(np.hstack([-p.Dyw, Z((l, pin))])),
        Du=_ro(p.Du),
        Dyu=_ro(p.Dyu),
        Dp=_ro(p.Dp),
        H=_ro(p.H),
        T=_ro(problem.design.T),
        d=float(p.d),
        mu=float(p.mu),
        n=n,
        nr=nr,
    )


def closed_loop(aug: AugmentedSystem, K: np.ndarray) -> dict[str, np.ndarray]:
    """All matrices of eq. (5) for the gain ``K = [K1 K2]``."""
    K = aug.check_gain(K)
    return {
        "At": aug.At(K), "Adt": aug.Adt, "Bpt": aug.Bpt, "Bwt": aug.Bwt,
        "Cqt": aug.Cqt(K), "Cqdt": aug.Cqdt, "Dwt": aug.Dwt, "Cyt": aug.Cyt(K), "Dywt": aug.Dywt,
    }
