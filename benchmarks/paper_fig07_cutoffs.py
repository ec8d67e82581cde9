"""Paper Fig. 7: effect of G_v and G_dis on the practical 1st-order observer (continuous).

The observer of the paper's Fig. 2 (dobopt family ``first-order``) on the paper's
problem, continuous time (``Loop(..., discrete=False)``: the paper's ideal loop).
G_dis is varied at G_v = 1000 and G_v at G_dis = 500; designs with the same
product G_v*G_dis are compared at high frequency, where |theta/eps| tends to
(Kp + Kv*G_v + G_v*G_dis)/w^2 (docs/model.md section 2).

Run:  /work/venv/bin/python benchmarks/paper_fig07_cutoffs.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import numpy as np
import paper_common as pc

from dobopt import Loop, Problem
from dobopt.output import align

G_DIS = (250.0, 500.0, 1000.0, 2000.0)  # at G_v = 1000
G_V = (250.0, 500.0, 1000.0, 2000.0)  # at G_dis = 500
EQUAL_PRODUCT = ((2000.0, 250.0), (1000.0, 500.0), (500.0, 1000.0), (250.0, 2000.0))  # G_v*G_dis = 5e5
HIGH = 1e5  # [rad/s], on the asymptote


def response(problem, g_v, g_dis, omega):
    return Loop(problem, "first-order", {"g_v": g_v, "g_dis": g_dis}, discrete=False).response(omega)


def run(out, quick: bool) -> pc.Result:
    problem = Problem()
    kp, kv = problem.controller.kp, problem.controller.kv
    omega = np.geomspace(0.1, 1e6, 300 if quick else 2000)
    at = np.array([1.0, HIGH])
    rows = [("G_v", "G_dis", "G_v*G_dis", "stable", "dist @1 rad/s dB", "noise @1e5 dB", "asymptote dB")]
    settings = sorted({*((1000.0, g) for g in G_DIS), *((g, 500.0) for g in G_V), *EQUAL_PRODUCT})
    figures = {}
    for g_v, g_dis in settings:
        m = response(problem, g_v, g_dis, at)
        stable = Loop(problem, "first-order", {"g_v": g_v, "g_dis": g_dis}, discrete=False).is_stable()
        asym = 20 * np.log10((kp + kv * g_v + g_v * g_dis) / HIGH**2)
        figures[(g_v, g_dis)] = (float(m.db("disturbance")[0]), float(m.db("noise")[1]))
        rows.append(
            (
                f"{g_v:g}",
                f"{g_dis:g}",
                f"{g_v * g_dis:.3g}",
                "yes" if stable else "NO",
                f"{figures[(g_v, g_dis)][0]:.2f}",
                f"{figures[(g_v, g_dis)][1]:.2f}",
                f"{asym:.2f}",
            )
        )
    low_by_gv = [figures[(g, 500.0)][0] for g in G_V]
    low_by_gdis = [figures[(1000.0, g)][0] for g in G_DIS]
    step = np.diff(low_by_gdis)  # per doubling of G_dis
    hf_equal = [figures[c][1] for c in EQUAL_PRODUCT]
    hf_by_product = figures[(1000.0, 2000.0)][1] - figures[(1000.0, 500.0)][1]  # product x4 at the same G_v
    claims = (
        pc.claim(
            "low-frequency disturbance suppression is determined by G_dis (not G_v)",
            f"G_v 250..2000 at G_dis = 500: spread {np.ptp(low_by_gv):.3f} dB at 1 rad/s; each doubling of "
            f"G_dis: {', '.join(pc.fmt_db(x) for x in step)}",
            np.ptp(low_by_gv) < 0.5 and np.all(np.abs(step + 6.02) < 0.5),
            "G_v spread < 0.5 dB; doubling G_dis gives -6.0 +- 0.5 dB",
        ),
        pc.claim(
            "high-frequency noise sensitivity is determined by the product G_v*G_dis",
            f"G_v*G_dis = 5e5 with G_dis/G_v from 1/8 to 8: spread {np.ptp(hf_equal):.2f} dB at 1e5 rad/s; "
            f"product x4 at G_v = 1000: {pc.fmt_db(hf_by_product)}",
            np.ptp(hf_equal) < 3.0 and hf_by_product > 9.0,
            "equal-product spread < 3 dB (the Kv*G_v term differs) while x4 the product gives > 9 dB",
        ),
    )
    fig = pc.figure(11, 7)
    axes = fig.subplots(2, 2, sharex=True)
    for col, (label, cases) in enumerate(
        (
            ("G_v = 1000, G_dis varied", [(1000.0, g) for g in G_DIS]),
            ("G_dis = 500, G_v varied", [(g, 500.0) for g in G_V]),
        )
    ):
        for g_v, g_dis in cases:
            m = response(problem, g_v, g_dis, omega)
            axes[0, col].semilogx(omega, m.db("disturbance"), label=f"G_v={g_v:g}, G_dis={g_dis:g}")
            axes[1, col].semilogx(omega, m.db("noise"), label=f"G_v={g_v:g}, G_dis={g_dis:g}")
        axes[0, col].set(title=f"|theta/tau_l|: {label}", ylabel="dB re rad/Nm", ylim=(-140, 10))
        axes[1, col].set(title=f"|theta/eps|: {label}", ylabel="dB", xlabel="rad/s", ylim=(-100, 15))
    for ax in axes.ravel():
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    name = pc.save(fig, out, "fig07_cutoffs.png")
    return pc.Result("Fig. 7", "effect of G_v and G_dis (continuous)", align(rows), claims, (name,))


if __name__ == "__main__":
    sys.exit(pc.main(run, __doc__))
