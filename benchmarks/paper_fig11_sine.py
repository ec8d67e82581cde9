"""Paper Fig. 11: sinusoidal load torque from 10 Hz to 100 Hz.

The discrete-time simulation (``dobopt.scenarios.SineScenario`` through
``scenario_batch`` and ``simulate``) of the paper's position-control problem
with a 0.05 Nm sinusoidal load; the figure is the amplitude of the position
error (half its peak-to-peak) after the transient (3 s settling, 1 s measured). Settings: proposed G_v = 100,
G_dis = 500 against G_v = G_dis = 500 and two conventional settings limited
by G_v (G_v = G_dis = 100 and 250). The paper's simulations have no
quantisation error, so the claims are judged on the ideal-sensing runs; the
quantised runs (2000 counts/rev) are shown beside them. The prediction
``load*|theta/tau_l(e^{jwTs})|`` of the discrete frequency response is a check
on the simulation (one source of truth).

Run:  /work/venv/bin/python benchmarks/paper_fig11_sine.py [--quick] [--out DIR]
"""

from __future__ import annotations

import math
import sys

import numpy as np
import paper_common as pc

from dobopt import Loop, Problem
from dobopt.output import align
from dobopt.scenarios import SineScenario, scenario_batch
from dobopt.simulate import simulate

SETTINGS = {
    "proposed 100/500": (100.0, 500.0),
    "500/500": (500.0, 500.0),
    "100/100": (100.0, 100.0),
    "250/250": (250.0, 250.0),
}
FREQUENCIES = (10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 70.0, 100.0)  # [Hz]
QUICK_FREQUENCIES = (10.0, 20.0, 30.0, 50.0, 100.0)
SETTLE_S = 3.0  # the proposed setting rings near 40 Hz: let the transient die out
SAME = 0.10  # "the same": within 10 %
PREDICTION_RTOL = 0.01  # simulated amplitude against the frequency response


def _amplitudes(loops, kind, quantise):
    """Half the peak-to-peak position error after settling, per (loop, frequency) [rad]."""
    keys, batch = scenario_batch(kind, loops, quantise)
    results, series = simulate(batch, range(len(batch)))
    out = {}
    for k, ((i, labels), r) in enumerate(zip(keys, results, strict=True)):
        e = series[k].theta[batch[k].windows.error[0] : batch[k].windows.error[1]]
        out[(i, labels["frequency_hz"])] = math.nan if r.diverged else 0.5 * float(e.max() - e.min())
    return out


def run(out, quick: bool) -> pc.Result:
    problem = Problem()
    freqs = QUICK_FREQUENCIES if quick else FREQUENCIES
    kind = SineScenario(load=0.05, frequencies_hz=freqs, settle=SETTLE_S, duration=SETTLE_S + 1.0)
    names = list(SETTINGS)
    loops = [Loop(problem, "first-order", {"g_v": a, "g_dis": b}) for a, b in SETTINGS.values()]
    ideal, quant = _amplitudes(loops, kind, False), _amplitudes(loops, kind, True)
    pred = {
        (i, f): kind.load * abs(lp.response(np.array([2 * math.pi * f])).disturbance[0])
        for i, lp in enumerate(loops)
        for f in freqs
    }
    rows = [
        ("f Hz", *(f"{n} ideal (pred.) mrad" for n in names), *(f"{n} quantised" for n in names), "proposed / 500/500")
    ]
    for f in freqs:
        rows.append(
            (
                f"{f:g}",
                *(f"{1e3 * ideal[(i, f)]:.3f} ({1e3 * pred[(i, f)]:.3f})" for i in range(len(names))),
                *(f"{1e3 * quant[(i, f)]:.3f}" for i in range(len(names))),
                f"{ideal[(0, f)] / ideal[(1, f)]:.2f}",
            )
        )
    ratio = {f: ideal[(0, f)] / ideal[(1, f)] for f in freqs}
    worst_pred = max(abs(ideal[k] / pred[k] - 1) for k in ideal)
    near = [f for f in freqs if 100 / (2 * math.pi) < f <= 30]  # "a bit higher than G_v" (16 Hz)
    spread_100 = max(ideal[(i, 100.0)] for i in range(len(names))) / min(ideal[(i, 100.0)] for i in range(len(names)))
    claims = (
        pc.claim(
            "low-frequency disturbance: the proposed 100/500 works the same as G_v = G_dis = 500",
            f"at 10 Hz proposed/500-500 = {ratio[10.0]:.2f}",
            abs(ratio[10.0] - 1) <= SAME,
            f"within {SAME:.0%}",
        ),
        pc.claim(
            "the performance deteriorates a little a bit above G_v (100 rad/s = 16 Hz)",
            ", ".join(f"{f:g} Hz: x{ratio[f]:.2f}" for f in near),
            all(1.0 < ratio[f] < 1.5 for f in near),
            "worse, by less than 50 %",
        ),
        pc.claim(
            "at 50 Hz the proposed setting is worse",
            f"at 50 Hz proposed/500-500 = {ratio[50.0]:.2f}; worst "
            f"ratio {max(ratio.values()):.2f} at {max(ratio, key=ratio.get):g} Hz",
            ratio[50.0] > 1 + SAME,
            f"worse by more than {SAME:.0%}",
        ),
        pc.claim(
            "with extremely high-frequency disturbance (100 Hz) all settings are almost the same",
            f"at 100 Hz largest/smallest amplitude = {spread_100:.2f}",
            spread_100 <= 1.25,
            "within 25 %",
        ),
        pc.claim(
            "the improvement is in the low range: proposed 100/500 beats the conventional 100/100 there",
            f"at 10 Hz proposed/100-100 = {ideal[(0, 10.0)] / ideal[(2, 10.0)]:.2f}",
            ideal[(0, 10.0)] < ideal[(2, 10.0)] * (1 - SAME),
            f"better by more than {SAME:.0%}",
        ),
        pc.claim(
            "(check) the simulation matches the discrete frequency response",
            f"worst |sim/prediction - 1| = {worst_pred:.3f} (ideal sensing)",
            worst_pred <= PREDICTION_RTOL,
            f"<= {PREDICTION_RTOL:.0%}",
        ),
    )
    fig = pc.figure(8, 4.5)
    ax = fig.subplots()
    for i, n in enumerate(names):
        ax.semilogy(freqs, [1e3 * ideal[(i, f)] for f in freqs], "o-", label=f"{n} (ideal)")
        ax.semilogy(freqs, [1e3 * quant[(i, f)] for f in freqs], "x:", color=f"C{i}", label=f"{n} (quantised)")
    ax.set(
        title="Fig. 11: position error amplitude under a 0.05 Nm sinusoidal load",
        xlabel="load frequency [Hz]",
        ylabel="position error amplitude after settling [mrad]",
    )
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    name = pc.save(fig, out, "fig11_sine.png")
    return pc.Result(
        "Fig. 11",
        "sinusoidal load 10-100 Hz (simulation)",
        align(rows),
        claims,
        (name,),
        ("Claims judged on ideal sensing (the paper's simulations); quantised runs beside them.",),
    )


if __name__ == "__main__":
    sys.exit(pc.main(run, __doc__))
