"""How fast the limit of performance is computed, and how it converges with N.

On the default problem (``Problem()``) and two specs, the default one
(``Spec(noise_bound_db=-20)``, position noise channel) and a torque-noise one
(``Spec(noise_bound_db=0, noise_channel="torque")``, |u/eps| <= 0 dB re 1 Nm/rad),
this measures for each FIR length N of the Youla parameter

* the median wall time of ``dobopt.bound.bound(problem, spec, n=N, nominal=...)``
  (nominal resolved once, outside the timing) and of Clarabel's solves in it,
* the certified limit ``bound_db`` (dense grid), the grid optimum, the
  controller order, grid refinements and points, and the pole radius,

and prints each family's certified optimum (``dobopt.optimise``) with its gap
to the bound at every N, and the Bode-integral floor (no LTI controller does
better).

Run:  /work/venv/bin/python benchmarks/bound_speed.py [--quick]   (--quick: 1 repeat, N <= 64; default 3 repeats)
Times are wall-clock medians (time.perf_counter), printed, never asserted. On a busy machine
OpenBLAS threads inflate them (the SVD and matrix products around each solve); compare with
OPENBLAS_NUM_THREADS=1 /work/venv/bin/python benchmarks/bound_speed.py.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import dobopt
from dobopt.bound import bound, gap_to_bound_db, nominal_controller
from dobopt.model import Problem
from dobopt.observers import FAMILIES
from dobopt.output import align
from dobopt.spec import Spec

NS = (8, 16, 32, 64, 128)
SPECS = {
    "position noise, |theta/eps| <= -20 dB": Spec(noise_bound_db=-20.0),
    "torque noise, |u/eps| <= 0 dB": Spec(noise_bound_db=0.0, noise_channel="torque"),
}


def fmt(x, digits=3):
    return "-" if x is None else f"{x:.{digits}f}"


def bench(problem, spec, ns, repeats):
    """Bounds per N (median times) and the families' optima; prints two tables."""
    clock = time.perf_counter()
    nominal = nominal_controller(problem, spec)
    t_nominal = time.perf_counter() - clock
    results = []
    for n in ns:
        runs = [bound(problem, spec, n=n, nominal=nominal) for _ in range(repeats)]
        results.append(
            (
                runs[-1],
                statistics.median(r.solve_time_s for r in runs),
                statistics.median(r.solver_time_s for r in runs),
            )
        )
    rows = [
        (
            "N",
            "status",
            "median s",
            "Clarabel s",
            "rounds",
            "grid pts",
            "bound dB (certified)",
            "grid objective dB",
            "order",
            "pole radius",
            "meets spec",
        )
    ]
    for b, t_wall, t_solver in results:
        ev = b.evaluation
        rows.append(
            (
                b.n,
                b.status,
                f"{t_wall:.3f}",
                f"{t_solver:.3f}",
                b.rounds,
                b.grid_points,
                fmt(b.bound_db, 4),
                fmt(b.grid_objective_db, 4),
                b.order if b.order is not None else "-",
                fmt(ev.pole_radius if ev else None, 6),
                "yes" if b.meets_spec else "no",
            )
        )
    print(align(rows))
    print(
        f"nominal: {nominal.label} (resolved in {t_nominal:.3f} s, not timed above); "
        f"Bode-integral floor {results[0][0].floor_db:.2f} dB (no LTI controller does better)"
    )
    if any(b.message for b, _, _ in results):
        for b, _, _ in results:
            if b.message:
                print(f"  N={b.n}: {b.message}")

    rows = [("family", "status", "certified dB", *(f"gap N={b.n} dB" for b, _, _ in results))]
    for name in FAMILIES:
        d = dobopt.optimise(problem, name, spec)
        gaps = [fmt(gap_to_bound_db(d, b), 2) for b, _, _ in results]
        rows.append((name, d.status, fmt(d.evaluation.disturbance_db if d.meets_spec else None, 4), *gaps))
    print(align(rows))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 repeat and N <= 64 instead of 3 repeats, N <= 128")
    quick = parser.parse_args().quick
    repeats, ns = (1, tuple(n for n in NS if n <= 64)) if quick else (3, NS)
    problem = Problem()
    print(
        f"dobopt {dobopt.__version__}, python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average "
        f"{os.getloadavg()[0]:.2f}; {repeats} repeats, medians of wall time; FIR Youla parameter of length N"
    )
    for title, spec in SPECS.items():
        print(
            f"\n{title} (disturbance band {spec.disturbance_band[0]:g}..{spec.disturbance_band[1]:g} rad/s, "
            f"noise band from {spec.noise_band[0]:g} rad/s to Nyquist, Ms <= {spec.ms:g})"
        )
        bench(problem, spec, ns, repeats)
    print(f"\nload average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
