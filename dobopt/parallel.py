"""Independent jobs on the machine's cores, in forked worker processes.

casadi holds the GIL through an IPOPT solve, so threads do not overlap two
searches; processes do. A job is a callable ``job(tick)`` (``tick(*values)``
reports progress, with picklable values); it runs in a
child forked from this process, so it sees this process's state at the fork
(its caches included) and nothing of the other jobs, and its result comes
back pickled. The results are those of the same jobs run one after another
in a fresh copy of this process: only the wall time changes.

Processes are forked only where that is safe: where ``fork`` exists, in a
process that is not itself a daemon (a pool's worker may not have children)
and before numba has started its thread pool (a fork after that can hang the
child). Otherwise, and for one worker or one job, the jobs run here, in order.

Nothing here knows about designs; ``dobopt.designs`` and ``dobopt.tradeoff``
split their families into jobs (``dobopt.observers.nesting_groups``).
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import sys
from collections.abc import Callable, Sequence
from typing import TypeVar

from .checks import check_int

__all__ = ["MAX_WORKERS", "cores", "run"]

T = TypeVar("T")
MAX_WORKERS = 256

_JOBS: Sequence[Callable] = ()  # the jobs of the running pool: inherited by its forked workers
_TICKS = None  # their progress ticks, back to the parent


def cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _can_fork() -> bool:
    if "fork" not in multiprocessing.get_all_start_methods() or multiprocessing.current_process().daemon:
        return False
    numba_threads = sys.modules.get("numba.np.ufunc.parallel")
    return numba_threads is None or not getattr(numba_threads, "_is_initialized", False)


def _call(i: int):
    return _JOBS[i](_tick)


def _tick(*values) -> None:
    _TICKS.put(values)


def run(jobs: Sequence[Callable[[Callable], T]], workers: int = 1, tick: Callable = lambda *values: None) -> list[T]:
    """Every ``job(tick)``, in up to ``workers`` processes; the results in job order.

    Jobs are started in the order given: put the longest first. ``tick`` is
    called here, in this process, for every tick of any job, with its values.
    An exception in a job is raised here.
    """
    global _JOBS, _TICKS
    jobs = list(jobs)
    n = min(len(jobs), check_int("workers", workers, 1, MAX_WORKERS))
    if n <= 1 or not _can_fork():
        return [job(tick) for job in jobs]
    context = multiprocessing.get_context("fork")
    _JOBS, _TICKS = jobs, context.SimpleQueue()
    try:
        with concurrent.futures.ProcessPoolExecutor(n, mp_context=context) as pool:
            futures = [pool.submit(_call, i) for i in range(len(jobs))]
            pending = set(futures)
            while pending:
                _, pending = concurrent.futures.wait(pending, timeout=0.05)
                while not _TICKS.empty():
                    tick(*_TICKS.get())
            return [f.result() for f in futures]
    finally:
        _JOBS, _TICKS = (), None
