"""Paper Figs. 12-13: position control under a load pulse, different G_v and G_dis.

The paper's experiment in the quantised discrete-time simulation
(``dobopt.scenarios.PositionScenario``: theta_cmd = 0.5 cos 2t - 0.5 rad,
0.05 Nm for 7.0 <= t < 7.5 s, Ts = 0.2 ms, 2000 counts/rev, Kp = 1600,
Kv = 80). Fig. 12: G_v = 500 and G_v = 300 at G_dis = 400. Fig. 13: G_v = 500
and G_dis raised from 400 to 1000. Metrics on the true angle: peak and RMS
error over 7-8 s, chatter (RMS torque-reference noise before the pulse).
Ideal sensing is shown beside the quantised runs.

Run:  /work/venv/bin/python benchmarks/paper_fig12_13_position.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import numpy as np
import paper_common as pc

from dobopt import Loop, Problem
from dobopt.output import align
from dobopt.scenarios import PositionScenario

FIG12 = ((500.0, 400.0), (300.0, 400.0))
FIG13 = ((500.0, 400.0), (500.0, 600.0), (500.0, 800.0), (500.0, 1000.0))
SAME = 0.10


def run(out, quick: bool) -> pc.Result:
    problem = Problem()
    kind = PositionScenario()
    settings = list(dict.fromkeys(FIG12 + FIG13))
    loops = [Loop(problem, "first-order", {"g_v": a, "g_dis": b}) for a, b in settings]
    runs, series = kind.run(loops, True, series=True)
    ideal, _ = kind.run(loops, False)
    res = {settings[i]: r for i, _, r in runs}
    res_ideal = {settings[i]: r for i, _, r in ideal}
    rows = [
        (
            "G_v",
            "G_dis",
            "stable (discrete)",
            "peak err mrad",
            "rms err mrad",
            "chatter mNm",
            "ideal peak mrad",
            "diverged",
        )
    ]
    for s, lp in zip(settings, loops, strict=True):
        r, ri = res[s], res_ideal[s]
        cells = (
            ("-", "-", "-")
            if r.diverged
            else (f"{1e3 * r.peak_error_rad:.3f}", f"{1e3 * r.rms_error_rad:.3f}", f"{1e3 * r.chatter_nm:.3f}")
        )
        rows.append(
            (
                f"{s[0]:g}",
                f"{s[1]:g}",
                "yes" if lp.is_stable() else "NO",
                *cells,
                "-" if ri.diverged else f"{1e3 * ri.peak_error_rad:.3f}",
                f"yes, at {r.diverged_at_s:.3f} s" if r.diverged else "no",
            )
        )

    def peak(s):
        return np.inf if res[s].diverged else res[s].peak_error_rad

    ratio12 = peak(FIG12[1]) / peak(FIG12[0])
    peaks13 = [peak(s) for s in FIG13]
    ok13 = not any(res[s].diverged for s in FIG13) and all(loops[settings.index(s)].is_stable() for s in FIG13)
    claims = (
        pc.claim(
            "Fig. 12: G_v = 300 (below G_dis = 400) responds almost the same as G_v = 500",
            f"peak error ratio 300/500 = {ratio12:.3f}",
            abs(ratio12 - 1) <= SAME,
            f"within {SAME:.0%}",
        ),
        pc.claim(
            "Fig. 13: G_dis can be raised to 1000 at G_v = 500 without divergence",
            f"{sum(not res[s].diverged for s in FIG13)}/{len(FIG13)} runs bounded, all loops stable: {ok13}",
            ok13,
            "no divergence, every closed-loop |z| < 1",
        ),
        pc.claim(
            "Fig. 13: the influence of the disturbance is greatly reduced as G_dis rises",
            "peak error "
            + " -> ".join(f"{1e3 * p:.1f}" for p in peaks13)
            + f" mrad; 1000 vs 400: x{peaks13[-1] / peaks13[0]:.2f}",
            bool(np.all(np.diff(peaks13) < 0)) and peaks13[-1] / peaks13[0] < 0.6,
            "decreasing, and below 60 % at 1000 (400/1000 = 40 % expected)",
        ),
    )
    ts = problem.implementation.ts
    window = slice(int(round(6.95 / ts)), int(round(7.8 / ts)))
    fig = pc.figure(11, 4.5)
    axes = fig.subplots(1, 2, sharey=True)
    for ax, group, title in ((axes[0], FIG12, "Fig. 12: different G_v"), (axes[1], FIG13, "Fig. 13: different G_dis")):
        for s in group:
            i = settings.index(s)
            se = series[i]
            ax.plot(
                se.time[window],
                1e3 * (se.theta - se.theta_cmd)[window],
                label=f"G_v={s[0]:g}, G_dis={s[1]:g}",
                linewidth=1,
            )
        ax.set(title=title + " (quantised)", xlabel="time [s]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("theta - theta_cmd [mrad]")
    name = pc.save(fig, out, "fig12_13_position.png")
    return pc.Result(
        "Figs. 12-13", "position control under a load pulse (quantised simulation)", align(rows), claims, (name,)
    )


if __name__ == "__main__":
    sys.exit(pc.main(run, __doc__))
