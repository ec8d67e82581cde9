"""The global search on problems that are not the paper's, against an independent brute force.

A seeded corpus of 50 random axes (``dobopt.corpus``: rigid and two-inertia,
delay 0-2, current lag, J/Jn 0.5-2, Tustin and backward Euler, Ts 50 us-1 ms,
noise bounds -30..-5 dB). On each, ``dobopt.design`` is checked against
``dobopt.reference.brute_force`` (a fine grid screened on the certification's
dense grid, polished by zooming, certified; it shares only the loop model with
the search) and against invariants that must hold: nested families, no
solver-failure or infeasible verdict where a certified design exists, and the
trade-off sweep monotone and equal to ``design`` at equal bounds.

The two-parameter families are checked on every problem, the
three-parameter families on every fifth (the brute force over three
parameters is the slow part). Resonant, delayed axes
(``dobopt.corpus.resonant_problems``, like a belt drive) are checked on two
problems and a belt axis; ``benchmarks/resonant.py`` runs more. A superset of
starts and known designs must never give a worse result.
"""

import dataclasses
import math
import warnings

import control
import numpy as np
import pytest

from dobopt import Loop, Problem, Spec, design, evaluate, get_family
from dobopt.corpus import random_problems, resonant_problems
from dobopt.reference import brute_force
from dobopt.solve import Search, SolverSettings, Status
from dobopt.tradeoff import tradeoff

CORPUS = random_problems(50, seed=2026)
AGREE_DB = 0.01  # an optimum may lie this far above the brute force's best certified point
SAME_DB = 1e-9  # shared results are the same design
TWO, THREE = ("first-order", "conventional"), ("second-order", "velocity-based")
BRUTE = {2: {"points": 32, "frequencies": 600}, 3: {"points": 12, "frequencies": 600}}  # zooming does the rest
SWEEP = range(0, 50, 10)  # problems whose trade-off sweep is checked
RESONANT = resonant_problems(8, seed=7)  # two-inertia, delay 1-2, lag, resonance within a decade of the noise band
REGRESSIONS = (6, 32)  # 3-parameter families checked here too: the 2nd-order basin was missed (scan, slices)


def _families(index: int) -> tuple[str, ...]:
    return TWO + (THREE if index % 5 == 0 or index in REGRESSIONS else ())


def _value(d) -> float:
    return d.evaluation.disturbance_db if d.meets_spec else math.inf


def test_the_corpus_is_varied():
    labels = " ".join(c.label for c in CORPUS)
    for word in ("two-inertia", "inertia,", "tustin", "backward", "delay 0", "delay 1", "delay 2", "lag 0 us"):
        assert word in labels
    ratios = [c.problem.plant.j / c.problem.nominal.jn for c in CORPUS]
    ts = [c.problem.implementation.ts for c in CORPUS]
    assert min(ratios) < 0.7 and max(ratios) > 1.5 and min(ts) < 1e-4 and max(ts) > 5e-4


@pytest.mark.parametrize("index", range(len(CORPUS)))
def test_search_on_a_random_problem(index):
    """Against the brute force, and the nested families' invariants."""
    cp = CORPUS[index]
    report = design(cp.problem, cp.spec, _families(index), include_baselines=False)
    for d in report.designs:
        ref = brute_force(cp.problem, d.family, cp.spec, **BRUTE[len(get_family(d.family).params)])
        if ref.evaluation is not None:
            # a certified design exists: the verdict cannot be infeasible or a solver failure
            assert d.status in (Status.OPTIMAL, Status.FEASIBLE), (cp.label, d.family, d.status, d.message)
            assert d.meets_spec
            if d.status == Status.OPTIMAL:
                assert _value(d) <= ref.disturbance_db + AGREE_DB, (cp.label, d.family, _value(d), ref.params)
        if d.meets_spec:  # an independent re-certification of what is reported
            ev = evaluate(Loop(cp.problem, d.family, d.params), cp.spec)
            assert ev.meets_spec and abs(ev.disturbance_db - d.evaluation.disturbance_db) <= SAME_DB

    fo, conv = report.get("first-order"), report.get("conventional")
    if conv.meets_spec:
        assert fo.meets_spec and _value(fo) <= _value(conv) + SAME_DB
        assert conv.params["g_dis"] <= conv.params["g_v"]
    if fo.meets_spec and fo.params["g_dis"] <= fo.params["g_v"]:
        assert conv.meets_spec and conv.params == fo.params
        assert "coincide" in report.first_order_verdict()
    elif fo.meets_spec and conv.meets_spec:
        assert "better than the best conventional design" in report.first_order_verdict()


