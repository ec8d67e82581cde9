"""Certified worst cases are exact: checked against brute force on lightly damped plants.

The reference is independent of ``dobopt.certify.peak`` and of the crossing
polynomials of ``Loop.margins``: a dense log grid plus a very fine linear
grid across every lightly damped pole (poles from python-control: the
closed loop's state-space interconnection, the plant's continuous
realisation mapped by ``z = e^{sT}``, the controller's transfer function),
the best point refined by a bounded scalar search, and crossings bracketed
on the same grids and refined by plain bisection.
"""

import dataclasses
import math

import control
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from dobopt import Loop, Problem, Spec, TwoInertiaPlant, evaluate
from dobopt.certify import SCREENS, dense_grid, peak, peaks, with_margins
from dobopt.model import Implementation, Nominal

TOL_DB = 1e-6  # the certified peak may be below the true one by at most this
TOL_DEG = 1e-6
BRUTE_POINTS = 10000
LIGHT = 0.05  # poles within this (relative to their frequency) of the axis get a fine local grid

# The issue's reproducer: a lightly damped two-inertia plant, backward Euler,
# two samples of delay, the paper's Butterworth baseline, Ms <= 9 dB. The
# dense grid alone sees |S| below 3 dB; the resonance near 32,586 rad/s
# (Nyquist 78,540 rad/s) takes it to 17.3 dB. (The issue gives the plant's damping,
# method and delay but not the rest; this problem fails the same way.)
REPRO_PLANT = dict(j_motor=2.72e-5, j_load=1e-5, stiffness=32591.0**2 * 2.72e-5 * 1e-5 / 3.72e-5, damping=4.3e-6)
REPRO_IMPL = dict(ts=4e-5, method="backward", delay=2)
BUTTERWORTH = ("second-order", {"g_v": 500.0, "k1": 1e6, "k2": math.sqrt(2) * 1000.0})


def _bands(loop: Loop, spec: Spec):
    """(name, lo, hi) of the three certified maps, as ``evaluate`` uses them."""
    spec = spec.resolve(loop.problem.implementation)
    w_dist, w_noise, w_all = dense_grid(spec, loop.problem.implementation.nyquist, loop.discrete)
    noise = "noise" if spec.noise_channel == "position" else "torque_noise"
    return [
        ("disturbance", w_dist[0], w_dist[-1]),
        (noise, w_noise[0], w_noise[-1]),
        ("sensitivity", w_all[0], w_all[-1]),
    ], w_all


def _light_poles(loop: Loop) -> np.ndarray:
    """(frequency, distance to the axis) [rad/s] of the loop's lightly damped poles, from python-control."""
    ts = loop.problem.implementation.ts
    plant = loop.problem.plant.state_space(loop.problem.nominal.ktn)
    s_plant = np.linalg.eigvals(plant.A)
    if loop.discrete:
        z = np.concatenate(
            [
                np.asarray(loop.closed_loop().poles()),
                np.exp(s_plant * ts),
                np.asarray(loop.controller().poles()),
            ]
        )
        z = z[np.abs(z) > 1e-300]
        w, sigma = np.abs(np.angle(z)) / ts, np.abs(np.log(np.abs(z))) / ts
    else:
        p = np.concatenate([np.asarray(loop.closed_loop().poles()), s_plant, np.asarray(loop.controller().poles())])
        w, sigma = np.abs(p.imag), np.abs(p.real)
    keep = (w > 0) & (sigma <= LIGHT * w)
    return np.column_stack([w[keep], sigma[keep]])


def _brute_grid(lo: float, hi: float, poles: np.ndarray) -> np.ndarray:
    parts = [np.geomspace(lo, hi, BRUTE_POINTS)]
    for w, sigma in poles:
        width = max(sigma, 1e-9 * w)
        parts.append(w + width * np.linspace(-60.0, 60.0, 2001))
    grid = np.concatenate(parts)
    return np.unique(grid[(grid >= lo) & (grid <= hi)])


def _noise_db(loop: Loop, name: str, w: float) -> float:
    """Spread of the evaluated map over +-5e-11 (relative) around ``w``: its rounding noise [dB].

    Polynomials in z^-1 evaluated near z = 1 lose digits; at a resonance of
    a few rad/s the response itself is only good to ~1e-5 dB, and a peak
    cannot be certified more finely than the map is evaluated.
    """
    v = loop.response(w * (1.0 + 1e-12 * np.arange(-50, 51))).db(name)
    return float(v.max() - v.min())


