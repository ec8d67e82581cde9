"""Encoder noise: predicted (dobopt.noise) against simulated, design by design.

For the paper's position problem (2000 counts/rev, and finer encoders) and
a seeded set of random axes (the corpus, encoders of 2000 to 2^20 counts):
the white model (exact H2), the count-rate model, the model that holds and
the simulator's measurement against the same run with ideal sensing
(chatter = RMS(u_q - u_ideal), jitter = fluctuation of theta_q - theta_ideal,
offset = its mean), with the ratios. Then the budgets in the search: the
first-order optimum under one chatter budget for encoders of 2^14 and 2^20
counts, and its simulated chatter.

Run:  .venv/bin/python benchmarks/noise_model.py [--quick]
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from test_noise import PAPER_DESIGNS, _random_cases, _run  # noqa: E402  (the test's seeded set, not a copy)

from dobopt import Problem  # noqa: E402
from dobopt.loop import Loop  # noqa: E402
from dobopt.model import Implementation  # noqa: E402
from dobopt.solve import Search  # noqa: E402
from dobopt.spec import Spec  # noqa: E402


def _ratio(a, b) -> str:
    return "-" if a is None or b is None else f"{a / b:.3f}"


def _row(label, pred, sim) -> str:
    w = pred.white
    cr = pred.count_rate_chatter_nm
    return (
        f"{label:<44} {pred.validity:<10} {1e3 * w.chatter_nm:8.4g} {'-' if cr is None else f'{1e3 * cr:8.4g}':>8}"
        f" {1e3 * sim.encoder_chatter_nm:8.4g} {_ratio(pred.chatter_nm, sim.encoder_chatter_nm):>6}"
        f" {1e6 * w.jitter_rad:8.4g} {'-' if pred.jitter_rad is None else f'{1e6 * pred.jitter_rad:8.4g}':>8}"
        f" {1e6 * sim.encoder_jitter_rad:8.4g} {_ratio(pred.jitter_rad, sim.encoder_jitter_rad):>6}"
        f" {'-' if pred.jitter_offset_rad is None else f'{1e6 * pred.jitter_offset_rad:8.4g}':>8}"
        f" {1e6 * sim.encoder_offset_rad:8.4g} {_ratio(pred.jitter_offset_rad, sim.encoder_offset_rad):>6}"
    )


HEADER = (
    f"{'design':<44} {'model':<10} {'white':>8} {'cnt-rate':>8} {'sim':>8} {'ratio':>6}"
    f" {'white':>8} {'pred':>8} {'sim':>8} {'ratio':>6} {'pred':>8} {'sim':>8} {'ratio':>6}\n"
    f"{'':<44} {'':<10} {'chatter mNm RMS':^33} {'jitter urad RMS':^33} {'offset urad':^24}"
)


def main(quick: bool) -> None:
    print(f"load average {os.getloadavg()[0]:.1f} (2 cores)")
    print(HEADER)
    paper = []
    for counts in (2000,) if quick else (2000, 2**14, 2**17):
        problem = Problem(implementation=Implementation(counts_per_rev=counts))
        for family, params in PAPER_DESIGNS:
            label = f"paper {counts}: {family} " + ",".join(f"{k}={v:g}" for k, v in params.items())
            pred, sim = _run(Loop(problem, family, params))
            paper.append((pred.chatter_nm / sim.encoder_chatter_nm, pred.jitter_rad / sim.encoder_jitter_rad))
            print(_row(label[:44], pred, sim))
    ratios = []
    for label, loop, kind in _random_cases():
        pred, sim = _run(loop, kind)
        if pred.chatter_nm is not None:
            ratios.append((pred.chatter_nm / sim.encoder_chatter_nm, pred.jitter_rad / sim.encoder_jitter_rad))
        print(_row(f"{label[:30]} {loop.problem.implementation.counts_per_rev}", pred, sim))
    for what, rows in (("paper's designs", paper), (f"random axes ({len(ratios)} predicted)", ratios)):
        c, j = np.array(rows).T
        print(f"{what}: pred/sim chatter {c.min():.3f} .. {c.max():.3f}, jitter {j.min():.3f} .. {j.max():.3f}")
    print()
    print("first-order optimum under a chatter budget of 1 mNm RMS (no dB bound):")
    for counts in (2**14, 2**20):
        problem = Problem(implementation=Implementation(counts_per_rev=counts))
        clock = time.perf_counter()
        sol = Search(problem, "first-order", Spec(noise_bound_db=None, chatter_bound="1mNm")).solve()
        took = time.perf_counter() - clock
        pred, sim = _run(Loop(problem, "first-order", sol.params))
        print(
            f"  {counts:>8} counts/rev: {sol.status}, g_v={sol.params['g_v']:.1f} g_dis={sol.params['g_dis']:.1f},"
            f" dist {sol.evaluation.disturbance_db:.2f} dB, certified chatter {1e3 * sol.evaluation.chatter_nm:.4f}"
            f" mNm, simulated {1e3 * sim.encoder_chatter_nm:.4f} mNm ({took:.1f} s)"
        )


if __name__ == "__main__":
    main("--quick" in sys.argv[1:])
