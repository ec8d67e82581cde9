"""Monte Carlo validation: how a design holds over the spread of real machines.

A ``[montecarlo]`` table of a problem file (or ``MonteCarloSettings``) says
which quantities vary from unit to unit and how (``Variation``: uniform,
normal or log-normal, optionally truncated to bounds); ``montecarlo`` draws
``samples`` machines, simulates each in one of the problem's scenarios with
the quantised simulator (``dobopt.simulate``, one batched kernel call per
chunk of samples), and summarises the spread (``dobopt.montecarlo_store``).

Chunks run on a dask.distributed cluster: a LocalCluster of one process per
core by default, or an existing scheduler. Chunk ``c`` covers samples
``c*chunk .. (c+1)*chunk - 1`` and draws them from its own generator,
``SeedSequence(seed, spawn_key=(c,))``, so the results depend on the seed and
the chunk size only, never on how many workers ran them or in which order.
Each finished chunk is written to the store as one Parquet file, so an
interrupted run resumes where it stopped.

dask and pyarrow are imported only when a run starts: ``import dobopt`` stays
light.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import itertools
import math
import os
import tempfile
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .checks import check_range
from .loop import Loop
from .model import Problem
from .montecarlo_settings import (
    DISTRIBUTIONS,
    VARIABLES,
    MonteCarloSettings,
    Variation,
    check_settings,
    nominal_value,
    parse_montecarlo,
    vary_kind,
)
from .plants import Plant
from .scenarios import SCENARIOS
from .simulate import simulate

__all__ = [
    "VARIABLES",
    "DISTRIBUTIONS",
    "METRICS",
    "Variation",
    "MonteCarloSettings",
    "MonteCarloPlan",
    "check_settings",
    "parse_montecarlo",
    "run_chunk",
    "run_sample",
    "replay",
    "montecarlo",
    "auto_chunk",
    "design_from_json",
]

# name: (unit, domain (lo, hi, lo_open), what it changes)
METRICS = ("peak_error_rad", "rms_error_rad", "chatter_nm", "steady_error_rad")
MAX_SAMPLES = 10**8  # machines per run: bounded work (a chunk list of at most ~1e5-1e8 entries)
TARGET_CHUNK_STEPS = 25_000_000  # scenario-steps per chunk: ~1 s of kernel on one core (2.5e7 steps/s)


def auto_chunk(kind, problem: Problem) -> int:
    """Samples per chunk for about ``TARGET_CHUNK_STEPS`` scenario-steps (a task of ~1 s).

    Task overhead on dask is a few ms, so it stays near 1 % of a chunk.
    """
    ts = problem.implementation.ts
    per_sample = int(round(kind.duration / ts)) * (len(kind.frequencies_hz) if kind.name == "sine" else 1)
    if kind.name == "bilateral":
        per_sample *= kind.substeps * 2
    return max(1, min(100_000, TARGET_CHUNK_STEPS // max(per_sample, 1)))


@dataclass(frozen=True)
class MonteCarloPlan:
    """Everything a chunk needs: the design, the scenario, the variations, the seed.

    Parameters
    ----------
    loop : Loop
        The design on the nominal problem.
    kind : scenario
        PositionScenario, SineScenario, StepScenario or BilateralScenario.
    settings : MonteCarloSettings
    samples : int
        Number of machines, 1 .. ``MAX_SAMPLES``.
    seed : int
        The run's seed, >= 0.
    """

    loop: Loop
    kind: object
    settings: MonteCarloSettings = field(default_factory=MonteCarloSettings)
    samples: int = 1000
    seed: int = 0

    def __post_init__(self):
        if not isinstance(self.loop, Loop) or not self.loop.discrete:
            raise ValueError("montecarlo: the design must be a discrete dobopt.Loop")
        if self.kind.name != self.settings.scenario:
            raise ValueError(
                f"montecarlo: scenario {self.kind.name!r} differs from settings.scenario {self.settings.scenario!r}"
            )
        for name, v, lo, hi in (("samples", self.samples, 1, MAX_SAMPLES), ("seed", self.seed, 0, 2**63 - 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ValueError(f"--{name} = {v!r} is out of range: allowed integers in [{lo}, {hi}]")
        check_settings(self.settings, self.loop.problem, self.kind)

    @property
    def chunk(self) -> int:
        """Samples per chunk."""
        return self.settings.chunk or auto_chunk(self.kind, self.loop.problem)

    @property
    def n_chunks(self) -> int:
        return -(-self.samples // self.chunk)

    @property
    def names(self) -> tuple[str, ...]:
        """The varied quantities, in the fixed order of ``VARIABLES`` (the order they are drawn in)."""
        given = {v.name for v in self.settings.variations}
        return tuple(n for n in VARIABLES if n in given)

    def draw(self, index: int) -> dict[str, np.ndarray]:
        """The varied values of chunk ``index``'s samples, from ``SeedSequence(seed, spawn_key=(index,))``."""
        first = index * self.chunk
        n = min(self.chunk, self.samples - first)
        rng = np.random.default_rng(np.random.SeedSequence(int(self.seed), spawn_key=(int(index),)))
        by_name = {v.name: v for v in self.settings.variations}
        out = {"sample": np.arange(first, first + n, dtype=np.int64)}
        for name in self.names:
            u = (np.floor(rng.random(n) * 2.0**52) + 0.5) / 2.0**52  # in (0, 1): inverse CDFs stay finite
            x = by_name[name].draw(u, nominal_value(name, self.loop.problem, self.kind))
            out[name] = np.rint(x).astype(np.int64) if name == "delay" else x
        return out

    def case(self, values: Mapping[str, float]) -> tuple[Loop, object]:
        """The design on the sampled machine, and its scenario."""
        problem = self.loop.problem
        plant, impl = problem.plant, problem.implementation
        pc = {}
        if "j_ratio" in values:
            if isinstance(plant, Plant):
                pc["j"] = float(values["j_ratio"]) * problem.nominal.jn
            else:
                f = float(values["j_ratio"]) * problem.nominal.jn / plant.j
                pc.update(j_motor=plant.j_motor * f, j_load=plant.j_load * f)
        if "kt_ratio" in values:
            pc["kt"] = float(values["kt_ratio"]) * problem.nominal.ktn
        if "friction" in values:
            pc["b" if isinstance(plant, Plant) else "b_motor"] = float(values["friction"])
        for name in ("stiffness", "damping"):
            if name in values:
                pc[name] = float(values[name])
        changes = {"plant": dataclasses.replace(plant, **pc)} if pc else {}
        if "delay" in values:
            changes["implementation"] = dataclasses.replace(impl, delay=int(values["delay"]))
        if changes:
            problem = dataclasses.replace(problem, **changes)
        return Loop(problem, self.loop.family, self.loop.params), vary_kind(self.kind, values)

    def scenarios(self, values: Mapping[str, float]) -> list[tuple[dict, object]]:
        """``[(labels, Scenario)]`` of one sampled machine (not for bilateral)."""
        loop, kind = self.case(values)
        out = kind.scenarios(loop, self.settings.quantise)
        if "encoder_offset" in values:  # the whole motion shifted against the encoder's counts
            e = float(values["encoder_offset"]) * loop.problem.implementation.quantum
            out = [
                (
                    lab,
                    dataclasses.replace(
                        sc,
                        theta0=sc.theta0 + e,
                        reference=dataclasses.replace(sc.reference, offset=sc.reference.offset + e),
                    ),
                )
                for lab, sc in out
            ]
        return out

    def to_dict(self) -> dict:
        from .problems import problem_to_dict

        return {
            "samples": int(self.samples),
            "seed": int(self.seed),
            "chunk": self.chunk,
            "design": {"family": self.loop.family.name, "params": dict(self.loop.params)},
            "problem": problem_to_dict(self.loop.problem),
            "scenario": {"name": self.kind.name, **dataclasses.asdict(self.kind)},
            "montecarlo": self.settings.to_dict(),
        }


