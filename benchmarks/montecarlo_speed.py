"""How fast and how lean ``dobopt montecarlo`` runs on dask.distributed.

On ``Problem()``, first-order design g_v = 767.2, g_dis = 1034 rad/s, the paper's position scenario
(10 s = 50,000 steps, quantised), with J/Jn, Kt/Ktn, friction, delay, load and encoder offset varied,
this measures

1. the single-process baseline: ``run_chunk`` (the batched kernel and its per-machine set-up) called
   directly, chunk after chunk, in this process; and the kernel's share of it;
2. samples/s on a LocalCluster of 1 and of 2 worker processes (started, warmed up and timed apart:
   the time is from the first submission to the last chunk stored), the scaling 2 vs 1, and the
   throughput per worker against the single-process baseline (what dask, pickling and storing cost);
3. the client's peak memory for 10^5 samples on 2 workers, with a SHORTER scenario (0.1 s = 500 steps,
   500 samples per chunk, 200 chunk files) so that it runs in about a minute here: RSS sampled every
   10 ms in a thread, before and during the run (the store streams, so the increase does not grow with N);
4. an extrapolation, stated as such, of 10^6 samples of the 10 s scenario on a 64-core cluster from the
   measured per-worker throughput.

Run:  .venv/bin/python benchmarks/montecarlo_speed.py [--quick]   (fewer samples, 2*10^4 in part 3)
Times are wall clock (time.perf_counter); targets are printed, never asserted. The machine's load
average is printed: on a shared machine the 2-worker figures suffer from whatever else runs.
"""

import argparse
import json
import math
import os
import shlex
import subprocess
import sys
import tempfile
import threading
import time
import tracemalloc

# One core per process: set before numba and numpy are imported (dask sets the same for its workers).
for _var in ("NUMBA_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import psutil  # noqa: E402  (a dependency of distributed)
from distributed import Client, LocalCluster  # noqa: E402

import dobopt  # noqa: E402
from dobopt import Loop, Problem  # noqa: E402
from dobopt.montecarlo import MonteCarloPlan, auto_chunk, parse_montecarlo, run_chunk  # noqa: E402
from dobopt.scenarios import PositionScenario  # noqa: E402
from dobopt.simulate import simulate  # noqa: E402

DESIGN = {"g_v": 767.2, "g_dis": 1034.0}
TABLE = {
    "j_ratio": {"distribution": "uniform", "low": 0.7, "high": 1.4},
    "kt_ratio": {"distribution": "normal", "std": 0.05, "bounds": [0.85, 1.15]},
    "friction": {"distribution": "log-normal", "median": 1e-4, "sigma": 1.0, "bounds": [0, 1e-2]},
    "delay": {"distribution": "uniform", "low": 0, "high": 1.45},
    "load": {"distribution": "normal", "std": 0.01},
    "encoder_offset": {"distribution": "uniform", "low": 0, "high": 1},
}
SHORT = PositionScenario(
    duration=0.1, load_start=0.05, load_end=0.06, error_window=(0.05, 0.08), chatter_window=(0.01, 0.05)
)
TARGET_SCALING, TARGET_PER_WORKER, TARGET_MEMORY_MIB = 1.8, 0.90, 200.0


def target(text, met, detail):
    print(f"target {text}: {'met' if met else 'missed'} ({detail})")


def _warm():
    """In a worker: import and compile (numba cache) before the clock starts."""
    from dobopt.montecarlo import run_chunk as rc  # noqa: F401

    simulate(SHORT.scenarios(Loop(Problem(), "first-order", DESIGN))[0][1:])
    return os.getpid()


def _cpu():
    """In a worker: its process's CPU time [s], all threads (the kernel's and dask's own)."""
    t = psutil.Process().cpu_times()
    return t.user + t.system


def _cluster(n):
    lc = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=":0",
                      silence_logs=50)  # fmt: skip
    client = Client(lc)
    client.wait_for_workers(n)
    client.run(_warm)
    return lc, client


