"""Closed-loop maps of ``dobopt.loop.Loop`` against an independent construction.

The reference follows the block diagram of docs/model.md section 2 with python-control
only (no ``dobopt.poly``, ``controller_polys`` or ``plant_polys``): every block is
a python-control system, discretised on its own with ``control.c2d``; ``tau_hat``
is eliminated algebraically, ``u = -K*theta_m`` with ``K = (Jn*(kp + kv*V) + B)/(1 - A)``
for ``tau_hat = A*u - B*theta_m``; the plant is the ZOH image times ``z^-d``.
"""

import dataclasses
import math

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.optimize import linear_sum_assignment

from dobopt.loop import Loop
from dobopt.model import Problem

RTOL = 1e-6  # maps: dobopt against the reference (they agree to ~1e-8)
POLE_RTOL = 1e-6  # closed-loop poles, relative ...
POLE_ATOL = 1e-9  # ... and absolute (delay poles at z = 0)
MARGIN_RTOL = 1e-6  # continuous margins: exact 'poly' method against dobopt
FRD_MARGIN_RTOL = 1e-4  # discrete margins: python-control on an interpolated FRD
ASYMPTOTE_RTOL = 1e-3  # the paper's asymptotes
LOW_BAND_SPREAD_DB = 0.1  # g_v leaves the low-band disturbance figure alone
SAME_NOISE_DB = 0.6  # equal g_v*g_dis gives equal high-band noise (see the test)
KV_TERM_DB = 0.05  # ... up to the Kv*g_v term of the exact asymptote

BASE = Problem()
TS = BASE.implementation.ts
METHOD = {"tustin": "tustin", "backward": "backward_diff"}  # python-control's names


def _impl(**changes) -> Problem:
    return dataclasses.replace(BASE, implementation=dataclasses.replace(BASE.implementation, **changes))


# Viscous friction (pole at 100 rad/s), torque-constant and inertia mismatch. Not J/B = Kv/Kp: then
# the phase of L stays within 0.01 deg of -180 deg below 0.03 rad/s and the lower margin is ill-posed.
FRICTION = dataclasses.replace(_impl(delay=1), plant=dataclasses.replace(BASE.plant, j=3.0e-5, b=3.0e-3, kt=1.15))
DISCRETE = {
    "tustin": BASE,
    "backward": _impl(method="backward"),
    "tustin-delay1": _impl(delay=1),
    "backward-delay2": _impl(method="backward", delay=2),
    "tustin-previous": _impl(dob_input="previous"),
    "backward-previous-delay1": _impl(method="backward", dob_input="previous", delay=1),
    "friction-tustin-delay1": FRICTION,
}
CONTINUOUS = {"ideal": BASE, "friction": FRICTION}
DESIGNS = {
    "fo-paper": ("first-order", {"g_v": 500.0, "g_dis": 1200.0}),
    "fo-low": ("first-order", {"g_v": 300.0, "g_dis": 400.0}),
    "fo-high": ("first-order", {"g_v": 2000.0, "g_dis": 5000.0}),
    "conv-paper": ("conventional", {"g_v": 1000.0, "g_dis": 600.0}),
    "conv-low": ("conventional", {"g_v": 800.0, "g_dis": 200.0}),
    "so-butterworth": ("second-order", {"g_v": 500.0, "k1": 1e6, "k2": math.sqrt(2) * 1e3}),
    "so-fast": ("second-order", {"g_v": 1000.0, "k1": 4e6, "k2": 3e3}),
    "vb-small-d": ("velocity-based", {"g_v": 1000.0, "g_disv": 600.0, "d": 1e-5}),
    "vb-large-d": ("velocity-based", {"g_v": 500.0, "g_disv": 1200.0, "d": 2.72e-3}),
}
# Margins are compared on fewer discrete problems: the FRD reference is the slow part.
MARGIN_PROBLEMS = ["tustin", "backward-delay2", "backward-previous-delay1", "friction-tustin-delay1"]
MAPS = ("disturbance", "noise", "torque_noise", "sensitivity", "complementary", "loop", "controller")
CASES = [(p, d, True) for p in DISCRETE for d in DESIGNS] + [(p, d, False) for p in CONTINUOUS for d in DESIGNS]


