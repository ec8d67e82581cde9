"""The exact H2 (chatter) norm and its cone in the limit of performance.

Independent sources: a brute-force frequency integral of each map's response
(``ControllerLoop.response`` on a uniform grid of the unit circle, where the
trapezoidal rule of a smooth periodic function converges geometrically);
python-control's own H2 norm of its state-space interconnection of the same
closed loop (``control.norm(..., 2)``, a Lyapunov equation of another
realisation); the issue's white-noise chatter figures of the paper's designs;
algebra (nested FIR sets, the cone's definition).
"""

import dataclasses
import math

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from dobopt import Loop, Spec
from dobopt.bound import CONVERGED_DB, bound_sweep, convergence
from dobopt.loop import ControllerLoop
from dobopt.solve import Status
from dobopt.youla import chatter_rms, h2_norm, noise_rms, nominal_controller, youla_controller, youla_h2

H2_RTOL = 1e-6  # exact H2 against the brute-force integral and python-control
PAPER_ATOL = 0.05e-3  # the issue's chatter figures, printed to 0.1 mNm [N*m]
CONE_RTOL = 1e-5  # a recovered controller's chatter against the budget it was held to (Clarabel)
TOL_DB = 0.01  # a bound against a design or a shorter FIR [dB] (the bound's grid tolerance)
CIRCLE_POINTS = 2**15  # brute-force grid over the whole unit circle

SPEC = Spec(noise_bound_db=-20.0)
CONVENTIONAL = {"g_v": 1000.0, "g_dis": 600.0}  # the paper's conventional setting, the nominal here
DESIGNS = {  # the designs whose white-noise chatter the issue gives [mNm]
    "first-order optimum": ("first-order", {"g_v": 767.2, "g_dis": 1034.0}, 21.8),
    "paper conventional": ("conventional", {"g_v": 1000.0, "g_dis": 600.0}, 16.7),
    "paper butterworth": ("second-order", {"g_v": 500.0, "k1": 1000.0**2, "k2": math.sqrt(2) * 1000.0}, 25.0),
    "paper 500/1200": ("first-order", {"g_v": 500.0, "g_dis": 1200.0}, 16.8),
}


def _brute_force_h2(loop, name):
    """sqrt(mean |H|^2) over a uniform grid of the unit circle: the H2 norm by Parseval."""
    ts = loop.problem.implementation.ts
    omega = 2 * np.pi * (np.arange(CIRCLE_POINTS) + 0.5) / (CIRCLE_POINTS * ts)  # midpoints: K has a pole at z = 1
    values = getattr(loop.response(omega), name)
    return math.sqrt(float(np.mean(np.abs(values) ** 2)))


def _python_control_h2(loop, output):
    """python-control's H2 norm of the eps -> output channel of its own interconnection."""
    sys = loop.closed_loop()
    return control.norm(sys[output, 1], 2, method="scipy")


@pytest.mark.parametrize("label", DESIGNS)
def test_h2_norm_matches_brute_force_and_python_control(problem, label):
    family, params, _ = DESIGNS[label]
    loop = Loop(problem, family, params)
    for name, output in (("torque_noise", 1), ("noise", 0)):
        exact = h2_norm(*loop.map_polys(name))
        assert_allclose(exact, _brute_force_h2(loop, name), rtol=H2_RTOL, err_msg=name)
        assert_allclose(exact, _python_control_h2(loop, output), rtol=H2_RTOL, err_msg=name)


@pytest.mark.parametrize("label", DESIGNS)
def test_chatter_of_the_paper_designs_is_the_issues_white_noise_figure(problem, label):
    family, params, mnm = DESIGNS[label]
    chatter = chatter_rms(Loop(problem, family, params))
    assert noise_rms(problem) == pytest.approx(2 * math.pi / 2000 / math.sqrt(12))
    assert_allclose(chatter, mnm * 1e-3, atol=PAPER_ATOL)