def design_from_json(path: str | os.PathLike, pick: str | None = None) -> tuple[str, dict]:
    """``(family, params)`` of a design in a ``dobopt design --json`` file: ``pick`` by name, default the best."""
    from .designs import design_from_file

    d = design_from_file(path, pick)
    return d.family, d.params


def _row(results) -> tuple[float, float, float, float, bool, float]:
    """One sample's figures from its scenarios' results: the worst of each (NaN: none)."""
    nan = math.nan
    if any(r.diverged for r in results):
        return nan, nan, nan, nan, True, min(r.diverged_at_s for r in results if r.diverged)

    def worst(name, absolute=False):
        vals = [getattr(r, name) for r in results if getattr(r, name) is not None]
        return max(vals, key=abs) if absolute and vals else max(vals) if vals else nan

    steady = "steady_error_rad" if hasattr(results[0], "steady_error_rad") else "final_difference_rad"
    return worst("peak_error_rad"), worst("rms_error_rad"), worst("chatter_nm"), worst(steady, True), False, nan


def run_sample(plan: MonteCarloPlan, values: Mapping[str, float], series: bool = False):
    """One machine: ``([(0, labels, result)], {run: series})`` as ``kind.run`` gives them (the replay)."""
    if plan.kind.name == "bilateral":
        loop, kind = plan.case(values)
        return kind.run([loop], plan.settings.quantise, series)
    pairs = plan.scenarios(values)
    results, ser = simulate([sc for _, sc in pairs], range(len(pairs)) if series else ())
    return [(0, lab, r) for (lab, _), r in zip(pairs, results, strict=True)], ser


