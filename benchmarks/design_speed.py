"""How fast dobopt designs, and whether its optimum beats brute force.

On the default problem (``Problem()``, ``Spec(noise_bound_db=-20)``) this measures

1. the median time of ``dobopt.optimise(problem, family, spec)`` per family, wall
   and CPU (the machine is shared: CPU time is the figure the load does not
   inflate), repeated in one process (the scan and the NLP's construction are
   cached on their inputs, ``dobopt.memo``) and cold (those caches cleared
   first), and the first-order NLP split into build, start scan and local
   solves (all starts);
2. the median wall time of ``dobopt design --noise-bound -20dB`` as a subprocess
   (interpreter start and imports included; the command runs with one BLAS
   thread unless the environment says otherwise, so also with
   OPENBLAS_NUM_THREADS set to every core, what it ran with before), and of ``import dobopt``;
3. a brute-force first-order design on a 400x400 log grid of (g_v, g_dis) in plain
   numpy, feasible on the optimiser's constraint grid (``default_grid``) and on
   certify's dense grid, each refined on 200x200 nearby, against the optimiser;
4. the corpus: on N seeded random problems (``dobopt.corpus``, seed 2026), per
   problem and family, ``dobopt.design``'s optimum and time against
   ``dobopt.reference.brute_force`` (fine grid, zoom polish, certified);
5. whole commands as subprocesses: ``dobopt tradeoff --noise-bounds -40dB:0dB:2dB``
   and ``dobopt report --noise-bound -20dB`` on the default problem and on the
   belt axis of issue "global search" (``BELT_TOML``).

Every row of issue 13's solver table is printed beside its target at the end.

Run:  .venv/bin/python benchmarks/design_speed.py [--quick] [--corpus N | --corpus-only] [--no-commands]
(--quick: 2 repeats, not 7, and 1 run of each command of part 5, not 3; --corpus 0 skips part 4)
Times are wall-clock medians (time.perf_counter), printed against targets, never asserted.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from paper_common import median_time

import dobopt
from dobopt.certify import DENSE_POINTS, TOLERANCE_DB, evaluate
from dobopt.corpus import random_problems
from dobopt.loop import Loop
from dobopt.model import Problem
from dobopt.observers import FAMILIES, get_family
from dobopt.optimize import Grid, Nlp, _built, default_grid
from dobopt.output import align
from dobopt.reference import brute_force
from dobopt.scan import _scan
from dobopt.solve import Search
from dobopt.spec import Spec

TARGET_SOLVE_S = 0.050  # first-order local solves (SQP, IPOPT where it fails), all starts
TARGET_CLI_S = 3.0  # the whole `dobopt design` command
TARGET_GAP_DB = 0.01  # to the locally refined grid optimum
TARGET_SPEEDUP = 50.0  # over the 400x400 grid
TARGET_FAMILY_S = {"first-order": 0.025, "conventional": 0.060, "second-order": 0.060, "velocity-based": 0.060}
TARGET_TRADEOFF_S = 3.0  # dobopt tradeoff --noise-bounds -40dB:0dB:2dB, whole process
TARGET_REPORT_S = {"default": 4.0, "belt": 15.0}  # dobopt report --noise-bound -20dB, whole process
BELT_TOML = """\
# The belt axis of issue "global search": two-inertia, one sample of delay, a current lag, Jn 20 % low.
[plant]
model = "two-inertia"
j_motor = 7.0e-5
j_load = 5.0e-5
stiffness = 103.6
damping = 2.2e-3
b_motor = 1e-5
b_load = 2e-5
kt = 1.0
current_lag = 2e-4
[nominal]
jn = 0.96e-4
ktn = 1.0
[controller]
kp = 5625.0
kv = 150.0
[implementation]
ts = 125e-6
method = "tustin"
delay = 1
counts_per_rev = 131072
torque_limit = 1.9
"""
GRID_N, LOCAL_N, LOCAL_CELLS = 400, 200, 2  # the local grid spans +-2 cells of the 400-grid
ELEMENTS = 1 << 18  # points x frequencies per vectorised block
CANDIDATES = 1000  # points per block of dense checks
CLI_ARGS = ["design", "--noise-bound", "-20dB"]


# --- the 1st-order loop in numpy, one row per (g_v, g_dis) point ---------------


def _pmul(a, b):
    """Row-wise product of polynomials (descending coefficients)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    out = np.zeros((max(len(a), len(b)), a.shape[1] + b.shape[1] - 1))
    for i in range(b.shape[1]):
        out[:, i : i + a.shape[1]] += a * b[:, i : i + 1]
    return out


