"""The one place that calls FMUs: fmpy's FMI 2.0 co-simulation functions, statuses to exceptions.

:func:`read_model_info` reads what the master needs from a modelDescription.xml
(variables, causalities, types, value references, start values and the
outputs' declared dependencies).  :class:`FmuInstance` owns one instance: it
loads the binary through :class:`fmpy.fmi2.FMU2Slave`, collects the FMU's log
messages through its own logger callback, and makes every FMI call through
:meth:`FmuInstance.call`, which turns discard / error / fatal (and a call that
raises) into :class:`~orchestrator.errors.FmuCallError` carrying the function,
the status, the instance name, the time and what the FMU logged.

The step loop in :mod:`orchestrator.master` calls the raw function pointers
(``set_real``, ``do_step``, ``get_real``) directly for speed, and hands any
non-zero status back to :meth:`FmuInstance.check`, the same status mapping.
"""

from __future__ import annotations

import collections
import ctypes
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import FmuCallError, FmuFileError, OrchestratorError, status_name

__all__ = ["VariableInfo", "ModelInfo", "read_model_info", "FmuInstance"]

_log = logging.getLogger(__name__)

FMI2_OK, FMI2_WARNING, FMI2_DISCARD, FMI2_ERROR, FMI2_FATAL = range(5)


@dataclass(frozen=True)
class VariableInfo:
    """One ScalarVariable of a model description."""

    name: str
    vr: int
    type: str  # 'Real', 'Integer', 'Boolean', 'String', 'Enumeration'
    causality: str  # 'parameter', 'calculatedParameter', 'input', 'output', 'local', 'independent'
    variability: str
    start: str | None = None


@dataclass(frozen=True)
class ModelInfo:
    """What the master needs to know about one FMU file."""

    path: Path
    model_name: str
    model_identifier: str
    guid: str
    generation_tool: str
    variables: Mapping[str, VariableInfo] = field(repr=False)
    #: output name -> names of the inputs it depends on directly; None: dependencies
    #: not declared, which FMI 2.0 says means "depends on all inputs".
    output_dependencies: Mapping[str, tuple[str, ...] | None] = field(repr=False)

    @property
    def inputs(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables.values() if v.causality == "input")

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables.values() if v.causality == "output")

    def feedthrough(self, output: str) -> tuple[str, ...]:
        """The inputs that ``output`` depends on directly (all inputs when undeclared)."""
        deps = self.output_dependencies.get(output)
        return self.inputs if deps is None else deps


def read_model_info(path: str | os.PathLike[str]) -> ModelInfo:
    """Read the model description of an FMI 2.0 co-simulation FMU.

    Raises
    ------
    FmuFileError
        The file is missing, not an FMU, not FMI 2.0, or has no co-simulation interface.
    """
    from fmpy import read_model_description

    path = Path(path)
    if not path.is_file():
        raise FmuFileError(f"FMU file not found: {path}")
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises bare Exception and zipfile/xml errors
        raise FmuFileError(f"{path}: not a readable FMU: {exc}") from exc
    if md.fmiVersion != "2.0":
        raise FmuFileError(f"{path}: expected an FMI 2.0 FMU, got FMI {md.fmiVersion}")
    if md.coSimulation is None:
        raise FmuFileError(f"{path}: expected a co-simulation FMU; this one only offers model exchange")
    variables: dict[str, VariableInfo] = {}
    for v in md.modelVariables:
        variables[v.name] = VariableInfo(
            name=v.name,
            vr=int(v.valueReference),
            type=str(v.type),
            causality=str(v.causality or "local"),
            variability=str(v.variability or "continuous"),
            start=None if v.start is None else str(v.start),
        )
    inputs = {v.name for v in variables.values() if v.causality == "input"}
    deps: dict[str, tuple[str, ...] | None] = {}
    for unknown in md.outputs:
        if unknown.dependencies is None:
            deps[unknown.variable.name] = None
        else:
            # dependencies may also list states; only inputs are direct feedthrough
            deps[unknown.variable.name] = tuple(d.name for d in unknown.dependencies if d.name in inputs)
    for name, v in variables.items():
        if v.causality == "output":
            deps.setdefault(name, None)
    return ModelInfo(
        path=path,
        model_name=md.modelName,
        model_identifier=md.coSimulation.modelIdentifier,
        guid=md.guid,
        generation_tool=md.generationTool or "",
        variables=variables,
        output_dependencies=deps,
    )


