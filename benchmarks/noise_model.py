"""Encoder noise: predicted (dobopt.noise) against simulated, design by design.

For the paper's position problem (2000 counts/rev, and finer encoders) and
a seeded set of random axes (the corpus, encoders of 2000 to 2^20 counts):
the white model (exact H2), the count-rate model, the model that holds and
the simulator's measurement against the same run with ideal sensing
(chatter = RMS(u_q - u_ideal), jitter = fluctuation of theta_q - theta_ideal,
offset = its mean), with the ratios. Then the budgets in the search: the
first-order optimum under one chatter budget for encoders of 2^14 and 2^20
counts, and its simulated chatter.

With ``--diagnose``, why the jitter prediction is coarser than the
chatter's: for the paper's designs, the simulated jitter power split by the
count rate of the moment over w_T, the frequency of |T|'s peak (against the
open-loop model, the sawtooth of the ideal run's angle filtered by the
exact theta/eps, and the describing function below), and the mean of the
quantiser's error by direction of motion; the spectra of jitter, error and
ideal sawtooth while the count rate is 1.5-3.5 w_T; then a tried model, the
quantiser's describing function at the count rate (``_balance``), against
the simulator on the paper's designs and two seeded random sets; and the
last, quasi-static: the exact error loop at constant speed where the count
rate is below 4 w_T (``quasi_static_jitter``), with the error loop's jitter
over the white model's at fast constant speeds.

Run:  .venv/bin/python benchmarks/noise_model.py [--quick | --diagnose]
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

import numpy as np
from scipy import signal

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))

from test_noise import PAPER_DESIGNS, _random_cases, _run  # noqa: E402  (the test's seeded set, not a copy)

from dobopt import Problem  # noqa: E402
from dobopt.loop import Loop  # noqa: E402
from dobopt.model import Implementation  # noqa: E402
from dobopt.noise import HARMONICS, _count_rate_power, noise_figures, noise_rms, window_velocity  # noqa: E402
from dobopt.output import align  # noqa: E402
from dobopt.scenarios import PositionScenario  # noqa: E402
from dobopt.simulate import simulate  # noqa: E402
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


PHASES = 512  # points of one count period in the describing function
BANDS = (0.0, 0.5, 1.0, 2.0, 4.0, 16.0, np.inf)  # count rate over the frequency of |T|'s peak


def _eps_to_theta(loop, eps: np.ndarray) -> np.ndarray:
    """theta(quantised) - theta(ideal) caused by the encoder error sequence ``eps``: the exact closed loop."""
    cl = loop.closed_loop()  # inputs [tau_l, eps], outputs [theta, u]
    _, y, _ = signal.dlsim((cl.A, cl.B[:, 1:2], cl.C[0:1], cl.D[0:1, 1:2], cl.dt), eps)
    return y.ravel()


def _peak_frequency(loop) -> float:
    w = np.geomspace(1.0, loop.problem.implementation.nyquist, 4000)
    return float(w[np.argmax(np.abs(loop.response(w).noise))])


def _twins(loop):
    """The paper's scenario quantised and with ideal sensing: the error, the ideal angle's sawtooth, the jitter.

    Also the count rate over ``w_T`` and the velocity at every sample, and the chatter window (a slice).
    """
    sc = PositionScenario().scenarios(loop)[0][1]
    _, runs = simulate([sc, dataclasses.replace(sc, quantise=False)], series=[0, 1])
    quantised, ideal = runs[0], runs[1]
    q, ts = loop.problem.implementation.quantum, loop.problem.implementation.ts
    eps = quantised.theta_m - quantised.theta
    jitter = quantised.theta - ideal.theta
    check = _eps_to_theta(loop, eps)  # the loop is linear: the encoder's jitter is exactly theta/eps * eps
    if np.max(np.abs(check - jitter)) > 1e-9 * q + 1e-6 * np.max(np.abs(jitter)):
        raise RuntimeError("the encoder's jitter is not theta/eps * eps: the run saturated")
    sawtooth = np.floor(ideal.theta / q) * q - ideal.theta
    v = -sc.reference.amplitude * sc.reference.omega * np.sin(sc.reference.omega * np.arange(sc.steps) * ts)
    rate = 2 * np.pi * np.abs(v) / q / _peak_frequency(loop)
    return sc, eps, sawtooth, jitter, rate, v, slice(*sc.windows.chatter)


def where_the_jitter_comes_from(loop) -> list[list[str]]:
    """Rows: per band of the count rate, the window's share, jitter power (simulated, open-loop), error mean."""
    sc, eps, sawtooth, jitter, rate, v, window = _twins(loop)
    q = loop.problem.implementation.quantum
    open_loop = _eps_to_theta(loop, sawtooth)
    eps, rate, v = eps[window], rate[window], v[window]
    sim, model = (x[window] - np.mean(x[window]) for x in (jitter, open_loop))
    df_rate, lines, slow, _ = _describing_function(sc)
    df_rate = df_rate / _peak_frequency(loop)
    df_power = lines + (slow - np.mean(slow)) ** 2
    rows = []
    for lo, hi in zip(BANDS[:-1], BANDS[1:], strict=True):
        band = (rate >= lo) & (rate < hi)
        if not band.any():
            continue
        bias = [np.mean(eps[band & (np.sign(v) == s)]) / q + 0.5 for s in (1, -1)]
        rows.append(
            [
                f"{lo:g}-{hi:g}",
                f"{band.mean():.3f}",
                f"{np.sum(sim[band] ** 2) / sim.size / q**2:.5f}",
                f"{np.sum(model[band] ** 2) / sim.size / q**2:.5f}",
                f"{np.sum(df_power[(df_rate >= lo) & (df_rate < hi)]) / df_power.size:.5f}",
                f"{bias[0]:+.3f} {bias[1]:+.3f}",
            ]
        )
    return rows


