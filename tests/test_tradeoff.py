"""The trade-off sweep: monotone, never worse than the contained family, every point certified."""

import dataclasses
import json
import math

import numpy as np
import pytest

import dobopt.tradeoff as tradeoff_module
from dobopt import Loop, Problem, Spec, evaluate, optimise
from dobopt.observers import contained_families
from dobopt.solve import Status
from dobopt.tradeoff import parse_noise_bounds, tradeoff

BOUNDS = "-40dB:0dB:10dB"
FAMILIES = ("first-order", "conventional")
AGREE_DB = 0.01  # a warm-started optimum agrees with a cold multi-start one to this
ATOL_DB = 1e-9  # a stored certified figure against its re-evaluation


@pytest.fixture(scope="module")
def sweep():
    return tradeoff(Problem(), Spec(), BOUNDS, FAMILIES)


def test_bounds_are_parsed_as_users_write_them():
    b = parse_noise_bounds("-40dB:0dB:2dB")
    assert len(b) == 21 and b[0] == -40.0 and b[-1] == 0.0
    np.testing.assert_allclose(np.diff(b), 2.0, rtol=0, atol=1e-12)
    assert list(parse_noise_bounds("-20dB, -30dB,-20")) == [-30.0, -20.0]
    assert list(parse_noise_bounds([-10, -30.5])) == [-30.5, -10.0]
    assert list(parse_noise_bounds("-30dB:-29dB:0.3dB")) == [-30.0, -29.7, -29.4, -29.1]
    for bad in ("-40dB:0dB:0dB", "0dB:-40dB:2dB", "-40Hz:0dB:2dB", "", "loud", "-40dB:0dB:1e-6dB"):
        with pytest.raises(ValueError, match="noise_bounds"):
            parse_noise_bounds(bad)


def test_conventional_is_contained_in_first_order():
    from dobopt import get_family

    assert contained_families(get_family("first-order"), ["conventional", "second-order"]) == ("conventional",)
    assert contained_families(get_family("conventional"), ["first-order"]) == ()


def test_a_looser_bound_never_gives_a_worse_optimum(sweep):
    for c in sweep.curves:
        assert list(c.bounds_db) == [-40.0, -30.0, -20.0, -10.0, 0.0]
        ok = c.feasible
        assert ok.all(), (c.family, c.status)  # the paper's problem is feasible over this range
        assert np.all(np.diff(c.disturbance_db) <= 0.0), (c.family, c.disturbance_db)


def test_the_proposed_family_is_never_worse_than_the_conventional_one(sweep):
    adv = sweep.advantage_db("first-order", "conventional")
    assert np.all(adv >= 0.0), adv
    # where the noise bound binds, g_dis > g_v buys suppression (the paper's claim, on the discrete loop)
    i = list(sweep.bounds_db).index(-20.0)
    assert adv[i] > 0.5
    fo = sweep.curve("first-order").params[i]
    assert fo["g_dis"] > 1.1 * fo["g_v"]


def test_every_point_is_certified_against_its_own_bound(sweep):
    problem = Problem()
    for c in sweep.curves:
        for b, p, d, n, status in zip(c.bounds_db, c.params, c.disturbance_db, c.noise_db, c.status, strict=True):
            assert status in (Status.OPTIMAL, Status.FEASIBLE)
            ev = evaluate(Loop(problem, c.family, p), Spec(noise_bound_db=float(b)))
            assert ev.meets_spec, (c.family, b, ev.violations)
            np.testing.assert_allclose([ev.disturbance_db, ev.noise_db], [d, n], rtol=0, atol=ATOL_DB)
            if c.family == "conventional":
                assert p["g_dis"] <= p["g_v"] * (1 + 1e-12)


def test_the_sweep_agrees_with_design_at_equal_bounds(sweep):
    """The same code: a point of the curve and ``optimise`` at its bound give the same optimum."""
    problem = Problem()
    for family in FAMILIES:
        c = sweep.curve(family)
        for i in (1, 3):  # -30 dB and -10 dB
            cold = optimise(problem, family, Spec(noise_bound_db=float(c.bounds_db[i])))
            assert cold.status == Status.OPTIMAL
            assert abs(c.disturbance_db[i] - cold.evaluation.disturbance_db) <= AGREE_DB, (family, c.bounds_db[i])


def test_a_solver_that_lands_worse_is_overruled_by_the_tighter_design(monkeypatch):
    """If the looser bound's solve is worse than the tighter bound's design, the latter is kept."""
    real = tradeoff_module.Search.solve

    def worse(self, spec=None, *args, **kw):
        sol = real(self, spec, *args, **kw)
        if spec.noise_bound_db <= -40 or sol.status != Status.OPTIMAL:
            return sol
        # a feasible but poor design: a low g_dis
        params = {"g_v": 300.0, "g_dis": 40.0}
        ev = evaluate(Loop(self.problem, self.family, params), spec)
        assert ev.meets_spec
        return dataclasses.replace(sol, params=params, evaluation=ev)

    monkeypatch.setattr(tradeoff_module.Search, "solve", worse)
    c = tradeoff(Problem(), Spec(), "-40dB,-30dB,-20dB", ["conventional"]).curve("conventional")
    assert c.status[0] == Status.OPTIMAL
    assert c.status[1:] == (Status.FEASIBLE, Status.FEASIBLE)
    assert c.source[1:] == ("carried from -40 dB", "carried from -30 dB")
    assert np.all(np.diff(c.disturbance_db) <= 0.0)
    assert c.params[2] == c.params[0]


def test_unreachable_bounds_are_infeasible_with_the_achievable_bound():
    c = tradeoff(Problem(), Spec(), "-90dB,-80dB,-30dB", ["conventional"]).curve("conventional")
    assert c.status[:2] == (Status.INFEASIBLE, Status.INFEASIBLE)
    assert c.status[2] == Status.OPTIMAL
    assert math.isnan(c.disturbance_db[0]) and c.params[0] == {}
    assert -80.0 < c.achievable_noise_db < -30.0
    assert c.source[1] == "below achievable"  # known unreachable: not solved again
    assert "the tightest theta/eps bound this family achieves in the search box" in c.messages[1]


def test_to_dict_is_json_and_can_leave_timing_out(sweep):
    d = sweep.to_dict()
    assert json.loads(json.dumps(d, allow_nan=False)) == d
    assert set(d["families"]) == set(FAMILIES)
    fo = d["families"]["first-order"]
    assert fo["noise_bounds_db"] == [-40.0, -30.0, -20.0, -10.0, 0.0]
    assert len(fo["disturbance_db"]) == len(fo["status"]) == len(fo["params"]) == len(fo["solve_time_s"]) == 5
    quiet = sweep.to_dict(timing=False)
    assert "solve_time_s" not in quiet and "solve_time_s" not in quiet["families"]["first-order"]
    assert "noise_bound_db" not in quiet["spec"]


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="unknown"):
        tradeoff(Problem(), Spec(), "-20dB", ["fourth-order"])
    with pytest.raises(ValueError, match="at least one family"):
        tradeoff(Problem(), Spec(), "-20dB", [])
    with pytest.raises(ValueError, match="bounds.k3: no family has a parameter 'k3'"):
        tradeoff(Problem(), Spec(bounds={"k3": (1.0, 10.0)}), "-20dB", ["first-order"])
    # a box of a family not swept (second-order's k1) applies where it can, as a problem file's [bounds] does:
    # tests/test_hardening.py::test_bounds_name_a_parameter_of_some_family_and_apply_to_the_families_that_have_it