def _abs2(coeffs, omega, ts):
    """|c(z)|^2 at z = exp(j*omega*ts), one row per polynomial (descending), by two real matmuls."""
    phase = np.outer(np.arange(coeffs.shape[1] - 1, -1, -1), omega * ts)
    re, im = coeffs @ np.cos(phase), coeffs @ np.sin(phase)
    return re * re + im * im


def loop_polys(problem, g_v, g_dis):
    """K(z) = nk/dk and the characteristic polynomial, descending powers of z.

    K(s) = Jn*[(Kp + Kv*V)*(s + g_dis)/s + g_dis*V], V = g_v*s/(s + g_v) (docs/model.md 2),
    with Tustin's s = c*(z-1)/(z+1), c = 2/Ts:  V = nv/dv, (s + g)/s = ng/(c*(z-1)).
    Plant (ZOH, B = 0): P(z) = b*(z+1)/(z-1)^2, b = Kt/Ktn*Ts^2/(2J).
    """
    ts, jn, outer = problem.implementation.ts, problem.nominal.jn, problem.controller
    c, gv, g = 2.0 / ts, g_v[:, None], g_dis[:, None]
    z_minus_1 = np.array([[1.0, -1.0]])
    dv, nv, ng = np.hstack([c + gv, gv - c]), gv * c * z_minus_1, np.hstack([c + g, g - c])
    nk = jn * (_pmul(outer.kp * dv + outer.kv * nv, ng) + g * c * _pmul(z_minus_1, nv))
    dk = c * _pmul(z_minus_1, dv)
    char = _pmul([1.0, -2.0, 1.0], dk)
    char[:, 1:] += problem.plant.kt / problem.nominal.ktn * ts**2 / (2 * problem.plant.j) * _pmul([1.0, 1.0], nk)
    return nk, dk, char