def replay(target: str, series: bool = False):
    """Re-run one stored sample, ``"DIR:INDEX"``: ``(plan, stored row, runs, series)`` (runs as ``kind.run``)."""
    from .montecarlo_store import Store, plan_from_manifest

    path, colon, index = str(target).rpartition(":")
    if not colon or not index.isdigit():
        raise ValueError(f"--replay {target!r}: write DIR:INDEX, e.g. mc/:17")
    store = Store(path)
    plan = plan_from_manifest(store.manifest)
    row = store.row(int(index))
    runs, ser = run_sample(plan, {k: row[k] for k in plan.names}, series)
    return plan, row, runs, ser


def run_chunk(plan: MonteCarloPlan, index: int) -> tuple[int, dict[str, np.ndarray]]:
    """Simulate chunk ``index``: ``(index, columns)``, one row per sample.

    Columns: ``sample``, the varied values (``MonteCarloPlan.names``), the
    figures of ``METRICS`` (the worst over a scenario's runs; NaN where
    diverged or undefined), ``diverged`` and ``diverged_at_s``. The
    single-axis scenarios of all the chunk's samples run as one batch.
    """
    values = plan.draw(index)
    n = len(values["sample"])
    rows_of = [{k: values[k][i] for k in plan.names} for i in range(n)]
    if plan.kind.name == "bilateral":
        per_sample = [[r for _, _, r in run_sample(plan, v)[0]] for v in rows_of]
    else:
        owners, batch = [], []
        for i, v in enumerate(rows_of):
            for _, sc in plan.scenarios(v):
                owners.append(i)
                batch.append(sc)
        results, _ = simulate(batch, threads=1)  # the cluster runs a process per core already
        per_sample = [[] for _ in range(n)]
        for i, r in zip(owners, results, strict=True):
            per_sample[i].append(r)
    table = np.array([_row(rs) for rs in per_sample], dtype=float).reshape(n, 6)
    cols = dict(values)
    for j, name in enumerate(METRICS):
        cols[name] = table[:, j]
    cols["diverged"] = table[:, 4].astype(bool)
    cols["diverged_at_s"] = table[:, 5]
    return index, cols


def _client(scheduler, workers):
    """``(client, cluster or None)``: a LocalCluster of processes unless given a scheduler or a Client."""
    from distributed import Client, LocalCluster

    if scheduler is not None and hasattr(scheduler, "submit"):
        return scheduler, None
    if scheduler is not None:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise ValueError(f"--scheduler {scheduler!r}: cannot connect ({exc})") from None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=":0", silence_logs=50
    )
    return Client(cluster), cluster


