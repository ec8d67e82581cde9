"""Independent jobs on the machine's cores, in forked worker processes.

casadi holds the GIL through an IPOPT solve, so threads do not overlap two
searches; processes do. A job is a callable ``job(tick)``; ``tick(*values)``
reports progress with picklable values. Each job runs in a child forked from
this process, so it sees this process's state at the fork (its caches
included) and nothing of the other jobs, and its result comes back pickled.
The results are those of the same jobs run one after another in a fresh copy
of this process: only the wall time changes.

Processes are forked only where that is safe: where ``fork`` exists, from a
process that is not a daemon (a pool's worker may not have children), runs
no other thread (a fork copies locks another thread may hold) and has not
started numba's thread pool (GNU OpenMP terminates a forked child; a
simulation shared among numba's threads starts it, a small one run by the
kernel compiled ahead of time does not: ``dobopt.ahead``). Otherwise, and
for one worker or one job, the jobs run here, in order.

The children ignore Ctrl-C: an interrupt, an error in a job or a dead child
stops every child at once and is raised here (``WorkerDied`` for a child that
ended without a result, e.g. killed for memory).

A **standby** (``standby(prepare)``) is one child forked now that runs
``prepare()`` (an import, a compiled kernel loaded, figures drawn) while this
process does other work, then one call this process hands it later: what the
call would spend getting ready overlaps the work before it, and with
``call.start`` the call overlaps the work after it.

Nothing here knows about designs; ``dobopt.designs`` and ``dobopt.tradeoff``
split their families into jobs (``dobopt.observers.nesting_groups``).
"""

from __future__ import annotations

import contextlib
import contextvars
import importlib
import multiprocessing
import os
import pickle
import queue
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.reduction import ForkingPickler
from typing import TypeVar

from .checks import check_int

__all__ = ["MAX_WORKERS", "WorkerDied", "cores", "run", "standby", "when_idle"]

T = TypeVar("T")
MAX_WORKERS = 256
_POLL_S = 0.05  # how often the parent looks at its children while it waits for a message
# Inside ``when_idle``: what starts its standby, called by ``run`` when one of its workers has no job left to start
_IDLE: contextvars.ContextVar[Callable[[], object] | None] = contextvars.ContextVar("dobopt_idle", default=None)


class WorkerDied(RuntimeError):
    """A worker process ended without a result (killed, out of memory)."""


def _died(exitcode: int) -> WorkerDied:
    how = f"signal {-exitcode}" if exitcode < 0 else f"exit status {exitcode}"
    return WorkerDied(f"a worker process died ({how}): killed, or out of memory?")


def cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _can_fork() -> bool:
    if "fork" not in multiprocessing.get_all_start_methods() or multiprocessing.current_process().daemon:
        return False
    if threading.active_count() > 1:
        return False
    numba_threads = sys.modules.get("numba.np.ufunc.parallel")
    return numba_threads is None or getattr(numba_threads, "_is_initialized", True) is False


def _with_origin(exc: BaseException, where: str) -> BaseException:
    """``exc`` with the child's own traceback as a note: re-raised in the parent, it would show only the parent's."""
    import traceback

    exc.add_note(f"raised in {where}, a worker process:\n" + "".join(traceback.format_tb(exc.__traceback__)).rstrip())
    return exc


