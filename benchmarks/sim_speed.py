"""How fast dobopt simulates, against a plain-Python loop and python-control.

On ``Problem()``, first-order design g_v = 767.2, g_dis = 1034 rad/s, the paper's position
scenario (10 s = 50,000 steps, quantised), on one core (``numba.set_num_threads(1)``, and the BLAS
thread counts set to 1 before numpy is imported) for parts 1-3, this measures

1. ``dobopt.simulate.simulate`` steps/s for one scenario (median after a warm-up; first call
   and cold numba compile apart) and scenario-steps/s for sweeps of 64, 256 and 1024 scenarios
   (g_v, g_dis, load pulse varied), with the largest sweep's peak memory;
2. the same simulation as a plain-Python scalar loop, checked against its peak and RMS error;
3. ``control.input_output_response`` on ``Loop.closed_loop()`` over 1000 steps, checked
   against the simulator with quantise=False;
4. the sweep of 1024 quantised scenarios on 2 numba threads against 1 (``numba.set_num_threads``,
   runs alternated in the same process), checked bit for bit against each other.

A batch below ``dobopt.simulate.SERIAL_WORK`` scenario-steps (every one of parts 1-3 but the
largest sweeps) runs serially in the kernel compiled ahead of time (``dobopt.ahead``), the same
machine code numba would run; part 4's batch is larger and runs in numba's kernels.

Run:  /work/venv/bin/python benchmarks/sim_speed.py [--quick]   (fewer repeats, batches 64 and 256)
Times are medians of wall (time.perf_counter) and CPU time; targets, on wall time, are never asserted."""

import argparse
import dataclasses
import math
import os
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc

# BLAS on one core: set before numpy is imported. OpenBLAS's idle workers spin after each BLAS call of
# simulate()'s set-up (the ZOH) and would take a second core. numba's threads are set per part.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import control  # noqa: E402
import numba  # noqa: E402
import numpy as np  # noqa: E402

from dobopt import Loop, Problem, ahead  # noqa: E402
from dobopt.output import align  # noqa: E402
from dobopt.scenarios import PositionScenario  # noqa: E402
from dobopt.simulate import Disturbance, Scenario, _kernel, controller_realisation, simulate  # noqa: E402

TARGET_ONE = 2e6  # steps/s, one scenario
TARGET_BATCH = 20e6  # scenario-steps/s, batch of 1024
TARGET_THREADS = 1.8  # batch of 1024: wall time on 1 numba thread / on 2 (issue 13)
RTOL_CHECK = 1e-9  # plain loop and python-control against the simulator
DESIGN = {"g_v": 767.2, "g_dis": 1034.0}
SWEEP = 2.0  # g_v, g_dis log-uniform in [x/SWEEP, x*SWEEP]; pulse amplitude uniform in [0.01, 0.1] Nm
SHORT_STEPS, SHORT_PULSE = 1000, (0.05, 200, 700)  # part 3: 0.2 s; 0.05 Nm on for 0.04 <= t < 0.14 s


def median_time(fn, repeats):
    """Median wall and CPU time [s] of ``repeats`` calls, and the last result."""
    wall, cpu, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return (statistics.median(wall), statistics.median(cpu)), out


def sweep(sc, n):
    """``n`` variants of ``sc``: log-uniform g_v, g_dis around the design, uniform pulse amplitude."""
    rng = np.random.default_rng(n)
    gv, gd = (x * SWEEP ** rng.uniform(-1, 1, n) for x in DESIGN.values())
    _, k0, k1 = sc.disturbance.pulse
    loops = [Loop(sc.loop.problem, "first-order", {"g_v": v, "g_dis": g}) for v, g in zip(gv, gd, strict=True)]
    pulses = [Disturbance(pulse=(float(a), k0, k1)) for a in rng.uniform(0.01, 0.1, n)]
    return [dataclasses.replace(sc, loop=lp, disturbance=p) for lp, p in zip(loops, pulses, strict=True)]


def setup(batch):
    """The Python work ``simulate`` does per scenario before its kernel."""
    return [(controller_realisation(s.loop), s.loop.problem.plant_realisation(True)) for s in batch]


def _acc(s, row, x):
    """``s + row[0]*x[0] + row[1]*x[1] + ...``, summed in the kernel's order."""
    for r, xi in zip(row, x, strict=True):
        s += r * xi
    return s


