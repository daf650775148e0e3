"""The error hierarchy of hinf-cosim: one root, every class also a built-in.

Every error the library raises on purpose derives from :class:`HinfCosimError`
and from the built-in exception that describes it best, so callers can catch
either (a dimension error is a ``ValueError``).  ``plant_fmus`` and the
application layer (:mod:`hinf_cosim`) raise these same classes; the
orchestrator, which must not import this package, has its own root
(:class:`orchestrator.OrchestratorError`) built the same way.

The command line maps them to exit codes (:class:`hinf_cosim.exit_codes.ExitCode`):
:class:`InputError` -> 2 (bad input); every other :class:`HinfCosimError` -> 1.
"""

from __future__ import annotations

__all__ = [
    "HinfCosimError",
    "InputError",
    "DimensionError",
    "BuildError",
    "SolverError",
    "InfeasibleError",
    "NotCertifiedError",
]


class HinfCosimError(Exception):
    """Root of every error raised on purpose by hinf-cosim."""


class InputError(HinfCosimError, ValueError):
    """User input (a problem file, a parameter, a gain) is not what was expected."""


class DimensionError(InputError):
    """A matrix or vector has the wrong shape."""


class BuildError(HinfCosimError, RuntimeError):
    """An FMU could not be built or patched."""


class SolverError(HinfCosimError, RuntimeError):
    """Every solver tried failed or returned an unusable answer."""


class InfeasibleError(HinfCosimError, RuntimeError):
    """The LMIs are infeasible (by the solver's status, confirmed by the numerical check)."""


class NotCertifiedError(HinfCosimError, RuntimeError):
    """A solution was returned but its LMIs do not hold with a positive margin."""