def _problem(name: str, discrete: bool) -> Problem:
    return (DISCRETE if discrete else CONTINUOUS)[name]


def reference(problem: Problem, family: str, params: dict, discrete: bool):
    """``(P, Pd, K)`` as python-control systems, built block by block."""
    impl, jn = problem.implementation, problem.nominal.jn
    kp, kv = problem.controller.kp, problem.controller.kv
    dt = impl.ts if discrete else 0
    s = control.tf("s")

    def block(sys):
        return control.c2d(sys, dt, METHOD[impl.method]) if discrete else sys

    v = block(params["g_v"] * s / (s + params["g_v"]))
    if family in ("first-order", "conventional"):
        # tau_hat = Q*(u + jn*g*w_hat) - jn*g*w_hat
        g = params["g_dis"]
        q = block(g / (s + g))
        a, b = q, jn * g * (1 - q) * v
    elif family == "second-order":
        # tau_hat = k1/(s^2+k2 s+k1)*u - jn*k1*s^2/(s^2+k2 s+k1)*theta_m
        den = s**2 + params["k2"] * s + params["k1"]
        a, b = block(params["k1"] / den), block(jn * params["k1"] * s**2 / den)
    else:
        # tau_hat = Q*(u - d*w_hat)
        q = block(params["g_disv"] / (s + params["g_disv"]))
        a, b = q, params["d"] * q * v
    if discrete and impl.dob_input == "previous":
        a = a * control.tf([1.0], [1.0, 0.0], dt)
    k = (jn * (kp + kv * v) + b) / (1 - a)
    plant = problem.plant
    pu = control.tf([plant.kt / problem.nominal.ktn], [plant.j, plant.b, 0.0])
    pd = control.tf([1.0], [plant.j, plant.b, 0.0])
    if discrete:
        delay = control.tf([1.0], [1.0] + [0.0] * impl.delay, dt)
        pu, pd = control.c2d(pu, dt, "zoh") * delay, control.c2d(pd, dt, "zoh")
    return pu, pd, k


def reference_maps(problem: Problem, family: str, params: dict, discrete: bool, omega: np.ndarray) -> dict:
    """The closed-loop maps of the reference at ``omega`` [rad/s].

    The loop is closed on the evaluated factors, ``L(z) = P(z)*K(z)``: the
    python-control product ``(P*K)(z)`` is one polynomial ratio of degree 6-9
    in z with a cluster of roots at z = 1, and evaluating it near z = 1 loses
    up to 20 % at 1 rad/s (the closed loop as a state-space system: 3e-6).
    """
    pu, pd, k = reference(problem, family, params, discrete)
    x = np.exp(1j * omega * problem.implementation.ts) if discrete else 1j * omega
    p_x, pd_x, k_x = pu(x), pd(x), k(x)
    ell = p_x * k_x
    sens = 1.0 / (1.0 + ell)
    return {
        "disturbance": -pd_x * sens,
        "noise": -ell * sens,
        "torque_noise": -k_x * sens,
        "sensitivity": sens,
        "complementary": ell * sens,
        "loop": ell,
        "controller": k_x,
    }


def reference_loop_gain(problem: Problem, family: str, params: dict, discrete: bool) -> control.TransferFunction:
    """L = P*K with the cancelling block poles removed from K.

    python-control's tf arithmetic keeps block poles that cancel (V's twice,
    Q's of ``1 - A``). python-control's default minreal tolerance, 1.5e-5
    relative, separates them: the cancelling pairs here lie <= 2e-6 apart
    (relative), the others >= 4e-4.
    """
    pu, _pd, k = reference(problem, family, params, discrete)
    return pu * control.minreal(k, verbose=False)


