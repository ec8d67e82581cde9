"""The limit of performance under a chatter budget: the bound against N, and the families' gaps.

On the default problem (``Problem()``, 2000 counts/rev) and spec (``Spec(noise_bound_db=-20)``):

1. the families' certified optima (``dobopt.design``) with their white-noise chatter
   ``sqrt(q^2/12)*||u/eps||_2`` (exact, ``dobopt.youla.chatter_rms``) and lower gain margin;
2. the bound against the FIR length N (so against the controller order), without a chatter
   budget and with the first-order optimum's chatter as the budget, with ``convergence``'s verdict;
3. each family's gap to the bound under its own chatter as the budget (the same constraints
   the family meets);
4. with ``--candidates``: the bound against N under the chatter budget plus each candidate
   constraint examined for convergence, convex where it is: a disk margin covering the gain
   spread of J/Jn in [0.5, 2] (``|S - 0.5| <= 1.5``: L avoids the disk on [-2, -0.5]), a peak
   torque-noise limit ``|u/eps| <=`` the first-order optimum's peak over the whole band, a
   position-jitter budget ``sqrt(q^2/12)*||theta/eps||_2 <=`` the first-order optimum's, and all
   three; and whether each family meets the candidate (a bound is comparable to a family only
   under constraints the family meets).

Run:  .venv/bin/python benchmarks/bound_chatter.py [--quick] [--candidates]
(--quick: N <= 32.) Times are single wall-clock runs (time.perf_counter), printed with the
load average, never asserted.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

import dobopt
from dobopt.bound import _bound, _rows, bound_sweep, convergence, gap_to_bound_db, nominal_controller
from dobopt.certify import dense_grid
from dobopt.model import Problem
from dobopt.output import align
from dobopt.spec import Spec
from dobopt.youla import chatter_rms, h2_norm, noise_rms, youla_h2, youla_maps

NS = (8, 16, 32, 64, 128)
GAP_NS = (16, 32)
FAMILIES = ("first-order", "conventional", "second-order", "velocity-based")
J_RATIO = (0.5, 2.0)  # the robust set's default inertia spread (dobopt.robust.RobustSet)


def fmt(x, digits=2):
    return "-" if x is None else f"{x:.{digits}f}"


def gain_disk(j_ratio):
    """``(centre, radius)`` of the S-disk that keeps L off the disk on [-1/k_lo, -1/k_hi], k = Jn/J."""
    k_lo, k_hi = 1 / j_ratio[1], 1 / j_ratio[0]
    a, b = 1 - 1 / k_lo, 1 - 1 / k_hi  # 1 + L avoids the disk on [a, b]; S = 1/(1 + L) stays in [1/a, 1/b]
    return (1 / a + 1 / b) / 2, (1 / b - 1 / a) / 2


def candidate_rows(problem, nom, n, names, torque_peak, jitter):
    """``extra(grid)`` for ``dobopt.bound._bound``: the candidates' cones, each normalised to 1."""
    centre, radius = gain_disk(J_RATIO)
    norms = ()
    if "jitter" in names:
        h2 = youla_h2(problem, nom, n, "noise")
        level = jitter / noise_rms(problem)
        norms = ((h2.offset / level, h2.gain / level),)

    def extra(grid):
        maps = youla_maps(problem, nom, grid.sensitivity, n)
        rows = []
        if "disk" in names:
            off, gain = _rows(maps.sensitivity, radius)
            m = len(off) // 2
            off = off - np.r_[np.full(m, centre / radius), np.zeros(m)]
            rows.append((off, gain))
        if "torque" in names:
            rows.append(_rows(maps.torque_noise, torque_peak))
        return norms, tuple(rows)

    return extra