def fast_segment_spectra(loop, block: int = 256) -> list[list[str]]:
    """Rows: per band of frequency / ``w_T``, the shares of jitter, error and ideal sawtooth power.

    Over the blocks of ``block`` samples in the window whose count rate stays within 1.5-3.5 ``w_T``
    (Hann-windowed periodograms, each block's mean removed).
    """
    _, eps, sawtooth, jitter, rate, _, window = _twins(loop)
    ts = loop.problem.implementation.ts
    starts = range(window.start, window.stop - block + 1, block)
    chosen = [k for k in starts if rate[k : k + block].min() > 1.5 and rate[k : k + block].max() < 3.5]
    omega = 2 * np.pi * np.fft.rfftfreq(block, ts) / _peak_frequency(loop)
    shares = []
    for x in (jitter, eps, sawtooth):
        power = np.zeros(omega.size)
        for k in chosen:
            y = x[k : k + block] - np.mean(x[k : k + block])
            power += np.abs(np.fft.rfft(y * np.hanning(block))) ** 2
        shares.append(power / np.sum(power))
    rows = []
    for lo, hi in ((0, 0.5), (0.5, 1.5), (1.5, 3.5), (3.5, np.inf)):
        band = (omega >= lo) & (omega < hi)
        rows.append([f"{lo:g}-{hi:g}", *(f"{p[band].sum():.3f}" for p in shares)])
    return rows


def _coefficients(a: np.ndarray, harmonics: int = HARMONICS) -> tuple[np.ndarray, np.ndarray]:
    """Fourier coefficients of the error (counts) over one count period, the loop's fundamental ``a`` given.

    The quantiser's input over the period is ``u = phi + Re(a*exp(2j*pi*phi))`` counts, its error
    ``floor(u) - u``; from the crossings of ``u`` through the integers (linear between ``PHASES`` points),
    ``E_m = sum(+-exp(-2j*pi*m*phi_c))/(2j*pi*m)``, less ``a/2`` at ``m = 1``, for m = 1 ..
    ``harmonics``; and the mean, its excess over -1/2 (the bias). Returns ``(E, bias)`` per entry of ``a``.
    """
    phi = np.arange(PHASES + 1) / PHASES
    u = phi[None, :] + (a[:, None] * np.exp(2j * np.pi * phi[None, :])).real
    f = np.floor(u)
    jump = np.diff(f, axis=1)  # -1, 0, +1: the slope of u stays below PHASES per period
    row, col = np.nonzero(jump)
    level = np.maximum(f[row, col], f[row, col + 1])
    crossing = phi[col] + (level - u[row, col]) / (u[row, col + 1] - u[row, col]) / PHASES
    m = np.arange(1, harmonics + 1)
    sums = np.zeros((a.size, harmonics), complex)
    np.add.at(sums, row, jump[row, col][:, None] * np.exp(-2j * np.pi * np.outer(crossing, m)))
    coefficients = sums / (2j * np.pi * m)
    coefficients[:, 0] -= a / 2
    floor_mean = np.mean(f[:, :-1], axis=1)
    np.add.at(floor_mean, row, jump[row, col] * (phi[col + 1] - crossing))
    return coefficients, floor_mean  # the mean of floor(u) - u is floor_mean - 1/2 (u's mean is 1/2)


