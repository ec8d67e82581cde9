"""How fast dobopt designs, and whether its optimum beats brute force.

Measures on the default problem (``Problem()``, ``Spec(noise_bound_db=-20)``):

1. the median time of ``optimise(problem, family, spec)`` per family, and the
   first-order NLP split into build, start scan and IPOPT solves (all starts);
2. the median wall time of ``dobopt design --noise-bound -20dB`` as a
   subprocess (interpreter start and imports included), and of ``import dobopt``;
3. a brute-force first-order design on a 400x400 log grid of (g_v, g_dis) in
   plain numpy, on the optimiser's own constraint grid (``default_grid``) and
   on the certification grid, refined locally on 200x200, compared with the
   optimiser's optimum.

Run:  /work/venv/bin/python benchmarks/design_speed.py [--quick]
(--quick: 2 repeats instead of 7.) Times are printed, never asserted.
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import dobopt
from dobopt.certify import DENSE_POINTS, TOLERANCE_DB, evaluate
from dobopt.loop import Loop
from dobopt.model import Problem
from dobopt.observers import FAMILIES, get_family
from dobopt.optimize import Grid, Nlp, default_grid
from dobopt.spec import Spec

TARGET_SOLVE_S = 0.050  # first-order IPOPT solves, all starts
TARGET_CLI_S = 3.0  # whole `dobopt design` command
TARGET_GAP_DB = 0.01  # to the tight (locally refined) grid optimum
TARGET_SPEEDUP = 50.0  # over the 400x400 grid
GRID_N, LOCAL_N, LOCAL_CELLS = 400, 200, 2  # local box: +-2 cells of the 400-grid
CHUNK = 4000  # grid points per vectorised block
CLI_ARGS = ["design", "--noise-bound", "-20dB"]


def median_time(fn, repeats):
    """Median wall time [s] of ``repeats`` calls and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def table(rows):
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    return "\n".join([lines[0], "  ".join("-" * w for w in widths), *lines[1:]])


# --- 1st-order loop in numpy, one row per (g_v, g_dis) point -------------------

