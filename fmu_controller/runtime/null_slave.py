"""A pythonfmu slave that does nothing: the floor of per-call cost (a pythonfmu slave script).

Inputs ``in[1..N]``, outputs ``out[1..M]`` (constant 0) and the stock pythonfmu
variable access (``register_variable`` with attribute getters/setters), so its
fmi2SetReal + fmi2DoStep + fmi2GetReal cost is what any pythonfmu FMU pays
before doing any work.  Like every FMU of the project it logs a call out of
order (status error) and ignores it, fmi2DoStep outside step mode returns
fmi2Discard, and state bytes that are not its own are refused with an error
(never fmi2Fatal).  Imports pythonfmu and the standard library only.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Real
from pythonfmu.enums import Fmi2Status

BUILD_CONFIG: dict = {}  # replaced at build time by fmu_controller.fmi_build.render_script

_INSTANTIATED, _INIT, _STEP, _TERMINATED = 0, 1, 2, 3
_PHASE_NAMES = ("instantiated", "initialization mode", "step mode", "terminated")


class NullSlave(Fmi2Slave):
    """Does nothing."""

    author = "hinf-cosim"
    description = "Does nothing: the per-call cost floor of a pythonfmu FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._phase = _INSTANTIATED
        for i in range(BUILD_CONFIG["n_inputs"]):
            setattr(self, f"in_{i + 1}", 0.0)
            self.register_variable(Real(f"in_{i + 1}", causality=Fmi2Causality.input))
        for i in range(BUILD_CONFIG["n_outputs"]):
            setattr(self, f"out_{i + 1}", 0.0)
            self.register_variable(Real(f"out_{i + 1}", causality=Fmi2Causality.output))

    def _order(self, call, expected, new_phase):
        if self._phase != expected:
            self.log(f"{call} called in {_PHASE_NAMES[self._phase]}; expected {_PHASE_NAMES[expected]}; ignored",
                     Fmi2Status.error)
        else:
            self._phase = new_phase

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._order("fmi2SetupExperiment", _INSTANTIATED, _INSTANTIATED)

    def enter_initialization_mode(self):
        self._order("fmi2EnterInitializationMode", _INSTANTIATED, _INIT)

    def exit_initialization_mode(self):
        self._order("fmi2ExitInitializationMode", _INIT, _STEP)

    def terminate(self):
        self._phase = _TERMINATED

    def do_step(self, current_time, step_size):
        if self._phase != _STEP:
            self.log(f"fmi2DoStep called in {_PHASE_NAMES[self._phase]}; expected step mode", Fmi2Status.error)
            return False
        return True

    def _get_fmu_state(self):
        return {"phase": self._phase, "v": {name: getattr(self, name) for name in self._names()}}

    @staticmethod
    def _fmu_state_from_bytes(state):
        try:  # an exception here would be fmi2Fatal
            return Fmi2Slave._fmu_state_from_bytes(state)  # pythonfmu's own reader (JSON)
        except (ValueError, TypeError, AttributeError, RecursionError) as exc:
            return {"corrupt": f"{type(exc).__name__}: {exc}"}

    def _set_fmu_state(self, state):
        try:
            phase, values = state["phase"], {str(k): float(x) for k, x in state["v"].items()}
            if phase not in range(len(_PHASE_NAMES)) or set(values) != set(self._names()):
                raise ValueError("other variables or phase")
        except (ValueError, TypeError, KeyError, AttributeError) as exc:
            self.log(f"fmi2SetFMUstate: not a state of this FMU ({type(exc).__name__}: {exc}); ignored",
                     Fmi2Status.error)
            return
        self._phase = phase
        for name, x in values.items():
            setattr(self, name, x)

    def _names(self):
        return [f"in_{i + 1}" for i in range(BUILD_CONFIG["n_inputs"])] + [
            f"out_{i + 1}" for i in range(BUILD_CONFIG["n_outputs"])]
