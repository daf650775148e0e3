"""A pythonfmu slave that does nothing: the floor of per-call cost (a pythonfmu slave script).

Inputs ``in[1..N]``, outputs ``out[1..M]`` (constant 0) and the stock pythonfmu
variable access (``register_variable`` with attribute getters/setters), so its
fmi2SetReal + fmi2DoStep + fmi2GetReal cost is what any pythonfmu FMU pays
before doing any work.  Imports pythonfmu only.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Real

BUILD_CONFIG = {}  # replaced at build time by fmu_controller.fmi_build.render_script


class NullSlave(Fmi2Slave):
    """Does nothing."""

    author = "hinf-cosim"
    description = "Does nothing: the per-call cost floor of a pythonfmu FMU"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for i in range(BUILD_CONFIG["n_inputs"]):
            setattr(self, f"in_{i + 1}", 0.0)
            self.register_variable(Real(f"in_{i + 1}", causality=Fmi2Causality.input))
        for i in range(BUILD_CONFIG["n_outputs"]):
            setattr(self, f"out_{i + 1}", 0.0)
            self.register_variable(Real(f"out_{i + 1}", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        return True
