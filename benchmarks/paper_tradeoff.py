"""The paper's thesis on the loop that runs: the trade-off curve of every family.

``dobopt.tradeoff`` sweeps the noise bound (-40 dB to 0 dB in 2 dB steps; quick:
10 dB steps, 1st-order and conventional only) on the paper's discrete problem,
each solve warm-started from its neighbour. The paper's claim (sections III-IV):
when the noise bound limits the design, G_dis > G_v buys low-band suppression at
the same noise. Also measured: the sweep's time against solving every bound
from cold (``dobopt.optimise``, multi-start), and that both reach the same optima.

Run:  /work/venv/bin/python benchmarks/paper_tradeoff.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys
import time

import numpy as np
import paper_common as pc

from dobopt import Problem, Spec, optimise
from dobopt.output import align
from dobopt.tradeoff import tradeoff

AGREE_DB = 0.01


def _cold(problem, family, bound):
    d = optimise(problem, family, Spec(noise_bound_db=float(bound)))
    return d.evaluation.disturbance_db if d.status == "optimal" else np.nan


def run(out, quick: bool) -> pc.Result:
    problem = Problem()
    bounds = "-40dB:0dB:10dB" if quick else "-40dB:0dB:2dB"
    families = (
        ("first-order", "conventional") if quick else ("first-order", "conventional", "second-order", "velocity-based")
    )
    clock = time.perf_counter()
    t = tradeoff(problem, Spec(), bounds, families)
    t_warm = time.perf_counter() - clock
    cold_families = families if not quick else ("first-order",)
    checked = np.arange(0, len(t.bounds_db), 1 if quick else 4)  # cold solves at these bounds only
    clock = time.perf_counter()
    cold = {f: np.array([_cold(problem, f, t.bounds_db[i]) for i in checked]) for f in cold_families}
    t_cold = (time.perf_counter() - clock) * len(t.bounds_db) / len(checked)  # for the whole sweep
    warm_time = sum(float(t.curve(f).solve_time_s.sum()) for f in cold_families)

    rows = [("bound dB", *(f"{c.family} dB" for c in t.curves), "first-order g_dis/g_v", "advantage dB")]
    adv = t.advantage_db()
    fo = t.curve("first-order")
    for i, b in enumerate(t.bounds_db):
        ratio = fo.params[i]["g_dis"] / fo.params[i]["g_v"] if fo.params[i] else np.nan
        rows.append(
            (
                f"{b:g}",
                *(
                    f"{c.disturbance_db[i]:.2f}" + ("" if c.status[i] == "optimal" else f" ({c.status[i]})")
                    for c in t.curves
                ),
                f"{ratio:.2f}",
                f"{adv[i]:.2f}",
            )
        )
    monotone = all(np.all(np.diff(c.disturbance_db[c.feasible]) <= 0) for c in t.curves)
    excess = max(float(np.nanmax(t.curve(f).disturbance_db[checked] - cold[f])) for f in cold_families)
    better = max(float(np.nanmax(cold[f] - t.curve(f).disturbance_db[checked])) for f in cold_families)
    binding = [i for i, b in enumerate(t.bounds_db) if -30 <= b <= -10]
    claims = (
        pc.claim(
            "G_dis > G_v buys low-band suppression at the same noise (first-order vs conventional optimum)",
            f"advantage {np.nanmin(adv[binding]):.2f}..{np.nanmax(adv[binding]):.2f} dB over -30..-10 dB, "
            f"optimum g_dis/g_v {min(fo.params[i]['g_dis'] / fo.params[i]['g_v'] for i in binding):.2f}.."
            f"{max(fo.params[i]['g_dis'] / fo.params[i]['g_v'] for i in binding):.2f}",
            bool(np.all(adv[binding] > 0.5)),
            "> 0.5 dB at every bound from -30 to -10 dB",
        ),
        pc.claim(
            "(dobopt) the proposed family is never worse than the conventional one",
            f"min advantage {np.nanmin(adv):.3g} dB",
            bool(np.nanmin(adv) >= 0),
            ">= 0 at every bound",
        ),
        pc.claim(
            "(dobopt) a looser noise bound never gives a worse optimum",
            "every curve non-increasing" if monotone else "a curve rises",
            monotone,
            "non-increasing in the bound",
        ),
        pc.claim(
            "(dobopt) the warm-started sweep is never worse than cold multi-start solves",
            f"at {len(checked)} bounds: sweep - cold <= {excess:.2g} dB (sweep better by up to {better:.2g} dB); "
            f"{', '.join(cold_families)}: sweep {warm_time:.2f} s vs cold {t_cold:.2f} s for all bounds "
            f"(x{t_cold / max(warm_time, 1e-9):.1f})",
            excess <= AGREE_DB,
            f"sweep - cold <= {AGREE_DB} dB",
        ),
    )
    fig = pc.figure(8, 5)
    ax = fig.subplots()
    for c in t.curves:
        ax.plot(c.bounds_db, c.disturbance_db, "o-", markersize=3, label=c.family)
    ax.set(
        title="Trade-off on the discrete loop (Ms <= 2)",
        xlabel="noise bound on |theta/eps| over 3000 rad/s..Nyquist [dB]",
        ylabel="best max |theta/tau_l| over 1-100 rad/s [dB]",
    )
    ax.grid(True, alpha=0.3)
    ax.legend()
    name = pc.save(fig, out, "tradeoff.png")
    notes = (f"tradeoff() over {len(t.bounds_db)} bounds x {len(families)} families: {t_warm:.2f} s in all.",)
    return pc.Result(
        "Trade-off",
        "best suppression against the noise bound, per family (discrete loop)",
        align(rows),
        claims,
        (name,),
        notes,
    )


if __name__ == "__main__":
    sys.exit(pc.main(run, __doc__))
