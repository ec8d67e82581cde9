"""Paper Figs. 9-10: the proposed observer against the 2nd-order and velocity-based observers.

The paper's settings, continuous time (``Loop(..., discrete=False)``): proposed
1st-order G_v = 500, G_dis = 1000; 2nd-order (position-based) Butterworth at
1000 rad/s (k1 = 1e6, k2 = 1414) with G_v = 500 for the PD; velocity-based
(simplified compensator, paper eq. 6) with G_disv = G_dis = 1000 and G_v = 500.
The paper gives no D.

With the pseudo-derivative at G_v = 500 the velocity-based loop is unstable at
G_disv = 1000 for every D >= 0: its characteristic polynomial is
s^4 + G_v s^3 + (Kp + Kv G_v) s^2 + (Kp G_v + Kp G + Kv G_v G + G D G_v/Jn) s + Kp G_v G
and the Routh entry G_v (Kp + Kv G_v) - (Kp G_v + Kp G + Kv G_v G + ...) is negative.
Its claims are then judged on a stand-in that is stable: G_v = 2000 (the
smallest round value above the D = 0 limit of about 1020 rad/s), G_disv = 1000,
D = 0.01*Jn*G_disv, said so in the table.

Run:  /work/venv/bin/python benchmarks/paper_fig09_10_observers.py [--quick] [--out DIR]
"""

from __future__ import annotations

import math
import sys

import numpy as np
import paper_common as pc

from dobopt import Loop, Problem
from dobopt.model import Outer
from dobopt.output import align

WC = 1000.0
LOW = (1.0, 10.0)
MID = (100.0, 3000.0)
HIGH = (1e4, 1e5)


def settings(problem: Problem) -> dict[str, tuple[str, dict]]:
    jn = problem.nominal.jn
    return {
        "proposed 500/1000": ("first-order", {"g_v": 500.0, "g_dis": 1000.0}),
        "2nd-order Butterworth 1000": ("second-order", {"g_v": 500.0, "k1": WC**2, "k2": math.sqrt(2) * WC}),
        "velocity-based 500/1000 (paper)": ("velocity-based", {"g_v": 500.0, "g_disv": 1000.0, "d": 0.01 * jn * 1000}),
        "velocity-based 2000/1000 (stand-in)": (
            "velocity-based",
            {"g_v": 2000.0, "g_disv": 1000.0, "d": 0.01 * jn * 1000},
        ),
    }


def _d_scan_stable(problem: Problem) -> int:
    """How many D in 1e-3*Jn .. 1e5*Jn give a stable velocity-based loop at G_v = 500, G_disv = 1000."""
    jn = problem.nominal.jn
    return sum(
        Loop(problem, "velocity-based", {"g_v": 500.0, "g_disv": 1000.0, "d": d * jn}, discrete=False).is_stable()
        for d in np.geomspace(1e-3, 1e5, 33)
    )