def _grid(n: int = 300) -> np.ndarray:
    return np.geomspace(1.0, 0.99 * math.pi / TS, n)


def _assert_same_roots(actual, desired, rtol=POLE_RTOL, atol=POLE_ATOL):
    """Equal as multisets: match by minimum total distance, then compare."""
    actual, desired = np.asarray(actual, complex), np.asarray(desired, complex)
    assert actual.shape == desired.shape, f"{actual.size} roots, expected {desired.size}"
    rows, cols = linear_sum_assignment(np.abs(actual[:, None] - desired[None, :]))
    assert_allclose(actual[rows], desired[cols], rtol=rtol, atol=atol)


def _summary(gm, pm) -> tuple[float, float, float]:
    """(upper gain margin, lower gain margin [dB], phase margin [deg]) from all crossings."""
    gm_db = 20 * np.log10(np.atleast_1d(np.asarray(gm, float)))
    pm = np.atleast_1d(np.asarray(pm, float))
    upper, lower = gm_db[gm_db > 0], gm_db[gm_db < 0]
    return (
        float(upper.min()) if upper.size else math.inf,
        float(lower.max()) if lower.size else -math.inf,
        float(pm[np.argmin(np.abs(pm))]) if pm.size else math.inf,
    )


def _dobopt_margins(loop: Loop, omega=None) -> tuple[float, float, float]:
    m = loop.margins(omega)
    return m.gain_margin_db, m.gain_margin_low_db, m.phase_margin_deg


def test_backward_diff_is_backward_euler():
    """python-control's 'backward_diff' is the substitution s = (1 - z^-1)/ts."""
    g, omega = 700.0, _grid(50)
    z = np.exp(1j * omega * TS)
    sys = control.c2d(control.tf([g, 0.0], [1.0, g]), TS, METHOD["backward"])
    s = (1 - 1 / z) / TS
    assert_allclose(sys(z), g * s / (s + g), rtol=RTOL)


@pytest.mark.parametrize("problem_name, design, discrete", CASES)
def test_maps_match_reference(problem_name, design, discrete):
    problem = _problem(problem_name, discrete)
    family, params = DESIGNS[design]
    omega = _grid()
    maps = Loop(problem, family, params, discrete).response(omega)
    ref = reference_maps(problem, family, params, discrete, omega)
    for name in MAPS:
        assert_allclose(getattr(maps, name), ref[name], rtol=RTOL, err_msg=name)


@pytest.mark.parametrize("problem_name, design, discrete", CASES)
def test_poles_match_reference(problem_name, design, discrete):
    problem = _problem(problem_name, discrete)
    family, params = DESIGNS[design]
    loop = Loop(problem, family, params, discrete)
    poles = np.asarray(control.feedback(reference_loop_gain(problem, family, params, discrete), 1).poles())
    stable = np.all(np.abs(poles) < 1.0) if discrete else np.all(poles.real < 0.0)
    assert loop.is_stable() == bool(stable)
    # With backward Euler, Q(z) has a zero at z = 0 that cancels the z^-1 of
    # dob_input='previous'; dobopt keeps that pair, a closed-loop pole at z = 0.
    extra = max(loop.poles().size - poles.size, 0) if discrete else 0
    _assert_same_roots(loop.poles(), np.concatenate([poles, np.zeros(extra)]))


@pytest.mark.parametrize("problem_name", CONTINUOUS)
@pytest.mark.parametrize("design", DESIGNS)
def test_continuous_margins(problem_name, design):
    """Continuous time: python-control's exact 'poly' method is reliable."""
    problem = CONTINUOUS[problem_name]
    family, params = DESIGNS[design]
    loop = Loop(problem, family, params, discrete=False)
    gm, pm, *_ = control.stability_margins(
        reference_loop_gain(problem, family, params, False), returnall=True, method="poly"
    )
    ref = _summary(gm, pm)
    assert_allclose(_dobopt_margins(loop), ref, rtol=MARGIN_RTOL)
    assert_allclose(_dobopt_margins(loop, np.geomspace(1e-2, 1e6, 4000)), ref, rtol=MARGIN_RTOL)