def baseline(plan, chunks):
    """Part 1: samples/s of run_chunk in this process; the kernel's share of a chunk."""
    run_chunk(plan, 0)  # compile / load the numba cache
    t, c = time.perf_counter(), time.process_time()
    for i in range(chunks):
        run_chunk(plan, i)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    values = plan.draw(0)
    batch = [sc for i in range(plan.chunk) for _, sc in plan.scenarios({k: values[k][i] for k in plan.names})]
    t = time.perf_counter()
    simulate(batch)
    sim = time.perf_counter() - t
    rate = chunks * plan.chunk / wall
    share = 100 * sim / (wall / chunks)
    print(f"\n1. single process, run_chunk x {chunks} chunks of {plan.chunk} samples (50,000 steps each)")
    print(f"   {wall:.2f} s: {rate:.1f} samples/s = {rate * 50000:.3e} scenario-steps/s; CPU {cpu:.2f} s")
    print(f"   simulate() of one chunk's prebuilt scenarios: {sim:.2f} s of the chunk's {wall / chunks:.2f} s")
    print(f"   (kernel and realisations {share:.0f} %; the rest draws the machines and builds their loops)")
    return rate, chunks * plan.chunk / cpu


def distributed_rate(loop, settings, kind, samples, n):
    """Part 2: samples/s on a LocalCluster of n workers (start and warm-up not timed)."""
    lc, client = _cluster(n)
    try:
        cpu0 = client.run(_cpu)
        with tempfile.TemporaryDirectory() as tmp:
            r = dobopt.montecarlo(
                loop, settings, samples, seed=1, kind=kind, out=os.path.join(tmp, "s"), scheduler=client
            )
        cpu = sum(client.run(_cpu).values()) - sum(cpu0.values())
        return samples / r.elapsed_s, samples / cpu
    finally:
        client.close()
        lc.close()


def memory(samples, chunk):
    """Part 3, in a fresh process (``--memory N``): the client's RSS and traced allocations over a run."""
    loop = Loop(Problem(), "first-order", DESIGN)
    settings = parse_montecarlo({**TABLE, "chunk": chunk})
    lc, client = _cluster(2)
    proc, peak, stop = psutil.Process(), [0], threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], proc.memory_info().rss)
            time.sleep(0.01)

    try:
        with tempfile.TemporaryDirectory() as tmp:
            before = proc.memory_info().rss
            thread = threading.Thread(target=sample, daemon=True)
            thread.start()
            tracemalloc.start()
            t = time.perf_counter()
            r = dobopt.montecarlo(
                loop, settings, samples, seed=2, kind=SHORT, out=os.path.join(tmp, "s"), scheduler=client
            )
            wall = time.perf_counter() - t
            traced = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            stop.set()
            thread.join()
            files = len(os.listdir(os.path.join(tmp, "s", "chunks")))
    finally:
        client.close()
        lc.close()
    out = {"before": before, "peak": peak[0], "traced": traced, "files": files, "wall": wall}
    out |= {"rate": samples / r.elapsed_s, "p50": r.metrics["peak_error_rad"]["p50"], "diverged": r.diverged}
    print(json.dumps(out))


