"""Benchmark: the paper's CSTR loop co-simulated by the orchestrator.

Four FMUs (controller with the paper's k = 8 gains, CSTR plant, sine
reference (33), uniform noise of amplitude 0.01), 40 s at a 1 ms communication
step (40,000 steps), Gauss-Seidel.  Reports, best of ``--repeat`` runs:

* wall time of the step loop and of the whole run (load, initialise, loop, free),
  communication steps per second;
* a timed run: time inside the FMU calls per FMU against the master's own time
  (the clock reads add a little to both);
* the floor: the same wiring with do-nothing pythonfmu FMUs
  (``fmu_controller.fmi_build.null_fmu_spec``) through the same master;
* for comparison, a naive master on the same four FMUs: fmpy's convenience
  methods ``setReal`` / ``doStep`` / ``getReal`` with lists and value
  references looked up by name every step.

Run::

    python benchmarks/cosim.py [--stop 40] [--step 0.001] [--repeat 3] [--json]
    python benchmarks/cosim.py --accuracy    # error against the monolithic DDE per step

Targets (issue 4): master's own time under 10 % of the run; the whole 40 s loop under 4 s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from orchestrator import Master, load_system


def build_floor(work: Path, stop: float, step: float) -> Path:
    """The CSTR wiring with do-nothing FMUs of the same input/output counts."""
    from fmu_controller.fmi_build import build_fmu, null_fmu_spec
    from orchestrator import Connection, FmuEntry, Simulation, SystemSpec, system_to_toml

    d = work / "floor"
    d.mkdir()
    sizes = {"plant": (2, 3), "ctrl": (4, 5), "ref": (0, 1), "noise": (0, 1)}
    for name, (n_in, n_out) in sizes.items():
        build_fmu(null_fmu_spec(n_in, n_out), d / f"{name}.fmu")
    connections = [
        "plant.out_1 -> ctrl.in_1", "plant.out_2 -> ctrl.in_2", "plant.out_3 -> ctrl.in_3", "ref.out_1 -> ctrl.in_4",
        "ctrl.out_1 -> plant.in_1", "noise.out_1 -> plant.in_2",
    ]
    spec = SystemSpec(
        fmus=tuple(FmuEntry(name, Path(f"{name}.fmu")) for name in sizes),
        connections=tuple(Connection.parse(c, "floor") for c in connections),
        simulation=Simulation(stop=stop, step=step),
    )
    path = d / "system.toml"
    path.write_text(system_to_toml(spec), encoding="utf-8")
    return path


def run_master(system: Path, timing: bool) -> Master:
    master = Master(load_system(system), timing=timing)
    master.run()
    return master


def naive_loop(system: Path) -> float:
    """fmpy convenience API, names looked up every step (the 'before' of the hot-path design)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    spec = load_system(system)
    master = Master(spec)  # only for the order and the validated wiring
    fmus, mds = {}, {}
    for entry in spec.fmus:
        md = read_model_description(str(entry.path))
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(entry.path)),
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName=entry.name)
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        for name, value in entry.start:
            vr = next(v.valueReference for v in md.modelVariables if v.name == name)
            (fmu.setInteger if isinstance(value, int) else fmu.setReal)([vr], [value])
        fmu.exitInitializationMode()
        fmus[entry.name], mds[entry.name] = fmu, md
    values: dict[str, float] = {}
    t, h, n = spec.simulation.start, spec.simulation.step, spec.simulation.n_steps
    t0 = time.perf_counter()
    for k in range(n):
        t = spec.simulation.start + k * h
        for name in master.order:
            md, fmu = mds[name], fmus[name]
            for conn in spec.connections:
                if conn.target.instance == name:
                    vr = next(v.valueReference for v in md.modelVariables if v.name == conn.target.variable)
                    fmu.setReal([vr], [values.get(str(conn.source), 0.0)])
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            outs = [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
            for v, value in zip(outs, fmu.getReal([v.valueReference for v in outs])):
                values[f"{name}.{v.name}"] = value
    loop = time.perf_counter() - t0
    for fmu in fmus.values():
        fmu.terminate()
        # not fmu.freeInstance(): it also unloads the binary, and unloading a pythonfmu
        # binary while the interpreter holds objects it created can crash at exit
        fmu.fmi2FreeInstance(fmu.component)
    return loop


def accuracy(work: Path, stop: float = 10.0, steps=(0.01, 0.005, 0.002, 0.001, 0.0005)) -> list[dict]:
    """Coupling error of the communication step: the noise-free k = 8 loop against the monolithic DDE.

    The DDE solver is the independent one of tests/orchestrator/test_cstr_loop.py.
    """
    import importlib.util

    import numpy as np

    from hinf_cosim.demo import LoopOptions, build_cstr_loop, paper_controller

    path = Path(__file__).resolve().parents[1] / "tests" / "orchestrator" / "test_cstr_loop.py"
    spec = importlib.util.spec_from_file_location("cstr_dde_reference", path)
    ref = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ref)
    system = build_cstr_loop(work / "acc", paper_controller(8),
                             LoopOptions(noise_amplitude=0.0, stop=stop, transient=stop / 2))
    t_ref, Z = ref.solve_dde(stop, ref.DT)
    rows = []
    for h in steps:
        master = Master(load_system(system).with_simulation(stop=stop, step=h))
        traj = master.run()
        idx = np.rint(traj.times / ref.DT).astype(int)
        err = traj.column("plant.y[1]") - Z[idx, 1]
        rows.append({"step": h, "max_abs_error_y": float(np.max(np.abs(err))),
                     "rms_error_y": float(np.sqrt(np.mean(err ** 2))), "loop_s": master.stats.loop_s,
                     "steps_per_simulated_s": 1.0 / h})
    return rows


