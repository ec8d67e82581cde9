"""The design search on resonant, delayed axes against two independent references.

For each problem of ``dobopt.corpus.resonant_problems(count, seed)`` (two-inertia
axes with one or two samples of delay, a current lag and a resonance within a
decade below the noise band) and each family, it prints ``dobopt.design``'s
status, optimum and time beside

* ``dobopt.reference.brute_force`` (a fine grid on the dense frequency grid,
  zoom polish, certification; shares only the loop model), and
* the same search with many more starts (``--heavy``: every basin, 16 slices
  of g_v), which must never be better than the default search by more than
  0.01 dB where the default result is ``optimal`` -- if it is, the default
  search missed a basin.

A row is marked MISS where a reference certifies a design more than 0.01 dB
better than an ``optimal`` result. Times are wall-clock on a shared machine:
the load average is printed beside them.

Run:  .venv/bin/python benchmarks/resonant.py [--count 12] [--seed 7] [--points 16] [--families ...]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import dobopt
from dobopt.corpus import resonant_problems
from dobopt.reference import brute_force
from dobopt.solve import SolverSettings, Status

AGREE_DB = 0.01
HEAVY = SolverSettings(basins=64, slices=16)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=12)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--start", type=int, default=0)
    parser.add_argument("--points", type=int, default=16, help="brute-force grid points a side (3 parameters)")
    parser.add_argument("--families", nargs="+", default=["first-order", "second-order", "velocity-based"])
    parser.add_argument("--no-heavy", action="store_true", help="skip the many-starts reference")
    args = parser.parse_args()
    misses = 0
    print(f"load average {os.getloadavg()[0]:.1f}")
    for cp in resonant_problems(args.count, args.seed)[args.start :]:
        print(cp.label, flush=True)
        for family in args.families:
            clock = time.perf_counter()
            d = dobopt.design(cp.problem, cp.spec, [family], include_baselines=False, reference=False).best
            t = time.perf_counter() - clock
            value = d.evaluation.disturbance_db if d.meets_spec else float("inf")
            n = len(dobopt.get_family(family).params)
            clock = time.perf_counter()
            ref = brute_force(cp.problem, family, cp.spec, points=args.points if n == 3 else 48, frequencies=800)
            t_ref = time.perf_counter() - clock
            refs = [ref.disturbance_db]
            heavy_text = ""
            if not args.no_heavy:
                clock = time.perf_counter()
                h = dobopt.optimise(cp.problem, family, cp.spec, settings=HEAVY)
                t_h = time.perf_counter() - clock
                h_value = h.evaluation.disturbance_db if h.meets_spec else float("inf")
                refs.append(h_value)
                heavy_text = f"  heavy {h_value:8.3f} ({t_h:5.1f} s)"
            miss = d.status == Status.OPTIMAL and min(refs) < value - AGREE_DB
            misses += miss
            print(
                f"  {family:15s} {str(d.status):14s} {value:8.3f} ({t:5.1f} s)  brute {ref.disturbance_db:8.3f}"
                f" ({t_ref:5.1f} s){heavy_text}{'  MISS' if miss else ''}",
                flush=True,
            )
    print(f"misses: {misses}; load average {os.getloadavg()[0]:.1f}")
    return 1 if misses else 0


if __name__ == "__main__":
    sys.exit(main())