def _child(job: Callable, i: int, messages) -> None:
    """Run job ``i`` in a forked child; its ticks, its result or its error go to ``messages``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what an interrupt stops
    try:
        result = ("done", i, job(lambda *values: messages.put(("tick", values))))
    except BaseException as exc:  # noqa: BLE001  (every failure goes to the parent, which raises it)
        result = ("error", i, _with_origin(exc, f"job {i}"))
    try:  # the queue pickles in a thread of its own, where a failure would be lost: try it here first
        pickle.loads(ForkingPickler.dumps(result))
    except Exception:  # noqa: BLE001
        if result[0] == "done":  # a result that does not pickle (a python-control plant in a design): the
            result = ("here", i)  # parent runs the job itself
        else:
            result = ("error", i, RuntimeError(f"job {i}: {type(result[2]).__name__}: {result[2]}"))
    messages.put(result)


def run(
    jobs: Sequence[Callable[[Callable], T]],
    workers: int = 1,
    tick: Callable = lambda *values: None,
    preload: Sequence[str] = (),
) -> list[T]:
    """Every ``job(tick)``, in up to ``workers`` forked processes; the results in job order.

    Parameters
    ----------
    jobs : sequence of callables
        ``job(tick) -> result``; started in the order given (put the longest
        first). Neither a job nor its inputs are pickled (the children are
        forked); its result and its ticks' values are. A job whose result
        does not pickle (a design of a python-control plant) is run again
        here, so the results are those of a serial run whatever they hold.
    workers : int
        Most processes at once (1: every job here, in order).
    tick : callable
        Called here, in this process, for every ``tick(*values)`` of any job.
    preload : sequence of str
        Modules to import here before forking: what every job would
        otherwise import on its own (casadi, scipy), once instead of in each.

    Returns
    -------
    list
        The jobs' results, in job order. The first error of a job is raised
        here, after every child has been stopped; so is ``KeyboardInterrupt``.
    """
    jobs = list(jobs)
    n = min(len(jobs), check_int("workers", workers, 1, MAX_WORKERS))
    if n <= 1 or not _can_fork():
        return [job(tick) for job in jobs]
    for module in preload:
        importlib.import_module(module)
    context = multiprocessing.get_context("fork")
    messages = context.Queue()
    waiting, running, results = list(range(len(jobs))), {}, {}
    try:
        while waiting or running:
            while waiting and len(running) < n:
                i = waiting.pop(0)
                running[i] = context.Process(target=_child, args=(jobs[i], i, messages), daemon=True)
                running[i].start()
            if not waiting and len(running) < n and (idle := _IDLE.get()) is not None:
                idle()  # a worker's core is free for the rest of this run: ``when_idle``'s standby starts there
            try:
                kind, *rest = messages.get(timeout=_POLL_S)
            except queue.Empty:
                dead = [i for i, p in running.items() if p.exitcode is not None]
                if dead and messages.empty():  # a child that ended has flushed its messages: none left means no result
                    raise _died(running[dead[0]].exitcode) from None
                continue
            if kind == "tick":
                tick(*rest[0])
            elif kind == "error":
                raise rest[1]
            elif kind == "here":
                i = rest[0]
                running.pop(i).join()
                results[i] = jobs[i](tick)
            else:
                i, value = rest
                results[i] = value
                running.pop(i).join()
        return [results[i] for i in range(len(jobs))]
    finally:
        for p in running.values():  # an error, an interrupt or a dead child: stop the rest now
            p.terminate()
        for p in running.values():
            p.join()
        messages.close()


def _standby(prepare: Callable[[], None], conn, other_end, parent: int) -> None:
    """The standby child: ``prepare()``, then the one call the parent sends, its result or error sent back.

    ``prepare`` is only a warm-up: if it fails, the call still runs (and meets
    the same failure, if any, as it would in the parent). The child ends when
    the parent closes the pipe or is gone (killed without its cleanup).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    other_end.close()  # the parent's end: held here too, it would hide the parent's closing it
    try:
        prepare()
    except Exception:  # noqa: BLE001, S110  (a failed warm-up leaves the call to fail or not by itself)
        pass
    try:
        while not conn.poll(10 * _POLL_S):
            if os.getppid() != parent:  # the parent was killed: nobody will call
                return
        fn, args = conn.recv()
    except (EOFError, OSError):  # the parent closed the pipe: it did not need the call
        return
    try:
        result = ("done", fn(*args))
    except BaseException as exc:  # noqa: BLE001  (every failure goes to the parent, which raises it)
        result = ("error", _with_origin(exc, "the standby"))
    try:
        pickle.loads(pickle.dumps(result))  # what the parent could not rebuild would be a confusing error there
    except Exception as exc:  # noqa: BLE001
        what = f"{type(result[1]).__name__}: {result[1]}" if result[0] == "error" else f"{type(exc).__name__}: {exc}"
        result = ("error", RuntimeError(f"standby: {what}"))
    conn.send(result)


