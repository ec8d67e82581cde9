"""Paper Figs. 5-6: the decomposed observer, inner cut-off G_disi and outer cut-off G_diso.

The decomposed observer of the paper's Fig. 4 (docs/model.md section 2),

    tau_hat = G_disi/(s+G_disi)*u - G_diso/(s+G_diso)*Jn*s^2*theta_m,

is not a dobopt family, so it is built here from python-control transfer
functions, continuous time, on the paper's problem (J = Jn = 2.72e-5 kg m^2,
Kp = 1600, Kv = 80). The PD uses the ideal velocity s*theta_m (the decomposed
analysis has no G_v). Eliminating tau_hat: u = -K*theta_m with

    K = [Jn*(Kp + Kv*s) + Q_o*Jn*s^2] * (s + G_disi)/s,

theta/tau_l = -P/(1 + P*K) (Fig. 5) and theta/eps = -P*K/(1 + P*K) (Fig. 6),
P = 1/(J s^2).

Run:  /work/venv/bin/python benchmarks/paper_fig05_06_decomposed.py [--quick] [--out DIR]
"""

from __future__ import annotations

import sys

import control
import numpy as np
import paper_common as pc

from dobopt import Problem
from dobopt.output import align

CASES = ((250, 250), (1000, 250), (4000, 250), (250, 1000), (1000, 1000))  # (G_disi, G_diso) [rad/s]
LOW = (1.0, 10.0)  # low band [rad/s]
HIGH = 1e5  # a high frequency, on the asymptote [rad/s]


def controller(problem: Problem, g_i: float, g_o: float) -> control.TransferFunction:
    """K of the decomposed observer with the PD (``u = -K*theta_m``), continuous."""
    s = control.tf("s")
    jn, kp, kv = problem.nominal.jn, problem.controller.kp, problem.controller.kv
    return control.minreal((jn * (kp + kv * s) + g_o / (s + g_o) * jn * s**2) * (s + g_i) / s, verbose=False)


def maps(problem: Problem, g_i: float, g_o: float) -> tuple[control.TransferFunction, control.TransferFunction]:
    """(theta/tau_l, theta/eps) of the decomposed observer, continuous."""
    plant = 1 / (problem.plant.j * control.tf("s") ** 2)
    loop = plant * controller(problem, g_i, g_o)
    return -plant / (1 + loop), -loop / (1 + loop)


def stable_loop(problem: Problem, g_i: float, g_o: float) -> bool:
    """Closed-loop poles: roots of J*s^2*den(K) + num(K)."""
    k = controller(problem, g_i, g_o)
    num, den = np.squeeze(k.num[0][0]), np.squeeze(k.den[0][0])
    char = np.polyadd(problem.plant.j * np.polymul([1.0, 0.0, 0.0], den), num)
    return bool(np.all(np.roots(char).real < 0))