def plain_loop(sc):
    """The simulator's step in floats and lists: ``(peak, rms)`` error [rad] (pulse load only)."""
    a, b, c, d = (m.tolist() for m in controller_realisation(sc.loop))
    plant = sc.loop.problem.plant_realisation(True)
    ap, bp, cp = np.asarray(plant.A).tolist(), np.asarray(plant.B).tolist(), np.asarray(plant.C).ravel().tolist()
    impl = sc.loop.problem.implementation
    ts, q, limit, delay = impl.ts, impl.quantum if sc.quantise else 0.0, impl.torque_limit, impl.delay
    r0, r1, wr = sc.reference.offset + 0.0, sc.reference.amplitude, sc.reference.omega
    (p_amp, p_k0, p_k1), (e0, e1) = sc.disturbance.pulse, sc.windows.error
    xc, xp, buf = [0.0] * len(a), [0.0] * len(ap), [0.0] * (delay + 1)
    xp[0] = sc.theta0
    peak = sq = 0.0
    for k in range(sc.steps):
        t = k * ts
        theta = _acc(0.0, cp, xp)
        cmd = r0 + r1 * math.cos(wr * t)
        err = theta - cmd
        theta_m = math.floor(theta / q) * q if q > 0.0 else theta  # floor quantiser
        vel, acc = -r1 * wr * math.sin(wr * t), -r1 * wr * wr * math.cos(wr * t)
        y = _acc(d[0] * theta_m + d[1] * cmd + d[2] * vel + d[3] * acc, c, xc)
        u = min(max(y / (1.0 - d[4]), -limit), limit)  # the observer's algebraic loop, then saturation
        w = (theta_m, cmd, vel, acc, u)  # the controller's inputs; 0.0 + x is x, so the order is the kernel's
        xc = [_acc(_acc(0.0, r, w), ar, xc) for r, ar in zip(b, a, strict=True)]
        buf = [u, *buf[:-1]]  # computation delay: buf[delay] is the u of `delay` steps ago
        tau = p_amp if p_k0 <= k < p_k1 else 0.0
        xp = [_acc(_acc(0.0, r, (buf[delay], tau)), ar, xp) for r, ar in zip(bp, ap, strict=True)]  # exact ZOH
        if e0 <= k < e1:
            peak, sq = max(peak, abs(err)), sq + err * err
    return peak, math.sqrt(sq / (e1 - e0))


def target(text, met, detail):
    print(f"target {text}: {'not measured' if met is None else 'met' if met else 'missed'} ({detail})")


def cells(t, steps):
    """Table cells for a ``median_time`` (wall, CPU) of ``steps`` steps: seconds and steps per second."""
    return f"{t[0]:.4f}", f"{steps / t[0]:.3e}", f"{t[1]:.4f}", f"{steps / t[1]:.3e}"


def bench_simulator(sc, batches, repeats):
    """Part 1: one scenario and sweeps; returns (wall, CPU) steps/s and ``{batch: (wall, CPU) steps/s}``."""
    clock = time.perf_counter()
    simulate([sc])
    first, hit = time.perf_counter() - clock, bool(_kernel.stats.cache_hits)
    with tempfile.TemporaryDirectory() as cache:  # a fresh process with an empty numba cache
        env, cmd = {**os.environ, "NUMBA_CACHE_DIR": cache}, [sys.executable, __file__, "--first-call"]
        cold = float(subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout)
    t, (res, _) = median_time(lambda: simulate([sc]), 5 * repeats)
    one = (sc.steps / t[0], sc.steps / t[1])
    rows = [("scenarios", "wall s", "steps/s", "CPU s", "steps/CPU-s", "Python set-up s", "diverged", "peak mrad")]
    rows.append((1, *cells(t, sc.steps), "", 0, f"{res[0].peak_error_rad * 1e3:.3f}"))
    rates, rss0 = {}, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    for n in batches:
        batch = sweep(sc, n)
        t_setup = median_time(lambda b=batch: setup(b), repeats)[0][0]
        t, (res, _) = median_time(lambda b=batch: simulate(b), repeats)
        rates[n] = (n * sc.steps / t[0], n * sc.steps / t[1])
        peaks = [r.peak_error_rad * 1e3 for r in res if not r.diverged] or [math.nan]
        span = f"{min(peaks):.3f} .. {max(peaks):.3f}"
        rows.append((n, *cells(t, n * sc.steps), f"{t_setup:.3f}", sum(r.diverged for r in res), span))
    print(f"\n1. dobopt.simulate.simulate, position scenario, {sc.steps} steps, quantised, one core")
    served = "the kernel compiled ahead of time, dobopt.ahead" if ahead.compiled() else (
        f"numba's kernel, cache {'hit' if hit else 'miss: compiled'}"
    )
    print(
        f"first call in this process {first:.3f} s ({served}); in a fresh process with an empty NUMBA_CACHE_DIR "
        f"{cold:.3f} s (cold: the ahead-of-time module built, or numba's kernel compiled where it cannot be)"
    )
    print(align(rows))
    print("steps/s: scenario-steps; Python set-up: controller_realisation + ZOH per scenario, part of simulate()")
    traced = []
    for series in ((), (0,)):
        tracemalloc.start()
        simulate(batch, series=series)
        traced.append(tracemalloc.get_traced_memory()[1] / 2**20)
        tracemalloc.stop()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(
        f"memory, batch of {n}: traced peak {traced[0]:.2f} MiB in simulate(), {traced[1]:.2f} MiB with series=[0]"
        f" (no series is stored unless asked: 5 x {sc.steps} float64 = {40 * sc.steps / 2**20:.2f} MiB per"
        f" requested scenario); process max RSS {rss / 1024:.0f} MiB ({rss0 / 1024:.0f} MiB before the sweeps)"
    )
    return one, rates