@pytest.mark.filterwarnings("ignore:stability_margins. Falling back to 'frd':UserWarning")
@pytest.mark.parametrize("problem_name", MARGIN_PROBLEMS)
@pytest.mark.parametrize("design", DESIGNS)
def test_discrete_margins(problem_name, design):
    """Discrete time: python-control on an interpolated FRD of the reference.

    python-control's 'poly' method is not used on a discrete L: its polynomials
    in z have a root cluster at z = 1 and it reports spurious crossings (for
    the Butterworth design with Tustin a lower margin of -29.53 dB instead of
    -30.16 dB); 'best' warns and falls back to a grid for the same reason, and
    then its lower gain margin is off by up to 0.07 dB or spurious (-177 dB
    from phase noise below 0.01 rad/s with friction). dobopt brackets the
    crossings on a grid and refines them on the exact response.
    """
    problem = DISCRETE[problem_name]
    family, params = DESIGNS[design]
    loop = Loop(problem, family, params)
    omega = np.geomspace(1e-1, 0.999 * math.pi / TS, 2000)
    certified = _dobopt_margins(loop, omega)
    frd = control.frd(reference_maps(problem, family, params, True, omega)["loop"], omega, smooth=True)
    gm, pm, *_ = control.stability_margins(frd, returnall=True)
    assert_allclose(certified, _summary(gm, pm), rtol=FRD_MARGIN_RTOL)
    # the default grid finds the same crossings
    assert_allclose(_dobopt_margins(loop), certified, rtol=MARGIN_RTOL)


# The paper's algebra (docs/model.md section 2): continuous time, Jn = J, B = 0.
PAPER_CUTOFFS = [(1000.0, 600.0), (500.0, 1200.0), (300.0, 400.0), (2000.0, 5000.0)]


def _paper_loop(g_v: float, g_dis: float) -> Loop:
    return Loop(BASE, "first-order", {"g_v": g_v, "g_dis": g_dis}, discrete=False)


@pytest.mark.parametrize("g_v, g_dis", PAPER_CUTOFFS)
def test_low_frequency_disturbance_asymptote(g_v, g_dis):
    """|theta/tau_l| ~ w/(Jn*Kp*G_dis) at low frequency."""
    omega = np.array([0.1])
    dist = _paper_loop(g_v, g_dis).response(omega).disturbance
    assert_allclose(np.abs(dist), omega / (BASE.nominal.jn * BASE.controller.kp * g_dis), rtol=ASYMPTOTE_RTOL)


@pytest.mark.parametrize("g_v, g_dis", PAPER_CUTOFFS)
def test_high_frequency_noise_asymptote(g_v, g_dis):
    """|T| ~ (G_v*G_dis + Kv*G_v + Kp)/w^2 at high frequency.

    ``K(inf) = Jn*(Kp + Kv*G_v + G_dis*G_v)``, the s^2 coefficient of the
    characteristic polynomial. The paper's ``G_v*G_dis/w^2`` is its leading
    term for G_dis >> Kv: 13.6 % low for (1000, 600), 6.9 % for (500, 1200).
    """
    omega = np.array([1e6])
    kp, kv = BASE.controller.kp, BASE.controller.kv
    t = _paper_loop(g_v, g_dis).response(omega).complementary
    assert_allclose(np.abs(t) * omega**2, g_v * g_dis + kv * g_v + kp, rtol=ASYMPTOTE_RTOL)


@pytest.mark.parametrize("g_v, g_dis", PAPER_CUTOFFS)
def test_continuous_characteristic_polynomial(g_v, g_dis):
    kp, kv = BASE.controller.kp, BASE.controller.kv
    coeffs = [1.0, g_v, kp + kv * g_v + g_dis * g_v, kp * g_dis + kv * g_v * g_dis + kp * g_v, kp * g_v * g_dis]
    _assert_same_roots(_paper_loop(g_v, g_dis).poles(), np.roots(coeffs))


