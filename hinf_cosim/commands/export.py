"""``hinf-cosim export``: turn a controller file into a controller FMU."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fmu_controller.controller_file import load_controller
from fmu_controller.controller_fmu import controller_variable_names, export_controller
from fmu_controller.errors import InputError
from hinf_cosim.exit_codes import ExitCode

_HELP = """\
Build an FMI 2.0 co-simulation FMU (Python-backed, pythonfmu) from a controller
file written by `hinf-cosim synthesize -o` or `certify -o`.

The FMU has inputs x[1..n] (plant state), r[1..p] (reference), y[1..l] (plant
output); outputs u[..] = K1 x + K2 xr, yr[..] = Cr xr, e[..] = yr - y and the
reference state xr[..]; tunable parameters K1[i,j], K2[i,j], Ar[i,j], Br[i,j],
Cr[i,j] and the initial reference state xr0[i].  The built FMU is checked with
fmpy's validator before it is written.

example:
  hinf-cosim export controller.json -o controller.fmu
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "export", help="build the controller FMU from a controller file",
        description=_HELP, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("controller", type=Path, help="controller file (JSON) from synthesize/certify")
    parser.add_argument("-o", "--output", type=Path, default=Path("controller.fmu"),
                        help="FMU to write (default: controller.fmu)")
    parser.add_argument("--xr0", default=None, metavar="V1,V2,...",
                        help="initial reference state, comma separated (default: zeros)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    spec = load_controller(args.controller)
    xr0 = None
    if args.xr0 is not None:
        try:
            xr0 = [float(v) for v in args.xr0.split(",")]
        except ValueError as exc:
            raise InputError(f"--xr0 {args.xr0!r}: expected {spec.nr} comma-separated numbers") from exc
    path = export_controller(spec, args.output, xr0=xr0)
    names = controller_variable_names(spec)
    if args.json:
        print(json.dumps({"fmu": str(path), "variables": names}))
    else:
        print(f"wrote {path}: inputs {', '.join(names['x'] + names['r'] + names['y'])}; "
              f"outputs {', '.join(names['u'] + names['yr'] + names['e'] + names['xr'])}")
    return ExitCode.OK