@pytest.mark.parametrize("index", SWEEP)
def test_the_sweep_is_monotone_and_agrees_with_design(index):
    cp = CORPUS[index]
    b = cp.spec.noise_bound_db
    bounds = [b - 6.0, b - 3.0, b]
    sweep = tradeoff(cp.problem, cp.spec, bounds, TWO)
    report = design(cp.problem, cp.spec, TWO, include_baselines=False)
    for c in sweep.curves:
        for i in range(len(bounds) - 1):  # a looser bound is never worse, nor infeasible where a tighter is not
            if c.feasible[i]:
                assert c.feasible[i + 1] and c.disturbance_db[i + 1] <= c.disturbance_db[i] + SAME_DB, (cp.label, c)
        d = report.get(c.family)
        if d.meets_spec:
            assert c.feasible[-1]
            assert abs(c.disturbance_db[-1] - d.evaluation.disturbance_db) <= AGREE_DB, (cp.label, c.family)
        else:
            assert not c.feasible[-1]
        for i, bound in enumerate(bounds):  # every point certified against its own bound
            if c.feasible[i]:
                spec = dataclasses.replace(cp.spec, noise_bound_db=bound)
                assert evaluate(Loop(cp.problem, c.family, c.params[i]), spec).meets_spec
    fo, conv = sweep.curve("first-order"), sweep.curve("conventional")
    both = fo.feasible & conv.feasible
    assert np.all(fo.disturbance_db[both] <= conv.disturbance_db[both] + SAME_DB)
    assert np.all(fo.feasible[conv.feasible])


@pytest.mark.parametrize("index, family", [(6, "second-order"), (1, "first-order")])
def test_search_on_a_resonant_delayed_axis(index, family):
    """Against the brute force on axes like the belt drive (``benchmarks/resonant.py`` runs the whole set).

    R6, 2nd order, once stopped at -29.67 dB where the brute force certifies -30.04 dB: the basin's
    feasible part is thinner than a scan cell, and only its nearly feasible scan points lead there.
    """
    cp = RESONANT[index]
    d = design(cp.problem, cp.spec, [family], include_baselines=False, reference=False).best
    n = len(get_family(family).params)
    ref = brute_force(cp.problem, family, cp.spec, points=16 if n == 3 else 32, frequencies=600)
    assert ref.evaluation is not None and d.status == Status.OPTIMAL, (cp.label, d.status, d.message)
    assert _value(d) <= ref.disturbance_db + AGREE_DB, (cp.label, family, _value(d), ref.params)
    ev = evaluate(Loop(cp.problem, family, d.params), cp.spec)
    assert ev.meets_spec and abs(ev.disturbance_db - d.evaluation.disturbance_db) <= SAME_DB


def _belt_axis():
    """A delayed belt axis (two-inertia, resonance at 816 rad/s, one sample of delay) and its spec."""
    from dobopt import Problem, Spec, TwoInertiaPlant
    from dobopt.model import Implementation, Nominal, Outer

    problem = Problem(
        plant=TwoInertiaPlant(4.0e-5, 1.2e-4, 20.0, 2e-4, 0.0, 0.0, 0.8),
        nominal=Nominal(1.6e-4, 0.8),
        controller=Outer(900.0, 60.0),
        implementation=Implementation(ts=1e-4, method="tustin", delay=1, counts_per_rev=131072),
    )
    return problem, Spec(noise_bound_db=-20.0, disturbance_band=(1.0, 50.0), noise_band=(5000.0, None), ms=2.0)


@pytest.mark.parametrize("index", (10,))
def test_more_starts_or_known_designs_never_make_the_result_worse(index):
    """The same problem with a superset of starts and known designs: never a worse optimum nor a worse status.

    Corpus #10 is where going from 4 to 8 slices of g_v once turned the 2nd-order optimum (-3.754 dB)
    into a false infeasible, because every start shared one NLP grid seeded with all starts' worst
    frequencies.
    """
    cp = CORPUS[index]
    fewer = Search(cp.problem, "second-order", cp.spec)  # the default: 4 slices
    more = Search(cp.problem, "second-order", cp.spec, settings=SolverSettings(slices=8))
    spec = fewer.spec

    def scan_starts(search):  # of the design objective and of the least-noisy search (#10 has only the latter)
        s, scan = search.settings, search.scan
        return {
            (objective, i)
            for objective in ("disturbance", "noise")
            for i in scan.basins(spec, objective, s.basins) + scan.slices(spec, objective, s.slices)
        }

    assert scan_starts(fewer) < scan_starts(more)  # a strict superset of scan starts
    feasible = np.flatnonzero(more.scan.violation(spec, "noise") <= 0)
    points = [more.scan.params(int(i)) for i in np.random.default_rng(index).choice(feasible, 3, replace=False)]
    a = fewer.solve()
    assert a.status in (Status.OPTIMAL, Status.FEASIBLE), (cp.label, a.status, a.message)
    for b in (more.solve(), more.solve(known=[("a scan point within the limits", points[0])], starts=points[1:])):
        assert b.status == Status.OPTIMAL or b.status == a.status, (cp.label, a.status, b.status, b.message)
        assert b.evaluation.disturbance_db <= a.evaluation.disturbance_db + AGREE_DB, (cp.label, a.params, b.params)


