"""Build the base closed loop of ``examples/sweep_cstr.toml``: the FMUs and the system file.

    python examples/sweep_cstr_build.py            # into examples/build/sweep_cstr/

writes the CSTR plant, the sine reference (eq. 33), the noise source (amplitude
0.01) and a controller FMU (the paper's k = 8 gains: a placeholder, since the
sweep rebuilds the ``ctrl`` instance from its own design) and the system file
``system.toml`` (40 s at 1 ms, the metrics with the sector region), all written
by :func:`hinf_cosim.demo.build_cstr_loop`.  Then:

    hinf-cosim sweep examples/sweep_cstr.toml -o sweep-cstr
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hinf_cosim.demo import LoopOptions, build_cstr_loop, paper_controller


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "build" / "sweep_cstr",
                        help="directory for the FMUs and system.toml (default: examples/build/sweep_cstr)")
    args = parser.parse_args(argv)
    system = build_cstr_loop(args.out, paper_controller(8), LoopOptions(stop=40.0, step=0.001, transient=5.0))
    print(system)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