def _brute_peak(loop: Loop, name: str, lo: float, hi: float, poles: np.ndarray) -> float:
    """The largest value and the map's rounding noise there [dB]."""
    grid = _brute_grid(lo, hi, poles)
    with np.errstate(all="ignore"):
        v = loop.response(grid).db(name)
    i = int(np.nanargmax(v))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    res = minimize_scalar(
        lambda w: -float(loop.response(np.array([w])).db(name)[0]),
        bounds=(a, b),
        method="bounded",
        options={"xatol": 1e-13 * grid[i]},
    )
    best, at = (float(v[i]), grid[i]) if v[i] >= -res.fun else (-float(res.fun), float(res.x))
    return best, _noise_db(loop, name, at)


def _spread(f, w: float) -> float:
    """Spread of ``f`` over +-5e-11 (relative) around ``w``: rounding noise."""
    v = f(w * (1.0 + 1e-12 * np.arange(-50, 51)))
    return float(v.max() - v.min())


def _margin_noise(loop: Loop, crossing, margin, w: float) -> float:
    """How far rounding noise can move ``margin`` (a function of frequency) at a crossing ``w`` of ``crossing``.

    The crossing moves by the noise of ``crossing`` over its slope; the
    margin changes by its own noise and by its slope over that distance.
    """
    h = 1e-6 * w
    slope = abs(float(crossing(np.array([w + h]))[0] - crossing(np.array([w - h]))[0])) / (2 * h)
    dw = _spread(crossing, w) / slope if slope > 0 else h
    m = margin(np.array([w - dw, w + dw]))
    return _spread(margin, w) + float(abs(m[1] - m[0])) / 2


def _brute_margins(loop: Loop, lo: float, hi: float, poles: np.ndarray):
    """(upper GM [dB], lower GM [dB], PM [deg]) with the definitions of ``Margins``, and the noise of each."""
    grid = _brute_grid(lo, hi, poles)

    def ell(w):
        return loop.response(np.atleast_1d(w)).loop

    def im(w):
        return ell(w).imag

    def gain(w):
        return np.abs(ell(w)) - 1.0

    def gm_of(w):
        return -20 * np.log10(np.abs(ell(w).real))

    def pm_of(w):
        pm = np.degrees(np.angle(ell(w))) + 180.0
        return np.where(pm > 180.0, pm - 360.0, pm)

    def bisect(f, values):
        """Plain bisection (60 halvings) of every sign change of ``values`` on the grid, all at once."""
        i = np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) < 0)
        a, b, fa = grid[i], grid[i + 1], values[i]
        for _ in range(60):
            m = 0.5 * (a + b)
            fm = f(m)
            left = np.sign(fm) == np.sign(fa)
            a, fa, b = np.where(left, m, a), np.where(left, fm, fa), np.where(left, b, m)
        return 0.5 * (a + b)

    resp = ell(grid)
    w = bisect(im, resp.imag)
    w = w[ell(w).real < 0] if w.size else w
    gms = list(zip(gm_of(w), w, strict=True))  # (margin, crossing frequency)
    w = bisect(gain, np.abs(resp) - 1.0)
    pms = list(zip(pm_of(w), w, strict=True))
    upper = [g for g in gms if g[0] > 0]
    lower = [g for g in gms if g[0] < 0]
    picks = (
        (min(upper), im, gm_of) if upper else None,
        (max(lower), im, gm_of) if lower else None,
        (min(pms, key=lambda p: abs(p[0])), gain, pm_of) if pms else None,
    )
    return tuple(
        (pick[0][0], _margin_noise(loop, pick[1], pick[2], pick[0][1])) if pick else (none, 0.0)
        for pick, none in zip(picks, (math.inf, -math.inf, math.inf), strict=True)
    )


def _reproducer(**impl) -> Problem:
    return Problem(
        plant=TwoInertiaPlant(**REPRO_PLANT),
        nominal=Nominal(jn=REPRO_PLANT["j_motor"] + REPRO_PLANT["j_load"]),
        implementation=Implementation(**{**REPRO_IMPL, **impl}),
    )