@pytest.mark.parametrize("seed", [0, 1])
def test_youla_h2_cone_is_the_exact_norm_of_the_closed_loop(problem, seed):
    """||offset + gain @ q|| is the H2 norm of K(q)'s closed loop, for any q (not a grid sum)."""
    nom = nominal_controller(problem, SPEC, Loop(problem, "conventional", CONVENTIONAL))
    rng = np.random.default_rng(seed)
    n = 12
    q = rng.normal(scale=30.0, size=n)
    loop = ControllerLoop(problem, *youla_controller(problem, nom, q))
    for name, output in (("torque_noise", 1), ("noise", 0)):
        cone = youla_h2(problem, nom, n, name)
        assert cone.gain.shape == (n + 1, n)
        assert_allclose(cone(q), _brute_force_h2(loop, name), rtol=H2_RTOL, err_msg=name)
        assert_allclose(cone(q), _python_control_h2(loop, output), rtol=H2_RTOL, err_msg=name)
        assert_allclose(cone(np.zeros(n)), h2_norm(*Loop(problem, "conventional", CONVENTIONAL).map_polys(name)))


def test_h2_norm_of_a_first_order_map_is_the_closed_form():
    # 1/(1 - a x): sum a^(2t) = 1/(1 - a^2); (b0 + b1 x)/(1 - a x) by the same sum
    a, b0, b1 = 0.97, 2.0, -1.5
    assert_allclose(h2_norm([1.0], [1.0, -a]), 1 / math.sqrt(1 - a * a), rtol=1e-12)
    h1 = b1 + a * b0  # impulse response b0, (b1 + a b0) a^(t-1), ...
    assert_allclose(h2_norm([b0, b1], [1.0, -a]), math.sqrt(b0**2 + h1**2 / (1 - a * a)), rtol=1e-12)
    assert h2_norm([1.0, 2.0, 3.0], [1.0]) == pytest.approx(math.sqrt(14.0))  # FIR
    assert_allclose(h2_norm([3.0 * b0, 3.0 * b1], [3.0, -3.0 * a]), h2_norm([b0, b1], [1.0, -a]), rtol=1e-12)


def test_h2_norm_gramian_tail_carries_a_short_sum(monkeypatch):
    """With the direct sum cut after a few terms the Lyapunov tail carries the rest, exactly."""
    import dobopt.youla as youla

    monkeypatch.setattr(youla, "_TAIL_DECAY", 0.5)
    monkeypatch.setattr(youla, "_MIN_TERMS", 4)
    a = 0.99  # 4 terms hold 4 % of the energy of 1/(1 - a x)
    assert_allclose(h2_norm([1.0], [2.0, -2.0 * a]), 0.5 / math.sqrt(1 - a * a), rtol=1e-12)
    # second order, complex poles 0.95*exp(+-0.3j), against the long direct sum
    den = [1.0, -2 * 0.95 * math.cos(0.3), 0.95**2]
    h = np.zeros(20000)
    for t in range(h.size):
        h[t] = (1.0 if t == 0 else 0.0) + (0.5 if t == 1 else 0.0) - den[1] * (h[t - 1] if t >= 1 else 0.0)
        h[t] -= den[2] * (h[t - 2] if t >= 2 else 0.0)
    assert_allclose(h2_norm([1.0, 0.5], den), math.sqrt(float(np.sum(h**2))), rtol=1e-12)


@pytest.mark.parametrize(
    ("num", "den", "match"),
    [
        ([1.0], [1.0, -1.0], "root at |z| = 1 >= 1"),
        ([1.0], [1.0, -1.2], "unstable"),
        ([1.0], [0.0, 1.0], "den\\[0\\]"),
        ([np.nan], [1.0], "finite"),
        ([], [1.0], "non-empty"),
    ],
)
def test_h2_norm_bad_maps_are_named(num, den, match):
    with pytest.raises(ValueError, match=match):
        h2_norm(num, den)


def test_youla_h2_refuses_other_maps(problem):
    nom = nominal_controller(problem, SPEC, Loop(problem, "conventional", CONVENTIONAL))
    with pytest.raises(ValueError, match="youla_h2: map 'sensitivity' is not allowed: one of torque_noise, noise"):
        youla_h2(problem, nom, 4, "sensitivity")


@pytest.mark.parametrize("value", [-5e-3, 0.0, math.inf, math.nan, "5mNm"])
def test_bad_chatter_budget_is_named(problem, value):
    nom = nominal_controller(problem, SPEC, Loop(problem, "conventional", CONVENTIONAL))
    with pytest.raises((ValueError, TypeError), match="chatter_bound"):
        bound_sweep(problem, SPEC, (4,), nominal=nom, chatter_bound=value)


