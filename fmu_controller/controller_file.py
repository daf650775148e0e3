"""Controller files: what ``hinf-cosim synthesize -o`` and ``certify -o`` write, and ``export`` reads.

A controller file is JSON holding everything needed to build the controller
FMU later: the gains ``K1``, ``K2``, the reference model ``Ar``, ``Br``, ``Cr``,
the problem it was designed for, ``gamma``, ``k`` and the certificate::

    {
      "format": "hinf-cosim-controller", "version": 1,
      "K1": [[...]], "K2": [[...]],
      "reference": {"Ar": [[...]], "Br": [[...]], "Cr": [[...]]},
      "gamma": 0.826, "k": 8.0,
      "problem": {"plant": {...}, "reference": {...}, "design": {...}},
      "certificate": {... the JSON of the synthesis/certification result ...}
    }
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from fmu_controller.errors import DimensionError, InputError
from fmu_controller.model import as_matrix

FORMAT = "hinf-cosim-controller"
VERSION = 1

__all__ = ["ControllerSpec", "load_controller", "save_controller", "FORMAT", "VERSION"]


@dataclass(frozen=True)
class ControllerSpec:
    """The controller u = K1 x + K2 xr (eq. 4) with its reference model (eq. 3) and provenance."""

    K1: np.ndarray
    K2: np.ndarray
    Ar: np.ndarray
    Br: np.ndarray
    Cr: np.ndarray
    gamma: float | None = None
    k: float | None = None
    problem: Mapping[str, Any] = field(default_factory=dict)
    certificate: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        m, n = self.K1.shape
        nr = self.Ar.shape[0]
        if self.Ar.shape != (nr, nr):
            raise DimensionError(f"Ar: expected a square matrix, got {self.Ar.shape[0]}x{self.Ar.shape[1]}")
        if self.K2.shape != (m, nr):
            raise DimensionError(f"K2: expected shape {m}x{nr} (m x r, as K1 rows and Ar), got {self.K2.shape[0]}x{self.K2.shape[1]}")
        if self.Br.shape[0] != nr:
            raise DimensionError(f"Br: expected {nr} rows (as Ar), got {self.Br.shape[0]}")
        if self.Cr.shape[1] != nr:
            raise DimensionError(f"Cr: expected {nr} columns (as Ar), got {self.Cr.shape[1]}")

    @property
    def n(self) -> int:
        """Plant states (inputs x[1..n] of the controller FMU)."""
        return self.K1.shape[1]

    @property
    def m(self) -> int:
        """Control inputs (outputs u[1..m])."""
        return self.K1.shape[0]

    @property
    def nr(self) -> int:
        """Reference states."""
        return self.Ar.shape[0]

    @property
    def p(self) -> int:
        """Reference inputs (r[1..p])."""
        return self.Br.shape[1]

    @property
    def l(self) -> int:  # noqa: E743 - the paper's symbol
        """Outputs tracked (y[1..l], yr[1..l], e[1..l])."""
        return self.Cr.shape[0]

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "K1": self.K1.tolist(),
            "K2": self.K2.tolist(),
            "reference": {"Ar": self.Ar.tolist(), "Br": self.Br.tolist(), "Cr": self.Cr.tolist()},
            "gamma": self.gamma,
            "k": self.k,
            "problem": dict(self.problem),
            "certificate": dict(self.certificate),
        }


def save_controller(spec: ControllerSpec, path: str | Path) -> Path:
    """Write ``spec`` as JSON to ``path`` and return the path."""
    path = Path(path)
    path.write_text(json.dumps(spec.to_dict(), indent=2) + "\n", encoding="utf-8")
    return path


def load_controller(path: str | Path) -> ControllerSpec:
    """Read and validate a controller file.

    Raises
    ------
    InputError
        If the file is missing, not JSON, not a controller file, or malformed.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise InputError(f"{path}: controller file not found") from exc
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path}: expected a controller file with \"format\": \"{FORMAT}\"")
    if data.get("version") != VERSION:
        raise InputError(f"{path}: expected controller file version {VERSION}, got {data.get('version')!r}")
    try:
        ref = data["reference"]
        spec = ControllerSpec(
            K1=as_matrix(data["K1"], "K1", where=f"{path}: "),
            K2=as_matrix(data["K2"], "K2", where=f"{path}: "),
            Ar=as_matrix(ref["Ar"], "Ar", where=f"{path}: reference."),
            Br=as_matrix(ref["Br"], "Br", where=f"{path}: reference."),
            Cr=as_matrix(ref["Cr"], "Cr", where=f"{path}: reference."),
            gamma=None if data.get("gamma") is None else float(data["gamma"]),
            k=None if data.get("k") is None else float(data["k"]),
            problem=data.get("problem") or {},
            certificate=data.get("certificate") or {},
        )
    except KeyError as exc:
        raise InputError(f"{path}: missing entry {exc.args[0]!r}") from exc
    except DimensionError as exc:
        raise InputError(f"{path}: {exc}") from exc
    return spec
