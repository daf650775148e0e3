"""Per-call cost of FMU steps through fmpy's raw FMI functions.

Times ``fmi2SetReal + fmi2DoStep + fmi2GetReal`` (preallocated ctypes arrays,
fmpy's ``FMU2Slave.fmi2*`` functions, which check the status of every call) on

* a do-nothing pythonfmu FMU with as many inputs set and outputs read (the floor),
* the controller FMU (paper k = 8 gains, reference model of examples/cstr.toml):
  set x[1], x[2], r[1], y[1]; doStep; get u[1], yr[1], e[1];
* the CSTR plant FMU (``plant_fmus.build.build_plant``): set u[1], w[1]; doStep
  of 1 ms at its default internal step; get x[1], x[2], y[1].

Targets (issue 3): controller within 1.3x of the floor, plant within 2x.

Run:  python benchmarks/fmu_step.py [--calls 20000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from ctypes import c_double, c_uint
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fmu_controller.controller_file import ControllerSpec
from fmu_controller.controller_fmu import export_controller
from fmu_controller.fmi_build import build_fmu, null_fmu_spec

DT = 1e-3


def paper_controller() -> ControllerSpec:
    """k = 8 gains printed in the paper (SPEC.md section 8), reference model (32)."""
    return ControllerSpec(
        K1=np.array([[-142.4924, -157.075]]), K2=np.array([[581.1610, 17.8439]]),
        Ar=np.array([[0.0, 1.0], [-4.0, -2.0]]), Br=np.array([[0.0], [1.0]]), Cr=np.array([[4.0, 0.0]]),
        gamma=0.826, k=8.0,
    )


def build_plant(out_dir: Path) -> Path | None:
    """Build the CSTR plant FMU with ``plant_fmus.build.build_plant``, if it is available."""
    try:
        from plant_fmus.build import build_plant
    except ImportError:
        return None
    return Path(build_plant("cstr", out_dir / "cstr.fmu"))


class Stepper:
    """One instantiated FMU with preallocated arrays for the timed calls."""

    def __init__(self, path: Path, inputs: list[str], outputs: list[str], name: str):
        md = read_model_description(str(path))
        vrs = {v.name: v.valueReference for v in md.modelVariables}
        self.dir = extract(str(path))
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=self.dir,
                             modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.vr_in = (c_uint * len(inputs))(*[vrs[n] for n in inputs])
        self.val_in = (c_double * len(inputs))(*([0.0] * len(inputs)))
        self.vr_out = (c_uint * len(outputs))(*[vrs[n] for n in outputs])
        self.val_out = (c_double * len(outputs))()
        self.n_in, self.n_out = len(inputs), len(outputs)
        self.t = 0.0

    def run(self, calls: int) -> float:
        """Seconds per set + doStep + get, over ``calls`` calls."""
        f = self.fmu
        c, set_real, do_step, get_real = f.component, f.fmi2SetReal, f.fmi2DoStep, f.fmi2GetReal
        vr_in, val_in, n_in = self.vr_in, self.val_in, self.n_in
        vr_out, val_out, n_out = self.vr_out, self.val_out, self.n_out
        t = self.t
        start = time.perf_counter()
        for _ in range(calls):
            set_real(c, vr_in, n_in, val_in)
            do_step(c, t, DT, 1)
            get_real(c, vr_out, n_out, val_out)
            t += DT
        elapsed = time.perf_counter() - start
        self.t = t
        return elapsed / calls

    def run_step_only(self, calls: int) -> float:
        """Seconds per fmi2DoStep alone (no set/get), over ``calls`` calls."""
        f = self.fmu
        c, do_step = f.component, f.fmi2DoStep
        t = self.t
        start = time.perf_counter()
        for _ in range(calls):
            do_step(c, t, DT, 1)
            t += DT
        elapsed = time.perf_counter() - start
        self.t = t
        return elapsed / calls

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=20000, help="calls per repeat (default 20000)")
    parser.add_argument("--repeats", type=int, default=5, help="repeats; the median is reported (default 5)")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="hinf_bench_") as tmp:
        out = Path(tmp)
        cases: list[tuple[str, Path, list[str], list[str]]] = []
        null_ctrl = build_fmu(null_fmu_spec(4, 3), out / "null_4x3.fmu")
        ctrl = export_controller(paper_controller(), out / "controller.fmu")
        cases.append(("floor: do-nothing FMU (set 4, get 3)", null_ctrl,
                      [f"in_{i}" for i in range(1, 5)], [f"out_{i}" for i in range(1, 4)]))
        cases.append(("controller doStep (set 4, get 3)", ctrl,
                      ["x[1]", "x[2]", "r[1]", "y[1]"], ["u[1]", "yr[1]", "e[1]"]))
        plant = build_plant(out)
        if plant is not None:
            null_plant = build_fmu(null_fmu_spec(2, 3), out / "null_2x3.fmu")
            cases.append(("floor: do-nothing FMU (set 2, get 3)", null_plant,
                          ["in_1", "in_2"], ["out_1", "out_2", "out_3"]))
            cases.append(("plant doStep 1 ms, default internal step (set 2, get 3)", plant,
                          ["u[1]", "w[1]"], ["x[1]", "x[2]", "y[1]"]))
        steppers = [Stepper(p, i, o, f"bench{k}") for k, (_, p, i, o) in enumerate(cases)]
        for s in steppers:
            s.run(max(args.calls // 10, 100))  # warm up
        results = [[] for _ in steppers]
        step_only = [[] for _ in steppers]
        for _ in range(args.repeats):
            for k, s in enumerate(steppers):  # interleaved, so drifts of the machine hit all cases alike
                results[k].append(s.run(args.calls))
                step_only[k].append(s.run_step_only(args.calls))
        for s in steppers:
            s.close()

    medians = [statistics.median(r) * 1e6 for r in results]
    step_medians = [statistics.median(r) * 1e6 for r in step_only]
    print(f"per call through fmpy raw functions (preallocated ctypes arrays); median of "
          f"{args.repeats} x {args.calls} calls; Python {sys.version.split()[0]}")
    print(f"{'case':58s} {'set+doStep+get':>15s} {'ratio':>6s} {'doStep only':>12s} {'ratio':>6s}  (us/call)")
    floor = floor_step = None
    for (label, *_), med, step in zip(cases, medians, step_medians):
        if label.startswith("floor"):
            floor, floor_step = med, step
        ratio = f"{med / floor:.2f}" if floor else "-"
        ratio_step = f"{step / floor_step:.2f}" if floor_step else "-"
        print(f"{label:58s} {med:15.2f} {ratio:>6s} {step:12.2f} {ratio_step:>6s}")
    if plant is None:
        print("(plant FMU not available from plant_fmus yet: plant row skipped)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