def bench_plain(sc, repeats):
    """Part 2: the plain-Python loop; returns (wall, CPU) steps/s and whether it matched the simulator."""
    (t, c), (peak, rms) = median_time(lambda: plain_loop(sc), repeats)
    ref = simulate([sc])[0][0]
    dp, dr = (abs(x - y) / abs(y) for x, y in ((peak, ref.peak_error_rad), (rms, ref.rms_error_rad)))
    ok = max(dp, dr) <= RTOL_CHECK
    print(
        f"\n2. plain-Python scalar loop, {sc.steps} steps: {t:.3f} s wall, {sc.steps / t:.3e} steps/s; "
        f"{c:.3f} s CPU, {sc.steps / c:.3e} steps/CPU-s"
    )
    print(
        f"check against simulate(): peak {peak:.12e} vs {ref.peak_error_rad:.12e} rad (rel {dp:.1e}), "
        f"RMS {rms:.12e} vs {ref.rms_error_rad:.12e} rad (rel {dr:.1e}): {'ok' if ok else 'FAILED'}"
    )
    return (sc.steps / t, sc.steps / c), ok


def bench_control(loop, repeats):
    """Part 3: python-control on the linear closed loop, against the unquantised simulator."""
    n, (amp, k0, k1) = SHORT_STEPS, SHORT_PULSE
    sc = Scenario(loop, n, disturbance=Disturbance(pulse=SHORT_PULSE), quantise=False)
    cl, timepts, inputs = loop.closed_loop(), np.arange(n) * loop.problem.implementation.ts, np.zeros((2, n))
    inputs[0, k0:k1] = amp  # inputs [tau_l, eps]
    t_ior, resp = median_time(lambda: control.input_output_response(cl, timepts, inputs), repeats)
    t_forced, _ = median_time(lambda: control.forced_response(cl, timepts, inputs), repeats)
    t_sim, (_, series) = median_time(lambda: simulate([sc], series=[0]), 5 * repeats)
    theta = series[0].theta
    diff, scale = float(np.max(np.abs(resp.outputs[0] - theta))), float(np.max(np.abs(theta)))
    rows = [
        ("method", "wall s", "steps/s", "CPU s", "steps/CPU-s"),
        ("control.input_output_response", *cells(t_ior, n)),
        ("control.forced_response (for reference)", *cells(t_forced, n)),
        ("dobopt simulate, quantise=False, series=[0]", *cells(t_sim, n)),
    ]
    print(f"\n3. linear unquantised closed loop [tau_l, eps] -> theta, {n} steps, {amp} Nm on steps {k0}..{k1 - 1}")
    print(align(rows))
    ok = diff <= RTOL_CHECK * scale
    print(
        f"check theta, input_output_response vs simulate(quantise=False): max |diff| {diff:.2e} rad = "
        f"{diff / scale:.1e} of max |theta| {scale:.3e} rad: {'ok' if ok else 'FAILED'}"
    )
    return ok


