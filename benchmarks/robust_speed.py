"""Design time of a robust design (9 plants plus the nominal) against the nominal design.

Run: python benchmarks/robust_speed.py [--quick]

The robust set is J/Jn in [0.5, 2] and Kt/Ktn in [0.9, 1.1] on a 3x3 log grid
(``dobopt.robust.RobustSet()``): nine plants besides the nominal one, each
with its own constraints in the NLP. Prints median wall times over repeats,
the certified worst-case figure and the J/Jn robustness interval of each
design. Times are medians on a shared machine; nothing is asserted.
"""

from __future__ import annotations

import sys
import time

from paper_common import median_time

from dobopt import Problem, Spec, optimise
from dobopt.robust import RobustSet, j_ratio_interval


def main(quick: bool = False) -> None:
    repeats = 2 if quick else 5
    problem, spec = Problem(), Spec(noise_bound_db=-20.0)
    robust = RobustSet()
    print(
        f"robust set: {robust.describe(problem)}: "
        f"{len(robust.members(problem))} plants besides the nominal; {repeats} repeats, medians"
    )
    rows = [("family", "set", "median s", "status", "worst dist dB", "g_v", "g_dis", "J/Jn interval", "interval s")]
    ratio = {}
    for family in ("first-order", "conventional"):
        for label, r in (("nominal", None), ("robust", robust)):
            t, d = median_time(lambda family=family, r=r: optimise(problem, family, spec, robust=r), repeats)
            t_int = time.perf_counter()
            lo, hi = j_ratio_interval(d.loop(), spec)
            t_int = time.perf_counter() - t_int
            ratio.setdefault(family, {})[label] = t
            rows.append(
                (
                    family,
                    label,
                    f"{t:.3f}",
                    d.status,
                    f"{d.evaluation.disturbance_db:.3f}",
                    f"{d.params['g_v']:.1f}",
                    f"{d.params['g_dis']:.1f}",
                    f"[{lo:.4g}, {hi:.4g}]",
                    f"{t_int:.3f}",
                )
            )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for i, r in enumerate(rows):
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))
        if i == 0:
            print("  ".join("-" * w for w in widths))
    for family, t in ratio.items():
        print(f"{family}: robust design takes {t['robust'] / t['nominal']:.1f}x the nominal design's time")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv[1:])