def montecarlo(
    loop: Loop,
    settings: MonteCarloSettings,
    samples: int,
    *,
    seed: int = 0,
    kind=None,
    out: str | os.PathLike | None = None,
    resume: bool = False,
    scheduler=None,
    workers: int | None = None,
    limits: Mapping[str, float] | None = None,
    worst: int = 10,
    progress: Callable[[int, int, float], None] | None = None,
    on_chunk: Callable[[int], None] | None = None,
):
    """Simulate ``samples`` machines drawn from ``settings`` and summarise them.

    Parameters
    ----------
    loop : Loop
        The design, on the nominal problem.
    settings : MonteCarloSettings
    samples : int
        Number of machines.
    seed : int
        The run's seed; with the chunk size it fixes every result.
    kind : scenario, optional
        The scenario to run (default: ``SCENARIOS[settings.scenario]()``).
    out : path, optional
        The store (``dobopt.montecarlo_store.Store``); default a temporary
        directory removed at the end.
    resume : bool
        Continue the run in ``out``: only its missing chunks are simulated.
    scheduler : str or distributed.Client, optional
        An existing cluster's address ("tcp://host:8786") or client; default
        a LocalCluster with ``workers`` processes (one per core).
    workers : int, optional
        Processes of the LocalCluster, >= 1.
    limits : mapping, optional
        ``{metric: limit}`` in SI units (rad, Nm), e.g. ``{"peak_error_rad": 0.02}``.
    worst : int
        How many of the worst samples (largest peak error; diverged first) to report.
    progress : callable, optional
        ``progress(samples_done, samples, elapsed_s)`` after each chunk.
    on_chunk : callable, optional
        ``on_chunk(index)`` after chunk ``index`` is stored (tests stop a run there).

    Returns
    -------
    dobopt.montecarlo_store.MonteCarloResult
    """
    from .montecarlo_store import Store, summarise

    kind = kind if kind is not None else SCENARIOS[settings.scenario]()
    plan = MonteCarloPlan(loop, kind, settings, samples, seed)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 1024):
        raise ValueError(f"--workers = {workers!r} is out of range: allowed integers 1..1024")
    if workers is not None and scheduler is not None:
        raise ValueError("--workers sizes the local cluster: give it or --scheduler, not both")
    limits = dict(limits or {})
    for k, v in limits.items():
        if k not in METRICS[:3]:
            raise ValueError(f"limits: {k!r} is not a figure: one of {', '.join(METRICS[:3])}")
        check_range(f"limits.{k}", v, 0, math.inf, lo_open=True, hi_open=True)
    temp = None
    if out is None:
        temp = tempfile.TemporaryDirectory(prefix="dobopt-mc-")
        out = os.path.join(temp.name, "store")
    try:
        store = Store.open(out, plan, resume, create=False)  # every check before anything is written
        done = store.done() if store is not None else set()
        todo = [i for i in range(plan.n_chunks) if i not in done]
        client, cluster = _client(scheduler, workers) if todo else (None, None)
        try:
            store = store or Store.open(out, plan)
            count = sum(min(plan.chunk, samples - i * plan.chunk) for i in done)
            start = time.perf_counter()
            if todo:
                _run(plan, todo, store, client, count, start, progress, on_chunk)
        finally:
            if cluster is not None:
                client.close()
                cluster.close()
            elif client is not None and client is not scheduler:
                client.close()
        return summarise(store, limits, worst, elapsed_s=time.perf_counter() - start, keep_store=temp is None)
    finally:
        if temp is not None:
            temp.cleanup()


def _run(plan, todo: Sequence[int], store, client, count, start, progress, on_chunk) -> None:
    """Run the chunks of ``todo`` on the cluster, storing each as it finishes; a bounded number in flight."""
    from distributed import as_completed

    running = set()
    slots = max(2, 2 * sum(client.nthreads().values()))
    queue = iter(todo)
    attempt = uuid.uuid4().hex[:8]  # keys of an interrupted attempt may still be being cancelled

    def submit(i):
        f = client.submit(run_chunk, plan, i, key=f"dobopt-mc-{store.token}-{attempt}-{i}", retries=2)
        running.add(f)
        return f

    try:
        pending = as_completed([submit(i) for i in itertools.islice(queue, slots)])
        for fut in pending:
            try:
                index, cols = fut.result()
            except (OSError, asyncio.CancelledError, concurrent.futures.CancelledError) as exc:
                raise ValueError(
                    f"the cluster was lost ({type(exc).__name__}: {exc}); the finished chunks are stored:"
                    " run again with --resume"
                ) from None
            running.discard(fut)
            fut.release()
            store.write_chunk(index, cols)
            count += len(cols["sample"])
            if progress is not None:
                progress(count, plan.samples, time.perf_counter() - start)
            if on_chunk is not None:
                on_chunk(index)
            nxt = next(queue, None)
            if nxt is not None:
                pending.add(submit(nxt))
    finally:
        for f in running:
            f.cancel()