def run(out, quick: bool) -> pc.Result:
    problem = Problem()
    omega = np.geomspace(0.1, 1e6, 300 if quick else 2000)
    cases = settings(problem)
    loops = {n: Loop(problem, f, p, discrete=False) for n, (f, p) in cases.items()}
    resp = {n: lp.response(omega) for n, lp in loops.items()}
    stable = {n: lp.is_stable() for n, lp in loops.items()}
    # without the outer loop (Kp -> 0, Kv = 0): does the observer alone keep the loop stable?
    alone = Problem(controller=Outer(kp=1e-6, kv=0.0))
    alone_stable = {n: Loop(alone, f, p, discrete=False).is_stable() for n, (f, p) in cases.items()}

    def band(n, which, lo, hi):
        m = (omega >= lo) & (omega <= hi)
        return resp[n].db(which)[m]

    rows = [
        (
            "observer",
            "params",
            "stable",
            "alone stable",
            "dist 1-10 mean dB",
            "dist peak 100-3000 dB",
            "noise peak 100-3000 dB",
            "noise @1e4 dB",
            "noise @1e5 dB",
        )
    ]
    for n, (_, p) in cases.items():
        hi = loops[n].response(np.array(HIGH)).db("noise")
        rows.append(
            (
                n,
                " ".join(f"{k}={v:.4g}" for k, v in p.items()),
                "yes" if stable[n] else "NO",
                "yes" if alone_stable[n] else "no",
                f"{band(n, 'disturbance', *LOW).mean():.2f}",
                f"{band(n, 'disturbance', *MID).max():.2f}",
                f"{band(n, 'noise', *MID).max():.2f}",
                f"{hi[0]:.2f}",
                f"{hi[1]:.2f}",
            )
        )
    prop, sec, vel_paper, vel = cases
    d_low_2nd = float(np.mean(band(sec, "disturbance", *LOW) - band(prop, "disturbance", *LOW)))
    hf = {n: loops[n].response(np.array(HIGH)).db("noise") for n in cases}
    d_hf_2nd = float(np.min(hf[sec] - hf[prop]))
    n_stable_d = _d_scan_stable(problem)
    d_low_vel = float(np.max(np.abs(band(vel, "disturbance", *LOW) - band(prop, "disturbance", *LOW))))
    mid_vel, mid_prop = float(band(vel, "disturbance", *MID).max()), float(band(prop, "disturbance", *MID).max())
    nmid_vel, nmid_prop = float(band(vel, "noise", *MID).max()), float(band(prop, "noise", *MID).max())
    stand_in = " [stand-in G_v = 2000]"
    claims = (
        pc.claim(
            "Fig. 9: the 2nd-order observer is inferior to the proposed one in the low range",
            f"2nd-order - proposed over 1-10 rad/s: {pc.fmt_db(d_low_2nd)}",
            d_low_2nd > 1.0,
            "> +1 dB (k2/k1 = sqrt(2)/wc: +3 dB expected)",
        ),
        pc.claim(
            "Fig. 10: the 2nd-order observer is more sensitive to noise at high frequency",
            f"2nd-order - proposed at 1e4 and 1e5 rad/s: >= {pc.fmt_db(d_hf_2nd)}",
            d_hf_2nd > 1.0,
            "> +1 dB",
        ),
        pc.claim(
            "Figs. 9-10: the velocity-based observer at G_v = 500, G_disv = G_dis = 1000 (paper setting)",
            f"unstable for {33 - n_stable_d} of 33 values of D from 1e-3 Jn to 1e5 Jn",
            None if n_stable_d == 0 else True,
            "a stable loop to compare",
        ),
        pc.claim(
            "Fig. 9: the velocity-based observer performs almost the same as the proposed one in the low range"
            + stand_in,
            f"max |difference| over 1-10 rad/s {d_low_vel:.2f} dB",
            d_low_vel < 1.0,
            "< 1 dB",
        ),
        pc.claim(
            "Fig. 9: the velocity-based observer deteriorates in a middle range, much more than the proposed"
            + stand_in,
            f"peak |theta/tau_l| over 100-3000 rad/s: {mid_vel:.2f} vs {mid_prop:.2f} dB",
            mid_vel > mid_prop + 1.0,
            "velocity-based peak > proposed peak + 1 dB",
        ),
        pc.claim(
            "Fig. 10: velocity-based noise is larger where it deteriorates, smaller than the others at high "
            "frequency" + stand_in,
            f"peak |theta/eps| 100-3000 rad/s {nmid_vel:.2f} vs {nmid_prop:.2f} dB; at 1e5 rad/s "
            f"{hf[vel][1]:.2f} vs {hf[prop][1]:.2f} (proposed), {hf[sec][1]:.2f} dB (2nd-order)",
            nmid_vel > nmid_prop and hf[vel][1] < min(hf[prop][1], hf[sec][1]),
            "mid peak above the proposed one, high-frequency value below both",
        ),
        pc.claim(
            "the velocity-based observer is unstable without an outer loop; the proposed one is not",
            f"Kp -> 0, Kv = 0: proposed {'stable' if alone_stable[prop] else 'unstable'}, velocity-based "
            f"{'stable' if alone_stable[vel] else 'unstable'}",
            alone_stable[prop] and not alone_stable[vel],
            "continuous poles with Kp = 1e-6, Kv = 0",
        ),
    )
    fig = pc.figure(11, 4.5)
    left, right = fig.subplots(1, 2)
    for n, m in resp.items():
        if not stable[n]:
            continue  # an unstable loop has no frequency response to compare
        left.semilogx(omega, m.db("disturbance"), label=n)
        right.semilogx(omega, m.db("noise"), label=n)
    left.set(title="Fig. 9: |theta/tau_l| (continuous)", xlabel="rad/s", ylabel="dB re rad/Nm", ylim=(-140, 10))
    right.set(title="Fig. 10: |theta/eps| (continuous)", xlabel="rad/s", ylabel="dB", ylim=(-100, 15))
    for ax in (left, right):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    name = pc.save(fig, out, "fig09_10_observers.png")
    notes = (
        "The paper gives no D for the velocity-based compensator; the stand-in uses D = 0.01*Jn*G_disv (small: "
        "D*G_disv adds position stiffness, large D destabilises).",
    )
    return pc.Result(
        "Figs. 9-10",
        "proposed vs 2nd-order and velocity-based observers (continuous)",
        align(rows),
        claims,
        (name,),
        notes,
    )


if __name__ == "__main__":
    sys.exit(pc.main(run, __doc__))