def main(argv: list[str] | None = None) -> int:
    import logging

    from hinf_cosim.demo import LoopOptions, build_cstr_loop, paper_controller

    logging.basicConfig(level=logging.ERROR)  # the plant's one-off region warning is not news here
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stop", type=float, default=40.0)
    parser.add_argument("--step", type=float, default=0.001)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-naive", action="store_true", help="skip the naive-master comparison")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--accuracy", action="store_true",
                        help="instead: coupling error in y against the monolithic DDE for several steps (10 s, noise off)")
    args = parser.parse_args(argv)

    if args.accuracy:
        with tempfile.TemporaryDirectory(prefix="hinf-cosim-acc-") as tmp:
            rows = accuracy(Path(tmp))
        if args.json:
            print(json.dumps(rows, indent=2))
            return 0
        print("| communication step | max abs error in y | RMS error in y | step loop (10 s simulated) |")
        print("|---|---|---|---|")
        for r in rows:
            print(f"| {1000 * r['step']:g} ms | {r['max_abs_error_y']:.2e} | {r['rms_error_y']:.2e} | {r['loop_s']:.2f} s |")
        return 0

    with tempfile.TemporaryDirectory(prefix="hinf-cosim-bench-") as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        system = build_cstr_loop(work / "cstr", paper_controller(8),
                                 LoopOptions(stop=args.stop, step=args.step, transient=min(5.0, args.stop / 2)))
        floor = build_floor(work, args.stop, args.step)
        build_s = time.perf_counter() - t0

        runs = [run_master(system, timing=False) for _ in range(args.repeat)]
        timed = [run_master(system, timing=True) for _ in range(args.repeat)]
        floors = [run_master(floor, timing=False) for _ in range(args.repeat)]
        floors_timed = [run_master(floor, timing=True) for _ in range(args.repeat)]
        naive = None if args.no_naive else naive_loop(system)

    best = min(runs, key=lambda m: m.stats.loop_s).stats
    best_t = min(timed, key=lambda m: m.stats.loop_s).stats
    best_f = min(floors, key=lambda m: m.stats.loop_s).stats
    best_ft = min(floors_timed, key=lambda m: m.stats.loop_s).stats
    steps = best.steps
    result = {
        "machine": {"python": sys.version.split()[0]},
        "steps": steps,
        "build_s": build_s,
        "cstr": {
            "loop_s": best.loop_s, "wall_s": best.wall_s, "steps_per_s": best.steps_per_s,
            "loop_s_all": [m.stats.loop_s for m in runs],
            "timed_loop_s": best_t.loop_s,
            "fmu_s": dict(best_t.fmu_s), "fmu_total_s": best_t.fmu_total_s, "master_s": best_t.master_s,
            "master_fraction": best_t.master_s / best_t.loop_s,
            "master_us_per_step": 1e6 * best_t.master_s / steps,
        },
        "floor": {
            "loop_s": best_f.loop_s, "steps_per_s": best_f.steps_per_s,
            "timed_loop_s": best_ft.loop_s, "fmu_total_s": best_ft.fmu_total_s, "master_s": best_ft.master_s,
            "fmu_us_per_call_group": 1e6 * best_ft.fmu_total_s / steps / 4,
        },
        "naive_loop_s": naive,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    c, f = result["cstr"], result["floor"]
    print(f"CSTR loop, {steps} communication steps ({args.stop:g} s at {args.step:g} s), best of {args.repeat}:")
    print()
    print("| measurement | value |")
    print("|---|---|")
    print(f"| step loop, wall | {c['loop_s']:.2f} s ({c['steps_per_s']:,.0f} steps/s) |")
    print(f"| whole run (load, init, loop, free) | {c['wall_s']:.2f} s |")
    print(f"| timed run: inside FMU calls | {c['fmu_total_s']:.2f} s "
          f"({', '.join(f'{k} {v:.2f}' for k, v in c['fmu_s'].items())}) |")
    print(f"| timed run: master's own | {c['master_s']:.3f} s = {100 * c['master_fraction']:.1f} % "
          f"({c['master_us_per_step']:.1f} us/step) |")
    print(f"| floor: do-nothing FMUs, same wiring | {f['loop_s']:.2f} s; timed: FMU calls {f['fmu_total_s']:.2f} s "
          f"({f['fmu_us_per_call_group']:.1f} us per set+doStep+get), master's own {f['master_s']:.3f} s |")
    if naive is not None:
        print(f"| naive master (fmpy convenience calls, lookups by name) | {naive:.2f} s |")
    print(f"\n(building the FMUs took {build_s:.1f} s; loop times of the untimed runs: "
          f"{', '.join(f'{v:.2f}' for v in c['loop_s_all'])} s, median {statistics.median(c['loop_s_all']):.2f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
