"""Small pythonfmu FMUs whose answers are known in closed form, for the master's tests.

Each script is written to a scratch directory and built with plain
``pythonfmu.builder.FmuBuilder.build_FMU``; :func:`declare_dependencies` then
writes the true output dependencies into modelDescription.xml (plain
pythonfmu declares none, which FMI 2.0 reads as "depends on every input").

Outputs are computed at the end of ``do_step`` (and in
``exit_initialization_mode``) from the inputs held over the step, so:

- ``OrchConst``: y = c.
- ``OrchRamp``: y(t) = a t + b.
- ``OrchIntegrator``: x(t_{k+1}) = x(t_k) + h u_k, y = x (exact for an input held over the step).
- ``OrchLag``: tau x' = u - x, advanced exactly for a held input: x_{k+1} = u_k + (x_k - u_k) exp(-h/tau).
- ``OrchGain``: y = k u + b (direct feedthrough); Integer output ``count`` (steps taken);
  on fmi2Terminate appends a line to the file named by the String parameter ``trace``.
- ``OrchFailing``: y = t; logs an error in the step that would pass ``fail_at``, then
  raises (pythonfmu returns fatal) or, with ``raise_error = false``, returns False (discard).
"""

from __future__ import annotations

import re
import textwrap
import zipfile
from pathlib import Path
from typing import Mapping, Sequence

_HEADER = """
from pythonfmu import Fmi2Slave, Fmi2Causality, Fmi2Variability, Real, Integer, Boolean, String
from pythonfmu.enums import Fmi2Status
import math

def _param(slave, name, cls=Real):
    slave.register_variable(cls(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable))
"""

SCRIPTS: dict[str, str] = {
    "OrchConst": """
class OrchConst(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.c = 1.0
        self.y = 0.0
        _param(self, "c")
        self.register_variable(Real("y", causality=Fmi2Causality.output))
    def exit_initialization_mode(self):
        self.y = self.c
    def do_step(self, t, h):
        self.y = self.c
        return True
""",
    "OrchRamp": """
class OrchRamp(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.a = 1.0
        self.b = 0.0
        self.y = 0.0
        self.t0 = 0.0
        _param(self, "a")
        _param(self, "b")
        self.register_variable(Real("y", causality=Fmi2Causality.output))
    def setup_experiment(self, start_time, stop_time, tolerance):
        self.t0 = start_time
    def exit_initialization_mode(self):
        self.y = self.a * self.t0 + self.b
    def do_step(self, t, h):
        self.y = self.a * (t + h) + self.b
        return True
""",
    "OrchIntegrator": """
class OrchIntegrator(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.u = 0.0
        self.y = 0.0
        self.x0 = 0.0
        self.x = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        _param(self, "x0")
        self.register_variable(Real("x", causality=Fmi2Causality.local))
    def exit_initialization_mode(self):
        self.x = self.x0
        self.y = self.x
    def do_step(self, t, h):
        self.x = self.x + h * self.u
        self.y = self.x
        return True
""",
    "OrchLag": """
class OrchLag(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.u = 0.0
        self.y = 0.0
        self.tau = 1.0
        self.x0 = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        _param(self, "tau")
        _param(self, "x0")
    def exit_initialization_mode(self):
        self.y = self.x0
    def do_step(self, t, h):
        a = math.exp(-h / self.tau)
        self.y = self.u + (self.y - self.u) * a
        return True
""",
    "OrchGain": """
class OrchGain(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.u = 0.0
        self.y = 0.0
        self.k = 1.0
        self.b = 0.0
        self.n = 3
        self.enabled = True
        self.label = "gain"
        self.trace = ""
        self.count = 0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        self.register_variable(Integer("count", causality=Fmi2Causality.output))
        _param(self, "k")
        _param(self, "b")
        _param(self, "n", Integer)
        _param(self, "enabled", Boolean)
        _param(self, "label", String)
        _param(self, "trace", String)
    def exit_initialization_mode(self):
        self.y = self.k * self.u + self.b
    def do_step(self, t, h):
        self.y = self.k * self.u + self.b
        self.count += 1
        return True
    def terminate(self):
        if self.trace:
            with open(self.trace, "a") as fh:
                fh.write(f"{self.instance_name} terminated after {self.count} steps\\n")
""",
    "OrchFailing": """
class OrchFailing(Fmi2Slave):
    def __init__(self, **kw):
        super().__init__(**kw)
        self.u = 0.0
        self.y = 0.0
        self.fail_at = 0.5
        self.raise_error = True
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        _param(self, "fail_at")
        _param(self, "raise_error", Boolean)
    def do_step(self, t, h):
        if t + h > self.fail_at + 1e-12:
            self.log(f"OrchFailing: cannot step past fail_at = {self.fail_at} (step from t = {t:g})", Fmi2Status.error)
            if self.raise_error:
                raise RuntimeError("deliberate failure")
            return False
        self.y = t + h
        return True
""",
}

#: The true direct-feedthrough dependencies: output -> inputs.
DEPENDENCIES: dict[str, dict[str, Sequence[str]]] = {
    "OrchConst": {"y": ()},
    "OrchRamp": {"y": ()},
    "OrchIntegrator": {"y": ()},
    "OrchLag": {"y": ()},
    "OrchGain": {"y": ("u",), "count": ()},
    "OrchFailing": {"y": ()},
}


def declare_dependencies(fmu: Path, dependencies: Mapping[str, Sequence[str]]) -> None:
    """Rewrite ``ModelStructure/Outputs`` of ``fmu`` with ``dependencies`` (output -> input names)."""
    with zipfile.ZipFile(fmu) as zf:
        items = {name: zf.read(name) for name in zf.namelist()}
    xml = items["modelDescription.xml"].decode("utf-8")
    names = re.findall(r'<ScalarVariable name="([^"]+)"', xml)
    index = {n: i + 1 for i, n in enumerate(names)}

    def repl(match: re.Match) -> str:
        i = int(match.group(1))
        out = names[i - 1]
        deps = " ".join(str(index[d]) for d in dependencies.get(out, ()))
        return f'<Unknown index="{i}" dependencies="{deps}"/>'

    xml = re.sub(r'<Unknown index="(\d+)"\s*/>', repl, xml)
    items["modelDescription.xml"] = xml.encode("utf-8")
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in items.items():
            zf.writestr(name, data)


def build_test_fmus(dest: Path, with_dependencies: bool = True) -> dict[str, Path]:
    """Build every test FMU into ``dest``; returns model name -> FMU path."""
    from pythonfmu.builder import FmuBuilder

    dest = Path(dest)
    src = dest / "src"
    src.mkdir(parents=True, exist_ok=True)
    out: dict[str, Path] = {}
    for name, body in SCRIPTS.items():
        script = src / f"{name}.py"
        script.write_text(textwrap.dedent(_HEADER) + textwrap.dedent(body), encoding="utf-8")
        fmu = Path(FmuBuilder.build_FMU(script, dest=dest))
        if with_dependencies:
            declare_dependencies(fmu, DEPENDENCIES[name])
        out[name] = fmu
    return out
