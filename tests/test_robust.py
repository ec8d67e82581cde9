"""Robust designs: every plant of the set meets the spec; the J/Jn interval's ends are real edges."""

import contextlib
import dataclasses
import io
import json
import tomllib
from pathlib import Path

import control
import numpy as np
import pytest

from dobopt import Loop, Problem, Spec, optimise
from dobopt.certify import evaluate
from dobopt.cli import main
from dobopt.plants import Plant, TwoInertiaPlant
from dobopt.problems import load_problem, parse_problem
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


# -- every plant model: the worst case is the certification's at each member ---------------

TWO_INERTIA = Path(__file__).resolve().parents[1] / "problems" / "two-inertia.toml"
RTOL = 1e-9  # the reported worst case against the per-plant certifications (same computation, JSON round trip)


def _certified_members(problem, robust, family, params, spec):
    """dobopt's certification of the design on the problem's own plant and on each member, separately."""
    problems = [problem, *(dataclasses.replace(problem, plant=p) for p in robust.members(problem))]
    return [evaluate(Loop(p, family, params), spec) for p in problems], problems


def _assert_worst_case(reported: dict, evaluations, spec):
    for ev in evaluations:
        assert ev.stable and ev.meets_spec, ev.violations
    for key in ("disturbance_db", "noise_db", "ms_db"):
        np.testing.assert_allclose(reported[key], max(getattr(ev, key) for ev in evaluations), rtol=RTOL)
    assert max(ev.ms_db for ev in evaluations) <= spec.ms_db + TOL_DB


def test_inertia_worst_case_is_the_certification_at_each_member(robust_design):
    d = robust_design
    evs, _ = _certified_members(Problem(), RobustSet(), d.family, d.params, SPEC.resolve(Problem().implementation))
    assert len(evs) == 10
    _assert_worst_case(dataclasses.asdict(d.evaluation), evs, SPEC)


def _pc_two_inertia(problem, k):
    """Independent: python-control's ZOH plant u -> theta_m from the two-inertia equations, closed with K."""
    p = problem.plant
    jm, jl, ks, c = p.j_motor, p.j_load, p.stiffness, p.damping
    a = [
        [0, 1, 0, 0],
        [-ks / jm, -(c + p.b_motor) / jm, ks / jm, c / jm],
        [0, 0, 0, 1],
        [ks / jl, c / jl, -ks / jl, -(c + p.b_load) / jl],
    ]
    plant = control.ss(a, [[0], [p.kt / problem.nominal.ktn / jm], [0], [0]], [[1, 0, 0, 0]], [[0]])
    ts = problem.implementation.ts
    pu = control.c2d(plant, ts, "zoh")
    radius = np.max(np.abs(control.feedback(pu * k, 1).poles()))
    w = np.geomspace(10.0, np.pi / ts, 4000)  # |S| is far below Ms under 10 rad/s
    ell = pu(np.exp(1j * w * ts)) * k(np.exp(1j * w * ts))
    return radius, float(np.max(20 * np.log10(np.abs(1 / (1 + ell)))))


@pytest.fixture(scope="module")
def two_inertia_run(tmp_path_factory):
    """``dobopt design --robustness`` on the resonant axis with a [robust.ratio] set: printed text, JSON, file."""
    d = tmp_path_factory.mktemp("robust-two-inertia")
    f = d / "robust.toml"
    f.write_text(
        TWO_INERTIA.read_text(encoding="utf-8")
        + "\n[robust]\nsamples = 2\n\n[robust.ratio]\nj_load = [0.7, 1.4]\nstiffness = [0.8, 1.25]\n",
        encoding="utf-8",
    )
    out, text = d / "r.json", io.StringIO()
    args = ["design", str(f), "--noise-bound", "-20dB", "--family", "first-order", "--no-baselines"]
    with contextlib.redirect_stdout(text):
        code = main([*args, "--no-simulation", "--robustness", "--json", str(out)])
    return code, text.getvalue(), json.loads(out.read_text(encoding="utf-8")), load_problem(f)