def bench_threads(sc, n, repeats):
    """Part 4: the batch on 2 numba threads against 1; returns the wall-time ratio (or None) and the check."""
    if numba.config.NUMBA_NUM_THREADS < 2:
        print(f"\n4. threads: numba has {numba.config.NUMBA_NUM_THREADS} thread (NUMBA_NUM_THREADS): not measured")
        return None, True
    batch = sweep(sc, n)
    runs = {1: [], 2: []}
    out = {}
    for k in (1, 2):  # warm-up: compiles or loads each kernel
        numba.set_num_threads(k)
        out[k] = simulate(batch)[0]
    for _ in range(repeats):  # alternated, so a change of the machine's load hits both alike
        for k in (1, 2):
            numba.set_num_threads(k)
            runs[k].append(median_time(lambda: simulate(batch), 1)[0])
    numba.set_num_threads(1)
    wall = {k: statistics.median(t[0] for t in v) for k, v in runs.items()}
    cpu = {k: statistics.median(t[1] for t in v) for k, v in runs.items()}
    same = out[1] == out[2]
    rows = [("numba threads", "wall s", "scenario-steps/s", "CPU s", "steps/CPU-s")]
    rows += [(k, *cells((wall[k], cpu[k]), n * sc.steps)) for k in (1, 2)]
    print(f"\n4. batch of {n} quantised scenarios (the sweep of part 1), numba.set_num_threads(1) vs (2)")
    print(align(rows))
    print(
        f"speed-up {wall[1] / wall[2]:.2f}x wall ({cpu[2] / cpu[1]:.2f}x the CPU time); results of 2 threads vs 1: "
        f"{'identical' if same else 'DIFFERENT'} ({n} scenarios, every metric compared exactly)"
    )
    return wall[1] / wall[2], same


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, batches of 64 and 256 only")
    parser.add_argument("--first-call", action="store_true", help=argparse.SUPPRESS)  # print one call's time [s]
    args = parser.parse_args()
    repeats, batches = (2, (64, 256)) if args.quick else (5, (64, 256, 1024))
    threads_available = numba.config.NUMBA_NUM_THREADS
    numba.set_num_threads(1)  # parts 1-3 on one core
    loop = Loop(Problem(), "first-order", DESIGN)
    sc = PositionScenario().scenarios(loop)[0][1]
    if args.first_call:  # part 1's subprocess
        print(median_time(lambda: simulate([sc]), 1)[0][0])
        return 0
    print(f"command: {shlex.join([sys.executable, *sys.argv])}")
    print(
        f"python {sys.version.split()[0]}, numba {numba.__version__}, control {control.__version__}, "
        f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; numba threads 1 (of "
        f"{threads_available}) but in part 4, OPENBLAS/OMP/MKL_NUM_THREADS=1; {repeats} repeats ({5 * repeats} for"
        " one scenario); medians of wall and CPU time (process_time; CPU > wall would mean extra threads)"
    )

    one, rates = bench_simulator(sc, batches, repeats)
    plain, plain_ok = bench_plain(sc, repeats)
    control_ok = bench_control(loop, repeats)
    speedup, threads_ok = bench_threads(sc, max(batches), repeats)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")
    target(f"one scenario >= {TARGET_ONE:.0e} steps/s", one[0] >= TARGET_ONE, f"{one[0]:.3e}; {one[1]:.3e} per CPU-s")
    ratio = (one[0] / plain[0], one[1] / plain[1])
    target("one scenario no slower than the plain loop", ratio[0] >= 1, f"{ratio[0]:.0f}x; CPU time {ratio[1]:.0f}x")
    batch = rates.get(1024)
    detail = f"{batch[0]:.3e}; {batch[1]:.3e} per CPU-s" if batch else "--quick runs 64 and 256 only"
    target(f"batch of 1024 >= {TARGET_BATCH:.0e} scenario-steps/s", batch and batch[0] >= TARGET_BATCH, detail)
    detail = "not measured" if speedup is None else f"{speedup:.2f}x on {max(batches)} scenarios"
    target(f"2 threads vs 1 >= {TARGET_THREADS}x", None if speedup is None else speedup >= TARGET_THREADS, detail)
    return 0 if plain_ok and control_ok and threads_ok else 1


if __name__ == "__main__":
    sys.exit(main())