def _balance(t1: np.ndarray, iterations: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """The fundamental ``a`` (counts) with ``a = 2*T(w_c)*E_1(a)`` for each count rate, by Newton; and converged.

    The quantiser's describing function at the count rate, the loop closed through ``T`` there: the
    loop's response at the count rate shifts the sawtooth's phase, which changes what drives it.
    Started at the open-loop response ``2*T/(2j*pi)``, then at 0.3 and 0.1 of it where that fails.
    """
    a_out = np.zeros(t1.size, complex)
    done = np.zeros(t1.size, bool)
    for start in (1.0, 0.3, 0.1):
        index = np.flatnonzero(~done)
        a = start * 2 * t1[index] / (2j * np.pi)
        r = 2 * t1[index] * _coefficients(a, 1)[0][:, 0] - a
        with np.errstate(all="ignore"):  # a diverging start overflows: it is then not converged
            for _ in range(iterations):
                going = np.flatnonzero(np.abs(r) >= 1e-9)
                if not going.size:
                    break
                a[going], r[going] = _newton_step(a[going], r[going], t1[index[going]])
        ok = (np.abs(r) < 1e-9) & (np.abs(a) < (PHASES - 1) / (2 * np.pi))  # then u moves < 1 count per point
        a_out[index[ok]], done[index[ok]] = a[ok], True
    return a_out, done


def _newton_step(a: np.ndarray, r: np.ndarray, t1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One damped Newton step on ``2*t1*E_1(a) - a = 0`` in the real and imaginary parts of each ``a``."""

    def residual(x):
        return 2 * t1 * _coefficients(x, 1)[0][:, 0] - x

    h = 1e-7
    jr, ji = ((residual(a + d) - r) / h for d in (h, 1j * h))  # columns d/dRe(a), d/dIm(a)
    det = jr.real * ji.imag - ji.real * jr.imag
    det = np.where(det == 0, 1e-300, det)
    step = -((ji.imag * r.real - ji.real * r.imag) + 1j * (jr.real * r.imag - jr.imag * r.real)) / det
    scale = np.ones(a.size)
    trial = residual(a + step)
    for _ in range(12):  # backtracking: halve the step where it does not lower |r|
        worse = np.abs(trial) >= np.abs(r)
        if not worse.any():
            break
        scale = np.where(worse, scale / 2, scale)
        trial = residual(a + scale * step)
    return a + scale * step, trial


def _describing_function(sc) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per instant of ``window_velocity``: count rate [rad/s], line power and slow signal [counts], balanced.

    The balance at the count rate gives the fundamental, the harmonics (``T(m w_c)*E_m``) and the
    error's mean, whose sign follows the motion's: a slow signal through ``T(1) = 1``. Where no balance
    exists the open-loop lines (``dobopt.noise``'s count-rate model at that instant) and no slow signal.
    """
    loop = sc.loop
    q = loop.problem.implementation.quantum
    v = window_velocity(sc)
    rate = 2 * np.pi * np.abs(v) / q
    m = np.arange(1, HARMONICS + 1)
    w = np.outer(rate, m)
    w = np.where(np.mod(w * loop.problem.implementation.ts, 2 * np.pi) < 1e-9, w + 1e-6, w)  # z = 1 is 0/0
    t = loop.response(w.ravel()).noise.reshape(w.shape)
    a, ok = _balance(t[:, 0])
    ok &= rate > 0
    coefficients, bias = _coefficients(a)
    h2 = noise_figures(loop).jitter_rad / (q / np.sqrt(12))
    tail = (1 / 12 - np.sum(1 / (2 * np.pi**2 * m**2))) * h2**2
    lines = np.abs(a) ** 2 / 2 + 2 * np.sum(np.abs(t[:, 1:] * coefficients[:, 1:]) ** 2, axis=1) + tail
    for i in np.flatnonzero(~ok):
        lines[i] = _count_rate_power(loop, "noise", rate[i : i + 1], q, h2) / q**2
    return rate, lines, np.where(ok, np.sign(v) * bias, 0.0), ok


def describing_function_jitter(sc) -> tuple[float, float, float]:
    """Jitter (rad RMS) of the describing-function model with and without the bias; share without a balance."""
    q = sc.loop.problem.implementation.quantum
    _, lines, slow, ok = _describing_function(sc)
    return q * np.sqrt(np.mean(lines) + np.var(slow)), q * np.sqrt(np.mean(lines)), float(np.mean(~ok))


_PSI = np.linspace(0.0, 2 * np.pi, 1024, endpoint=False)  # phase over two count periods
_BETA = np.linspace(0.0, 2 * np.pi, 360, endpoint=False)


def period_two_amplitude(g: complex) -> float:
    """The largest amplitude [count] of a jitter ``a cos(psi)`` at half the count rate that sustains itself.

    Over two count periods (``psi`` in [0, 2 pi)) the angle is ``(psi - beta)/pi + a cos(psi)`` counts, the
    error its ``-frac``, and the balance is ``a = g * N(a, beta)``, ``N`` the error's component at half
    the count rate and ``g`` theta/eps there. Some ``beta`` makes ``g N`` real (the oscillation picks
    its phase against the sawtooth): the amplitude is the largest ``a`` where that real gain reaches ``a``.
    """
    best = 0.0
    for a in np.linspace(0.005, 1.0, 200):
        s = -np.mod((_PSI[None, :] - _BETA[:, None]) / np.pi + a * np.cos(_PSI)[None, :], 1.0)
        f = g * 2 * np.mean(s * np.exp(-1j * _PSI)[None, :], axis=1)
        cross = np.nonzero(np.sign(f.imag) != np.sign(np.roll(f.imag, -1)))[0]
        nxt = (cross + 1) % _BETA.size
        t = f.imag[cross] / (f.imag[cross] - f.imag[nxt])
        gain = f.real[cross] + t * (f.real[nxt] - f.real[cross])
        if gain.size and gain.max() >= a:
            best = float(a)
    return best


def constant_speed(loop, multiples=(0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0, 8.0, 12.0)) -> list[list[str]]:
    """At constant speed (count rate ``m * w_T``, 3 s): the simulated jitter against the models, and how
    much of it sits at half the count rate (``|w - w_c/2| < 2 %``), beside the period-2 balance."""
    impl = loop.problem.implementation
    q, ts, w_t = impl.quantum, impl.ts, _peak_frequency(loop)
    sigma = noise_rms(loop.problem)
    h2 = noise_figures(loop).jitter_rad / sigma
    omega, t0, t1 = 0.1, 14.0, 17.0  # a slow cosine: over 14-17 s its speed moves by 0.7 %
    batch = []
    for m in multiples:
        speed = m * w_t * q / (2 * np.pi)
        kind = PositionScenario(
            offset=0.0, amplitude=speed / omega / np.sin(omega * (t0 + t1) / 2), omega=omega, load=0.0,
            load_start=0.0, load_end=0.0, error_window=(t0, t1), chatter_window=(t0, t1), duration=t1,
        )  # fmt: skip
        sc = kind.scenarios(loop)[0][1]
        batch += [sc, dataclasses.replace(sc, quantise=False)]
    _, runs = simulate(batch, series=range(len(batch)))
    rows = []
    for i, m in enumerate(multiples):
        c0, c1 = batch[2 * i].windows.chatter
        d = (runs[2 * i].theta[c0:c1] - runs[2 * i + 1].theta[c0:c1]) / q
        d -= d.mean()
        rate = 2 * np.pi * np.abs(window_velocity(batch[2 * i])) / q
        model = _count_rate_power(loop, "noise", rate, q, h2) / q**2
        spectrum = np.abs(np.fft.rfft(d)) ** 2
        w = np.fft.rfftfreq(d.size, ts) * 2 * np.pi
        half = np.abs(w - m * w_t / 2) < 0.02 * m * w_t / 2
        g = complex(loop.response(np.array([m * w_t / 2])).noise[0])
        a = period_two_amplitude(g)
        rows.append(
            [f"{m:g}", f"{np.mean(d * d):.4f}", f"{model:.4f}", f"{h2**2 / 12:.4f}",
             f"{spectrum[half].sum() / spectrum[1:].sum():.2f}", f"{abs(g):.2f}", f"{a**2 / 2:.4f}"]
        )  # fmt: skip
    return rows


def error_loop_at_constant_speed(loop, rates: np.ndarray, periods: float = 40.0) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance [q, q^2] of theta(quantised) - theta(ideal) at the constant count rates ``rates`` [rad/s].

    The exact error loop, vectorised over the rates: ``d = -T*eps`` (the
    closed loop's theta/eps, no feedthrough) with ``eps = floor(theta_i +
    d) - (theta_i + d)`` [q] on the ideal angle ``theta_i = rate*t/2pi``;
    0.2 s to settle, then ``periods`` count periods (at least 0.5 s).
    """
    ts = loop.problem.implementation.ts
    cl = loop.closed_loop()
    a, b, c = np.asarray(cl.A), np.asarray(cl.B)[:, 1], np.asarray(cl.C)[0]
    if float(np.asarray(cl.D)[0, 1]) != 0.0:
        raise RuntimeError("theta/eps has a feedthrough: the recursion below assumes none")
    settle = int(0.2 / ts)
    stop = settle + np.ceil(np.maximum(periods * 2 * np.pi / rates, 0.5) / ts).astype(int)
    x = np.zeros((a.shape[0], rates.size))
    total, squares = np.zeros(rates.size), np.zeros(rates.size)
    step = rates * ts / (2 * np.pi)  # counts per sample
    for k in range(int(stop.max())):
        d = c @ x
        theta = 0.37 + step * k + d
        eps = np.floor(theta) - theta
        x = a @ x + b[:, None] * eps
        on = (k >= settle) & (k < stop)
        total += np.where(on, d, 0.0)
        squares += np.where(on, d * d, 0.0)
    mean = total / (stop - settle)
    return mean, squares / (stop - settle) - mean**2


QUASI_STATIC_CUT = 4.0  # count rate / w_T below which the constant-speed error loop is used


def quasi_static_jitter(sc) -> float:
    """Jitter fluctuation [rad RMS]: the constant-speed error loop where the count rate is below
    ``QUASI_STATIC_CUT * w_T`` (its mean follows the direction of motion), the count-rate model's
    lines above (mean q/2), averaged over the window's velocity."""
    loop = sc.loop
    q = loop.problem.implementation.quantum
    w_t = _peak_frequency(loop)
    rates = np.geomspace(w_t / 64, QUASI_STATIC_CUT * w_t, 24)
    mean, var = error_loop_at_constant_speed(loop, rates)
    v = window_velocity(sc)
    rate = 2 * np.pi * np.abs(v) / q
    at = np.clip(np.log(np.maximum(rate, 1e-300)), np.log(rates[0]), np.log(rates[-1]))
    mu = np.interp(at, np.log(rates), mean)
    mu = np.where(v >= 0, mu, 1.0 - mu)  # the error of the reverse motion is -eps - q: the mean mirrors about q/2
    square = np.interp(at, np.log(rates), var) + mu**2
    h2 = noise_figures(loop).jitter_rad / noise_rms(loop.problem)
    fast = rate > rates[-1]
    for i in np.flatnonzero(fast):  # per instant: the same lines the count-rate model averages
        square[i] = _count_rate_power(loop, "noise", rate[i : i + 1], 1.0, h2) + 0.25
    mu = np.where(fast, 0.5, mu)
    return q * float(np.sqrt(max(np.mean(square) - np.mean(mu) ** 2, 0.0)))


def fast_constant_speed(loop, counts_per_sample=(0.5, 4.2)) -> float:
    """RMS jitter of the constant-speed error loop over a fine grid of 0.5-4.2 counts per sample, over the white
    model's (where the count rate is far above ``T``'s band and aliased over the whole circle)."""
    ts = loop.problem.implementation.ts
    delta = np.linspace(*counts_per_sample, 200) + 1.234e-3
    _, var = error_loop_at_constant_speed(loop, delta * 2 * np.pi / ts, periods=2000)
    h2 = noise_figures(loop).jitter_rad / noise_rms(loop.problem)
    return float(np.sqrt(np.mean(var) / (h2**2 / 12)))


def diagnose() -> None:
    print(f"load average {os.getloadavg()[0]:.1f} (2 cores)")
    print("where the jitter comes from: by count rate / frequency of |T|'s peak (window share), the")
    print("simulated jitter power, the open-loop model's and the describing function's (q^2 per window), and the")
    print("quantiser error's mean + 1/2 by direction of motion")
    for counts in (2000, 2**14):
        problem = Problem(implementation=Implementation(counts_per_rev=counts))
        for family, params in PAPER_DESIGNS:
            loop = Loop(problem, family, params)
            print(f"\npaper {counts}: {family} " + ",".join(f"{k}={v:g}" for k, v in params.items()))
            head = ["rate/w_T", "share", "sim", "open-loop", "describing fn", "bias v>0 v<0 [count]"]
            print(align([head, *where_the_jitter_comes_from(loop)]))
    loop = Loop(Problem(), *PAPER_DESIGNS[0])
    print("\nthe first-order optimum at 2000 counts, while the count rate is 1.5-3.5 w_T: where the power is")
    print(align([["omega/w_T", "jitter", "error", "ideal sawtooth"], *fast_segment_spectra(loop)]))
    loop = Loop(Problem(), *PAPER_DESIGNS[2])
    print("\nthe paper's first-order 500/1200 at 2000 counts, at constant speed (count rate w_c = m w_T): jitter")
    print("power [q^2] simulated, by the count-rate and the white model; the share of it at w_c/2; |theta/eps|")
    print("at w_c/2 and the power of the period-2 oscillation that balances there (a^2/2)")
    head = ["m", "sim", "count-rate", "white", "at w_c/2", "|T(w_c/2)|", "period 2"]
    print(align([head, *constant_speed(loop)]))
    print("\ntried: the quantiser's describing function at the count rate (pred/sim jitter)")
    sets = [("paper's designs", _paper_cases()), ("random axes, seed 3", _random_cases(seed=3))]
    sets.append(("random axes, seed 5", _random_cases(seed=5)))
    for what, cases in sets:
        rows, clock = [], time.process_time()
        for _label, loop, kind in cases:
            pred, sim = _run(loop, kind)
            if pred.jitter_rad is None:
                continue
            sc = (kind or PositionScenario()).scenarios(loop)[0][1]
            with_bias, lines_only, failed = describing_function_jitter(sc)
            rows.append([x / sim.encoder_jitter_rad for x in (pred.jitter_rad, with_bias, lines_only)] + [failed])
        r = np.array(rows)
        print(
            f"  {what} ({len(rows)} predicted, {time.process_time() - clock:.0f} s CPU): count-rate model"
            f" {r[:, 0].min():.3f} .. {r[:, 0].max():.3f}; describing function {r[:, 1].min():.3f} .. "
            f"{r[:, 1].max():.3f}, without the bias {r[:, 2].min():.3f} .. {r[:, 2].max():.3f}; no balance in"
            f" {r[:, 3].min():.2f} .. {r[:, 3].max():.2f} of the window"
        )
    quasi_static_section()


def quasi_static_section() -> None:
    """The quasi-static model against the count-rate model (the paper's designs per encoder, the random axes), and
    the fast motion's constant-speed figure beside the scenario's simulated jitter over the white model."""
    print(
        f"\ntried: quasi-static, the constant-speed error loop below {QUASI_STATIC_CUT:g} w_T and the count-rate"
        " lines above (pred/sim jitter, against the count-rate model and the white model)"
    )
    sets = [(f"paper's designs, {c} counts", _paper_cases((c,))) for c in (2000, 2**14, 2**17)]
    for what, cases in [*sets, ("random axes, seed 3", _random_cases(seed=3))]:
        rows, clock = [], time.process_time()
        for _label, loop, kind in cases:
            pred, sim = _run(loop, kind)
            if pred.jitter_rad is not None:
                sc = (kind or PositionScenario()).scenarios(loop)[0][1]
                figures = (pred.jitter_rad, quasi_static_jitter(sc), pred.white.jitter_rad)
                rows.append([x / sim.encoder_jitter_rad for x in figures])
        r = np.array(rows)
        print(
            f"  {what} ({len(rows)}, {time.process_time() - clock:.0f} s CPU): count-rate model"
            f" {r[:, 0].min():.3f} .. {r[:, 0].max():.3f}, quasi-static {r[:, 1].min():.3f} .. {r[:, 1].max():.3f},"
            f" white {r[:, 2].min():.3f} .. {r[:, 2].max():.3f}"
        )
    print("\nfast motion: the constant-speed error loop at 0.5-4.2 counts per sample over the white model, 2^17 counts")
    problem = Problem(implementation=Implementation(counts_per_rev=2**17))
    for family, params in PAPER_DESIGNS:
        ratio = fast_constant_speed(Loop(problem, family, params))
        print(f"  {family} " + ",".join(f"{k}={v:g}" for k, v in params.items()) + f": {ratio:.3f}")


def _paper_cases(resolutions=(2000, 2**14, 2**17)):
    for counts in resolutions:
        problem = Problem(implementation=Implementation(counts_per_rev=counts))
        for family, params in PAPER_DESIGNS:
            yield f"paper {counts} {family}", Loop(problem, family, params), None


if __name__ == "__main__":
    if "--diagnose" in sys.argv[1:]:
        diagnose()
    else:
        main("--quick" in sys.argv[1:])