def test_two_inertia_robust_set_varies_the_plants_own_parameters(two_inertia_run):
    *_, pf = two_inertia_run
    plant = pf.problem.plant
    members = pf.robust.members(pf.problem)
    np.testing.assert_allclose(
        sorted((p.j_load, p.stiffness) for p in members),
        sorted((plant.j_load * a, plant.stiffness * b) for a in (0.7, 1.4) for b in (0.8, 1.25)),
        rtol=1e-12,
    )
    for p in members:  # everything else is the file's plant
        assert dataclasses.replace(p, j_load=plant.j_load, stiffness=plant.stiffness) == plant


def test_two_inertia_worst_case_is_the_certification_at_each_member(two_inertia_run):
    code, text, data, pf = two_inertia_run
    assert code == 0
    (row,) = [d for d in data["designs"] if d["kind"] != "reference"]  # and the PD loop alone
    assert row["meets_spec"]
    spec = pf.spec(noise_bound="-20dB").resolve(pf.problem.implementation)
    evs, problems = _certified_members(pf.problem, pf.robust, "first-order", row["params"], spec)
    _assert_worst_case(row, evs, spec)
    k = Loop(pf.problem, "first-order", row["params"]).controller()
    for problem, ev in zip(problems, evs, strict=True):
        radius, ms_db = _pc_two_inertia(problem, k)
        assert radius < 1.0
        assert ms_db <= ev.ms_db + TOL_DB and ms_db >= ev.ms_db - 0.05  # a grid sees no higher peak, nearly as high


def test_two_inertia_robustness_interval_is_printed_and_its_ends_are_real_edges(two_inertia_run):
    _, text, data, pf = two_inertia_run
    assert "robust: every figure is the worst over the nominal plant and 4 more (j_load x[0.7, 1.4], " in text
    lo, hi = data["robust_j_ratio_interval"]
    assert f"stable with |S| <= 2 for J/Jn in [{lo:.4g}, {hi:.4g}] (J = j_motor + j_load, j_load varied)" in text
    problem, params = pf.problem, data["designs"][0]["params"]
    k = Loop(problem, "first-order", params).controller()
    spec = pf.spec().resolve(problem.implementation)
    jm, jn = problem.plant.j_motor, problem.nominal.jn

    def ok(ratio):
        p = dataclasses.replace(problem, plant=dataclasses.replace(problem.plant, j_load=ratio * jn - jm))
        radius, ms_db = _pc_two_inertia(p, k)
        return radius < 1.0 and ms_db <= spec.ms_db + 1e-4

    assert jm / jn < lo < 1.0 < hi
    for edge, inward in ((lo, 1 + 1e-3), (hi, 1 - 1e-3)):
        assert ok(edge * inward)
        assert not ok(edge / inward**2)


def test_lti_plant_needs_explicit_plants_and_certifies_each():
    lti = dataclasses.replace(Problem(), plant=control.tf([1.0], [2.72e-5, 0, 0]))
    with pytest.raises(ValueError, match="give the plants explicitly"):
        RobustSet().members(lti)
    with pytest.raises(ValueError, match="give the plants explicitly"):
        RobustSet(ratio={"j": (0.5, 2.0)}).members(lti)
    with pytest.raises(ValueError, match="inertia or two-inertia"):
        j_ratio_interval(Loop(lti, "first-order", {"g_v": 500.0, "g_dis": 1000.0}), SPEC)


def test_lti_robust_design_worst_case_is_the_certification_at_each_member():
    ratios = (1.0, 1.5, 0.7)  # the problem's own plant, then the explicit ones
    lti, *plants = (control.tf([1.0], [r * 2.72e-5, 0, 0]) for r in ratios)
    problem = dataclasses.replace(Problem(), plant=lti)
    robust = RobustSet(plants=plants)
    d = optimise(problem, "first-order", SPEC, robust=robust)
    assert d.status == "optimal"
    spec = SPEC.resolve(problem.implementation)
    evs, _ = _certified_members(problem, robust, d.family, d.params, spec)
    _assert_worst_case(dataclasses.asdict(d.evaluation), evs, SPEC)
    # independent of the LTI path: the same plants as inertia plants give the same figures
    for r, ev in zip(ratios, evs, strict=True):
        rigid = dataclasses.replace(Problem(), plant=dataclasses.replace(Problem().plant, j=r * 2.72e-5))
        other = evaluate(Loop(rigid, d.family, d.params), spec)
        for key in ("disturbance_db", "noise_db", "ms_db"):
            np.testing.assert_allclose(getattr(ev, key), getattr(other, key), atol=1e-6)