def figures(problem, grid, g_v, g_dis):
    """Peak dB of theta/tau_l, theta/eps and S on ``grid``, and stability, per point.

    With char = (z-1)^2*dk + b*(z+1)*nk:  S = (z-1)^2*dk/char, T = b*(z+1)*nk/char,
    theta/tau_l = -Pd*S = -Ts^2/(2J)*(z+1)*dk/char. Stable: every root of char in |z| < 1.
    """
    impl, j = problem.implementation, problem.plant.j
    if problem.plant.b != 0 or impl.method != "tustin" or impl.delay or impl.dob_input != "current":
        raise ValueError("the numpy brute force models B = 0, Tustin, no delay, DOB on the current u")
    ts, b = impl.ts, problem.plant.kt / problem.nominal.ktn * impl.ts**2 / (2 * j)
    omegas = (grid.disturbance, grid.noise, grid.sensitivity)
    weights = (
        (ts**2 / (2 * j)) ** 2 * np.abs(np.exp(1j * omegas[0] * ts) + 1) ** 2,
        b**2 * np.abs(np.exp(1j * omegas[1] * ts) + 1) ** 2,
        np.abs(np.exp(1j * omegas[2] * ts) - 1) ** 4,
    )
    block, out = max(1, ELEMENTS // max(map(len, omegas))), []
    for i in range(0, len(g_v), block):
        nk, dk, char = loop_polys(problem, g_v[i : i + block], g_dis[i : i + block])
        comp = np.zeros((len(char), 4, 4))  # companion matrices of the monic polynomial
        comp[:, 0, :] = -char[:, 1:] / char[:, :1]
        comp[:, [1, 2, 3], [0, 1, 2]] = 1.0
        peaks = (
            10 * np.log10((wt * _abs2(poly, w, ts) / _abs2(char, w, ts)).max(axis=1))
            for w, poly, wt in zip(omegas, (dk, nk, dk), weights, strict=True)
        )
        out.append((*peaks, np.abs(np.linalg.eigvals(comp)).max(axis=1) < 1.0))
    return tuple(np.concatenate(col) for col in zip(*out, strict=True))


def feasible(spec, fig):
    _, noise, ms, stable = fig
    return stable & (noise <= spec.noise_bound_db + TOLERANCE_DB) & (ms <= spec.ms_db + TOLERANCE_DB)


def dense_grid(spec, nyquist):
    """The frequencies ``dobopt.certify.evaluate`` checks."""
    (d_lo, d_hi), (n_lo, n_hi) = spec.disturbance_band, spec.noise_band
    w_dist, w_noise = np.geomspace(d_lo, d_hi, DENSE_POINTS // 2), np.geomspace(n_lo, n_hi, DENSE_POINTS // 2)
    w_all = np.unique(np.concatenate([np.geomspace(d_lo / 100, nyquist, DENSE_POINTS), w_dist, w_noise]))
    return Grid(w_dist, w_noise, w_all)


def search(problem, spec, coarse, dense, box, n):
    """Best point of an n x n log grid over ``box``: feasible on ``coarse``, and on ``dense`` too.

    Dense candidates are the coarse-feasible points in order of coarse objective,
    checked in blocks until the coarse objective passes the best dense one (a
    point's dense objective is not below its coarse one: the peak is at or next
    to the band's upper edge, on both grids). Returns both optima as
    ``(g_v, g_dis, dB)``, the counts of coarse-feasible points and of dense
    candidates, and the times [s] of the two stages.
    """
    clock = time.perf_counter()
    gv, gd = (x.ravel() for x in np.meshgrid(*(np.geomspace(*b, n) for b in box), indexing="ij"))
    fig = figures(problem, coarse, gv, gd)
    obj = np.where(feasible(spec, fig), fig[0], np.inf)
    best, t_coarse = int(np.argmin(obj)), time.perf_counter() - clock
    order, best_dense, checked = np.argsort(obj)[: int(np.isfinite(obj).sum())], (None, None, np.inf), 0
    for k in range(0, len(order), CANDIDATES):
        idx = order[k : k + CANDIDATES]
        if obj[idx[0]] >= best_dense[2]:
            break
        dfig = figures(problem, dense, gv[idx], gd[idx])
        dobj = np.where(feasible(spec, dfig), dfig[0], np.inf)
        j, checked = int(np.argmin(dobj)), checked + len(idx)
        if dobj[j] < best_dense[2]:
            best_dense = (gv[idx[j]], gd[idx[j]], dobj[j])
    return (
        (gv[best], gd[best], obj[best]),
        best_dense,
        len(order),
        checked,
        t_coarse,
        time.perf_counter() - clock - t_coarse,
    )


def local_box(point, box, n):
    """+-LOCAL_CELLS cells of an n-point log axis around ``point``, clipped to ``box``."""
    h = [LOCAL_CELLS * math.log(hi / lo) / (n - 1) for lo, hi in box]
    return [(max(lo, x * math.exp(-d)), min(hi, x * math.exp(d))) for x, d, (lo, hi) in zip(point, h, box, strict=True)]


# --- the three measurements -----------------------------------------------------


def clear_caches():
    """Forget the cached scans and NLP constructions (``dobopt.memo``): the next search starts cold."""
    _scan.cache_clear()
    _built.cache_clear()


def timed(fn, repeats, before=None):
    """Medians of wall and CPU time [s] of ``repeats`` calls (``before()`` untimed ahead of each), the last result."""
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        if before is not None:
            before()
        wall, cpu = time.perf_counter(), time.process_time()
        out = fn()
        cpus.append(time.process_time() - cpu)
        walls.append(time.perf_counter() - wall)
    return float(np.median(walls)), float(np.median(cpus)), out


def bench_optimise(problem, spec, bounds, coarse, repeats):
    """Part 1: optimise() per family, warm and cold, and the first-order NLP by phase."""
    head = ("family", "status", "first call s", "warm wall s", "warm CPU s", "cold wall s", "cold CPU s")
    rows, designs, timings = [(*head, "dist dB (certified)", "NLP iterations")], {}, {}
    for name in FAMILIES:  # the first call in the process (IPOPT plugin load etc.) is shown apart
        first = time.perf_counter()
        dobopt.optimise(problem, name, spec)
        first = time.perf_counter() - first
        wall, cpu, d = timed(lambda n=name: dobopt.optimise(problem, n, spec), repeats)
        cold_wall, cold_cpu, _ = timed(lambda n=name: dobopt.optimise(problem, n, spec), repeats, clear_caches)
        designs[name] = (wall, d)
        timings[name] = (wall, cpu, cold_wall, cold_cpu)
        rows.append(
            (
                name,
                d.status,
                f"{first:.3f}",
                *(f"{t:.3f}" for t in timings[name]),
                f"{d.evaluation.disturbance_db:.4f}" if d.evaluation else "-",
                d.stats.iterations if d.stats else "-",
            )
        )
    print("\n1. dobopt.optimise(problem, family, spec)\n" + align(rows))
    samples = []
    for _ in range(repeats):
        clear_caches()
        clock = [time.perf_counter()]
        nlp = Nlp(problem, get_family("first-order"), spec, coarse, bounds)
        clock.append(time.perf_counter())
        search = Search(problem, "first-order", spec)
        points = [search.scan.params(i) for i in search.scan.basins(spec)]
        clock.append(time.perf_counter())
        runs = [nlp.solve(p) for p in points]
        clock.append(time.perf_counter())
        samples.append(np.diff(clock))
    phases = np.median(samples, axis=0)
    accepted = [r for r in runs if r.success]
    print(
        f"\nfirst-order NLP on default_grid ({len(coarse.disturbance)}/{len(coarse.noise)}/"
        f"{len(coarse.sensitivity)} points): {len(runs)} starts, {len(accepted)} accepted "
        f"({', '.join(sorted({r.return_status for r in runs}))}), iterations {[r.iterations for r in runs]}"
    )
    names = (
        "build (casadi expressions and derivative functions)",
        "scan of the box and basins",
        "solve, all basins (an SQP solver per start, IPOPT built where one needs it)",
        "total",
    )
    print(
        align([("phase", "median s"), *((n, f"{t:.4f}") for n, t in zip(names, [*phases, sum(phases)], strict=True))])
    )
    solvers = []
    for _ in range(repeats):  # each solver alone, from the structure's derivative functions
        clear_caches()
        nlp = Nlp(problem, get_family("first-order"), spec, coarse, bounds)
        clock = [time.process_time()]
        for kind in ("ipopt", "sqp"):
            nlp._solver(kind)
            clock.append(time.process_time())
        solvers.append(np.diff(clock))
    ipopt_s, sqp_s = np.median(solvers, axis=0)
    print(f"solver builds (CPU, median): IPOPT {ipopt_s * 1e3:.1f} ms, SQP {sqp_s * 1e3:.1f} ms")
    return designs, timings, phases, min(accepted, key=lambda r: r.objective) if accepted else None


def bench_command(repeats):
    """Part 2: the whole command, the bare import, and where the import spends its time."""
    script = Path(sys.executable).with_name("dobopt")
    cmd = ([str(script)] if script.exists() else [sys.executable, "-m", "dobopt.cli"]) + CLI_ARGS
    module_ok = subprocess.run([sys.executable, "-m", "dobopt.cli", "--help"], capture_output=True).returncode == 0
    codes = []

    def run(**env):
        codes.append(subprocess.run(cmd, capture_output=True, env={**os.environ, **env}).returncode)

    t_cli, _ = median_time(run, repeats)
    t_cli1, _ = median_time(lambda: run(OPENBLAS_NUM_THREADS=str(os.cpu_count())), repeats)
    t_import, _ = median_time(lambda: subprocess.run([sys.executable, "-c", "import dobopt"], check=True), repeats)
    t_python, _ = median_time(lambda: subprocess.run([sys.executable, "-c", "pass"], check=True), repeats)
    trace = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import dobopt"], capture_output=True, text=True
    ).stderr.splitlines()[1:]  # "import time: self [us] | cumulative | name"
    heavy: dict[str, int] = {}
    for _, cumulative, name in (line.split("|") for line in trace):
        top = name.strip().split(".")[0]
        heavy[top] = max(heavy.get(top, 0), int(cumulative))
    print(
        f"\n2. command: {' '.join(cmd)}   (exit codes {'all 0' if set(codes) == {0} else codes}; "
        f"'python -m dobopt.cli --help' {'works' if module_ok else 'FAILS'})"
    )
    print(
        align(
            [
                ("what", "median s"),
                ("the command", f"{t_cli:.3f}"),
                (f"the command, OPENBLAS_NUM_THREADS={os.cpu_count()} (BLAS threads on)", f"{t_cli1:.3f}"),
                ("python -c 'import dobopt'", f"{t_import:.3f}"),
                ("python -c 'pass'", f"{t_python:.3f}"),
            ]
        )
    )
    print(
        f"import dobopt (-X importtime, cumulative, overlapping): {heavy.pop('dobopt', 0) / 1e6:.3f} s; "
        + ", ".join(f"{k} {v / 1e6:.3f} s" for v, k in sorted(((v, k) for k, v in heavy.items()), reverse=True)[:5])
    )
    return t_cli, t_cli1, t_import, codes


def bench_brute_force(problem, spec, box, coarse, dense, nlp_best, opt):
    """Part 3: the 400x400 grid, 200x200 refinements, and the optimiser's optima, on both grids."""
    grid_best, grid_dense, n_ok, checked, t_grid, t_check = search(problem, spec, coarse, dense, box, GRID_N)
    local_best = search(problem, spec, coarse, dense, local_box(grid_best[:2], box, GRID_N), LOCAL_N)[0]
    local_dense = search(problem, spec, coarse, dense, local_box(grid_dense[:2], box, GRID_N), LOCAL_N)[1]
    edges = [f"[{lo:g}, {hi:.1f}]" for lo, hi in box]
    print(
        f"\n3. brute force, first-order, {GRID_N}x{GRID_N} log grid, g_v in {edges[0]}, g_dis in {edges[1]} rad/s: "
        f"{n_ok} points feasible on default_grid; grid {t_grid:.3f} s; dense check of the best {checked} "
        f"{t_check:.3f} s"
    )
    points = {
        "grid 400x400, feasible on default_grid": grid_best[:2],
        "local 200x200, feasible on default_grid": local_best[:2],
        "NLP on default_grid (no refinement)": (nlp_best.params["g_v"], nlp_best.params["g_dis"]),
        "grid 400x400, feasible on dense grid": grid_dense[:2],
        "local 200x200, feasible on dense grid": local_dense[:2],
        "optimise() (refined, certified)": (opt.params["g_v"], opt.params["g_dis"]),
    }
    rows = [
        (
            "point",
            "g_v",
            "g_dis",
            "default_grid: dist/noise/Ms dB",
            "ok",
            "dense: dist/noise/Ms dB",
            "ok",
            "certify dist dB",
            "meets",
        )
    ]
    coarse_obj, certified, mismatch = [], [], 0.0
    for label, (v, g) in points.items():
        cf, df = (figures(problem, grid, np.array([v]), np.array([g])) for grid in (coarse, dense))
        ev = evaluate(Loop(problem, "first-order", {"g_v": v, "g_dis": g}), spec)
        coarse_obj.append(cf[0][0])
        certified.append(ev.disturbance_db)
        mismatch = max(
            mismatch, *(abs(a[0] - b) for a, b in zip(df[:3], (ev.disturbance_db, ev.noise_db, ev.ms_db), strict=True))
        )
        cells = [("/".join(f"{x[0]:.4f}" for x in f[:3]), "yes" if feasible(spec, f)[0] else "no") for f in (cf, df)]
        rows.append(
            (
                label,
                f"{v:.2f}",
                f"{g:.2f}",
                *cells[0],
                *cells[1],
                f"{ev.disturbance_db:.4f}",
                "yes" if ev.meets_spec else "no",
            )
        )
    print(align(rows))
    print(
        f"default_grid = the NLP's constraint grid before refinement; dense = certify's grid "
        f"({len(dense.disturbance)}/{len(dense.noise)}/{len(dense.sensitivity)} points); ok = stable and within "
        f"{spec.noise_bound_db:g} dB noise and {spec.ms_db:.4f} dB Ms (+{TOLERANCE_DB:g} dB) on that grid; "
        f"numpy dense figures vs dobopt.certify: max difference {mismatch:.1e} dB"
    )
    return coarse_obj, certified, t_grid, t_check


def bench_commands(repeats: int) -> dict:
    """Part 5: ``dobopt tradeoff`` and ``dobopt report`` as whole processes (medians of wall time [s])."""
    script = Path(sys.executable).with_name("dobopt")
    base = [str(script)] if script.exists() else [sys.executable, "-m", "dobopt.cli"]
    out, rows = {}, [("command", "runs", "median wall s", "median CPU s", "exit codes")]
    with tempfile.TemporaryDirectory() as tmp:
        belt = Path(tmp) / "belt.toml"
        belt.write_text(BELT_TOML)
        commands = {
            "tradeoff": ["tradeoff", "--noise-bounds", "-40dB:0dB:2dB"],
            "report default": ["report", "--noise-bound", "-20dB", "--out", str(Path(tmp) / "default")],
            "report belt": ["report", str(belt), "--noise-bound", "-20dB", "--out", str(Path(tmp) / "belt")],
        }
        for label, args in commands.items():
            codes, cpus = [], []

            def run(args=args, codes=codes, cpus=cpus):
                before = resource.getrusage(resource.RUSAGE_CHILDREN)
                codes.append(subprocess.run(base + args, capture_output=True).returncode)
                after = resource.getrusage(resource.RUSAGE_CHILDREN)
                cpus.append(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)

            out[label], _ = median_time(run, repeats)
            out[label + " cpu"] = float(np.median(cpus))
            shown = " ".join(a if tmp not in a else "..." for a in args)
            codes_text = "all 0" if set(codes) == {0} else str(codes)
            rows.append((f"dobopt {shown}", repeats, f"{out[label]:.2f}", f"{out[label + ' cpu']:.2f}", codes_text))
            out[label + " ok"] = set(codes) == {0}
    print("\n5. whole commands (subprocesses; interpreter start and imports included)\n" + align(rows))
    return out


def bench_corpus(count: int, seed: int) -> bool:
    """Part 4: the search against the brute force (dobopt.reference) on a random corpus, problem by problem."""
    rows = [("problem", "family", "status", "dobopt dB", "time s", "brute dB", "brute s", "dobopt - brute")]
    worse, failures, times, brute_times = [], [], [], []
    for cp in random_problems(count, seed):
        report = dobopt.design(cp.problem, cp.spec, include_baselines=False)
        for d in report.designs:
            ref = brute_force(cp.problem, d.family, cp.spec)
            value = d.evaluation.disturbance_db if d.meets_spec else math.inf
            gap = value - ref.disturbance_db if ref.evaluation is not None and d.meets_spec else math.nan
            if ref.evaluation is not None and d.status not in ("optimal", "feasible"):
                failures.append((cp.label, d.family, d.status))
            if d.status == "optimal" and gap > TARGET_GAP_DB:
                worse.append((cp.label, d.family, gap))
            times.append(d.solve_time_s)
            brute_times.append(ref.time_s)
            rows.append(
                (
                    cp.label.split(" ")[0],
                    d.family,
                    d.status,
                    f"{value:.3f}" if d.meets_spec else "-",
                    f"{d.solve_time_s:.2f}",
                    f"{ref.disturbance_db:.3f}" if ref.evaluation is not None else "-",
                    f"{ref.time_s:.1f}",
                    f"{gap:+.4f}" if math.isfinite(gap) else "-",
                )
            )
        print(f"  {cp.label}", file=sys.stderr)
    print(f"\n4. corpus: {count} random problems (dobopt.corpus, seed {seed}) against dobopt.reference.brute_force")
    print(align(rows))
    print(
        f"optimal results worse than the brute force by > {TARGET_GAP_DB:g} dB: {len(worse)} {worse}; "
        f"no certified design where the brute force has one: {len(failures)} {failures}; "
        f"median time per family: dobopt {np.median(times):.2f} s, brute force {np.median(brute_times):.1f} s"
    )
    return not worse and not failures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 repeats instead of 7")
    parser.add_argument("--corpus", type=int, default=20, metavar="N", help="random problems in part 4 (0: none)")
    parser.add_argument("--corpus-only", action="store_true", help="only part 4")
    parser.add_argument("--no-commands", action="store_true", help="skip part 5 (tradeoff and report commands)")
    args = parser.parse_args()
    repeats = 2 if args.quick else 7
    if args.corpus_only:
        return 0 if bench_corpus(args.corpus, 2026) else 1
    problem = Problem()
    spec = Spec(noise_bound_db=-20).resolve(problem.implementation)
    bounds = get_family("first-order").default_bounds(problem.implementation, problem.nominal.jn)
    coarse = default_grid(spec, problem.implementation.nyquist)
    print(
        f"dobopt {dobopt.__version__}, python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average "
        f"{os.getloadavg()[0]:.2f}; {repeats} repeats, medians of wall time"
    )

    designs, timings, (build, scan, solve), nlp_best = bench_optimise(problem, spec, bounds, coarse, repeats)
    t_opt, opt = designs["first-order"]
    t_cli, t_cli1, t_import, codes = bench_command(repeats)
    if nlp_best is None or opt.status != "optimal":
        print(f"\nno brute-force comparison: NLP accepted {nlp_best is not None}, optimise() status {opt.status}")
        return 1
    box = (bounds["g_v"], bounds["g_dis"])
    obj, cert, t_grid, t_check = bench_brute_force(
        problem, spec, box, coarse, dense_grid(spec, problem.implementation.nyquist), nlp_best, opt
    )
    nlp_total = build + scan + solve
    corpus_ok = bench_corpus(args.corpus, 2026) if args.corpus else True
    commands = {} if args.no_commands else bench_commands(1 if args.quick else 3)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")
    print("\nissue 13, the certified search (medians; warm: repeated in one process; cold: caches cleared)")
    rows = [("figure", "measured", "target", "")]
    for name, (wall, cpu, cold_wall, cold_cpu) in timings.items():
        target = TARGET_FAMILY_S[name]
        rows.append(
            (
                f"{name} certified optimum",
                f"{wall * 1e3:.0f} ms warm ({cpu * 1e3:.0f} ms CPU), "
                f"{cold_wall * 1e3:.0f} ms cold ({cold_cpu * 1e3:.0f} ms CPU)",
                f"<= {target * 1e3:g} ms",
                "met" if wall <= target else "missed",
            )
        )
    t_cold = timings["first-order"][2]
    rows.append(
        (
            "first-order optimum vs 400x400 numpy grid",
            f"{t_grid / t_opt:.1f}x warm, {t_grid / t_cold:.1f}x cold (grid {t_grid:.3f} s)",
            f">= {TARGET_SPEEDUP:g}x",
            "met" if t_grid / t_opt >= TARGET_SPEEDUP else "missed",
        )
    )
    for label, target in (
        ("tradeoff", TARGET_TRADEOFF_S),
        ("report default", TARGET_REPORT_S["default"]),
        ("report belt", TARGET_REPORT_S["belt"]),
    ):
        if label in commands:
            ok = commands[label] <= target and commands[label + " ok"]
            measured = f"{commands[label]:.2f} s ({commands[label + ' cpu']:.2f} s CPU)"
            rows.append((f"dobopt {label}", measured, f"<= {target:g} s", "met" if ok else "missed"))
    print(align(rows))
    for text, met, detail in [
        (
            f"first-order NLP solve, all starts < {TARGET_SOLVE_S * 1e3:g} ms",
            solve < TARGET_SOLVE_S,
            f"{solve * 1e3:.1f} ms; build {build * 1e3:.1f} ms, scan {scan * 1e3:.1f} ms",
        ),
        (
            f"dobopt design wall time < {TARGET_CLI_S:g} s",
            t_cli < TARGET_CLI_S and set(codes) == {0},
            f"{t_cli:.2f} s; {t_cli1:.2f} s with BLAS threads on every core; import dobopt {t_import:.2f} s",
        ),
        (
            "NLP optimum no worse than the 400x400 grid's (default_grid)",
            obj[2] <= obj[0],
            f"{obj[2]:.4f} vs {obj[0]:.4f} dB",
        ),
        (
            "optimise() optimum no worse than the 400x400 grid's (dense, certified)",
            cert[5] <= cert[3],
            f"{cert[5]:.4f} vs {cert[3]:.4f} dB",
        ),
        (
            f"NLP within {TARGET_GAP_DB:g} dB of the local 200x200 optimum (default_grid)",
            abs(obj[2] - obj[1]) <= TARGET_GAP_DB,
            f"{obj[2] - obj[1]:+.4f} dB",
        ),
        (
            f"optimise() within {TARGET_GAP_DB:g} dB of the local 200x200 optimum (dense, certified)",
            abs(cert[5] - cert[4]) <= TARGET_GAP_DB,
            f"{cert[5] - cert[4]:+.4f} dB",
        ),
        (
            f"optimise() >= {TARGET_SPEEDUP:g}x faster than the 400x400 grid",
            t_grid / t_opt >= TARGET_SPEEDUP,
            f"{t_grid / t_opt:.1f}x: grid {t_grid:.3f} s (+ dense check {t_check:.3f} s) vs optimise() {t_opt:.3f} s;"
            f" NLP alone {nlp_total:.3f} s, {t_grid / nlp_total:.1f}x",
        ),
        (
            "every optimal corpus result within the gap of the brute force; none missing",
            corpus_ok,
            f"{args.corpus} problems" if args.corpus else "not run",
        ),
    ]:
        print(f"target {text}: {'met' if met else 'missed'} ({detail})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