def run(out, quick: bool) -> pc.Result:
    problem = Problem()
    omega = np.geomspace(0.1, 1e6, 300 if quick else 2000)
    curves, rows, stable = (
        {},
        [
            (
                "G_disi",
                "G_diso",
                "stable",
                "dist @1 dB",
                "dist @10 dB",
                "peak dist dB (at rad/s)",
                "noise @1 dB",
                "noise @1e5 dB",
            )
        ],
        {},
    )
    for g_i, g_o in CASES:
        dist, noise = maps(problem, g_i, g_o)
        d, n = pc.db(dist(1j * omega)), pc.db(noise(1j * omega))
        at = {w: (pc.db(dist(1j * w)), pc.db(noise(1j * w))) for w in (*LOW, HIGH)}
        stable[(g_i, g_o)] = is_stable = stable_loop(problem, g_i, g_o)
        curves[(g_i, g_o)] = (d, n)
        i = int(np.argmax(d))
        rows.append(
            (
                g_i,
                g_o,
                "yes" if is_stable else "NO",
                f"{at[1.0][0]:.2f}",
                f"{at[10.0][0]:.2f}",
                f"{d[i]:.2f} ({omega[i]:.0f})",
                f"{at[1.0][1]:.3f}",
                f"{at[HIGH][1]:.2f}",
            )
        )

    def band(case, which, lo, hi):
        m = (omega >= lo) & (omega <= hi)
        return curves[case][which][m]

    # Fig. 5: the low band follows G_disi
    gain = float(np.mean(band((1000, 250), 0, *LOW) - band((250, 250), 0, *LOW)))
    same_i = max(float(np.max(np.abs(band((gi, 250), 0, *LOW) - band((gi, 1000), 0, *LOW)))) for gi in (250, 1000))
    mid_lo, mid_hi = 250.0, 1000.0
    mid = max(
        float(np.max(np.abs(band((gi, 250), 0, mid_lo, mid_hi) - band((gi, 1000), 0, mid_lo, mid_hi))))
        for gi in (250, 1000)
    )
    # Fig. 6: noise
    low_noise = max(float(np.max(np.abs(band(c, 1, *LOW)))) for c in CASES)
    hf = {c: float(pc.db(maps(problem, *c)[1](1j * HIGH))) for c in CASES}
    same_o = max(abs(hf[(gi, 250)] - hf[(250, 250)]) for gi in (1000, 4000))
    by_o = hf[(250, 1000)] - hf[(250, 250)]
    expected = 20 * np.log10(1000 / 250)
    claims = (
        pc.claim(
            "Fig. 5: heightening the inner cut-off G_disi improves low-frequency disturbance suppression",
            f"G_disi 250 -> 1000 (G_diso = 250): {pc.fmt_db(gain)} over 1-10 rad/s",
            gain <= -0.9 * expected,
            f"<= -{0.9 * expected:.1f} dB (90% of 20 log10 4)",
        ),
        pc.claim(
            "Fig. 5: with the same G_disi the low-frequency characteristic is the same for different G_diso",
            f"G_diso 250 vs 1000: max |diff| {same_i:.3f} dB over 1-10 rad/s",
            same_i < 0.5,
            "< 0.5 dB",
        ),
        pc.claim(
            "Fig. 5: G_diso has a small influence in the middle range (between G_diso and G_disi)",
            f"G_diso 250 vs 1000: max |diff| {mid:.2f} dB over {mid_lo:g}-{mid_hi:g} rad/s",
            mid > 10 * same_i and mid > 0.5,
            "> 0.5 dB and > 10x the low-band difference",
        ),
        pc.claim(
            "Fig. 6: noise sensitivity in the low range is affected by neither cut-off",
            f"max ||theta/eps|| {low_noise:.4f} dB over 1-10 rad/s, every case",
            low_noise < 0.1,
            "< 0.1 dB",
        ),
        pc.claim(
            "Fig. 6: the high-frequency noise sensitivity is determined mainly by G_diso",
            f"at 1e5 rad/s: G_disi 250 -> 4000 changes it by <= {same_o:.2f} dB, G_diso 250 -> 1000 by "
            f"{pc.fmt_db(by_o)}",
            same_o < 1.0 and by_o > 6.0,
            "G_disi effect < 1 dB, G_diso effect > 6 dB",
        ),
        pc.claim(
            "(analysis) every decomposed case is a stable loop",
            f"{sum(stable.values())}/{len(stable)} stable",
            all(stable.values()),
            "all closed-loop poles in Re s < 0",
        ),
    )
    fig = pc.figure(11, 4.5)
    left, right = fig.subplots(1, 2)
    for c, (d, n) in curves.items():
        style = "-" if c[1] == 250 else "--"
        left.semilogx(omega, d, style, label=f"G_disi={c[0]}, G_diso={c[1]}")
        right.semilogx(omega, n, style, label=f"G_disi={c[0]}, G_diso={c[1]}")
    left.set(
        title="Fig. 5: disturbance suppression |theta/tau_l|", xlabel="rad/s", ylabel="dB re rad/Nm", ylim=(-140, 15)
    )
    right.set(title="Fig. 6: noise sensitivity |theta/eps|", xlabel="rad/s", ylabel="dB", ylim=(-100, 10))
    for ax in (left, right):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    name = pc.save(fig, out, "fig05_06_decomposed.png")
    return pc.Result(
        "Figs. 5-6",
        "decomposed observer: inner and outer cut-offs (continuous)",
        align(rows),
        claims,
        (name,),
        ("PD on the ideal velocity; python-control transfer functions.",),
    )


if __name__ == "__main__":
    sys.exit(pc.main(run, __doc__))