class _Call:
    """``call(fn, *args)``: ``fn(*args)`` in the standby; ``call.start(fn, *args)`` sends it and returns ``result()``.

    ``result()`` waits for the value (or raises the call's error): what this
    process does between the two overlaps the call. ``here``: the calls run
    in this process (no child: ``prepare`` was not run).
    """

    def __init__(self, start: Callable[..., Callable[[], T]], here: Callable[[], bool]):
        self.start, self._here = start, here

    @property
    def here(self) -> bool:
        return self._here()

    def __call__(self, fn: Callable[..., T], *args) -> T:
        return self.start(fn, *args)()


def _at_once(fn: Callable[..., T], *args) -> Callable[[], T]:
    value = fn(*args)
    return lambda: value


@contextlib.contextmanager
def standby(prepare: Callable[[], None] | None) -> Iterator[_Call]:
    """A child forked now, getting ready with ``prepare()``; yields ``call(fn, *args)``, which runs there.

    ``call`` sends ``fn`` and ``args`` (pickled: ``fn`` a module-level
    function) to the child, which has run ``prepare()`` meanwhile (a warm-up:
    its failure is ignored), and returns ``fn(*args)`` from it; its error is
    raised here. ``call.start(fn, *args)`` sends the same and returns
    ``result()``, which waits for it: work here in between overlaps it.
    ``call`` (or ``call.start``) may be used once; ``call.here`` says there
    is no child (the arguments of a call that only a prepared child needs
    can then be left out). Without ``prepare``, where
    a fork is unsafe (see the module's notes), if ``fn`` or ``args`` do not
    pickle, or if the child is already gone when ``call`` is made, ``fn``
    runs here (at once, for ``start``); a child that dies during the call is
    ``WorkerDied``. On leaving the block the child ends (it is stopped if it
    is still running: an interrupt, an error).
    """
    if prepare is None or not _can_fork():
        yield _Call(_at_once, lambda: True)
        return
    context = multiprocessing.get_context("fork")
    mine, theirs = context.Pipe()  # a pipe, not a queue: no feeder thread here, so later forks stay safe
    child = context.Process(target=_standby, args=(prepare, theirs, mine, os.getpid()), daemon=True)
    child.start()
    theirs.close()
    used = []

    def start(fn: Callable[..., T], *args) -> Callable[[], T]:
        if used:
            raise RuntimeError("standby: call may be used once")
        used.append(fn)
        try:
            data = ForkingPickler.dumps((fn, args))
        except Exception:  # noqa: BLE001  (what cannot be pickled, e.g. a python-control plant, runs here)
            data = None
        if data is None or child.exitcode is not None:  # or gone before it was needed: nothing forks after this
            return _at_once(fn, *args)
        try:
            mine.send_bytes(data)
        except OSError:  # the child is gone and its end of the pipe with it
            child.join()
            raise _died(child.exitcode) from None

        def result() -> T:
            while not mine.poll(_POLL_S):
                if child.exitcode is not None and not mine.poll():
                    raise _died(child.exitcode)
            try:
                kind, value = mine.recv()
            except (EOFError, OSError):  # the child ended without an answer
                child.join()
                raise _died(child.exitcode) from None
            if kind == "error":
                raise value
            return value

        return result

    try:
        yield _Call(start, lambda: False)
    except BaseException:  # an interrupt or an error: stop the child now
        child.terminate()
        raise
    finally:
        mine.close()  # an idle child sees the end of the pipe and returns
        child.join(timeout=20 * _POLL_S)
        if child.exitcode is None:
            child.terminate()
            child.join()


@contextlib.contextmanager
def when_idle(prepare: Callable[[], None] | None) -> Iterator[_Call]:
    """``standby(prepare)``, forked only once a worker of a ``run`` in the block is idle, or at the call.

    Work that may wait (figures to draw) starts where a pool of ``run``
    leaves a core free (it has fewer jobs left than workers) instead of
    sharing the cores with the jobs; if no pool does, the standby is forked
    at the first use of ``call`` (``call.start``: its ``prepare()`` and the
    call then overlap what this process does next). Yields ``call`` as
    ``standby`` does; ``call.here`` forks the standby if it is not yet.
    """
    with contextlib.ExitStack() as stack:
        started: list[_Call] = []

        def begin() -> _Call:
            if not started:
                started.append(stack.enter_context(standby(prepare)))
            return started[0]

        token = _IDLE.set(begin)
        try:
            yield _Call(lambda fn, *args: begin().start(fn, *args), lambda: begin().here)
        finally:
            _IDLE.reset(token)