class FmuInstance:
    """One FMU instance driven through fmpy's FMI 2.0 co-simulation functions.

    Parameters
    ----------
    name : str
        The instance name (from the system file); passed to fmi2Instantiate and
        used in every message.
    info : ModelInfo
        The FMU's model description.
    max_messages : int
        How many of the FMU's log messages to keep (the newest).

    Notes
    -----
    The logger callback is registered without fmpy's variadic-argument proxy,
    whose target is a single process-wide static: a message an FMU formats with
    printf arguments arrives with its format string unexpanded.
    """

    def __init__(self, name: str, info: ModelInfo, max_messages: int = 200):
        self.name = name
        self.info = info
        self.messages: collections.deque[str] = collections.deque(maxlen=max_messages)
        self._fmu_log = logging.getLogger(f"{__name__}.{name}")
        self._unzip_dir: str | None = None
        self._slave: Any = None
        self._callbacks: Any = None
        self._logger_fn: Any = None
        self.component: Any = None
        self.instantiated = False
        self.initialized = False
        self.failed = False
        self.fatal = False  #: returned fmi2Fatal (or an unknown status): may not even be freed
        self.terminated = False
        #: raw fmpy function pointers, bound after :meth:`load`
        self.set_real: Callable[..., int] | None = None
        self.get_real: Callable[..., int] | None = None
        self.do_step: Callable[..., int] | None = None

    # -- loading ---------------------------------------------------------------------------

    def load(self) -> None:
        """Extract the FMU and load its binary for this platform."""
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave

        self._unzip_dir = tempfile.mkdtemp(prefix=f"hinf-cosim-{self.name}-")
        try:
            extract(str(self.info.path), self._unzip_dir)
            self._slave = FMU2Slave(
                guid=self.info.guid,
                unzipDirectory=self._unzip_dir,
                modelIdentifier=self.info.model_identifier,
                instanceName=self.name,
            )
        except Exception as exc:  # fmpy raises bare Exception for a missing binary
            self._cleanup_dir()
            raise FmuFileError(f"fmus.{self.name}: cannot load {self.info.path}: {exc}") from exc
        functions = self._slave._functions
        self.set_real = functions["fmi2SetReal"]
        self.get_real = functions["fmi2GetReal"]
        self.do_step = functions["fmi2DoStep"]

    def _make_callbacks(self) -> Any:
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        messages = self.messages
        fmu_log = self._fmu_log

        def logger(env, instance_name, status, category, message):  # noqa: ARG001 - FMI signature
            text = message.decode("utf-8", "replace") if message else ""
            cat = category.decode("utf-8", "replace") if category else ""
            label = status_name(status)
            messages.append(f"[{label}] {cat + ': ' if cat else ''}{text}")
            fmu_log.log(logging.DEBUG if status == FMI2_OK else logging.WARNING, "[%s] %s", label, text)

        callbacks = fmi2CallbackFunctions()
        self._logger_fn = fmi2CallbackLoggerTYPE(logger)  # kept alive as long as the instance
        callbacks.logger = self._logger_fn
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        return callbacks

    # -- the chokepoint --------------------------------------------------------------------

    def check(self, status: int, function: str, time: float | None) -> None:
        """Map a non-OK status: warning is logged, discard / error / fatal raise."""
        if status == FMI2_OK:
            return
        if status == FMI2_WARNING:
            _log.warning("FMU '%s': %s returned warning at t = %s", self.name, function, time)
            return
        self.failed = True
        self.fatal = status >= FMI2_FATAL
        raise FmuCallError(self.name, function, status, time, tuple(self.messages))

    def call(self, function: str, *args: Any, time: float | None = None) -> int:
        """Call an FMI 2.0 function of this FMU and check its status."""
        fn = self._slave._functions[function]
        try:
            status = fn(*args)
        except Exception as exc:
            self.failed = True
            self.fatal = True
            raise FmuCallError(
                self.name, function, None, time, tuple(self.messages), detail=f"{type(exc).__name__}: {exc}"
            ) from exc
        if fn.restype is ctypes.c_int and status:
            self.check(status, function, time)
        return status

    # -- lifecycle -------------------------------------------------------------------------

    def instantiate(self, logging_on: bool = True) -> None:
        """fmi2Instantiate (co-simulation), with this instance's logger callback."""
        import pathlib

        from fmpy.fmi2 import fmi2CoSimulation

        if self._unzip_dir is None:
            raise OrchestratorError(
                f"FMU '{self.name}': instantiate() called before load() (or after free()); load() comes first"
            )
        self._callbacks = self._make_callbacks()
        resources = pathlib.Path(self._unzip_dir, "resources").as_uri()
        fn = self._slave._functions["fmi2Instantiate"]
        try:
            component = fn(
                self.name.encode("utf-8"), fmi2CoSimulation, self.info.guid.encode("utf-8"),
                resources.encode("utf-8"), ctypes.byref(self._callbacks), 0, 1 if logging_on else 0,
            )
        except Exception as exc:
            self.failed = True
            raise FmuCallError(self.name, "fmi2Instantiate", None, None, tuple(self.messages),
                               detail=f"{type(exc).__name__}: {exc}") from exc
        if not component:
            self.failed = True
            raise FmuCallError(self.name, "fmi2Instantiate", None, None, tuple(self.messages),
                               detail="a NULL instance")
        self.component = component
        self._slave.component = component
        self.instantiated = True

    def setup_experiment(self, start: float, stop: float | None) -> None:
        self.call("fmi2SetupExperiment", self.component, 0, 0.0, start,
                  0 if stop is None else 1, 0.0 if stop is None else stop, time=start)

    def enter_initialization_mode(self, time: float) -> None:
        self.call("fmi2EnterInitializationMode", self.component, time=time)

    def exit_initialization_mode(self, time: float) -> None:
        self.call("fmi2ExitInitializationMode", self.component, time=time)
        self.initialized = True

    def set_values(self, values: Mapping[str, Any], time: float | None = None) -> None:
        """Set start values by variable name, batched per type."""
        groups: dict[str, list[tuple[int, Any]]] = collections.defaultdict(list)
        for name, value in values.items():
            var = self.info.variables[name]
            groups["Integer" if var.type == "Enumeration" else var.type].append((var.vr, value))
        for vtype, items in groups.items():
            n = len(items)
            vr = (ctypes.c_uint * n)(*[i[0] for i in items])
            if vtype == "Real":
                self.call("fmi2SetReal", self.component, vr, n, (ctypes.c_double * n)(*[float(i[1]) for i in items]),
                          time=time)
            elif vtype == "Integer":
                self.call("fmi2SetInteger", self.component, vr, n, (ctypes.c_int * n)(*[int(i[1]) for i in items]),
                          time=time)
            elif vtype == "Boolean":
                self.call("fmi2SetBoolean", self.component, vr, n,
                          (ctypes.c_int * n)(*[1 if i[1] else 0 for i in items]), time=time)
            elif vtype == "String":
                self.call("fmi2SetString", self.component, vr, n,
                          (ctypes.c_char_p * n)(*[str(i[1]).encode("utf-8") for i in items]), time=time)

    def get_values(self, names: Sequence[str], time: float | None = None) -> list[float]:
        """Get numeric values by name as floats (slow path: initialisation, not the step loop)."""
        out: list[float] = []
        for name in names:
            var = self.info.variables[name]
            vr = (ctypes.c_uint * 1)(var.vr)
            buf: ctypes.Array[Any]
            if var.type == "Real":
                buf = (ctypes.c_double * 1)()
                self.call("fmi2GetReal", self.component, vr, 1, buf, time=time)
            elif var.type in ("Integer", "Enumeration"):
                buf = (ctypes.c_int * 1)()
                self.call("fmi2GetInteger", self.component, vr, 1, buf, time=time)
            elif var.type == "Boolean":
                buf = (ctypes.c_int * 1)()
                self.call("fmi2GetBoolean", self.component, vr, 1, buf, time=time)
            else:
                raise TypeError(f"{self.name}.{name} is a {var.type}, not numeric")
            out.append(float(buf[0]))
        return out

    def terminate(self, time: float | None = None) -> None:
        """fmi2Terminate, skipped for an instance that failed (FMI 2.0 allows only freeing it)."""
        if not self.instantiated or not self.initialized or self.failed or self.terminated:
            return
        self.terminated = True
        self.call("fmi2Terminate", self.component, time=time)

    def free(self) -> None:
        """fmi2FreeInstance, unload the binary, delete the extracted files. Never raises."""
        try:
            if self.instantiated and self.fatal:
                # FMI 2.0: after fmi2Fatal no function of the FMU may be called, not even
                # fmi2FreeInstance.  (pythonfmu 0.7.0 also releases its Python objects when a
                # callback raises and releases them again when freed: freeing would corrupt
                # the interpreter.)  The instance is left allocated.
                _log.debug("FMU '%s' returned fatal: not freeing it", self.name)
                self.instantiated = False
            if self.instantiated:
                self.instantiated = False
                self._slave._functions["fmi2FreeInstance"](self.component)
            # The binary stays loaded: unloading a Python-backed (pythonfmu) binary while the
            # interpreter still holds objects it created crashes a later garbage collection.
        except Exception:  # pragma: no cover - a crash while freeing must not hide the first error
            _log.exception("FMU '%s': freeing the instance failed", self.name)
        finally:
            self._slave = None
            self.component = None
            self._cleanup_dir()

    def _cleanup_dir(self) -> None:
        if self._unzip_dir is not None:
            shutil.rmtree(self._unzip_dir, ignore_errors=True)
            self._unzip_dir = None