def test_low_band_disturbance_independent_of_g_v():
    """At fixed G_dis, G_v moves max |theta/tau_l| over [1, 10] rad/s by < 0.1 dB."""
    omega = np.geomspace(1.0, 10.0, 200)
    worst = [_paper_loop(g_v, 400.0).response(omega).db("disturbance").max() for g_v in (300.0, 500.0, 1000.0)]
    assert max(worst) - min(worst) < LOW_BAND_SPREAD_DB


def test_equal_product_gives_equal_noise():
    """(1000, 600) and (500, 1200): same G_v*G_dis, same |theta/eps| at 12000 rad/s.

    The difference is 0.505 dB, not below 0.5 dB: the Kv*G_v term of the exact
    asymptote (see test_high_frequency_noise_asymptote) predicts 0.525 dB.
    """
    omega = np.array([12000.0])
    kp, kv = BASE.controller.kp, BASE.controller.kv
    designs = [(1000.0, 600.0), (500.0, 1200.0)]
    noise_db = [_paper_loop(g_v, g_dis).response(omega).db("noise")[0] for g_v, g_dis in designs]
    predicted_db = [20 * math.log10(g_v * g_dis + kv * g_v + kp) for g_v, g_dis in designs]
    assert abs(noise_db[0] - noise_db[1]) < SAME_NOISE_DB
    assert abs((noise_db[0] - noise_db[1]) - (predicted_db[0] - predicted_db[1])) < KV_TERM_DB


@pytest.mark.parametrize("discrete", [True, False])
def test_closed_loop_poles_are_python_controls_interconnection(discrete):
    """The numpy interconnection the certification uses has the poles of python-control's."""
    from dobopt.corpus import random_problems

    for cp in random_problems(8, seed=5):
        jn = cp.problem.nominal.jn
        for family, params in [
            ("first-order", {"g_v": 500.0, "g_dis": 1200.0}),
            ("second-order", {"g_v": 500.0, "k1": 1e6, "k2": 1414.0}),
            ("velocity-based", {"g_v": 500.0, "g_disv": 300.0, "d": 100 * jn}),
        ]:
            loop = Loop(cp.problem, family, params, discrete)
            mine = loop.closed_loop_poles()
            theirs = np.asarray(loop.closed_loop().poles())
            assert len(mine) == len(theirs)
            scale = max(1.0, float(np.max(np.abs(theirs))))
            for p in mine:
                assert np.min(np.abs(theirs - p)) <= 1e-9 * scale, (cp.label, family)


def test_horner_is_numpys_polyval_bit_for_bit():
    """``loop.horner``, the one pass behind ``response`` and the scan, against numpy's own evaluation."""
    from dobopt.loop import horner

    rng = np.random.default_rng(7)
    coeffs = rng.normal(size=(6, 9)) * 10.0 ** rng.integers(-6, 6, size=(6, 9))
    coeffs[2, 5:] = 0.0  # a shorter polynomial, zero-padded as the loop's factors are
    x = np.exp(-1j * rng.uniform(0, np.pi, 257))
    got = horner(coeffs, x)
    for row, c in zip(got, coeffs, strict=True):
        np.testing.assert_array_equal(row, np.polynomial.polynomial.polyval(x, c))
    grid = np.exp(-1j * rng.uniform(0, np.pi, (6, 33)))  # a row of points per polynomial
    for row, c, xs in zip(horner(coeffs, grid), coeffs, grid, strict=True):
        np.testing.assert_array_equal(row, np.polynomial.polynomial.polyval(xs, c))


@pytest.mark.parametrize("discrete", [True, False])
def test_some_maps_are_the_same_bits_as_all_maps(discrete):
    """``map_values`` (what certification asks for, one map at a time) is ``response``'s arithmetic."""
    from dobopt.loop import MAP_NAMES

    loop = Loop(Problem(), "second-order", {"g_v": 338.2, "k1": 824800.0, "k2": 683.9}, discrete=discrete)
    omega = np.geomspace(1.0, 15000.0, 301)
    maps = loop.response(omega)
    for name in MAP_NAMES:
        (alone,) = loop.map_values(omega, (name,))
        np.testing.assert_array_equal(alone, getattr(maps, name), err_msg=name)