def test_robust_toml_forms():
    base = parse_problem(tomllib.loads(TWO_INERTIA.read_text(encoding="utf-8")))
    text = TWO_INERTIA.read_text(encoding="utf-8")

    def parse(extra):
        return parse_problem(tomllib.loads(text + "\n" + extra))

    # J/Jn of a two-inertia plant moves its load inertia; Kt/Ktn its torque constant
    pf = parse("[robust]\nj_ratio = [0.8, 1.25]\nkt_ratio = [1.0, 1.0]\nsamples = 2\n")
    jn, jm = pf.problem.nominal.jn, pf.problem.plant.j_motor
    assert sorted(p.j_load for p in pf.robust.members(pf.problem)) == pytest.approx([0.8 * jn - jm, 1.25 * jn - jm])
    # the default set of a two-inertia plant: j_load x[0.5, 2] and Kt/Ktn [0.9, 1.1], 3 x 3
    pf = parse("[robust]\n")
    members = pf.robust.members(pf.problem)
    assert len(members) == 9 and {round(p.j_load / base.problem.plant.j_load, 12) for p in members} == {0.5, 1.0, 2.0}
    # explicit plants, each a [plant] table
    pf = parse(
        '[[robust.plant]]\nmodel = "two-inertia"\nj_motor = 1.36e-5\nj_load = 2e-5\nstiffness = 25.0\n'
        '[[robust.plant]]\nmodel = "inertia"\nj = 3e-5\n'
    )
    assert pf.robust.members(pf.problem) == (
        TwoInertiaPlant(j_motor=1.36e-5, j_load=2e-5, stiffness=25.0),
        Plant(j=3e-5),
    )
    for extra, match in (
        ("[robust]\nj_ratio = [0.5, 2.0]\n", r"J/Jn must exceed j_motor/Jn = 0.5"),
        (
            "[robust.ratio]\nj = [0.5, 2.0]\n",
            r"robust.ratio.j: a two-inertia plant has no parameter 'j'; allowed: j_motor",
        ),
        ("[robust.ratio]\nb_motor = [0.5, 2.0]\n", r"robust.ratio.b_motor: plant.b_motor is 0"),
        ("[robust]\nj_ratio = [0.8, 1.2]\n[robust.ratio]\nj_load = [0.5, 2.0]\n", r"both vary plant.j_load"),
        ("[robust]\nsamples = 20\n[robust.ratio]\nj_load = [0.5, 2.0]\nstiffness = [0.5, 2.0]\n", r"400 plants"),
        ("[robust]\nj_ratios = [0.5, 2.0]\n", r"unknown key robust.j_ratios; \[robust\] takes .*\[robust.ratio\]"),
        ("[robust]\nratio = [0.5, 2.0]\n", r"robust.ratio must be a table"),
        ('[robust]\nkt_ratio = [1.0, 1.1]\n[[robust.plant]]\nj = 3e-5\n', r"either explicit plants or"),
        ('[[robust.plant]]\nmodel = "belt"\n', r"robust.plant\[0\]: plant.model = 'belt' is unknown"),
        ('[[robust.plant]]\nmodel = "inertia"\nj = 3e-5\n[[robust.plant]]\n', r"robust.plant\[1\] gives no parameters"),
        ('[[robust.plant]]\nmodel = "two-inertia"\n', r"robust.plant\[0\] gives no parameters"),
    ):
        with pytest.raises(ValueError, match=match):
            parse(extra).robust.members(base.problem)
    with pytest.raises(ValueError, match="robust.ratio.j upper"):
        RobustSet(ratio={"j": (2.0, 0.5)})
    with pytest.raises(TypeError, match="robust.ratio"):
        RobustSet(ratio=5)