def test_issue_reproducer_butterworth_is_not_certified_within_9db():
    loop = Loop(_reproducer(), *BUTTERWORTH)
    spec = Spec(noise_bound_db=0.0, ms="9dB")
    _, w_all = _bands(loop, spec)
    assert loop.response(w_all).db("sensitivity").max() < 9.0  # the grid alone would certify it
    ev = evaluate(loop, spec)
    assert ev.ms_db > 17.0
    assert 32000.0 < ev.ms_at < 33000.0
    assert "ms" in {k for k, _ in ev.violated} and not ev.meets_spec
    assert ev.ms_db >= _brute_peak(loop, "sensitivity", 1e-2, w_all[-1], _light_poles(loop))[0] - TOL_DB
    # python-control's own loop gain, from the plant's realisation, agrees at the reported frequency
    ts = loop.problem.implementation.ts
    pu = control.c2d(control.ss(*(loop.problem.plant.state_space(1.0).__getattribute__(m) for m in "ABCD")), ts)
    pu = control.ss2tf(pu[0, 0]) * control.tf([1.0], [1.0, 0.0, 0.0], ts)
    z = np.exp(1j * ev.ms_at * ts)
    s_pc = 1.0 / (1.0 + pu(z) * loop.controller()(z))
    assert 20 * math.log10(abs(s_pc)) == pytest.approx(ev.ms_db, abs=1e-3)


def _random_case(rng: np.random.Generator, discrete: bool, low: bool = False) -> tuple[Loop, Spec]:
    """A lightly damped two-inertia plant and a random design of a random family.

    The resonance is log-uniform from ``0.02/ts`` to 0.999 Nyquist, or with
    ``low`` from 10 rad/s to ``0.02/ts``.
    """
    ts = float(rng.choice([5e-5, 1e-4, 2e-4]))
    nyq = math.pi / ts
    zeta = 10 ** rng.uniform(-6, -2)
    w_r = 10 ** (
        rng.uniform(1.0, math.log10(0.02 / ts)) if low else rng.uniform(math.log10(0.02 / ts), math.log10(0.999 * nyq))
    )
    j = 2.72e-5 * 10 ** rng.uniform(-0.3, 0.3)
    ratio = 10 ** rng.uniform(-1, 1)  # j_load/j_motor
    jm, jl = j / (1 + ratio), j * ratio / (1 + ratio)
    mu = jm * jl / j
    plant = TwoInertiaPlant(
        j_motor=jm, j_load=jl, stiffness=w_r**2 * mu, damping=2 * zeta * mu * w_r, b_motor=rng.choice([0.0, 1e-5])
    )
    impl = Implementation(ts=ts, method=str(rng.choice(["tustin", "backward"])), delay=int(rng.integers(0, 3)))
    family = str(rng.choice(["first-order", "conventional", "second-order", "velocity-based"]))
    g = lambda: float(10 ** rng.uniform(2, 3.5))  # noqa: E731
    if family in ("first-order", "conventional"):
        a, b = g(), g()
        params = {"g_v": max(a, b), "g_dis": min(a, b)} if family == "conventional" else {"g_v": a, "g_dis": b}
    elif family == "second-order":
        wn, zq = g(), rng.uniform(0.4, 1.0)
        params = {"g_v": g(), "k1": wn**2, "k2": 2 * zq * wn}
    else:
        params = {"g_v": g(), "g_disv": g(), "d": float(10 ** rng.uniform(-3, -1))}
    problem = Problem(plant=plant, nominal=Nominal(jn=j), implementation=impl)
    return Loop(problem, family, params, discrete), Spec(noise_bound_db=0.0, ms="9dB")


DISCRETE_CASES = 40
CONTINUOUS_CASES = 12
LOW_CASES = 10


def _corpus():
    rng = np.random.default_rng(20261216)
    cases = [_random_case(rng, True) for _ in range(DISCRETE_CASES)]
    return cases + [_random_case(rng, False) for _ in range(CONTINUOUS_CASES)]


CORPUS = _corpus()
LOW = [_random_case(np.random.default_rng(1000 + i), True, low=True) for i in range(LOW_CASES)]


def _check_peaks(loop: Loop, spec: Spec, ev, poles: np.ndarray) -> None:
    bands, _ = _bands(loop, spec)
    for (name, lo, hi), (db, at) in zip(
        bands,
        [(ev.disturbance_db, ev.disturbance_at), (ev.noise_db, ev.noise_at), (ev.ms_db, ev.ms_at)],
        strict=True,
    ):
        if name == "sensitivity":
            lo = 1e-2  # the brute force starts well below any peak of |S|
        brute, noise = _brute_peak(loop, name, lo, hi, poles)
        assert db >= brute - TOL_DB - noise, name
        # the certified figure is a value of the map, at a frequency of the band
        assert (lo <= at or name == "sensitivity") and at <= hi * (1 + 1e-12), name
        assert loop.response(np.array([at])).db(name)[0] == pytest.approx(db, abs=1e-9), name