def _pmul(a, b):
    """Row-wise product of polynomials (descending coefficients)."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    out = np.zeros((max(len(a), len(b)), a.shape[1] + b.shape[1] - 1))
    for i in range(b.shape[1]):
        out[:, i:i + a.shape[1]] += a * b[:, i:i + 1]
    return out


def _horner(coeffs, z):
    acc = np.zeros((len(coeffs), len(z)), complex)
    for k in range(coeffs.shape[1]):
        acc = acc * z + coeffs[:, k:k + 1]
    return acc


def loop_polys(problem, g_v, g_dis):
    """K(z) = nk/dk and the characteristic polynomial, descending powers of z.

    K(s) = Jn*[(Kp + Kv*V)*(s + g_dis)/s + g_dis*V], V = g_v*s/(s + g_v), each
    mapped by Tustin, s = c*(z-1)/(z+1), c = 2/Ts:  V = nv/dv, (s+g)/s = ng/(c*(z-1)).
    Plant (ZOH, B = 0): P(z) = b*(z+1)/(z-1)^2, b = Kt/Ktn*Ts^2/(2J).
    """
    ts, jn, outer = problem.implementation.ts, problem.nominal.jn, problem.controller
    c, gv, g = 2.0 / ts, g_v[:, None], g_dis[:, None]
    z_minus_1 = np.array([[1.0, -1.0]])
    dv = np.hstack([c + gv, gv - c])
    nv = gv * c * z_minus_1
    ng = np.hstack([c + g, g - c])
    nk = jn * (_pmul(outer.kp * dv + outer.kv * nv, ng) + g * c * _pmul(z_minus_1, nv))
    dk = c * _pmul(z_minus_1, dv)
    b = problem.plant.kt / problem.nominal.ktn * ts**2 / (2 * problem.plant.j)
    char = _pmul([1.0, -2.0, 1.0], dk)
    char[:, 1:] += b * _pmul([1.0, 1.0], nk)
    return nk, dk, char


def figures(problem, grid, g_v, g_dis):
    """Max dB of theta/tau_l, theta/eps and S on ``grid``, and stability, per point."""
    if problem.plant.b != 0 or problem.implementation.method != "tustin" or problem.implementation.delay:
        raise ValueError("the numpy brute force models B = 0, Tustin, no delay")
    ts = problem.implementation.ts
    kt_ratio = problem.plant.kt / problem.nominal.ktn
    blocks = []
    for i in range(0, len(g_v), CHUNK):
        nk, dk, char = loop_polys(problem, g_v[i:i + CHUNK], g_dis[i:i + CHUNK])

        def peak(omega, which):
            z = np.exp(1j * omega * ts)
            pd = ts**2 / (2 * problem.plant.j) * (z + 1) / (z - 1) ** 2
            ell = kt_ratio * pd * _horner(nk, z) / _horner(dk, z)
            s = 1.0 / (1.0 + ell)
            return 20 * np.log10(np.abs({"dist": pd * s, "noise": ell * s, "sens": s}[which])).max(axis=1)

        monic = char[:, 1:] / char[:, :1]
        comp = np.zeros((len(char), 4, 4))
        comp[:, 0, :] = -monic
        comp[:, [1, 2, 3], [0, 1, 2]] = 1.0
        radius = np.abs(np.linalg.eigvals(comp)).max(axis=1)
        blocks.append((peak(grid.disturbance, "dist"), peak(grid.noise, "noise"), peak(grid.sensitivity, "sens"),
                       radius < 1.0))
    return tuple(np.concatenate(col) for col in zip(*blocks))


def feasible(spec, fig):
    _, noise, ms, stable = fig
    return stable & (noise <= spec.noise_bound_db + TOLERANCE_DB) & (ms <= spec.ms_db + TOLERANCE_DB)


def log_grid(box_v, box_d, n):
    gv, gd = np.meshgrid(np.geomspace(*box_v, n), np.geomspace(*box_d, n), indexing="ij")
    return gv.ravel(), gd.ravel()


def dense_grid(spec, nyquist):
    """The frequencies ``dobopt.certify.evaluate`` checks."""
    (d_lo, d_hi), (n_lo, n_hi) = spec.disturbance_band, spec.noise_band
    w_dist, w_noise = np.geomspace(d_lo, d_hi, DENSE_POINTS // 2), np.geomspace(n_lo, n_hi, DENSE_POINTS // 2)
    return Grid(w_dist, w_noise, np.unique(np.concatenate([np.geomspace(d_lo / 100, nyquist, DENSE_POINTS),
                                                           w_dist, w_noise])))


def search(problem, spec, coarse, dense, box_v, box_d, n):
    """Best point of an n x n grid feasible on ``coarse``, and on ``dense`` too.

    Dense candidates are the coarse-feasible points in order of coarse
    objective, checked in blocks until the coarse objective passes the best
    dense one (the peak sits at the band edge, which both grids contain).
    Returns the two optima ``(g_v, g_dis, objective dB)``, the number of
    coarse-feasible points, of dense candidates, and the times [s] of both stages.
    """
    clock = time.perf_counter()
    gv, gd = log_grid(box_v, box_d, n)
    fig = figures(problem, coarse, gv, gd)
    obj = np.where(feasible(spec, fig), fig[0], np.inf)
    best = int(np.argmin(obj))
    t_coarse = time.perf_counter() - clock
    order, best_dense, checked = np.argsort(obj)[: int(np.isfinite(obj).sum())], None, 0
    for k in range(0, len(order), CHUNK):
        idx = order[k:k + CHUNK]
        if best_dense is not None and obj[idx[0]] >= best_dense[2]:
            break
        dfig = figures(problem, dense, gv[idx], gd[idx])
        dobj = np.where(feasible(spec, dfig), dfig[0], np.inf)
        checked += len(idx)
        j = int(np.argmin(dobj))
        if np.isfinite(dobj[j]) and (best_dense is None or dobj[j] < best_dense[2]):
            best_dense = (gv[idx[j]], gd[idx[j]], dobj[j])
    return ((gv[best], gd[best], obj[best]), best_dense, len(order), checked, t_coarse,
            time.perf_counter() - clock - t_coarse)


def local_box(point, bounds, n):
    """+-LOCAL_CELLS cells of an n-point log axis around ``point``, within ``bounds``."""
    out = []
    for x, (lo, hi) in zip(point, bounds):
        h = LOCAL_CELLS * math.log(hi / lo) / (n - 1)
        out.append((max(lo, x * math.exp(-h)), min(hi, x * math.exp(h))))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 repeats instead of 7")
    repeats = 2 if parser.parse_args().quick else 7
    problem = Problem()
    spec = Spec(noise_bound_db=-20).resolve(problem.implementation)
    nyquist = problem.implementation.nyquist
    fam = get_family("first-order")
    bounds = fam.default_bounds(problem.implementation, problem.nominal.jn)
    coarse, dense = default_grid(spec, nyquist), dense_grid(spec, nyquist)
    print(f"dobopt {dobopt.__version__}, python {sys.version.split()[0]}, {repeats} repeats, medians of wall time")

    # 1. optimise() per family; first call in the process separately (IPOPT load etc.)
    rows, designs = [("family", "status", "first call s", "median s", "dist dB (certified)", "NLP iterations")], {}
    for name in FAMILIES:
        first = time.perf_counter()
        dobopt.optimise(problem, name, spec)
        first = time.perf_counter() - first
        t, d = median_time(lambda n=name: dobopt.optimise(problem, n, spec), repeats)
        designs[name] = (t, d)
        dist = f"{d.evaluation.disturbance_db:.4f}" if d.evaluation else "-"
        rows.append((name, d.status, f"{first:.3f}", f"{t:.3f}", dist, d.stats.iterations if d.stats else "-"))
    print("\n1. dobopt.optimise(problem, family, spec)\n" + table(rows))

    def phases():
        t0 = time.perf_counter()
        nlp = Nlp(problem, fam, spec, coarse, bounds)
        t1 = time.perf_counter()
        points = nlp.starts()
        t2 = time.perf_counter()
        runs = [nlp.solve(p) for p in points]
        return (t1 - t0, t2 - t1, time.perf_counter() - t2), runs

    samples = [phases() for _ in range(repeats)]
    build, scan, solve = (statistics.median(s[0][k] for s in samples) for k in range(3))
    runs = samples[-1][1]
    accepted = [r for r in runs if r.success]
    nlp_best = min(accepted, key=lambda r: r.objective) if accepted else None
    print(f"\nfirst-order NLP on default_grid ({len(coarse.disturbance)}/{len(coarse.noise)}/"
          f"{len(coarse.sensitivity)} points), {len(runs)} starts, {len(accepted)} accepted "
          f"({', '.join(sorted({r.return_status for r in runs}))}), iterations {[r.iterations for r in runs]}")
    print(table([("phase", "median s"), ("build (casadi + IPOPT)", f"{build:.4f}"), ("scan (starts())", f"{scan:.4f}"),
                 ("solve, all starts", f"{solve:.4f}"), ("total", f"{build + scan + solve:.4f}")]))

    # 2. the whole command and the import
    script = Path(sys.executable).with_name("dobopt")
    cmd = [str(script)] if script.exists() else [sys.executable, "-m", "dobopt.cli"]
    module_ok = subprocess.run([sys.executable, "-m", "dobopt.cli", "--help"], capture_output=True).returncode == 0
    codes = []
    t_cli, _ = median_time(lambda: codes.append(subprocess.run(cmd + CLI_ARGS, capture_output=True).returncode),
                           repeats)
    t_import, _ = median_time(lambda: subprocess.run([sys.executable, "-c", "import dobopt"], check=True), repeats)
    t_python, _ = median_time(lambda: subprocess.run([sys.executable, "-c", "pass"], check=True), repeats)
    trace = subprocess.run([sys.executable, "-X", "importtime", "-c", "import dobopt"], capture_output=True,
                           text=True).stderr
    heavy: dict[str, int] = {}
    for line in trace.splitlines()[1:]:
        _, _, cumulative, name = (part.strip() for part in line.replace("import time:", "|").split("|"))
        top = name.split(".")[0]
        heavy[top] = max(heavy.get(top, 0), int(cumulative))
    heaviest = sorted(((v, k) for k, v in heavy.items() if k != "dobopt"), reverse=True)[:5]
    print(f"\n2. command: {' '.join(cmd + CLI_ARGS)}   (exit codes {codes}; "
          f"'python -m dobopt.cli --help' {'works' if module_ok else 'FAILS'})")
    print(table([("what", "median s"), ("dobopt design --noise-bound -20dB", f"{t_cli:.3f}"),
                 ("python -c 'import dobopt'", f"{t_import:.3f}"), ("python -c 'pass'", f"{t_python:.3f}")]))
    print(f"import dobopt (-X importtime, cumulative, overlapping): {heavy.get('dobopt', 0) / 1e6:.3f} s; "
          + ", ".join(f"{k} {v / 1e6:.3f} s" for v, k in heaviest))

    # 3. brute force on the 400x400 grid, then 200x200 around each optimum
    clock = time.perf_counter()
    gv, gd = log_grid(bounds["g_v"], bounds["g_dis"], GRID_N)
    grid_fig = figures(problem, coarse, gv, gd)
    t_grid = time.perf_counter() - clock
    clock = time.perf_counter()
    grid_best, grid_dense, checked = search(problem, spec, coarse, dense, bounds["g_v"], bounds["g_dis"], GRID_N)
    t_search = time.perf_counter() - clock
    box = [bounds["g_v"], bounds["g_dis"]]
    local_best = search(problem, spec, coarse, dense, *local_box(grid_best[:2], box, GRID_N), LOCAL_N)[0]
    local_dense = search(problem, spec, coarse, dense, *local_box(grid_dense[:2], box, GRID_N), LOCAL_N)[1]
    t_opt, opt = designs["first-order"]
    print(f"\n3. brute force, first-order, {GRID_N}x{GRID_N} log grid over g_v {bounds['g_v']}, g_dis "
          f"{bounds['g_dis']} rad/s: {int(feasible(spec, grid_fig).sum())} points feasible on default_grid; "
          f"evaluation {t_grid:.3f} s; with the dense check of {checked} candidates {t_search:.3f} s")
    points = [("grid 400x400, feasible on default_grid", *grid_best[:2]),
              ("local 200x200, feasible on default_grid", *local_best[:2]),
              ("NLP on default_grid (no refinement)", nlp_best.params["g_v"], nlp_best.params["g_dis"]),
              ("grid 400x400, feasible on dense grid", *grid_dense[:2]),
              ("local 200x200, feasible on dense grid", *local_dense[:2]),
              ("optimise() (refined, certified)", opt.params["g_v"], opt.params["g_dis"])]
    rows, value = [("point", "g_v", "g_dis", "coarse: dist/noise/Ms dB", "ok", "dense: dist/noise/Ms dB", "ok",
                    "certify dist dB", "meets")], {}
    for label, v, g in points:
        arr = (np.array([v]), np.array([g]))
        cf, df = figures(problem, coarse, *arr), figures(problem, dense, *arr)
        ev = evaluate(Loop(problem, fam, {"g_v": v, "g_dis": g}), spec)
        value[label] = (cf[0][0], ev.disturbance_db)
        rows.append((label, f"{v:.2f}", f"{g:.2f}", "/".join(f"{x[0]:.4f}" for x in cf[:3]),
                     "yes" if feasible(spec, cf)[0] else "no", "/".join(f"{x[0]:.4f}" for x in df[:3]),
                     "yes" if feasible(spec, df)[0] else "no", f"{ev.disturbance_db:.4f}",
                     "yes" if ev.meets_spec else "no"))
    print(table(rows))
    print("coarse = default_grid (the NLP's constraint grid before refinement); dense = certify's grid "
          f"({len(dense.disturbance)}/{len(dense.noise)}/{len(dense.sensitivity)} points); ok = stable and within "
          f"{spec.noise_bound_db:g} dB noise and {spec.ms_db:.4f} dB Ms (+{TOLERANCE_DB:g} dB)")
    resp = Loop(problem, fam, opt.params).response(dense.sensitivity)
    mine = figures(problem, Grid(dense.sensitivity[-1:], dense.sensitivity, dense.sensitivity), *(
        np.array([opt.params[p]]) for p in ("g_v", "g_dis")))
    print(f"check: numpy vs dobopt.loop at the optimum, peak |S| {mine[2][0]:.6f} vs {resp.db('sensitivity').max():.6f}"
          f" dB, peak |T| {mine[1][0]:.6f} vs {resp.db('noise').max():.6f} dB")

    # targets
    nlp_coarse, grid_coarse = value[points[2][0]][0], value[points[0][0]][0]
    local_coarse, grid_cert = value[points[1][0]][0], value[points[3][0]][1]
    local_cert, opt_cert = value[points[4][0]][1], opt.evaluation.disturbance_db
    nlp_total = build + scan + solve
    targets = [
        (f"first-order NLP solve, all starts < {TARGET_SOLVE_S * 1e3:g} ms", solve < TARGET_SOLVE_S,
         f"{solve * 1e3:.1f} ms; build {build * 1e3:.1f} ms, scan {scan * 1e3:.1f} ms"),
        (f"dobopt design wall time < {TARGET_CLI_S:g} s", t_cli < TARGET_CLI_S and set(codes) == {0},
         f"{t_cli:.2f} s, import dobopt {t_import:.2f} s"),
        ("NLP optimum no worse than the 400x400 grid's (default_grid)", nlp_coarse <= grid_coarse,
         f"{nlp_coarse:.4f} vs {grid_coarse:.4f} dB"),
        ("optimise() optimum no worse than the 400x400 grid's (dense, certified)", opt_cert <= grid_cert,
         f"{opt_cert:.4f} vs {grid_cert:.4f} dB"),
        (f"NLP within {TARGET_GAP_DB:g} dB of the local 200x200 optimum (default_grid)",
         abs(nlp_coarse - local_coarse) <= TARGET_GAP_DB, f"{nlp_coarse - local_coarse:+.4f} dB"),
        (f"optimise() within {TARGET_GAP_DB:g} dB of the local 200x200 optimum (dense, certified)",
         abs(opt_cert - local_cert) <= TARGET_GAP_DB, f"{opt_cert - local_cert:+.4f} dB"),
        (f"optimise() >= {TARGET_SPEEDUP:g}x faster than the 400x400 grid", t_grid / t_opt >= TARGET_SPEEDUP,
         f"{t_grid / t_opt:.1f}x: grid {t_grid:.3f} s (with dense check {t_search:.3f} s) vs optimise() "
         f"{t_opt:.3f} s; NLP alone {nlp_total:.3f} s, {t_grid / nlp_total:.1f}x"),
    ]
    print()
    for text, met, detail in targets:
        print(f"target {text}: {'met' if met else 'missed'} ({detail})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
