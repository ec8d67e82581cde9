"""Paper Fig. 8: equal product G_v*G_dis, conventional 1000/600 against proposed 500/1200.

Continuous analysis as in the paper (``Loop(..., discrete=False)``), then the
same two settings certified on the discrete loop that runs (Ts = 0.2 ms,
Tustin; ``dobopt.evaluate``), and dobopt's first-order optimum at the
conventional setting's certified noise figure, under the default Ms <= 2.

Run:  /work/venv/bin/python benchmarks/paper_fig08_equal_product.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import numpy as np
import paper_common as pc

from dobopt import Loop, Problem, Spec, evaluate, optimise
from dobopt.output import align

CONVENTIONAL = {"g_v": 1000.0, "g_dis": 600.0}
PROPOSED = {"g_v": 500.0, "g_dis": 1200.0}
LOW = (1.0, 10.0)
HIGH = 1e5


def run(out, quick: bool) -> pc.Result:
    problem = Problem()
    omega = np.geomspace(0.1, 1e6, 300 if quick else 2000)
    cont = {
        n: Loop(problem, "first-order", p, discrete=False).response(omega)
        for n, p in (("conventional 1000/600", CONVENTIONAL), ("proposed 500/1200", PROPOSED))
    }
    mc, mp = cont.values()
    low = (omega >= LOW[0]) & (omega <= LOW[1])
    d_low = mp.db("disturbance")[low] - mc.db("disturbance")[low]
    hf = (
        Loop(problem, "first-order", PROPOSED, discrete=False).response(np.array([HIGH])).db("noise")[0]
        - Loop(problem, "first-order", CONVENTIONAL, discrete=False).response(np.array([HIGH])).db("noise")[0]
    )
    mid = (omega >= 100) & (omega <= 3000)
    band = (omega >= 1.0) & (omega <= 100.0)  # the spec's disturbance band
    peaks = {n: float(m.db("disturbance")[mid].max()) for n, m in cont.items()}

    spec = Spec(noise_bound_db=-20.0)
    ev = {
        n: evaluate(Loop(problem, "first-order", p), spec)
        for n, p in (("conventional 1000/600", CONVENTIONAL), ("proposed 500/1200", PROPOSED))
    }
    rows = [
        (
            "setting",
            "loop",
            "dist @1 rad/s dB",
            "max dist 1-100 dB",
            "peak dist 100-3000 dB",
            "noise @1e5 dB (cont.) / max over noise band (disc.)",
            "Ms dB",
        )
    ]
    for n, m in cont.items():
        at = Loop(problem, "first-order", CONVENTIONAL if "1000" in n else PROPOSED, discrete=False).response(
            np.array([1.0, HIGH])
        )
        rows.append(
            (
                n,
                "continuous",
                f"{at.db('disturbance')[0]:.2f}",
                f"{m.db('disturbance')[band].max():.2f}",
                f"{peaks[n]:.2f}",
                f"{at.db('noise')[1]:.2f}",
                f"{m.db('sensitivity').max():.2f}",
            )
        )
    for n, e in ev.items():
        rows.append(
            (n, "discrete (certified)", "-", f"{e.disturbance_db:.2f}", "-", f"{e.noise_db:.2f}", f"{e.ms_db:.2f}")
        )
    conv_noise = ev["conventional 1000/600"].noise_db
    best = optimise(problem, "first-order", Spec(noise_bound_db=conv_noise))
    if best.evaluation is not None:
        rows.append(
            (
                f"dobopt first-order optimum ({' '.join(f'{k}={v:.0f}' for k, v in best.params.items())})",
                f"discrete, noise <= {conv_noise:.2f} dB, Ms <= 2",
                "-",
                f"{best.evaluation.disturbance_db:.2f}",
                "-",
                f"{best.evaluation.noise_db:.2f}",
                f"{best.evaluation.ms_db:.2f}",
            )
        )
    dd = ev["proposed 500/1200"].disturbance_db - ev["conventional 1000/600"].disturbance_db
    dn = ev["proposed 500/1200"].noise_db - ev["conventional 1000/600"].noise_db
    claims = (
        pc.claim(
            "low-frequency disturbance suppression improves with the proposed setting",
            f"proposed - conventional over 1-10 rad/s: {pc.fmt_db(float(d_low.mean()))} (continuous); "
            f"{pc.fmt_db(dd)} on the certified discrete figure",
            d_low.max() < -5.0 and dd < -5.0,
            "< -5 dB (20 log10(600/1200) = -6.02 dB expected)",
        ),
        pc.claim(
            "noise sensitivity in the high range is the same",
            f"proposed - conventional at 1e5 rad/s: {pc.fmt_db(hf)} (continuous); max over the noise band "
            f"{pc.fmt_db(dn)} (discrete)",
            abs(hf) < 1.0 and abs(dn) < 1.0,
            "|difference| < 1 dB",
        ),
        pc.claim(
            "(observation, not a claim of the paper) the proposed setting pays with a higher sensitivity peak",
            f"Ms {ev['proposed 500/1200'].ms_db:.2f} dB against {ev['conventional 1000/600'].ms_db:.2f} dB "
            f"(discrete); mid-band peak {peaks['proposed 500/1200']:.2f} vs "
            f"{peaks['conventional 1000/600']:.2f} dB",
            ev["proposed 500/1200"].ms_db > ev["conventional 1000/600"].ms_db,
            "proposed Ms above conventional",
        ),
    )
    fig = pc.figure(11, 4.5)
    left, right = fig.subplots(1, 2)
    for (n, m), style in zip(cont.items(), ("-", "--"), strict=True):
        left.semilogx(omega, m.db("disturbance"), style, label=n)
        right.semilogx(omega, m.db("noise"), style, label=n)
    left.set(title="Fig. 8: |theta/tau_l| (continuous)", xlabel="rad/s", ylabel="dB re rad/Nm", ylim=(-140, 10))
    right.set(title="Fig. 8: |theta/eps| (continuous)", xlabel="rad/s", ylabel="dB", ylim=(-100, 15))
    for ax in (left, right):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    name = pc.save(fig, out, "fig08_equal_product.png")
    notes = (
        f"dobopt: at the conventional setting's certified noise ({conv_noise:.2f} dB) and Ms <= 2, the "
        f"first-order optimum is {best.status}"
        + (f" with {best.evaluation.disturbance_db:.2f} dB" if best.evaluation is not None else "")
        + ".",
    )
    return pc.Result("Fig. 8", "equal product: 1000/600 against 500/1200", align(rows), claims, (name,), notes)


if __name__ == "__main__":
    sys.exit(pc.main(run, __doc__))