def report_memory(samples, chunk):
    """Part 3's figures, from the fresh process."""
    cmd = [sys.executable, __file__, "--memory", str(samples), "--chunk", str(chunk)]
    m = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])
    mib = 2**20
    print(f"\n3. client memory, {samples} samples of the SHORT scenario (0.1 s = 500 steps), {chunk} per chunk,")
    print(f"   2 workers, a fresh client process: {m['files']} chunk files, {m['wall']:.1f} s wall with the summary")
    print(f"   ({m['rate']:.0f} samples/s); client RSS {m['before'] / mib:.0f} MiB before the run (python, numpy,")
    print("   numba, python-control with the matplotlib it imports, dask client, pyarrow), peak during it")
    print(f"   {m['peak'] / mib:.0f} MiB: +{(m['peak'] - m['before']) / mib:.1f} MiB for the run; peak of the")
    print(f"   allocations traced during the run (tracemalloc) {m['traced'] / mib:.1f} MiB")
    return m["peak"] / mib, m["before"] / mib, m["traced"] / mib


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples")
    parser.add_argument("--memory", type=int, help=argparse.SUPPRESS)  # part 3's subprocess
    parser.add_argument("--chunk", type=int, default=500, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory:
        memory(args.memory, args.chunk)
        return 0
    print(f"command: {shlex.join([sys.executable, *sys.argv])}")
    print(f"{os.cpu_count()} CPUs, load average at the start {os.getloadavg()[0]:.2f}; workers: 1 process, 1 thread")
    loop, kind = Loop(Problem(), "first-order", DESIGN), PositionScenario()
    chunk = auto_chunk(kind, loop.problem)
    settings = parse_montecarlo(TABLE)
    per_worker_chunks = 1 if args.quick else 3
    plan = MonteCarloPlan(loop, kind, settings, 10**6, 1)
    base, base_cpu = baseline(plan, per_worker_chunks)

    rates, cpu_rates = {}, {}
    for n in (1, 2):
        rates[n], cpu_rates[n] = distributed_rate(loop, settings, kind, n * per_worker_chunks * chunk, n)
    print(f"\n2. LocalCluster, {per_worker_chunks} chunk(s) of {chunk} samples per worker (auto size: ~2.5e7 steps)")
    for n, r in rates.items():
        print(f"   {n} worker(s): {r:.1f} samples/s, {r / n:.1f} per worker = {r / n / base:.1%} of the single process")
        print(
            f"     per worker CPU-second {cpu_rates[n]:.1f} samples = {cpu_rates[n] / base_cpu:.1%} of the single"
            " process's per CPU-second (independent of what else the machine runs)"
        )
    scaling = rates[2] / rates[1]
    print(f"   scaling 2 vs 1 workers: {scaling:.2f}x")

    n_memory = 2 * 10**4 if args.quick else 10**5
    peak, before, traced = report_memory(n_memory, 500)

    per_worker = rates[2] / 2
    chunks = math.ceil(10**6 / chunk)
    waves = math.ceil(chunks / 64)
    t, t_cpu = waves * chunk / per_worker, waves * chunk / cpu_rates[2]
    print("\n4. EXTRAPOLATION (not measured): 10^6 samples of the 10 s scenario, 64 cores, one worker per core:")
    print(f"   {chunks} chunks of {chunk} samples in {waves} waves of 64. With each worker as fast as one here per")
    print(f"   CPU-second ({cpu_rates[2]:.1f} samples/s, a core of its own): {t_cpu:.0f} s ({t_cpu / 60:.1f} min);")
    print(f"   as fast as one here per wall second ({per_worker:.1f} samples/s, this shared machine): {t:.0f} s")
    print(f"   ({t / 60:.1f} min); plus cluster start-up. Assumes the scheduler keeps 64 workers fed ({chunks} tasks")
    print("   of seconds each, far below its ~1000 tasks/s), scaling as measured on 2 cores, and a client that")
    print(f"   stores 64 small files per wave. On one core of this machine: {10**6 / base_cpu / 3600:.1f} h of CPU")
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")
    target(f"scaling >= {TARGET_SCALING}x on 2 cores", scaling >= TARGET_SCALING, f"{scaling:.2f}x")
    ratio = per_worker / base
    detail = f"{ratio:.1%} at 2 workers, {rates[1] / base:.1%} at 1; per CPU-second {cpu_rates[2] / base_cpu:.1%}"
    target(
        f"per-worker throughput >= {TARGET_PER_WORKER:.0%} of the single process", ratio >= TARGET_PER_WORKER, detail
    )
    run = peak - before
    detail = f"+{run:.1f} MiB RSS, {traced:.1f} MiB traced allocations"
    target(
        f"client memory of the run <= {TARGET_MEMORY_MIB:.0f} MiB for {n_memory} samples",
        run <= TARGET_MEMORY_MIB,
        detail,
    )
    detail = f"{peak:.0f} MiB, of which {before:.0f} MiB before the run: the imports"
    target(f"whole client process <= {TARGET_MEMORY_MIB:.0f} MiB RSS", peak <= TARGET_MEMORY_MIB, detail)
    return 0


if __name__ == "__main__":
    sys.exit(main())
