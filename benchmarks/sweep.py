"""Benchmark: a sweep of co-simulation points on a LocalCluster of 1 and of 2 workers, in the same run.

32 points (``--points``) of the paper's k = 8 CSTR loop (the paper's printed
gains, sine reference, noise; 10 s at a 1 ms step, ``--stop``), varying the
noise seed and the delay profile; no synthesis, so the figures are those of
the engine and the co-simulations.  For each worker count the cluster is
started first and warmed up (one trivial task per worker), then the sweep is
timed from submission to the last row of points.csv.

Reports, per worker count: the wall time, the points per second, the mean
time of a point inside its task (``wall_s`` of points.csv: writing its FMUs,
the co-simulation, the metrics), and the **engine's own cost per point**:

    engine = (workers x wall - sum of the points' task times) / points

i.e. the worker time not spent inside a point (scheduling, shipping the FMUs
and results, the table), as a fraction of a point's time.  Then the speed-up
wall(1) / wall(2), and the **CPU share**: the points' CPU time over their wall
time (``cpu_s`` / ``wall_s`` of points.csv; 1.0 when a worker has its core to
itself), which tells a speed-up lost to other processes' load from one lost
in the engine.

Targets (issue 11): speed-up >= 1.7 on 2 cores; engine cost <= 5 % of a
point's time.  Other processes competing for the cores lower the speed-up;
the load average (``os.getloadavg``) before and after each measurement is
printed beside it.

Run::

    python benchmarks/sweep.py [--points 32] [--stop 10] [--workers 1 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from hinf_cosim.demo import LoopOptions, build_cstr_loop, paper_controller
from hinf_cosim.sweep import SweepOptions, load_sweep, open_client, run_sweep
from hinf_cosim.sweep.table import read_table


def _sweep_file(work: Path, points: int) -> Path:
    seeds = list(range(max(1, points // 2)))
    text = f"""
[sweep]
system = "base/system.toml"
[grid]
delay = [{{ label = "paper", "plant.tau0" = 0.1, "plant.tau1" = 0.1 }},
         {{ label = "constant", "plant.tau0" = 0.2, "plant.tau1" = 0.0 }}]
"noise.seed" = {seeds}
"""
    path = work / "bench.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _warm() -> None:
    import fmpy  # noqa: F401

    import orchestrator  # noqa: F401
    from hinf_cosim.sweep import tasks  # noqa: F401


def measure(sweep: Path, out: Path, workers: int) -> dict:
    load_before = os.getloadavg()
    with open_client(workers=workers) as client:
        client.wait_for_workers(workers)
        client.run(_warm)  # every worker up, the co-simulation's modules imported
        t0 = time.perf_counter()
        result = run_sweep(load_sweep(sweep), out, SweepOptions(report=False), client=client)
        wall = time.perf_counter() - t0
    _, rows = read_table(out / "points.csv")
    task = [float(r["wall_s"]) for r in rows if r["status"] == "ok"]
    cpu = [float(r["cpu_s"]) for r in rows if r["status"] == "ok"]
    n = len(rows)
    engine = (workers * wall - sum(task)) / n
    mean = sum(task) / len(task)
    return {"workers": workers, "points": n, "ok": result.ok, "wall_s": wall, "points_per_s": n / wall,
            "point_s": mean, "engine_s_per_point": engine, "engine_fraction": engine / mean,
            "cpu_share": sum(cpu) / sum(task),
            "load_before": load_before, "load_after": os.getloadavg()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, default=32)
    parser.add_argument("--stop", type=float, default=10.0, help="simulated time of every point (s)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        work = Path(tmp)
        build_cstr_loop(work / "base", paper_controller(8), LoopOptions(stop=args.stop, step=0.001, transient=5.0
                                                                        if args.stop > 5 else 0.0))
        sweep = _sweep_file(work, args.points)
        rows = [measure(sweep, work / f"out-{n}", n) for n in args.workers]
    by = {r["workers"]: r for r in rows}
    speedup = by[1]["wall_s"] / by[2]["wall_s"] if 1 in by and 2 in by else None
    if args.json:
        json.dump({"runs": rows, "speedup": speedup, "cpus": os.cpu_count()}, sys.stdout, indent=2)
        print()
        return 0
    print(f"{args.points} points of the CSTR loop, {args.stop:g} s at 1 ms each; {os.cpu_count()} CPUs")
    print(f"{'workers':>7} {'wall s':>8} {'points/s':>9} {'point s':>8} {'engine s/pt':>11} {'engine %':>8} "
          f"{'CPU share':>9}  load")
    for r in rows:
        load = " ".join(f"{x:.1f}" for x in r["load_before"]) + " -> " + " ".join(f"{x:.1f}" for x in r["load_after"])
        print(f"{r['workers']:>7} {r['wall_s']:>8.2f} {r['points_per_s']:>9.2f} {r['point_s']:>8.3f} "
              f"{r['engine_s_per_point']:>11.4f} {100 * r['engine_fraction']:>7.1f}% {r['cpu_share']:>9.2f}  {load}")
    if speedup is not None:
        print(f"speed-up 1 -> 2 workers: {speedup:.2f} (target >= 1.7)")
        share = by[2]["cpu_share"] / by[1]["cpu_share"]
        print(f"  CPU share of a point 2 / 1 workers: {share:.2f}; speed-up per unit of CPU the workers got: "
              f"{speedup / share:.2f} (2.0 = the engine scales perfectly; the rest is other processes' load)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