@pytest.mark.parametrize("index", range(len(CORPUS)))
def test_certified_peaks_and_margins_match_brute_force(index):
    loop, spec = CORPUS[index]
    ev = evaluate(loop, spec)
    poles = _light_poles(loop)
    _check_peaks(loop, spec, ev, poles)
    _, w_all = _bands(loop, spec)
    (gm, gm_noise), (gm_low, low_noise), (pm, pm_noise) = _brute_margins(loop, w_all[0], w_all[-1], poles)
    assert ev.gain_margin_db == pytest.approx(gm, abs=TOL_DB + gm_noise)
    assert ev.gain_margin_low_db == pytest.approx(gm_low, abs=TOL_DB + low_noise)
    assert ev.phase_margin_deg == pytest.approx(pm, abs=TOL_DEG + pm_noise)


@pytest.mark.parametrize("index", range(LOW_CASES))
def test_low_frequency_resonance_peaks_match_brute_force(index):
    """Resonances below 0.02/ts: the response near z = 1 carries rounding noise of up to ~1e-2 dB.

    The peaks are still found (to 1e-6 dB plus that noise, measured where
    the brute force peaks). The margins are not compared: with the phase
    within rounding of -180 deg over a band, where Im L crosses zero is
    noise.
    """
    loop, spec = LOW[index]
    _check_peaks(loop, spec, evaluate(loop, spec), _light_poles(loop))


def test_peak_on_any_loop_and_band():
    """``peak`` on a sub-band and on a continuous loop agrees with ``peaks`` and brute force."""
    loop = Loop(_reproducer(), *BUTTERWORTH)
    band = (30000.0, 35000.0)
    at, db = peak(loop, "sensitivity", band)
    assert (at, db) == peaks(loop, [("sensitivity", band, None)])[0]
    assert db >= _brute_peak(loop, "sensitivity", *band, _light_poles(loop))[0] - TOL_DB
    continuous = Loop(_reproducer(), *BUTTERWORTH, discrete=False)
    at, db = peak(continuous, "disturbance", (1.0, 1e5))
    assert db >= _brute_peak(continuous, "disturbance", 1.0, 1e5, _light_poles(continuous))[0] - TOL_DB
    with pytest.raises(ValueError, match="band"):
        peak(loop, "sensitivity", (10.0, 1.0))


def test_screened_evaluation_is_the_full_one_where_it_is_read():
    """``evaluate(..., screen=...)`` stops only where the full evaluation breaks a screened limit.

    Each loop of the corpus under a tight and a loose spec: the screened
    evaluation either equals the full one, or the full one breaks a screened
    limit and the screened one has the same worst cases (figure and
    frequency, bit for bit: what a refinement reads), the same screened
    violations and no margins.
    """
    stopped = 0
    for loop, spec in CORPUS + LOW:
        for tight in (spec, dataclasses.replace(spec, noise_bound_db=-80.0, ms=1.01)):
            full = evaluate(loop, tight)
            for screen in (("stability",), SCREENS):
                ev = evaluate(loop, tight, screen=screen)
                broken = [v for v in full.violated if v[0] in screen]
                if not broken:
                    assert ev == full
                    continue
                stopped += 1
                assert math.isnan(ev.gain_margin_db) and ev.gain_crossovers_rad_s == ()
                assert (ev.stable, ev.pole_radius) == (full.stable, full.pole_radius)
                if not full.stable:  # stopped at the poles: only their violations
                    assert ev.violated == tuple(v for v in full.violated if v[0] in ("stability", "pole_radius"))
                    continue
                assert ev.violated == tuple(v for v in full.violated if v[0] in SCREENS)
                worst = ("disturbance_db", "disturbance_at", "noise_db", "noise_at", "ms_db", "ms_at")
                assert [getattr(ev, k) for k in worst] == [getattr(full, k) for k in worst]
    assert stopped >= len(CORPUS)  # the tight spec stops every loop's screened evaluation
    with pytest.raises(ValueError, match="gain_margin"):
        evaluate(*CORPUS[0], screen=("gain_margin",))


def test_margins_added_later_are_the_evaluation_s_own():
    """``evaluate(..., margins=False)`` then ``with_margins`` is ``evaluate`` bit for bit, on every loop of the
    corpus (whose margins are checked against brute force above); with a margin limit the margins are not left
    out, which would leave the limit unjudged."""
    for loop, spec in CORPUS + LOW:
        spec = dataclasses.replace(spec, gain_margin_db=None, phase_margin_deg=None)
        part = evaluate(loop, spec, margins=False)
        assert math.isnan(part.gain_margin_db) and part.gain_crossovers_rad_s == ()
        assert with_margins(loop, part, spec) == evaluate(loop, spec)
    with pytest.raises(ValueError, match="limits a margin"):
        evaluate(CORPUS[0][0], dataclasses.replace(CORPUS[0][1], phase_margin_deg=30.0), margins=False)
