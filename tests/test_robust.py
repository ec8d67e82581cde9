"""Robust designs: every plant of the set meets the spec; the J/Jn interval's ends are real edges."""

import dataclasses

import control
import numpy as np
import pytest

from dobopt import Loop, Problem, Spec, optimise
from dobopt.problems import parse_problem
from dobopt.robust import RobustSet, j_ratio_interval

SPEC = Spec(noise_bound_db=-20.0)
TOL_DB = 1e-6


@pytest.fixture(scope="module")
def robust_design():
    return optimise(Problem(), "first-order", SPEC, robust=RobustSet())


def _pc_check(problem, design):
    """Independent: python-control closed loop of this plant, poles and dense |S|, |T|."""
    ts = problem.implementation.ts
    k = design.controller()
    pu = control.c2d(control.tf([problem.plant.kt / problem.nominal.ktn], [problem.plant.j, problem.plant.b, 0]), ts)
    ell_poles = control.feedback(pu * k, 1).poles()
    w = np.geomspace(0.1, np.pi / ts, 6000)
    z = np.exp(1j * w * ts)
    ell = pu(z) * k(z)
    s_db = 20 * np.log10(np.abs(1 / (1 + ell)))
    t_db = 20 * np.log10(np.abs(ell / (1 + ell)))
    return np.max(np.abs(ell_poles)), s_db.max(), t_db[w >= 3000].max()


def test_robust_design_meets_the_spec_at_every_plant(robust_design):
    d = robust_design
    assert d.status == "optimal" and d.meets_spec
    members = RobustSet().members(Problem())
    assert len(members) == 9  # 3x3 grid; its Kt centre is the geometric mean 0.995, not the nominal
    for plant in (Problem().plant, *members):
        problem = dataclasses.replace(Problem(), plant=plant)
        radius, ms_db, noise_db = _pc_check(problem, d)
        assert radius < 1.0
        assert ms_db <= SPEC.ms_db + TOL_DB
        assert noise_db <= SPEC.noise_bound_db + TOL_DB


def test_robust_design_is_more_conservative_than_the_nominal(robust_design):
    nominal = optimise(Problem(), "first-order", SPEC)
    assert robust_design.evaluation.disturbance_db > nominal.evaluation.disturbance_db
    # the nominal optimum violates the spec somewhere in the set
    j_half = dataclasses.replace(Problem(), plant=dataclasses.replace(Problem().plant, j=0.5 * 2.72e-5))
    assert _pc_check(j_half, nominal)[1] > SPEC.ms_db


def test_interval_ends_are_where_the_property_is_lost(robust_design):
    loop = robust_design.loop()
    lo, hi = j_ratio_interval(loop, SPEC)
    assert lo <= 0.5 and hi >= 2.0
    problem = Problem()

    def ok(ratio):
        p = dataclasses.replace(problem, plant=dataclasses.replace(problem.plant, j=2.72e-5 * ratio))
        radius, ms_db, _ = _pc_check(p, robust_design)
        return radius < 1.0 and ms_db <= SPEC.ms_db + TOL_DB

    for edge, inward in ((lo, 1 + 1e-4), (hi, 1 - 1e-4)):
        assert ok(edge * inward)
        assert not ok(edge / inward**2)
    # the edge is lost through the margin or through stability, and it is a real edge
    assert lo > 0.01 and hi < 100


def test_robust_set_from_a_problem_file():
    pf = parse_problem({"robust": {"j_ratio": [0.8, 1.25], "kt_ratio": [1.0, 1.0], "samples": 2}})
    assert pf.robust == RobustSet(j_ratio=(0.8, 1.25), kt_ratio=(1.0, 1.0), samples=2)
    assert len(pf.robust.members(pf.problem)) == 2
    with pytest.raises(ValueError, match="robust.j_ratios"):
        parse_problem({"robust": {"j_ratios": [0.5, 2]}})
    with pytest.raises(ValueError, match="robust.j_ratio upper"):
        RobustSet(j_ratio=(2.0, 0.5))
    with pytest.raises(ValueError, match="robust.samples"):
        RobustSet(samples=0)


def test_explicit_plants_as_python_control_systems():
    plants = (control.tf([1.0], [1.5 * 2.72e-5, 0, 0]), control.tf([1.0], [0.7 * 2.72e-5, 0, 0]))
    d = optimise(Problem(), "first-order", SPEC, robust=RobustSet(plants=plants))
    assert d.status == "optimal"
    for plant in plants:
        ev = Loop(dataclasses.replace(Problem(), plant=plant), "first-order", d.params)
        assert ev.is_stable()
