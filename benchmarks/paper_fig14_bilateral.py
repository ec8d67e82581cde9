"""Paper Fig. 14: bilateral control, master-slave position difference at the contact moment.

The bilateral simulation of ``dobopt.bilateral`` on ``problems/paper-bilateral.toml``
(Table I: Ts = 0.1 ms, Kp = 2500, Kv = 100, Kf = 1, operator and environment as
spring-dampers; the file's choices where the paper gives none). The paper's
simulation is without quantisation: claims are judged on ideal sensing, the
quantised runs (2000 counts/rev) are beside them. Metrics: peak |theta_m -
theta_s| over the window after contact, and the difference at the contact moment.

Run:  /work/venv/bin/python benchmarks/paper_fig14_bilateral.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import paper_common as pc

from dobopt import Loop, load_problem
from dobopt.output import align

PROBLEM = Path(__file__).resolve().parents[1] / "problems" / "paper-bilateral.toml"
SAME_G_DIS = ((1000.0, 500.0), (500.0, 500.0))  # lower G_v at the same G_dis
RAISED = ((500.0, 500.0), (500.0, 1000.0), (500.0, 2000.0), (500.0, 3500.0))  # G_v = 500, G_dis raised
SAME = 0.10


def run(out, quick: bool) -> pc.Result:
    pf = load_problem(PROBLEM)
    kind = pf.scenarios.bilateral
    settings = list(dict.fromkeys(SAME_G_DIS + RAISED))
    loops = [Loop(pf.problem, "first-order", {"g_v": a, "g_dis": b}) for a, b in settings]
    ideal, series = kind.run(loops, False, series=True)
    quant, _ = kind.run(loops, True)
    res = {settings[i]: r for i, _, r in ideal}
    resq = {settings[i]: r for i, _, r in quant}

    def mrad(x):
        return "-" if x is None else f"{1e3 * x:.3f}"

    rows = [
        (
            "G_v",
            "G_dis",
            "stable",
            "ideal: peak diff mrad",
            "diff at contact mrad",
            "contact s",
            "quantised: peak diff mrad",
            "chatter mNm",
        )
    ]
    for s, lp in zip(settings, loops, strict=True):
        r, q = res[s], resq[s]
        rows.append(
            (
                f"{s[0]:g}",
                f"{s[1]:g}",
                "yes" if lp.is_stable() else "NO",
                "diverged" if r.diverged else mrad(r.peak_error_rad),
                mrad(r.difference_at_contact_rad),
                "-" if r.contact_time_s is None else f"{r.contact_time_s:.4f}",
                "diverged" if q.diverged else mrad(q.peak_error_rad),
                "-" if q.chatter_nm is None else f"{1e3 * q.chatter_nm:.3f}",
            )
        )

    def peak(s, table=res):
        r = table[s]
        return np.inf if r.diverged or r.peak_error_rad is None else r.peak_error_rad

    ratio = peak(SAME_G_DIS[1]) / peak(SAME_G_DIS[0])
    peaks = [peak(s) for s in RAISED]
    claims = (
        pc.claim(
            "with the same G_dis, a lower G_v gives almost the same master-slave difference",
            f"G_dis = 500, G_v 500 vs 1000: peak difference ratio {ratio:.3f} (quantised "
            f"{peak(SAME_G_DIS[1], resq) / peak(SAME_G_DIS[0], resq):.3f})",
            abs(ratio - 1) <= SAME,
            f"within {SAME:.0%}",
        ),
        pc.claim(
            "following is decided by G_dis: raising G_dis at G_v = 500 reduces the difference at contact",
            "peak difference "
            + " -> ".join(f"{1e3 * p:.1f}" for p in peaks)
            + " mrad for G_dis "
            + ", ".join(f"{s[1]:g}" for s in RAISED),
            bool(np.all(np.diff(peaks) < 0)),
            "decreasing in G_dis",
        ),
    )
    t = series[0].time
    fig = pc.figure(8, 4.5)
    ax = fig.subplots()
    contact = [r.contact_time_s for r in res.values() if r.contact_time_s is not None]
    t0 = min(contact) if contact else kind.step_time
    window = (t >= t0 - 0.02) & (t <= t0 + 3 * kind.window)
    for i, s in enumerate(settings):
        se = series[i]
        ax.plot(t[window], 1e3 * (se.theta_master - se.theta_slave)[window], label=f"G_v={s[0]:g}, G_dis={s[1]:g}")
    ax.axvline(t0, color="0.5", linestyle=":")
    ax.set(
        title="Fig. 14: master - slave position (ideal sensing)",
        xlabel="time [s]",
        ylabel="theta_master - theta_slave [mrad]",
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    name = pc.save(fig, out, "fig14_bilateral.png")
    return pc.Result(
        "Fig. 14",
        "bilateral control: position difference at contact (simulation)",
        align(rows),
        claims,
        (name,),
        (f"problem: {PROBLEM.name}; {kind.describe()}",),
    )


if __name__ == "__main__":
    sys.exit(pc.main(run, __doc__))
