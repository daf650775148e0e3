"""Benchmark: EVP synthesis time against the state dimension (issue 2).

Seeded random delayed unified models with n plant states, L = n/2 sector
nonlinearities, one input, one disturbance and a 2-state reference model.
For each n the EVP of Theorem 2 is solved (minimum gamma) and the design
point re-checked with numpy; build, solve and check times of the design are
reported separately ("solves" counts solver calls), then the Theorem 1
re-certification ("recert") and the total.  Modes: ``naive`` is the
straightforward transcription (cvxpy + Clarabel defaults, EVP only, no
re-certification) for the "before" column; ``clarabel`` runs
``synthesize(optimal=True)`` with Clarabel only; ``dense`` with the native
solver but its old dense Schur complement; ``default`` as shipped (native
solver with the structured Schur complement, fallback on).  ``p`` is the size
of LMI (17), ``m`` the number of scalar unknowns.  Run::

    python benchmarks/synthesis.py                 # n = 2 5 10 20; slow modes up to n = 10
    python benchmarks/synthesis.py --n 20 --slow-max-n 20 --modes dense default
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fmu_controller.problem import TrackingProblem  # noqa: E402
from tests.support.problems import random_problem  # noqa: E402



def _naive(problem: TrackingProblem) -> dict:
    """The "before" column: Theorem 2's EVP straight through cvxpy + Clarabel's defaults, then the numpy check."""
    import cvxpy as cp

    from fmu_controller import lmi
    from fmu_controller.augmented import augment
    from fmu_controller.solver import _pose

    t0 = time.perf_counter()
    form = lmi.theorem2(augment(problem))
    prob, cvars, g, _tau, _margin = _pose(form, None, 1e-7, False, float("inf"))
    t1 = time.perf_counter()
    prob.solve(solver=cp.CLARABEL)
    t2 = time.perf_counter()
    chk = lmi.check_point(form, {k: v.value for k, v in cvars.items()}, g.value)
    t3 = time.perf_counter()
    return {"gamma": float(np.sqrt(g.value)), "build": t1 - t0, "solve": t2 - t1, "check": t3 - t2,
            "design": t3 - t0, "recert": float("nan"), "total": t3 - t0, "margin": chk.margin,
            "certified": chk.holds, "solves": 1}


def _pipeline(problem: TrackingProblem, mode: str) -> dict:
    """``synthesize(optimal=True)``: EVP, well-centred point at 1.01 gamma_min, numpy check, Theorem 1 re-certification.

    ``default``: the default options (native first, fallback on).  ``clarabel``: Clarabel only.
    ``dense``: the native solver with its old dense Schur complement (probed coefficients), for the
    same-run before/after of the structured one.
    """
    from unittest import mock

    from fmu_controller import sdp
    from fmu_controller.synthesis import SolveOptions, Solver, SynthesisOptions, synthesize

    solve = SolveOptions() if mode == "default" else SolveOptions(solver=Solver(
        "native" if mode == "dense" else mode), fallback=False)
    options = SynthesisOptions(optimal=True, solve=solve)
    t0 = time.perf_counter()
    if mode == "dense":
        with mock.patch.object(sdp, "formulation_structured", side_effect=TypeError("benchmark: dense path")):
            res = synthesize(problem, options)
    else:
        res = synthesize(problem, options)
    total = time.perf_counter() - t0
    d = res.design
    recert = res.certification.time_s if res.certification else 0.0
    return {"gamma": res.gamma or float("nan"), "build": d.build_s, "solve": d.solve_s, "check": d.check_s,
            "design": total - recert, "recert": recert, "total": total, "margin": res.margin,
            "certified": res.certified, "solves": len(d.attempts)}


def main(argv=None) -> int:
    import logging

    from fmu_controller.solver import load_backend

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[2, 5, 10, 20])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--modes", nargs="+", default=["naive", "clarabel", "dense", "default"],
                    choices=["naive", "clarabel", "dense", "default"],
                    help="naive: EVP via cvxpy + Clarabel defaults (before); clarabel: synthesize() with Clarabel only; "
                         "dense: native solver with the dense Schur complement; default: synthesize() as shipped")
    ap.add_argument("--slow-max-n", type=int, default=10,
                    help="run naive / clarabel / dense only up to this n (default 10; larger ones take minutes)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    load_backend()
    print(f"{'n':>3} {'p':>4} {'m':>5} {'mode':>8} {'gamma':>9} {'build s':>8} {'solve s':>8} {'check s':>8} "
          f"{'design s':>8} {'recert s':>8} {'total s':>8} {'solves':>6} {'margin':>9} {'cert':>5}")
    for n in args.n:
        problem = random_problem(n, seed=args.seed)
        N, L = n + 2, max(1, n // 2)
        size = 4 * N + L + 2 + 1
        m = 5 * N * (N + 1) // 2 + L + N + 1
        for mode in args.modes:
            if mode != "default" and n > args.slow_max_n:
                print(f"{n:>3} {size:>4} {m:>5} {mode:>8}   (skipped: n > --slow-max-n {args.slow_max_n})", flush=True)
                continue
            r = _naive(problem) if mode == "naive" else _pipeline(problem, mode)
            print(f"{n:>3} {size:>4} {m:>5} {mode:>8} {r['gamma']:>9.4g} {r['build']:>8.2f} {r['solve']:>8.2f} "
                  f"{r['check']:>8.3f} {r['design']:>8.2f} {r['recert']:>8.2f} {r['total']:>8.2f} {r['solves']:>6} "
                  f"{r['margin']:>9.2e} {str(r['certified']):>5}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
