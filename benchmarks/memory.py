"""Benchmark: peak memory of ``hinf-cosim run`` against the number of steps (issue 10).

Runs ``hinf-cosim run`` as a subprocess, once per stop time, on the same
system at the same communication step, and reads the child's peak resident
set size from ``os.wait4`` (the kernel's ``ru_maxrss`` of that child alone,
which includes everything it ran: FMU loading, the step loop, writing
results.csv, the metrics and the plots).  Memory is flat in the number of
steps when the long run's peak is within ``--target`` (1.2x) of the short one's.

The default system is a closed-form loop (``OrchConst -> OrchIntegrator``,
the test FMUs of ``tests/support/closed_form_fmus.py``: two Python-backed FMUs,
the cheapest loop the master can step, so the log dominates); ``--system``
runs any system file instead (e.g. the paper's CSTR loop).

Run::

    python benchmarks/memory.py                          # 40 s and 4000 s at 1 ms, with plots
    python benchmarks/memory.py --stops 40 400 --no-plots
    python benchmarks/memory.py --system hinf-cosim-demo/runs/k8-designed-sine/system.toml

Exit status 0 when the target is met, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def closed_form_system(work: Path) -> Path:
    """A two-FMU loop whose FMUs cost next to nothing per step."""
    sys.path.insert(0, str(ROOT))
    from tests.support.closed_form_fmus import build_test_fmus

    fmus = build_test_fmus(work / "fmus")
    path = work / "loop.toml"
    path.write_text(f"""
connections = ["c.y -> int.u"]
[simulation]
stop = 40.0
step = 0.001
[fmus.c]
path = "{fmus['OrchConst']}"
start = {{ c = 1.0 }}
[fmus.int]
path = "{fmus['OrchIntegrator']}"
[metrics]
error = ["int.y"]
reference = ["c.y"]
k = 1.0
""", encoding="utf-8")
    return path


def hinf_cosim() -> list[str]:
    exe = Path(sys.executable).with_name("hinf-cosim")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "hinf_cosim"]


def peak_rss(system: Path, out: Path, stop: float, step: float, plots: bool) -> dict:
    """Run once; the child's peak RSS (MiB), wall time and exit status."""
    cmd = [*hinf_cosim(), "run", str(system), "-o", str(out), "--stop", repr(stop), "--step", repr(step)]
    if not plots:
        cmd.append("--no-plots")
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode("utf-8", "replace") if proc.stderr else ""
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else {}
    return {
        "stop": stop, "step": step, "steps": summary.get("simulation", {}).get("steps"),
        "peak_rss_mib": usage.ru_maxrss / 1024.0,  # Linux: kilobytes
        "wall_s": wall, "exit": proc.returncode, "status": summary.get("status"),
        "results_csv_mib": (out / "results.csv").stat().st_size / 2**20 if (out / "results.csv").exists() else None,
        "stderr": err.strip()[-500:],
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--system", type=Path, default=None, help="system file (default: the closed-form loop)")
    parser.add_argument("--stops", type=float, nargs="+", default=[40.0, 4000.0], metavar="T",
                        help="stop times; the first is the baseline (default: 40 4000)")
    parser.add_argument("--step", type=float, default=0.001, help="communication step (default 0.001)")
    parser.add_argument("--no-plots", action="store_true", help="run without the PNG plots")
    parser.add_argument("--target", type=float, default=1.2, help="allowed ratio of peaks (default 1.2)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="hinf-cosim-memory-") as tmp:
        work = Path(tmp)
        system = args.system.resolve() if args.system else closed_form_system(work)
        rows = [peak_rss(system, work / f"out-{i}", stop, args.step, not args.no_plots)
                for i, stop in enumerate(args.stops)]
    base = rows[0]["peak_rss_mib"]
    ok = all(r["exit"] == 0 for r in rows) and all(r["peak_rss_mib"] <= args.target * base for r in rows)
    if args.json:
        print(json.dumps({"rows": rows, "target": args.target, "ok": ok}, indent=2))
    else:
        print(f"hinf-cosim run, step {args.step:g} s, {'no plots' if args.no_plots else 'with plots'}; "
              f"system {args.system or 'closed-form OrchConst -> OrchIntegrator'}")
        for r in rows:
            print(f"  stop {r['stop']:>8g} s  {r['steps'] or 0:>10,} steps  peak RSS {r['peak_rss_mib']:7.1f} MiB "
                  f"({r['peak_rss_mib'] / base:.3f}x)  wall {r['wall_s']:7.1f} s  results.csv "
                  f"{r['results_csv_mib'] or 0:8.1f} MiB  exit {r['exit']}")
            if r["exit"] != 0:
                print(f"    {r['stderr']}")
        print(f"target: every peak within {args.target:g}x of the first: {'met' if ok else 'NOT met'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
