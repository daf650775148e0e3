"""How many BLAS threads the native solver uses: :func:`solver_threads`, a context-managed limit.

The interior-point iteration is a long sequence of small and medium BLAS /
LAPACK calls (the Schur complement's products, its ``m x m`` Cholesky, the
``p x p`` inverses and eigenvalues).  OpenBLAS threads busy-wait between
calls; on a shared machine they compete with every other process for the
cores, and each call waits for its slowest thread.  So the solver pins the
BLAS pools for the duration of one solve:

- ``HINF_COSIM_SOLVER_THREADS`` (or the ``threads`` argument of
  :func:`~fmu_controller.sdp.solve_formulation_native`) forces a count;
- otherwise one thread when the Schur complement has fewer than
  :data:`MULTITHREAD_MIN_UNKNOWNS` rows, else as many as the CPUs this
  process may run on (``os.sched_getaffinity``) that no other task wants
  (:func:`idle_cpus`), at most :data:`MAX_AUTO_THREADS`;
- never more than the limit already in effect (``OPENBLAS_NUM_THREADS=1`` in
  a sweep worker, an enclosing ``threadpool_limits``): the automatic choice
  only ever lowers the pools' thread count.

Nothing is changed at import; the pools are restored when the ``with`` block
exits.  The thread count does not change the solver's answers beyond
round-off (a BLAS reduction may be summed in another order).
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from typing import Any

__all__ = ["ENV_VAR", "MULTITHREAD_MIN_UNKNOWNS", "MAX_AUTO_THREADS", "available_cpus", "idle_cpus",
           "forced_threads", "choose_threads", "solver_threads"]

log = logging.getLogger(__name__)

#: Environment variable that forces the native solver's BLAS thread count (a positive integer).
ENV_VAR = "HINF_COSIM_SOLVER_THREADS"

#: Below this many scalar unknowns ``m`` (rows of the Schur complement) the solver runs on one BLAS thread.
#:
#: Measured on the development machine (2 vCPUs, KVM, OpenBLAS 0.3.31; docs/performance.md, "Synthesis
#: under load"), the Theorem 2 EVP of ``random_problem(n)``: at n = 5, 10, 20 (m = 150, 408, 1298) it took
#: 0.27 / 0.43 / 5.9 s on one thread and 2.1 / 1.9-5.0 / 46 s on two while one other process ran -- two
#: threads were 4-8x *slower*, every call waiting for the thread the scheduler had parked; at n = 30
#: (m = 2688) and n = 40 (m = 4578) with no other process running two threads gained nothing (29.2 s
#: against 29.0 s; 141.8 s against 133.2 s).  Only the ``m x m`` Cholesky alone gains (1.3-1.5x at
#: m = 4500), and its share of an iteration grows with m.  So no crossover exists on this machine up to
#: m = 4578: two or more threads are used only above it (m >= 5000, n >= 42, not measured), and only on
#: CPUs that no other task wants at the start of the solve (:func:`idle_cpus`).
MULTITHREAD_MIN_UNKNOWNS = 5000

#: The automatic choice uses at most this many threads (``os.sched_getaffinity`` caps it further).
MAX_AUTO_THREADS = 8

_controller: Any = None


def available_cpus() -> int:
    """The CPUs this process may run on (``os.sched_getaffinity``; ``os.cpu_count()`` where that is missing)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def idle_cpus() -> int:
    """The available CPUs not wanted by another runnable task now (``/proc/loadavg``'s running count, minus this one).

    A snapshot, not an average: a second thread only pays on a core nobody else wants.  Where
    ``/proc/loadavg`` cannot be read, every available CPU counts as idle.
    """
    cpus = available_cpus()
    try:
        with open("/proc/loadavg", encoding="ascii") as f:
            running = int(f.read().split()[3].split("/")[0])
    except (OSError, ValueError, IndexError):
        return cpus
    return max(1, cpus - max(0, running - 1))


def forced_threads(requested: int | None = None) -> int | None:
    """The forced count: ``requested`` if given, else :data:`ENV_VAR` if set, else None.

    Raises ``ValueError`` for a count that is not a positive integer.
    """
    if requested is None:
        raw = os.environ.get(ENV_VAR, "").strip()
        if not raw:
            return None
        try:
            requested = int(raw)
        except ValueError:
            raise ValueError(f"{ENV_VAR}={raw!r}: expected a positive integer") from None
        source = ENV_VAR
    else:
        source = "threads"
    if isinstance(requested, bool) or not isinstance(requested, int) or requested < 1:
        raise ValueError(f"{source}={requested!r}: expected a positive integer")
    return requested


def choose_threads(m: int, current: int | None = None, requested: int | None = None) -> int:
    """The BLAS thread count of one solve with ``m`` unknowns.

    ``current``: the limit the BLAS pools have now (None: unknown); the
    automatic choice never exceeds it.  ``requested`` (or :data:`ENV_VAR`)
    forces the count.
    """
    forced = forced_threads(requested)
    if forced is not None:
        return forced
    n = 1 if m < MULTITHREAD_MIN_UNKNOWNS else max(1, min(MAX_AUTO_THREADS, available_cpus(), idle_cpus()))
    if current is not None:
        n = min(n, max(1, current))
    return n


def _blas_controller() -> Any:
    """A threadpoolctl controller of the BLAS libraries loaded now (made on the first solve, then reused)."""
    global _controller
    if _controller is None:
        from threadpoolctl import ThreadpoolController  # type: ignore[import-untyped, unused-ignore]

        _controller = ThreadpoolController().select(user_api="blas")
    return _controller


@contextlib.contextmanager
def solver_threads(m: int, requested: int | None = None) -> Iterator[int]:
    """Limit the BLAS pools to :func:`choose_threads` ``(m, ...)`` threads inside the block; yield the count.

    The pools' previous limits are restored on exit (also on an exception).
    """
    ctl = _blas_controller()
    counts = [lib.num_threads for lib in ctl.lib_controllers]
    # The largest pool's count is the limit in effect: an explicit one (OPENBLAS_NUM_THREADS, an enclosing
    # threadpool_limits) applies to every pool, while a single-threaded build (SCS's bundled OpenBLAS) is 1 anyway.
    current = max(counts) if counts else None
    n = choose_threads(m, current, requested)
    log.debug("sdp: %d BLAS thread(s) for m = %d (pools at %s)", n, m, counts)
    if counts and all(c == n for c in counts):
        yield n
        return
    with ctl.limit(limits=n):
        yield n