def test_second_order_on_a_delayed_belt_axis_is_not_beaten_by_a_known_design():
    """A resonant axis with one sample of delay where the 2nd-order search once stopped 2.46 dB short.

    It returned ``optimal`` at -10.71 dB (a local optimum limited by the |S|
    peak at 1576 rad/s) while its own trade-off sweep certified g_v=15708,
    k1=90182, k2=184.8 at -13.17 dB under the same spec (limited by the |S|
    peak at 256 rad/s). An optimum must not be beaten by a design the
    certification accepts.
    """
    problem, spec = _belt_axis()
    known = evaluate(Loop(problem, "second-order", {"g_v": 15707.96, "k1": 90182.14, "k2": 184.824}), spec)
    assert known.meets_spec and known.disturbance_db == pytest.approx(-13.166, abs=0.01)
    best = design(problem, spec, ["second-order"], include_baselines=False, reference=False).best
    assert best.status == Status.OPTIMAL
    assert best.evaluation.disturbance_db <= known.disturbance_db + AGREE_DB


REFINED_DB = 1e-6  # two refinements from one point end at one design, within the certification's tolerance


@pytest.mark.parametrize("family", ["second-order", "velocity-based"])
def test_a_point_refined_once_is_the_point_refined_for_every_start(family):
    """``same_point``: starts that end where an earlier one's certified refinement began are not refined again.

    On the default problem at -20 dB four 2nd-order starts end at one point whose |S| peak the grid misses.
    Against the search that refines every start (``same_point`` below any distance): the same status and
    optimum, in fewer refinement rounds (2nd order) and no more.
    """
    problem, spec = Problem(), Spec(noise_bound_db=-20.0)
    once = Search(problem, family, spec).solve()
    every = Search(problem, family, spec, settings=SolverSettings(same_point=1e-300)).solve()
    assert once.status == every.status == Status.OPTIMAL
    np.testing.assert_allclose(once.evaluation.disturbance_db, every.evaluation.disturbance_db, atol=REFINED_DB)
    assert once.stats.rounds <= every.stats.rounds
    if family == "second-order":
        assert once.stats.rounds < every.stats.rounds


def test_same_point_must_be_positive():
    with pytest.raises(ValueError, match=r"settings\.same_point = 0 is out of range"):
        SolverSettings(same_point=0)


def _exact_grid_best(problem, family, spec, axes) -> float:
    """The best certified disturbance figure over a grid of designs, each evaluated exactly (margins included)."""
    best = math.inf
    for point in np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1):
        ev = evaluate(Loop(problem, family, dict(zip(("g_v", "g_dis"), point, strict=True))), spec)
        if ev.meets_spec:
            best = min(best, ev.disturbance_db)
    return best


@pytest.mark.parametrize("case", ["default", 1, 3, 6, 12, 14])  # corpus problems whose first-order meets the margins
def test_margin_limits_are_optimised_as_they_are(case):
    """With a phase and a gain margin the NLP holds them at fixed crossovers, which move with the design: the
    default problem's first-order search stopped 2.3 dB short (g_v 1330, g_dis 599, its phase margin 55 deg) and
    called it optimal. The optimum is where the noise bound meets the 45 deg margin: no certified point of an exact
    grid beats it, over the whole box and around it."""
    if case == "default":
        problem, spec = Problem(), Spec(noise_bound_db=-20.0)
    else:
        problem, spec = CORPUS[case].problem, CORPUS[case].spec
    spec = dataclasses.replace(spec, gain_margin_db=6.0, phase_margin_deg=45.0)
    search = Search(problem, "first-order", spec)
    sol, box = search.solve(), search.box
    assert sol.status == Status.OPTIMAL and sol.stats.source == "margin polish", (sol.status, sol.message)
    whole = [np.geomspace(*box[p], 24) for p in ("g_v", "g_dis")]
    near = [np.geomspace(sol.params[p] / 1.5, sol.params[p] * 1.5, 24) for p in ("g_v", "g_dis")]
    assert sol.evaluation.disturbance_db <= _exact_grid_best(problem, "first-order", spec, whole) + 0.01
    assert sol.evaluation.disturbance_db <= _exact_grid_best(problem, "first-order", spec, near) + 0.01
    if case == "default":
        assert sol.evaluation.disturbance_db < -4.6  # what the brute force reaches; the search gave -2.44
        # the margins by python-control, on the design's loop gain: the phase margin is the active limit there
        loop = Loop(problem, "first-order", sol.params)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # its note that it falls back to a frequency-response method
            gms, pms, *_ = control.stability_margins(loop.loop_gain(), returnall=True)
        assert min(abs(np.atleast_1d(pms))) == pytest.approx(45.0, abs=0.05)
        assert 20 * np.log10(max(g for g in np.atleast_1d(gms) if g > 1)) >= 6.0
