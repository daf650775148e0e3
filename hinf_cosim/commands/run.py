"""``hinf-cosim run``: co-simulate the FMUs of a system file (a thin layer over :mod:`orchestrator`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from orchestrator import Algorithm, FmuCallError, ProgressBar, SystemFileError, load_system, run_system

from hinf_cosim.exit_codes import ExitCode


_HELP = """\
Step the FMUs of a system file together (FMI 2.0 co-simulation through fmpy),
log the signals and measure the tracking metrics.

A system file (TOML, paths relative to it) names the FMU instances, their
start values, the connections, the signals to log and the time grid:

  connections = ["plant.x[1] -> ctrl.x[1]", "plant.x[2] -> ctrl.x[2]",
                 "plant.y[1] -> ctrl.y[1]", "ref.y -> ctrl.r[1]",
                 "ctrl.u[1] -> plant.u[1]"]
  log = ["plant.y[1]", "ctrl.yr[1]", "ctrl.e[1]"]      # default: every output

  [simulation]
  stop = 40.0
  step = 0.001
  algorithm = "gauss-seidel"                         # or "jacobi"

  [fmus.plant]
  path = "cstr.fmu"
  start = { tau0 = 0.1, "w[1]" = 0.0 }               # parameters, unconnected inputs

  [fmus.ctrl]
  path = "controller.fmu"

  [fmus.ref]
  path = "sine.fmu"

  [metrics]                                          # optional
  error = ["ctrl.e[1]"]
  reference = ["ref.y"]
  T = 0.01
  k = 8
  gamma_certified = 0.83
  transient = 10.0

Gauss-Seidel (default) steps the FMUs in an order that respects direct
feedthrough, so the controller's u at t uses the plant's x at t; Jacobi uses
every output of the previous communication point (one step of lag per FMU).

Writes OUTDIR/results.csv (time and the logged signals, headed
instance.variable), OUTDIR/summary.json (system, versions, seeds, wall time,
metrics, how the run ended), OUTDIR/system.toml (the system as run) and PNG
plots.  A failing FMU or Ctrl-C still leaves the log up to the last completed
step.  A progress bar is shown on a terminal only.

exit codes: 0 done, 1 an FMU failed (log kept), 2 bad system file or missing FMU,
130 interrupted (log kept).

example:
  hinf-cosim run hinf-cosim-demo/runs/k8-designed-sine/system.toml -o rerun --stop 10
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "run", help="co-simulate the FMUs of a system file",
        description=_HELP, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("system", type=Path, help="system file (TOML)")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR",
                        help="directory for results.csv, summary.json and the plots")
    parser.add_argument("--stop", type=float, default=None, metavar="T", help="override simulation.stop")
    parser.add_argument("--step", type=float, default=None, metavar="H",
                        help="override simulation.step (the communication step)")
    parser.add_argument("--algorithm", choices=[a.value for a in Algorithm], default=None,
                        help="override simulation.algorithm")
    parser.add_argument("--timing", action="store_true",
                        help="split the time inside FMU calls from the master's own (small overhead)")
    parser.add_argument("--no-plots", action="store_true", help="do not write the PNG plots")
    parser.add_argument("--json", action="store_true", help="print summary.json on stdout")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        spec = load_system(args.system)
        spec = spec.with_simulation(
            stop=args.stop, step=args.step,
            algorithm=None if args.algorithm is None else Algorithm.parse(args.algorithm, "--algorithm"),
        )
    except SystemFileError as exc:
        print(f"hinf-cosim run: error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    progress = ProgressBar(sys.stderr)
    try:
        report = run_system(spec, args.output, timing=args.timing, progress=progress, plots=not args.no_plots)
    except SystemFileError as exc:
        print(f"hinf-cosim run: error: {exc}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except FmuCallError as exc:
        report = getattr(exc, "report", None)
        print(f"hinf-cosim run: {exc}", file=sys.stderr)
        if report is not None:
            _print_report(report, args, sys.stderr)
        return ExitCode.FAILED
    except KeyboardInterrupt as exc:
        report = getattr(exc, "report", None)
        print("hinf-cosim run: interrupted", file=sys.stderr)
        if report is not None:
            _print_report(report, args, sys.stderr)
        return ExitCode.INTERRUPTED
    _print_report(report, args, sys.stdout)
    return ExitCode.OK


def _print_report(report, args: argparse.Namespace, stream) -> None:
    if args.json:
        print(json.dumps(report.summary, indent=2), file=sys.stdout)
        return
    traj = report.trajectory
    t_end = traj.times[-1] if len(traj) else float("nan")
    line = f"{report.status}: {max(0, len(traj) - 1)} steps to t = {t_end:g}"
    if report.stats is not None:
        line += f" in {report.stats.wall_s:.2f} s ({report.stats.steps_per_s:,.0f} steps/s in the loop"
        if report.stats.master_s is not None:
            line += f"; master's own {100 * report.stats.master_s / report.stats.loop_s:.1f}%"
        line += ")"
    print(line, file=stream)
    print(f"wrote {', '.join(str(p) for p in report.files)}", file=stream)
    m = report.metrics
    if m is not None:
        for s in m.signals:
            print(f"  {s.name}: RMS {s.rms:.4g}, max |e| {s.max_abs:.4g}; after {m.transient:g} s: "
                  f"RMS {s.rms_after:.4g}, max |e| {s.max_abs_after:.4g}, mean {s.mean_after:.4g}", file=stream)
        if m.energy_ratio is not None:
            gamma = "" if m.gamma_certified is None else f" (certified gamma {m.gamma_certified:.4g})"
            print(f"  energy ratio sqrt(int e'Te / int v'v) = {m.energy_ratio:.4g}{gamma}", file=stream)
        for r in m.region:
            where = "stayed inside" if r.inside else (
                f"outside for {r.time_outside:.3g} s in all, first at t = {r.first_exit_time:g}, "
                f"last at t = {r.last_outside_time:g}")
            print(f"  {r.name} in [{r.low:g}, {r.high:g}]: min {r.min:.4g}, max {r.max:.4g}, {where}", file=stream)
