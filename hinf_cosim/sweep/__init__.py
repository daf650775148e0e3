"""Sweeps: many designs and scenarios of one closed loop, run on Dask (``hinf-cosim sweep``).

- :mod:`~hinf_cosim.sweep.spec`: the sweep file (axes over ``design.*`` and
  ``instance.variable``) and the expansion into points;
- :mod:`~hinf_cosim.sweep.plan`: the checks against the base system, its FMUs
  and the problem; the distinct designs;
- :mod:`~hinf_cosim.sweep.tasks`: what a worker runs (a design, a point);
- :mod:`~hinf_cosim.sweep.engine`: the Dask execution (LocalCluster or an
  existing scheduler), points.csv, ``--resume``, Ctrl-C;
- :mod:`~hinf_cosim.sweep.report`: report.md and the summary plots.

Typical use::

    from hinf_cosim.sweep import SweepOptions, load_sweep, run_sweep
    result = run_sweep(load_sweep("examples/sweep_cstr.toml"), "out", SweepOptions(workers=2))

Documented in docs/sweeps.md.
"""

from hinf_cosim.sweep.engine import SweepOptions, SweepProgress, SweepResult, default_workers, open_client, run_sweep
from hinf_cosim.sweep.plan import Plan, make_plan
from hinf_cosim.sweep.spec import Axis, AxisKind, Point, SweepSpec, expand_points, load_sweep, parse_sweep

__all__ = [
    "run_sweep", "SweepOptions", "SweepResult", "SweepProgress", "default_workers", "open_client",
    "load_sweep", "parse_sweep", "expand_points", "SweepSpec", "Axis", "AxisKind", "Point", "make_plan", "Plan",
]
