"""FMU runtime of the signal sources (a pythonfmu slave script).

One output ``y``; the kind is fixed at build time (BUILD_CONFIG["kind"]):

* ``sine``:  y(t) = offset + amplitude sin(omega t + phase)            (paper eq. 33)
* ``table``: y(t) = values[i] for times[i] <= t < times[i+1], values[N] after
  times[N], values[1] before times[1] (piecewise constant, eq. 34); a time
  within 1e-9 (relative) before a breakpoint counts as at it, so that a master's
  accumulated time 7.999999999999998 still gives the value that starts at 8
* ``noise``: y(t) = amplitude w_k for t0 + k period <= t < t0 + (k+1) period,
  w_k = -1 + 2 U_k with U_k the k-th ``random()`` of the standard library's
  Mersenne Twister ``random.Random(seed)`` (w_0 at t0); the value at a time
  depends on (seed, t0, period, t) only, not on the step sizes; reproducible
  for the same seed.

y is the value at the communication point: after initialisation y = f(t0); after
fmi2DoStep(t, dt), y = f(t + dt).  Faults (negative or non-finite step, a step
that does not start where the previous one ended, a call out of order,
non-finite parameters) are logged with status error and make fmi2DoStep return
fmi2Discard; nothing raises (a Python exception is fmi2Fatal in pythonfmu).
State bytes that are not a saved state of this source are refused the same way
and leave the instance as it was.

Imports pythonfmu and the standard library only: an embedded interpreter that
has imported numpy aborts at process exit in native (non-Python) hosts with
pythonfmu 0.7.0.  Build-time values arrive in BUILD_CONFIG.
"""

import itertools
import math
import random

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

BUILD_CONFIG: dict = {}  # replaced at build time by fmu_controller.fmi_build.render_script

_INSTANTIATED, _INIT, _STEP, _TERMINATED = 0, 1, 2, 3
_PHASE_NAMES = ("instantiated", "initialization mode", "step mode", "terminated")
#: The key of the marker _fmu_state_from_bytes returns for bytes that are not a saved state.
_CORRUPT = "__corrupt_state__"
#: Sample boundaries t0 + k period are snapped by this relative amount, so that
#: t = 0.3 with period 0.1 is sample 3 although 0.3 / 0.1 = 2.9999999999999996.
_SNAP = 1e-9


