"""``hinf-cosim certify``: check a given gain K = [K1 K2] with Theorem 1."""

from __future__ import annotations

import argparse
import logging
import re

import numpy as np

from fmu_controller.controller_file import load_controller, save_controller
from fmu_controller.errors import InputError
from fmu_controller.model import check_magnitude
from fmu_controller.problem import TrackingProblem
from fmu_controller.synthesis import CertifyOptions, certification_to_controller_spec, certify
from hinf_cosim.commands._design_args import (
    _fmt_num,
    accept_negative_values,
    add_design_arguments,
    fmt_exact,
    load_with_overrides,
    print_human,
    print_json,
    require_output_ok,
    say_solver_failed,
    solve_options,
)
from hinf_cosim.exit_codes import ExitCode
from hinf_cosim.outputs import check_output_file

log = logging.getLogger(__name__)

_HELP = """\
Certify a given state feedback u = K1 x + K2 xr with Theorem 1 (LMIs (15)+(8)):
at the gamma of --gamma or the file's [design] gamma, or, with --optimal (or no
gamma anywhere), find the smallest gamma Theorem 1 certifies for that K.  The
LMIs are re-evaluated with numpy at the solver's point; only a positive margin
is "certified".  The --optimal level is confirmed by feasibility: --gamma at it
certifies, 0.99 times it does not (docs/certificate.md).  Levels must lie in
the supported range [1e-06, 1e+06].

The gain comes from a controller file (--controller) or from --gains: the full
K = [K1 K2], one row per control input, rows separated by ';', entries by
spaces or commas.  -o writes a controller file for the gain with its
certificate, so published or hand-tuned gains can be exported as FMUs too.

examples:
  hinf-cosim certify examples/cstr.toml --gains "-142.4924 -157.075 581.1610 17.8439"
  hinf-cosim certify examples/cstr.toml --controller controller.json --optimal --json

exit codes: 0 certified, 1 not certified, 2 bad input.
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "certify", help="certify a given K = [K1 K2] with Theorem 1",
        description=_HELP, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    accept_negative_values(parser)
    add_design_arguments(parser, optimal_help="find the smallest gamma Theorem 1 certifies for K")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--controller", default=None, metavar="controller.json", help="controller file with K1, K2")
    source.add_argument("--gains", default=None, metavar='"K ROW; ..."',
                        help="K = [K1 K2]: rows separated by ';', entries by spaces or commas")
    parser.set_defaults(func=run)


def parse_gains(text: str, m: int, N: int, n: int) -> np.ndarray:
    """Parse ``--gains`` into an ``m x N`` array, or raise :class:`InputError` naming what was expected."""
    expect = f"{m} row(s) of {N} numbers ([K1 K2] with n = {n} plant and {N - n} reference states)"
    rows = [r for r in text.split(";")]
    if any(r.strip() == "" for r in rows):
        raise InputError(f"--gains {text!r}: empty row; expected {expect}, rows separated by ';'")
    parsed = []
    for row in rows:
        entries = [e for e in re.split(r"[\s,]+", row.strip()) if e]
        try:
            vals = [float(e) for e in entries]
        except ValueError:
            bad = next(e for e in entries if not _is_float(e))
            raise InputError(f"--gains: {bad!r} is not a number; expected {expect}") from None
        parsed.append(vals)
    if any(len(r) != N for r in parsed) or len(parsed) != m:
        got = f"{len(parsed)} row(s) of {', '.join(str(len(r)) for r in parsed)} numbers"
        raise InputError(f"--gains: expected {expect}, got {got}")
    K = np.array(parsed, dtype=float)
    if not np.all(np.isfinite(K)):
        raise InputError(f"--gains: expected finite numbers, got {text!r}")
    check_magnitude(K, "--gains")
    return K


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _gain(args: argparse.Namespace, problem: TrackingProblem) -> np.ndarray:
    m, n, nr = problem.plant.m, problem.plant.n, problem.reference.nr
    if args.gains is not None:
        return parse_gains(args.gains, m, n + nr, n)
    spec = load_controller(args.controller)
    if spec.K1.shape != (m, n) or spec.K2.shape != (m, nr):
        raise InputError(
            f"{args.controller}: K1 is {spec.K1.shape[0]}x{spec.K1.shape[1]} "
            f"and K2 {spec.K2.shape[0]}x{spec.K2.shape[1]}; "
            f"expected {m}x{n} and {m}x{nr} for {args.problem}"
        )
    ref = problem.reference
    if spec.Ar.shape != ref.Ar.shape or not (
        np.allclose(spec.Ar, ref.Ar) and np.allclose(spec.Br, ref.Br) and np.allclose(spec.Cr, ref.Cr)
    ):
        log.warning("%s: its reference model differs from the problem's; certifying K with the problem's",
                    args.controller)
    return np.hstack([spec.K1, spec.K2])


def run(args: argparse.Namespace) -> int:
    require_output_ok(args.output)
    check_output_file(args.output)  # before the work: a directory, symlink or unwritable place is refused
    problem = load_with_overrides(args)
    K = _gain(args, problem)
    result = certify(problem, K, CertifyOptions(optimal=args.optimal, solve=solve_options(args)))
    d = result.to_dict()
    written = None
    if args.output is not None:
        if result.certified:
            written = str(save_controller(certification_to_controller_spec(problem, result), args.output))
        else:
            log.warning("not writing %s: the gain is not certified", args.output)
    d["output"] = written
    if args.json:
        print_json(d)
    else:
        how = "minimum gamma (EVP)" if result.optimal else f"at gamma = {_fmt_num(result.gamma)}"
        print_human(
            f"{problem.name or args.problem}: Theorem 1 (15)+(8), {how}, k = {result.k:g}",
            d,
            [
                ("gamma", f"{_fmt_num(result.gamma)} (checked)"),
                ("gamma_certified", fmt_exact(result.gamma_certified)),
                ("gamma/k", f"{_fmt_num(d['gamma_over_k'])} (attenuation from r alone, w = 0)"),
                *([("wrote", written)] if written else []),
            ],
        )
    say_solver_failed("certify", result.status, result.report)
    return ExitCode.OK if result.certified else ExitCode.FAILED