def candidate_margins(loop, w_all, torque_peak, jitter):
    """How far a loop is inside each candidate (>= 0: meets it), on the dense grid."""
    centre, radius = gain_disk(J_RATIO)
    r = loop.response(w_all)
    return {
        "disk": float(radius - np.max(np.abs(r.sensitivity - centre))),
        "torque": float(torque_peak - np.max(np.abs(r.torque_noise))),
        "jitter": float(jitter - noise_rms(loop.problem) * h2_norm(*loop.map_polys("noise"))),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N <= 32")
    ap.add_argument("--candidates", action="store_true", help="also the candidate constraints against N")
    args = ap.parse_args(argv)
    ns = tuple(n for n in NS if n <= 32) if args.quick else NS
    problem, spec = Problem(), Spec(noise_bound_db=-20.0)
    print(f"dobopt {dobopt.__version__}, python {sys.version.split()[0]}, load average {os.getloadavg()}")
    print(f"problem: default, {problem.implementation.counts_per_rev} counts/rev; spec: noise bound -20 dB")
    print()

    report = dobopt.design(problem, spec, FAMILIES, include_baselines=False)
    fams = [d for d in report.designs if d.meets_spec]
    chatter = {d.name: chatter_rms(d.loop()) for d in fams}
    w_all = dense_grid(spec.resolve(problem.implementation), problem.implementation.nyquist)[2]
    fo = report.get("first-order").loop()
    torque_peak = float(np.max(np.abs(fo.response(w_all).torque_noise)))
    jitter = noise_rms(problem) * h2_norm(*fo.map_polys("noise"))
    rows = [("family", "status", "max |theta/tau_l| dB", "chatter mNm", "lower GM dB", "disk", "torque", "jitter")]
    for d in report.designs:
        margins = candidate_margins(d.loop(), w_all, torque_peak, jitter) if d.params else {}
        rows.append(
            (
                d.name,
                d.status,
                fmt(d.evaluation and d.evaluation.disturbance_db),
                fmt(1e3 * chatter_rms(d.loop()) if d.params else None),
                fmt(d.evaluation and d.evaluation.gain_margin_low_db),
                *("meets" if margins.get(k, -1) >= 0 else "fails" for k in ("disk", "torque", "jitter")),
            )
        )
    print("families' certified optima (no chatter budget); candidate constraints each meets:")
    print(align(rows))
    print()

    budget = chatter["first-order"]
    nom = nominal_controller(problem, spec, report.get("conventional"))
    plain = bound_sweep(problem, spec, ns, nominal=nom)
    capped = bound_sweep(problem, spec, ns, nominal=nom, chatter_bound=budget)
    rows = [
        ("N", "order", "bound dB", f"bound dB, chatter <= {budget * 1e3:.2f} mNm", "chatter mNm", "lower GM dB", "s")
    ]
    for a, b in zip(plain, capped, strict=True):
        rows.append(
            (
                a.n,
                b.order,
                fmt(a.bound_db),
                fmt(b.bound_db) + ("" if b.status == "optimal" else f" ({b.status})"),
                fmt(b.chatter_rms and b.chatter_rms * 1e3, 3),
                fmt(b.evaluation and b.evaluation.gain_margin_low_db),
                f"{b.solve_time_s:.1f}",
            )
        )
    print(f"bound against N (nominal {nom.label}); Bode floor {plain[0].floor_db:.1f} dB")
    print(align(rows))
    print("without a budget:", convergence(plain).text)
    print("with the budget: ", convergence(capped).text)
    print()

    gap_ns = tuple(n for n in GAP_NS if n in ns) or ns[:1]
    rows = [
        ("family", "figure dB", "budget mNm", *(f"bound N={n} dB" for n in gap_ns), *(f"gap N={n} dB" for n in gap_ns))
    ]
    for d in fams:
        bs = bound_sweep(problem, spec, gap_ns, nominal=nom, chatter_bound=chatter[d.name])
        rows.append(
            (
                d.name,
                fmt(d.evaluation.disturbance_db),
                fmt(chatter[d.name] * 1e3),
                *(fmt(b.bound_db) for b in bs),
                *(fmt(gap_to_bound_db(d, b)) for b in bs),
            )
        )
    print("each family against the bound under its own chatter as the budget (the constraints it meets):")
    print(align(rows))

    if args.candidates:
        print()
        names = ("disk", "torque", "jitter", "disk+torque+jitter")
        rows = [("N", *(f"chatter + {c} dB" for c in names))]
        results = {c: [] for c in names}
        for n in ns:
            for c in names:
                clock = time.perf_counter()
                extra = candidate_rows(problem, nom, n, c.split("+"), torque_peak, jitter)
                results[c].append(
                    _bound(problem, spec.resolve(problem.implementation), n, nom, clock, {}, budget, extra)
                )
            rows.append((n, *(fmt(results[c][-1].bound_db) for c in names)))
        peak_db = 20 * np.log10(torque_peak)
        print(f"candidates (J/Jn in {J_RATIO}, torque peak {peak_db:.2f} dB, jitter {jitter * 1e6:.1f} urad):")
        print(align(rows))
        for c in names:
            print(f"{c}: {convergence(results[c]).text}")
        print(f"load average at the end {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