@pytest.fixture(scope="module")
def chatter_sweep(problem, default_report):
    """Bounds at N = 8 and 16 under the first-order optimum's own chatter as the budget."""
    fo = default_report.get("first-order")
    budget = chatter_rms(fo.loop())
    nominal = default_report.get("conventional")  # the default nominal, already certified
    return fo, budget, bound_sweep(problem, SPEC, (8, 16), nominal=nominal, chatter_bound=budget)


def test_chatter_bound_is_certified_and_the_cone_binds(chatter_sweep):
    _, budget, sweep = chatter_sweep
    for b in sweep:
        assert b.status == Status.OPTIMAL, b.message
        assert b.meets_spec and b.chatter_bound == budget
        # the budget binds: without it the bound is ~18 dB lower at N = 8 (tests/test_bound.py)
        assert_allclose(b.chatter_rms, budget, rtol=CONE_RTOL)
        assert b.chatter_rms <= budget
        independent = noise_rms(b.problem) * _python_control_h2(b.loop(), 1)
        assert_allclose(independent, b.chatter_rms, rtol=H2_RTOL)
        d = b.to_dict()
        assert d["chatter_bound_nm"] == budget and d["chatter_rms_nm"] == b.chatter_rms


def test_chatter_bound_lies_below_every_design_within_the_budget_and_falls_with_n(chatter_sweep, default_report):
    fo, budget, (b8, b16) = chatter_sweep
    assert b16.bound_db <= b8.bound_db + TOL_DB  # FIR(8) is a subset of FIR(16)
    # the first-order optimum meets the same constraints (spec and its own chatter), so no limit is above it
    for b in (b8, b16):
        assert b.bound_db <= fo.evaluation.disturbance_db + TOL_DB
        assert b.gap_db(fo) == pytest.approx(fo.evaluation.disturbance_db - b.bound_db)
    within = [d for d in default_report.designs if d.meets_spec and chatter_rms(d.loop()) <= budget]
    assert {d.family for d in within} >= {"first-order", "conventional"}  # conventional optimum: 21.62 mNm
    for d in within:
        assert b16.gap_db(d) >= -TOL_DB, d.name
    # at N = 8 the FIR class does not contain the second-order optimum, which beats it under the same budget:
    # a short Q's figure is a controller of that order, not a limit (hence bound against N)
    second = default_report.get("second-order")
    assert second in within and b8.gap_db(second) < -TOL_DB
    # a design over the budget has no gap to a bound under it: it does not meet the same constraints
    tighter = dataclasses.replace(b8, chatter_bound=0.99 * budget)
    assert tighter.gap_db(fo) is None


def test_convergence_says_what_the_sweep_shows(chatter_sweep):
    _, _, (b8, b16) = chatter_sweep
    c = convergence([b16, b8])
    assert not c.converged and (c.n_from, c.n_to) == (8, 16)
    assert c.change_db == pytest.approx(b16.bound_db - b8.bound_db)
    assert c.change_db < -CONVERGED_DB  # under the chatter budget alone the bound still falls with N
    assert "NOT converged" in c.text and f"order {b16.order}" in c.text
    settled = dataclasses.replace(b16, bound_db=b8.bound_db - 0.5 * CONVERGED_DB)
    c = convergence([b8, settled])
    assert c.converged and "has converged" in c.text
    assert not convergence([b8]).converged and "not shown" in convergence([b8]).text
    # two very short Q that agree show nothing of longer ones (seen: N=1 and N=2 agree, N=16 is 7.5 dB lower)
    short = [dataclasses.replace(b8, n=1), dataclasses.replace(settled, n=2)]
    c = convergence(short)
    assert not c.converged and "not shown" in c.text and (c.n_from, c.n_to) == (1, 2)
    assert not convergence([b8, dataclasses.replace(settled, status=Status.SOLVER_FAILURE)]).converged
    with pytest.raises(ValueError, match="tol_db"):
        convergence([b8, b16], tol_db=0.0)



def test_a_true_peak_over_a_limit_refines_the_grid_there(chatter_sweep):
    """Certification finds true maxima between dense points; the bound's refinement adds those frequencies."""
    from dobopt.bound import _violated_peaks

    _, _, (b8, _) = chatter_sweep
    ev = b8.evaluation
    assert _violated_peaks(ev) == {}  # certified: nothing to add
    broken = dataclasses.replace(ev, violated=(("noise", "noise over"), ("ms", "Ms over")))
    extra = _violated_peaks(broken)
    assert extra["noise"].tolist() == [ev.noise_at] and extra["sensitivity"].tolist() == [ev.ms_at]