@pytest.mark.parametrize("discrete", [True, False])
def test_maps_each_at_its_own_points_are_the_same_bits(discrete):
    """``map_values(..., where)`` (several maps, each at its own points, in one call) as each map alone."""
    from dobopt.loop import MAP_NAMES

    loop = Loop(Problem(), "second-order", {"g_v": 338.2, "k1": 824800.0, "k2": 683.9}, discrete=discrete)
    omega = np.geomspace(1.0, 15000.0, 301)
    rng = np.random.default_rng(3)
    where = [np.sort(rng.choice(omega.size, size=40 + 20 * k, replace=False)) for k in range(len(MAP_NAMES))]
    where[1] = where[1][:0]  # a map asked at no point
    got = loop.map_values(omega, MAP_NAMES, where)
    for name, i, values in zip(MAP_NAMES, where, got, strict=True):
        (alone,) = loop.map_values(omega[i], (name,))
        assert values.shape == i.shape
        np.testing.assert_array_equal(values, alone, err_msg=name)


def test_margins_from_a_given_loop_gain_are_the_same():
    """``margins(omega, gain)`` (L on the grid from the certification's evaluation) as ``margins(omega)``."""
    loop = Loop(Problem(), "first-order", {"g_v": 500.0, "g_dis": 1200.0})
    omega = np.geomspace(0.01, loop.problem.implementation.nyquist, 3000)
    (gain,) = loop.map_values(omega, ("loop",))
    assert loop.margins(omega, gain) == loop.margins(omega)
    assert loop.margins(omega, np.ones(omega.size)) != loop.margins(omega)  # the given values are used


@pytest.mark.parametrize("problem_name", ["tustin-delay1", "friction-tustin-delay1"])
def test_scan_figures_are_the_maps_at_the_scans_own_frequencies(problem_name):
    """Each scan point's worst cases (``dobopt.scan``) against ``Loop.response`` at its own frequencies.

    The scan's frequencies are its band grids and the point's pole frequencies
    (``|arg z|/ts`` inside the band); 343 points, so more than one block of
    the scan's band arithmetic. Every figure is the largest value over those
    frequencies, and where the scan puts it.
    """
    from dobopt.observers import get_family
    from dobopt.scan import _band_grids, scan_box
    from dobopt.spec import Spec

    problem, family = DISCRETE[problem_name], get_family("second-order")
    spec = Spec(noise_bound_db=-20.0).resolve(problem.implementation)
    bounds = {"g_v": (100.0, 3000.0), "k1": (1e4, 1e7), "k2": (100.0, 5000.0)}
    scan = scan_box(problem, family, spec, bounds, 7, frequencies=64)
    grids = _band_grids(spec, problem.implementation.nyquist, 64)
    figures = {"disturbance": "disturbance", "noise": "noise", "sensitivity": "ms"}
    ts, checked = problem.implementation.ts, 0
    for i in range(0, scan.size, 7):
        loop = Loop(problem, family, scan.params(i))
        poles = loop.poles()
        if not np.max(np.abs(poles)) < 1.0:
            continue
        for band, field in figures.items():
            w = grids[band]
            pole_w = np.abs(np.angle(poles)) / ts
            omega = np.concatenate([w, pole_w[(pole_w >= w[0]) & (pole_w <= w[-1])]])
            db = loop.response(omega).db(band)
            at = getattr(scan, f"{field}_at")[i]
            assert_allclose(getattr(scan, f"{field}_db")[i], np.max(db), rtol=0, atol=1e-6, err_msg=(i, band))
            assert_allclose(loop.response([at]).db(band)[0], np.max(db), rtol=0, atol=1e-6, err_msg=(i, band))
        checked += 1
    assert checked >= 20
