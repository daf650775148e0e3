"""Benchmark: one plant doStep through fmpy, against a do-nothing FMU (the floor).

Times, per call, ``fmi2SetReal(u, w) + fmi2DoStep(1 ms) + fmi2GetReal(x, y)``
through fmpy's raw ctypes functions (``fmu.fmi2SetReal`` etc.) for

* the CSTR plant FMU at its default internal step (a 1 ms step is one RK4
  step with Hermite-interpolated delayed values), and
* a pythonfmu FMU with the same interface (2 inputs, 3 outputs) whose
  ``do_step`` returns immediately.

Both FMUs are built here with :mod:`fmu_controller.fmi_build` and run in the same
process, interleaved over several rounds; the median per-call CPU time
(``time.process_time``, so other jobs on the machine count less) is reported.

    python benchmarks/plant_step.py [--steps 20000] [--rounds 5] [--json]
"""

from __future__ import annotations

import argparse
import ctypes
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from plant_fmus.build import build_plant
from fmu_controller.fmi_build import FmuBuildSpec, build_fmu

NULL_SCRIPT = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

BUILD_CONFIG = {}


class NullPlant(Fmi2Slave):
    """Same interface as the CSTR plant FMU; do_step does nothing."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._u = [0.0]
        self._w = [0.0]
        self._x = [0.0, 0.0]
        self._y = [0.0]
        self.register_variable(Real("u[1]", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                    start=0.0, getter=lambda: self._u[0], setter=lambda v: self._u.__setitem__(0, v)))
        self.register_variable(Real("w[1]", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                    start=0.0, getter=lambda: self._w[0], setter=lambda v: self._w.__setitem__(0, v)))
        self.register_variable(Real("x[1]", causality=Fmi2Causality.output, getter=lambda: self._x[0]))
        self.register_variable(Real("x[2]", causality=Fmi2Causality.output, getter=lambda: self._x[1]))
        self.register_variable(Real("y[1]", causality=Fmi2Causality.output, getter=lambda: self._y[0]))

    def do_step(self, current_time, step_size):
        return True
'''


def _open(path: Path, name: str) -> tuple[FMU2Slave, dict[str, int]]:
    md = read_model_description(str(path))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(path)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    return fmu, {v.name: v.valueReference for v in md.modelVariables}


def _time_calls(fmu: FMU2Slave, vr: dict[str, int], t0: float, steps: int, h: float) -> float:
    """Seconds per set(u, w) + doStep(h) + get(x, y), raw fmpy functions."""
    comp = fmu.component
    in_vr = (ctypes.c_uint * 2)(vr["u[1]"], vr["w[1]"])
    out_vr = (ctypes.c_uint * 3)(vr["x[1]"], vr["x[2]"], vr["y[1]"])
    in_val = (ctypes.c_double * 2)(0.5, 0.0)
    out_val = (ctypes.c_double * 3)()
    set_real, do_step, get_real = fmu.fmi2SetReal, fmu.fmi2DoStep, fmu.fmi2GetReal
    start = time.process_time()  # CPU time of this process: robust when other jobs share the cores
    for k in range(steps):
        in_val[0] = 0.5 + 0.001 * (k % 7)  # inputs change every step, as in a closed loop
        set_real(comp, in_vr, 2, in_val)
        do_step(comp, t0 + k * h, h, 1)
        get_real(comp, out_vr, 3, out_val)
    return (time.process_time() - start) / steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20000, help="calls per round (default 20000)")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default 5)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)
    h = 1e-3
    with tempfile.TemporaryDirectory(prefix="plant_bench_") as tmp:
        plant_path = build_plant("cstr", Path(tmp) / "cstr.fmu")
        null_path = build_fmu(FmuBuildSpec(script=NULL_SCRIPT, dependencies={"x[1]": (), "x[2]": (), "y[1]": ()}),
                              Path(tmp) / "null.fmu")
        plant, plant_vr = _open(plant_path, "plant")
        null, null_vr = _open(null_path, "null")
        times: dict[str, list[float]] = {"plant": [], "null": []}
        t = {"plant": 0.0, "null": 0.0}
        for _ in range(args.rounds):
            for name, fmu, vr in (("null", null, null_vr), ("plant", plant, plant_vr)):
                times[name].append(_time_calls(fmu, vr, t[name], args.steps, h))
                t[name] += args.steps * h
        for fmu in (plant, null):
            fmu.terminate()
            fmu.freeInstance()
    med = {k: statistics.median(v) * 1e6 for k, v in times.items()}
    result = {
        "step_size_s": h,
        "calls_per_round": args.steps,
        "rounds": args.rounds,
        "null_us_per_call": round(med["null"], 2),
        "plant_cstr_us_per_call": round(med["plant"], 2),
        "ratio_plant_over_null": round(med["plant"] / med["null"], 3),
        "python": sys.version.split()[0],
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"set(u,w) + doStep(1 ms) + get(x,y) through fmpy raw functions, median of {args.rounds} rounds "
              f"x {args.steps} calls")
        print(f"  do-nothing pythonfmu FMU : {med['null']:7.2f} us/call")
        print(f"  CSTR plant FMU           : {med['plant']:7.2f} us/call")
        print(f"  ratio                    : {med['plant'] / med['null']:7.2f}  (target <= 2)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
