"""Tracking problems: plant (eq. 1), reference model (eq. 3) and design data.

A problem file is TOML with three tables, using the paper's names::

    [plant]      A, Ad, Bp, Bu, Bw, Cq, Cqd, Dp, Du, Dw, Cy, Dyu, Dyw, H, d, mu
    [reference]  Ar, Br, Cr
    [design]     T, k, gamma (optional)

See :func:`load_problem`.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from fmu_controller.errors import DimensionError, InputError
from fmu_controller.model import UnifiedModel, as_matrix, _scalar

__all__ = ["ReferenceModel", "Design", "TrackingProblem", "load_problem", "problem_from_mapping"]


@dataclass(frozen=True)
class ReferenceModel:
    """Reference model of eq. (3): ``xr' = Ar xr + Br r``, ``yr = Cr xr`` with ``Ar`` Hurwitz."""

    Ar: np.ndarray
    Br: np.ndarray
    Cr: np.ndarray

    def __post_init__(self) -> None:
        nr = self.Ar.shape[0]
        if self.Ar.shape != (nr, nr):
            raise DimensionError(f"reference.Ar: expected a square matrix, got {self.Ar.shape[0]}x{self.Ar.shape[1]}")
        if self.Br.shape[0] != nr:
            raise DimensionError(f"reference.Br: expected {nr} rows (as Ar), got {self.Br.shape[0]}")
        if self.Cr.shape[1] != nr:
            raise DimensionError(f"reference.Cr: expected {nr} columns (as Ar), got {self.Cr.shape[1]}")
        eig = np.linalg.eigvals(self.Ar)
        if np.max(eig.real) >= 0:
            raise InputError(
                f"reference.Ar: expected a Hurwitz matrix (all eigenvalues with negative real part), "
                f"got eigenvalues {np.round(eig, 6).tolist()}"
            )

    @property
    def nr(self) -> int:
        """Number of reference states (the paper's ``r`` as a size)."""
        return self.Ar.shape[0]

    @property
    def p(self) -> int:
        """Number of reference inputs."""
        return self.Br.shape[1]

    def to_mapping(self) -> dict[str, Any]:
        return {"Ar": self.Ar.tolist(), "Br": self.Br.tolist(), "Cr": self.Cr.tolist()}


@dataclass(frozen=True)
class Design:
    """Design data: weight ``T`` (l x l, symmetric positive definite), scaling factor ``k > 0``, optional ``gamma``."""

    T: np.ndarray
    k: float
    gamma: float | None = None

    def __post_init__(self) -> None:
        if self.T.shape[0] != self.T.shape[1]:
            raise DimensionError(f"design.T: expected a square matrix, got {self.T.shape[0]}x{self.T.shape[1]}")
        if not np.allclose(self.T, self.T.T, rtol=1e-12, atol=1e-14):
            raise InputError(f"design.T: expected a symmetric matrix, got {self.T.tolist()}")
        if np.min(np.linalg.eigvalsh(self.T)) <= 0:
            raise InputError(f"design.T: expected a positive definite matrix, got eigenvalues {np.linalg.eigvalsh(self.T).tolist()}")
        if not np.isfinite(self.k) or self.k <= 0:
            raise InputError(f"design.k: expected a scaling factor k > 0, got {self.k!r}")
        if self.gamma is not None and (not np.isfinite(self.gamma) or self.gamma <= 0):
            raise InputError(f"design.gamma: expected gamma > 0, got {self.gamma!r}")

    def to_mapping(self) -> dict[str, Any]:
        out: dict[str, Any] = {"T": self.T.tolist(), "k": float(self.k)}
        if self.gamma is not None:
            out["gamma"] = float(self.gamma)
        return out


@dataclass(frozen=True)
class TrackingProblem:
    """A complete H-infinity tracking problem: plant, reference model and design data."""

    plant: UnifiedModel
    reference: ReferenceModel
    design: Design
    name: str = ""

    def __post_init__(self) -> None:
        if self.reference.Cr.shape[0] != self.plant.l:
            raise DimensionError(
                f"reference.Cr: expected {self.plant.l} rows (one per plant output, Cy has {self.plant.l}), "
                f"got {self.reference.Cr.shape[0]}"
            )
        if self.design.T.shape != (self.plant.l, self.plant.l):
            raise DimensionError(
                f"design.T: expected shape {self.plant.l}x{self.plant.l} (l x l, l = number of outputs), "
                f"got {self.design.T.shape[0]}x{self.design.T.shape[1]}"
            )

    def with_design(self, *, k: float | None = None, gamma: float | None = None, clear_gamma: bool = False) -> "TrackingProblem":
        """Copy with ``k`` and/or ``gamma`` overridden (command-line values override the file's)."""
        design = self.design
        new_gamma = None if clear_gamma else (design.gamma if gamma is None else float(gamma))
        new_k = design.k if k is None else float(k)
        return dataclasses.replace(self, design=Design(T=design.T, k=new_k, gamma=new_gamma))

    def to_mapping(self) -> dict[str, Any]:
        """Plain-data form, the same tables as a problem file."""
        return {"plant": self.plant.to_mapping(), "reference": self.reference.to_mapping(), "design": self.design.to_mapping()}


_TABLES = ("plant", "reference", "design")


def problem_from_mapping(data: Mapping[str, Any], *, name: str = "") -> TrackingProblem:
    """Validate a parsed problem (the three tables) and build a :class:`TrackingProblem`.

    Raises
    ------
    InputError
        Naming the offending entry and what was expected.
    """
    unknown = sorted(set(data) - set(_TABLES))
    if unknown:
        raise InputError(f"{unknown[0]}: unknown table; expected only [plant], [reference] and [design]")
    for table in _TABLES:
        if table not in data:
            raise InputError(f"[{table}]: missing table; a problem file needs [plant], [reference] and [design]")
        if not isinstance(data[table], Mapping):
            raise InputError(f"{table}: expected a table, got {data[table]!r}")
    plant = UnifiedModel.from_mapping(data["plant"], where="plant.")

    ref = data["reference"]
    unknown = sorted(set(ref) - {"Ar", "Br", "Cr"})
    if unknown:
        raise InputError(f"reference.{unknown[0]}: unknown key; expected Ar, Br, Cr")
    for key in ("Ar", "Br", "Cr"):
        if key not in ref:
            raise InputError(f"reference.{key}: missing; it is required")
    reference = ReferenceModel(*(as_matrix(ref[key], key, where="reference.") for key in ("Ar", "Br", "Cr")))

    des = data["design"]
    unknown = sorted(set(des) - {"T", "k", "gamma"})
    if unknown:
        raise InputError(f"design.{unknown[0]}: unknown key; expected T, k, gamma")
    for key in ("T", "k"):
        if key not in des:
            raise InputError(f"design.{key}: missing; it is required")
    T = as_matrix(des["T"], "T", where="design.")
    gamma = _scalar(des["gamma"], "gamma", "design.") if "gamma" in des else None
    design = Design(T=T, k=_scalar(des["k"], "k", "design."), gamma=gamma)
    return TrackingProblem(plant=plant, reference=reference, design=design, name=name)


def load_problem(path: str | Path) -> TrackingProblem:
    """Read and validate a problem TOML file.

    Raises
    ------
    InputError
        If the file is missing, is not valid TOML, or any entry is wrong.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise InputError(f"{path}: problem file not found") from exc
    except OSError as exc:
        raise InputError(f"{path}: cannot read problem file ({exc.strerror})") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from exc
    try:
        return problem_from_mapping(data, name=path.stem)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from exc