class SignalSource(Fmi2Slave):
    """A signal source with one output y (sine, piecewise-constant table or noise)."""

    author = "hinf-cosim"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = BUILD_CONFIG
        self._kind = cfg["kind"]
        specs = [("y", Fmi2Causality.output, None, cfg["output_description"], 0.0)]
        for name, value, variability, desc in cfg["parameters"]:
            specs.append((name, Fmi2Causality.parameter,
                          Fmi2Variability.fixed if variability == "fixed" else Fmi2Variability.tunable,
                          desc, float(value)))
        self._v = [s[4] for s in specs]
        self._names = [s[0] for s in specs]
        self._index = {s[0]: i for i, s in enumerate(specs)}
        self._settable_step = [s[1] == Fmi2Causality.parameter and s[2] == Fmi2Variability.tunable for s in specs]
        self._settable_init = [s[1] == Fmi2Causality.parameter for s in specs]
        for vr, (name, causality, variability, desc, _value) in enumerate(specs):
            self.register_variable(
                Real(name, causality=causality, variability=variability, description=desc,
                     getter=(lambda i=vr: self._v[i]), setter=(lambda x, i=vr: self.set_real([i], [x]))),
                nested=False,
            )
        self._seed = int(cfg.get("seed", 0))
        if self._kind == "noise":
            self.register_variable(
                Integer("seed", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                        description="seed of the Mersenne Twister random.Random(seed) (same seed, same sequence)",
                        getter=lambda: self._seed, setter=self._set_seed),
                nested=False,
            )
        self._n_table = int(cfg.get("n_table", 0))
        self._phase = _INSTANTIATED
        self._t0 = 0.0
        self._t = None
        self._fault = None
        self._bad = {}
        self._rng = None
        self._k = -1
        self._w = 0.0
        self._update(0.0)

    # ------------------------------------------------------------------ signal
    def _p(self, name):
        return self._v[self._index[name]]

    def _update(self, t):
        """Set y = f(t)."""
        kind = self._kind
        if kind == "sine":
            y = self._p("offset") + self._p("amplitude") * math.sin(self._p("omega") * t + self._p("phase"))
        elif kind == "table":
            v, i_t, i_v, n = self._v, self._index["times[1]"], self._index["values[1]"], self._n_table
            y = v[i_v]
            ts = t + _SNAP * (1.0 + abs(t))
            for i in range(n):
                if ts >= v[i_t + i]:
                    y = v[i_v + i]
                else:
                    break
        else:
            period = self._p("period")
            k = math.floor((t - self._t0) / period + _SNAP)
            if self._rng is None or k < self._k:
                # Restart the sequence (first use, or a time before the current sample).
                self._rng = random.Random(self._seed)
                self._k = -1
            if k > self._k:
                k = max(k, 0)
                draw = self._rng.random
                for _ in range(k - self._k):
                    u = draw()
                self._w = -1.0 + 2.0 * u
                self._k = k
            y = self._p("amplitude") * self._w
        self._v[0] = y

    def _check_parameters(self):
        """Message describing the first invalid parameter, or None."""
        for vr in range(1, len(self._v)):
            x = self._v[vr]
            if x * 0.0 != 0.0:
                return f"parameter {self._names[vr]} = {x!r} is not finite; expected a finite number"
        if self._kind == "table":
            i_t = self._index["times[1]"]
            times = self._v[i_t:i_t + self._n_table]
            if any(b < a for a, b in itertools.pairwise(times)):
                return f"table times {times} are not nondecreasing; expected times[1] <= times[2] <= ..."
        if self._kind == "noise" and not self._p("period") > 0.0:
            return f"parameter period = {self._p('period')!r}; expected a number > 0"
        return None

    def _set_seed(self, value):
        if self._phase == _STEP:
            self._fault = "fmi2SetInteger of seed in step mode is not allowed (seed is fixed); value ignored"
            self.log(self._fault, Fmi2Status.error)
            return
        self._seed = int(value)
        self._rng = None

    # ------------------------------------------------------------------ FMI
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        if self._phase != _INSTANTIATED:
            self._fault = (f"fmi2SetupExperiment called in {_PHASE_NAMES[self._phase]}; "
                           "expected right after instantiation")
            self.log(self._fault, Fmi2Status.error)
            return
        self._t0 = float(start_time)
        self._t = float(start_time)

    def enter_initialization_mode(self):
        if self._phase != _INSTANTIATED:
            self._fault = f"fmi2EnterInitializationMode called in {_PHASE_NAMES[self._phase]}"
            self.log(self._fault, Fmi2Status.error)
            return
        self._phase = _INIT

    def exit_initialization_mode(self):
        if self._phase != _INIT:
            self._fault = (f"fmi2ExitInitializationMode called in {_PHASE_NAMES[self._phase]}; "
                           "expected initialization mode")
            self.log(self._fault, Fmi2Status.error)
            return
        self._phase = _STEP
        if self._t is None:
            self._t = self._t0
        problem = self._check_parameters()
        if problem is not None:
            self._fault = problem
            self.log(problem, Fmi2Status.error)
            return
        self._rng = None
        self._update(self._t0)

    def terminate(self):
        self._phase = _TERMINATED

    def set_real(self, vrs, values):
        settable = self._settable_step if self._phase == _STEP else self._settable_init
        for vr, x in zip(vrs, values):
            if not 0 <= vr < len(self._v):
                self._bad_reference("fmi2SetReal", vrs)
                continue
            if not settable[vr]:
                self._fault = (f"fmi2SetReal of {self._names[vr]} in {_PHASE_NAMES[self._phase]} is not allowed "
                               "(the output is never set; fixed parameters only before initialization ends); "
                               "value ignored")
                self.log(self._fault, Fmi2Status.error)
                continue
            if x * 0.0 != 0.0:
                self.log(f"fmi2SetReal: {self._names[vr]} = {x!r} is not finite; expected a finite number. "
                         "fmi2DoStep fails until a finite value is set", Fmi2Status.error)
            self._v[vr] = x
        if self._phase < _STEP and self._check_parameters() is None:
            self._rng = None
            self._update(self._t0 if self._t is None else self._t)

    def get_real(self, vrs):
        v = self._v
        try:
            return [v[vr] for vr in vrs]
        except IndexError:
            self._bad_reference("fmi2GetReal", vrs)
            return [v[vr] if 0 <= vr < len(v) else math.nan for vr in vrs]

    def _bad_reference(self, function, vrs):
        """Log a value reference that is not a Real of this FMU (raising would make it fmi2Fatal)."""
        wrong = [vr for vr in vrs if not 0 <= vr < len(self._v)]
        self._fault = (f"{function}: value reference(s) {wrong} are not Real variables of this FMU; "
                       f"expected 0..{len(self._v) - 1}")
        self.log(self._fault, Fmi2Status.error)

    def do_step(self, current_time, step_size):
        if self._phase != _STEP:
            self.log(f"fmi2DoStep called in {_PHASE_NAMES[self._phase]}; expected step mode", Fmi2Status.error)
            return False
        if self._fault is not None:
            msg, self._fault = self._fault, None
            self.log(f"fmi2DoStep refused after an earlier error: {msg}", Fmi2Status.error)
            return False
        if not (0.0 <= step_size < math.inf):
            self.log(f"fmi2DoStep: communicationStepSize = {step_size!r}; expected a finite number >= 0",
                     Fmi2Status.error)
            return False
        t = self._t
        # t is a float in step mode (set by exit_initialization_mode)
        if abs(current_time - t) > 1e-9 * (1.0 + abs(t)):  # type: ignore[arg-type]
            self.log(f"fmi2DoStep: currentCommunicationPoint = {current_time!r}; expected {t!r} "
                     "(the end of the previous step, or a restored FMU state)", Fmi2Status.error)
            return False
        problem = self._check_parameters()
        if problem is not None:
            self.log(f"fmi2DoStep: {problem}", Fmi2Status.error)
            return False
        t_end = current_time + step_size
        self._update(t_end)
        self._t = t_end
        return True

    # ------------------------------------------------------------------ state
    def _get_fmu_state(self):
        return {
            "v": list(self._v),
            "t": self._t,
            "t0": self._t0,
            "phase": self._phase,
            "fault": self._fault,
            "seed": self._seed,
            "k": self._k,
            "w": self._w,
            "rng": None if self._rng is None else self._rng.getstate(),
        }

    @staticmethod
    def _fmu_state_from_bytes(state):
        # fmi2DeSerializeFMUstate: an exception here would be fmi2Fatal; bytes that are not a saved state
        # become a marker that _set_fmu_state refuses with an error (the next fmi2DoStep is discarded).
        try:
            return Fmi2Slave._fmu_state_from_bytes(state)  # pythonfmu's own reader (JSON)
        except (ValueError, TypeError, AttributeError, RecursionError) as exc:
            return {_CORRUPT: f"{type(exc).__name__}: {exc}"}

    def _set_fmu_state(self, state):
        # Read and checked before anything is assigned: a foreign or corrupt state leaves the instance as it
        # was, logs an error and makes the next fmi2DoStep return fmi2Discard.
        try:
            if not isinstance(state, dict) or _CORRUPT in state:
                raise ValueError(state.get(_CORRUPT) if isinstance(state, dict) else "not a mapping")
            v = [float(x) for x in state["v"]]
            t = None if state["t"] is None else float(state["t"])
            t0 = float(state["t0"])
            phase = int(state["phase"])
            fault = state["fault"]
            seed, k, w = int(state["seed"]), int(state["k"]), float(state["w"])
            rng = None
            if state["rng"] is not None:
                version, internal, gauss = state["rng"]
                rng = random.Random()
                rng.setstate((version, tuple(internal), gauss))
            if len(v) != len(self._v) or phase not in range(len(_PHASE_NAMES)):
                raise ValueError(f"{len(v)} values and phase {phase}; expected {len(self._v)} values "
                                 f"and a phase 0..{len(_PHASE_NAMES) - 1}")
            if not (fault is None or isinstance(fault, str)):
                raise ValueError(f"fault {fault!r}")
        except (ValueError, TypeError, KeyError, AttributeError, RecursionError, OverflowError) as exc:
            self._fault = f"fmi2SetFMUstate: not a state of this source FMU ({type(exc).__name__}: {exc}); ignored"
            self.log(self._fault, Fmi2Status.error)
            return
        self._v, self._t, self._t0, self._phase, self._fault = v, t, t0, phase, fault
        self._seed, self._k, self._w, self._rng = seed, k, w, rng
