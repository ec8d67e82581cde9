"""Dump, or compare against a dump, the certified optima of the default problem and the corpus.

Every family's certified optimum (``dobopt.design``, no baselines) of the
default problem (``Problem()``, ``Spec(noise_bound_db=-20)``) and of
``dobopt.corpus.random_problems(50, 2026)``, as JSON: a speed change must
leave them where they are (to ``--tolerance`` dB, 0.01 by default).

The optima of main at d6f913f (before the speed work) are in ``optima_d6f913f.json``.

Run:  .venv/bin/python benchmarks/optima.py --write before.json
      .venv/bin/python benchmarks/optima.py --compare benchmarks/optima_d6f913f.json [--count N]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import dobopt
from dobopt.corpus import random_problems
from dobopt.model import Problem
from dobopt.spec import Spec


def optima(count: int, before: dict | None = None, tolerance: float = 0.01, start: int = 0) -> dict:
    """``{problem label: {family: {status, disturbance_db, params}}}``, each compared on the way to ``before``."""
    cases = [("default", Problem(), Spec(noise_bound_db=-20))] if start == 0 else []
    cases += [(cp.label, cp.problem, cp.spec) for cp in random_problems(50, 2026)[start:count]]
    out = {}
    for label, problem, spec in cases:
        clock = time.perf_counter()
        report = dobopt.design(problem, spec, include_baselines=False)
        out[label] = {
            d.family: {
                "status": str(d.status),
                "disturbance_db": d.evaluation.disturbance_db if d.meets_spec else None,
                "params": dict(d.params),
            }
            for d in report.designs
        }
        verdict = ""
        if before is not None:
            moved = compare(before, {label: out[label]}, tolerance)
            verdict = f"  largest change {_largest(before, {label: out[label]}):.1e} dB" + "".join(
                f"\n    MOVED {m}" for m in moved
            )
        print(f"{time.perf_counter() - clock:6.2f} s  {label}{verdict}", file=sys.stderr, flush=True)
    return out


def _largest(before: dict, after: dict) -> float:
    """The largest change of a certified optimum present in both [dB]."""
    worst = 0.0
    for label, families in after.items():
        for family, a in families.items():
            x, y = before[label][family]["disturbance_db"], a["disturbance_db"]
            if x is not None and y is not None:
                worst = max(worst, abs(x - y))
    return worst


def compare(before: dict, after: dict, tolerance: float) -> list[str]:
    """Every family whose status or optimum moved by more than ``tolerance`` dB."""
    moved = []
    for label, families in after.items():
        for family, a in families.items():
            b = before[label][family]
            x, y = b["disturbance_db"], a["disturbance_db"]
            same = (x is None and y is None) or (x is not None and y is not None and abs(x - y) <= tolerance)
            if not same or a["status"] != b["status"]:
                moved.append(f"{label} / {family}: {b['status']} {x} -> {a['status']} {y}")
    return moved


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", metavar="JSON")
    group.add_argument("--compare", metavar="JSON")
    parser.add_argument("--count", type=int, default=50, help="corpus problems (default 50)")
    parser.add_argument("--tolerance", type=float, default=0.01, help="dB")
    parser.add_argument("--start", type=int, default=0, help="first corpus problem (0: with the default one)")
    args = parser.parse_args()
    clock = time.perf_counter()
    before = None
    if args.compare:
        with open(args.compare) as f:
            before = json.load(f)
    found = optima(args.count, before, args.tolerance, args.start)
    print(f"total {time.perf_counter() - clock:.1f} s", file=sys.stderr)
    if args.write:
        with open(args.write, "w") as f:
            json.dump(found, f, indent=1)
        return 0
    moved = compare(before, found, args.tolerance)
    worst = _largest(before, found)
    print(f"{len(found)} problems; largest change {worst:.2e} dB; moved beyond {args.tolerance:g} dB: {len(moved)}")
    for line in moved:
        print("  " + line)
    return 1 if moved or math.isnan(worst) else 0


if __name__ == "__main__":
    sys.exit(main())
