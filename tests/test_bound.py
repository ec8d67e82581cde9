"""Limits of performance (``dobopt.bound``) against independent constructions.

Independent sources: the nominal's maps from ``dobopt.loop.Loop`` (not the
Youla formulas); each controller K(Q) closed around the plant by
``ControllerLoop`` and by python-control's own state-space feedback of the
ZOH plant; Bode's sensitivity integral evaluated numerically on a design's
sensitivity; the families' certified optima.
"""

import dataclasses
import importlib
import json
import math

import control
import cvxpy as cp
import numpy as np
import pytest
from numpy.testing import assert_allclose

from dobopt import Implementation, Loop, Plant, Problem, Spec
from dobopt.bound import (
    NominalController,
    bode_floor_db,
    bound,
    bound_sweep,
    gap_to_bound_db,
    nominal_controller,
    youla_controller,
    youla_maps,
)
from dobopt.loop import ControllerLoop, char_poly
from dobopt.solve import Status

INFEASIBLE, OPTIMAL, SOLVER_FAILURE = Status.INFEASIBLE, Status.OPTIMAL, Status.SOLVER_FAILURE

RTOL = 1e-9  # Youla maps against ControllerLoop's response (same arithmetic, other route)
ATOL = 1e-12  # ... absolute, for maps that vanish (S at low frequency)
FUZZ_RTOL = 1e-7  # the same for any q up to 1e3: 1/(1+P*K) of large polynomials loses a few digits
CHAR_RTOL = 1e-9  # characteristic polynomial of K(Q) against the nominal's
TOL_DB = 1e-6  # float slack on a certified dB bound (as dobopt.certify)
GRID_TOL_DB = 0.01  # grid optimum against the dense-grid figure; N against 2N
INTEGRAL_ATOL = 1e-3  # Bode's sensitivity integral, numerical quadrature [rad]

BASE = Problem()
TS = BASE.implementation.ts
SPEC = Spec(noise_bound_db=-20.0)
PAPER_CONVENTIONAL = {"g_v": 1000.0, "g_dis": 600.0}
PROBLEMS = {
    "tustin": BASE,
    "delay1": dataclasses.replace(BASE, implementation=Implementation(delay=1)),
    "backward-previous": dataclasses.replace(
        BASE, implementation=Implementation(method="backward", dob_input="previous")
    ),
    "friction-mismatch": dataclasses.replace(BASE, plant=Plant(j=3.0e-5, kt=1.15, b=3.0e-3)),
}
MAPS = ("disturbance", "noise", "torque_noise", "sensitivity")


def _omega():
    return np.geomspace(0.1, BASE.implementation.nyquist, 300)


@pytest.fixture(scope="module")
def sweep(problem):
    """Bounds at N = 8 and 16 around the default nominal, computed once."""
    return bound_sweep(problem, SPEC, ns=(8, 16))


@pytest.mark.parametrize("name", PROBLEMS)
def test_zero_parameter_reproduces_the_nominal_maps(name):
    problem = PROBLEMS[name]
    loop = Loop(problem, "conventional", PAPER_CONVENTIONAL)
    nom = nominal_controller(problem, SPEC, loop)
    omega = _omega()
    ref = loop.response(omega)
    maps = youla_maps(problem, nom, omega, 6)
    for m in MAPS:
        assert_allclose(getattr(maps, m)(np.zeros(6)), getattr(ref, m), rtol=RTOL, atol=ATOL, err_msg=m)
        assert_allclose(getattr(maps, m).offset, getattr(ref, m), rtol=RTOL, atol=ATOL, err_msg=m)
    num, den = youla_controller(problem, nom, np.zeros(6))
    assert (num, den) == (list(nom.num), list(nom.den))
    k_num = loop.k_polys[0]
    assert_allclose(nom.num, k_num[: len(nom.num)], rtol=1e-15)
    assert not any(k_num[len(nom.num) :])  # only zero padding trimmed


@pytest.mark.parametrize("name", PROBLEMS)
def test_maps_are_affine_and_keep_the_nominal_poles(name):
    problem = PROBLEMS[name]
    nom = nominal_controller(problem, SPEC, Loop(problem, "first-order", {"g_v": 500.0, "g_dis": 1200.0}))
    q = np.random.default_rng(3).normal(0.0, 50.0, 10)
    omega = _omega()
    k = ControllerLoop(problem, *youla_controller(problem, nom, q))
    ref = k.response(omega)
    maps = youla_maps(problem, nom, omega, len(q))
    for m in MAPS:
        assert_allclose(getattr(maps, m)(q), getattr(ref, m), rtol=RTOL, atol=ATOL, err_msg=m)
    c0 = char_poly(problem, (list(nom.num), list(nom.den)))
    c = char_poly(problem, k.k_polys)
    scale = np.max(np.abs(c))
    assert_allclose(c[: len(c0)], c0, rtol=CHAR_RTOL, atol=CHAR_RTOL * scale)
    assert_allclose(c[len(c0) :], 0.0, atol=CHAR_RTOL * scale)  # extra poles at z = 0
    assert k.is_stable()
    assert k.den[0] == pytest.approx(1.0)  # proper, no direct feed-through added to the loop


@pytest.mark.parametrize("seed", range(12))
def test_any_fir_parameter_keeps_the_loop_stable_and_the_maps_affine(seed):
    """Random lengths, magnitudes and delays (seeded; hypothesis would write .hypothesis/ into the tree)."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.0, 1.0, int(rng.integers(1, 25))) * 10 ** rng.uniform(-3, 3)
    problem = dataclasses.replace(BASE, implementation=Implementation(delay=int(rng.integers(0, 3))))
    nom = nominal_controller(problem, SPEC, Loop(problem, "conventional", PAPER_CONVENTIONAL))
    omega = np.geomspace(1.0, problem.implementation.nyquist, 40)
    k = ControllerLoop(problem, *youla_controller(problem, nom, q))
    assert k.is_stable()
    s_youla = youla_maps(problem, nom, omega, len(q)).sensitivity(q)
    assert_allclose(s_youla, k.response(omega).sensitivity, rtol=FUZZ_RTOL)


def test_recovered_controller_is_stable_and_meets_the_spec_in_python_control(sweep, problem):
    b = sweep[1]
    assert b.status == OPTIMAL and b.meets_spec and b.n == 16
    k = b.controller()
    assert isinstance(k, control.TransferFunction) and k.dt == TS
    assert b.order == len(k.den[0][0]) - 1 == 17  # n + order of the nominal - 1
    # python-control's own loop: K as state space, ZOH plant J s^2 + B s written here, not taken from dobopt
    plant, den = problem.plant, [problem.plant.j, problem.plant.b, 0.0]
    gains = (plant.kt / problem.nominal.ktn, 1.0)
    pu, pd = (control.ss(control.c2d(control.tf([g], den), TS, "zoh")) for g in gains)
    ks = control.ss(k)
    sens = control.feedback(control.ss([], [], [], [[1.0]], TS), pu * ks)
    comp = control.feedback(pu * ks, 1)
    assert np.max(np.abs(comp.poles())) < 1.0
    assert np.max(np.abs(comp.poles())) == pytest.approx(b.evaluation.pole_radius, rel=1e-9)
    rng = np.random.default_rng(0)  # an independent grid: random points, not the certifier's
    spec = SPEC.resolve(problem.implementation)
    w_dist = np.sort(rng.uniform(*spec.disturbance_band, 3000))
    w_noise = np.sort(rng.uniform(*spec.noise_band, 3000))
    w_all = np.sort(np.exp(rng.uniform(math.log(0.1), math.log(spec.noise_band[1]), 6000)))

    def db(sys, w):
        return 20 * np.log10(np.abs(sys(np.exp(1j * w * TS))).ravel())

    assert db(comp, w_noise).max() <= spec.noise_bound_db + TOL_DB
    assert db(sens, w_all).max() <= spec.ms_db + TOL_DB
    dist = db(pd * sens, w_dist).max()
    assert dist <= b.bound_db + 1e-4
    assert dist >= b.bound_db - 1e-2
    assert abs(b.bound_db - b.grid_objective_db) <= GRID_TOL_DB


def test_bound_beats_every_family_and_does_not_worsen_with_n(sweep, default_report):
    b8, b16 = sweep
    assert [b.status for b in sweep] == [OPTIMAL, OPTIMAL]
    optima = [d for d in default_report.designs if d.status == OPTIMAL and d.kind == "optimal"]
    assert {d.family for d in optima} >= {"first-order", "conventional", "second-order"}
    for b in sweep:
        assert b.floor_db <= b.bound_db
        for d in optima:
            assert b.bound_db <= d.evaluation.disturbance_db + GRID_TOL_DB, (b.n, d.name)
            assert gap_to_bound_db(d, b) == pytest.approx(d.evaluation.disturbance_db - b.bound_db)
            assert b.gap_db(d) >= -GRID_TOL_DB
    assert b16.bound_db <= b8.bound_db + GRID_TOL_DB
    assert b16.order > b8.order
    # default nominal: the conventional optimum, resolved once for the sweep
    conv = default_report.get("conventional")
    assert b8.nominal == b16.nominal
    assert_allclose(b8.nominal.num, conv.loop().k_polys[0], rtol=1e-6)


def test_infeasible_spec_is_reported_as_infeasible(problem):
    # |theta/eps| = |T| <= -20 dB from 1 rad/s up, while T = 1 at DC: no FIR Q of length 8 gets there
    b = bound(problem, Spec(noise_bound_db=-20.0, noise_band=(1.0, None)), n=8)
    assert b.status == INFEASIBLE and b.solver_status == "infeasible"
    assert b.bound_db is None and b.evaluation is None and b.order is None and not b.meets_spec
    assert "FIR of length 8" in b.message
    with pytest.raises(ValueError, match="no controller"):
        b.controller()
    # the floor says why it is hopeless: |S| >= 0.9 at 1 rad/s, where |Pd| ~ 1/(J w^2)
    assert b.floor_db == pytest.approx(20 * math.log10(0.9 / problem.plant.j), abs=0.01)


def test_a_solver_that_stops_early_is_a_failure_not_infeasible(problem, default_report):
    nom = nominal_controller(problem, SPEC, Loop(problem, "conventional", PAPER_CONVENTIONAL))
    b = bound(problem, SPEC, n=8, nominal=nom, solver_options={"max_iter": 2})
    assert b.status == SOLVER_FAILURE and b.solver_status not in ("optimal", "infeasible")
    assert "CLARABEL" in b.message
    assert gap_to_bound_db(default_report.get("conventional"), b) is None


def test_a_missing_solver_is_a_failure(problem, monkeypatch):
    # the module from sys.modules: a package-level re-export of bound() would shadow dobopt.bound
    monkeypatch.setattr(importlib.import_module("dobopt.bound"), "SOLVER", "NOT_A_SOLVER")
    nom = nominal_controller(problem, SPEC, Loop(problem, "conventional", PAPER_CONVENTIONAL))
    b = bound(problem, SPEC, n=4, nominal=nom)
    assert b.status == SOLVER_FAILURE and "not installed" in b.message


@pytest.mark.parametrize(
    "spec",
    [
        Spec(noise_bound_db=0.0, noise_channel="torque"),
        Spec(noise_bound_db=-20.0, gain_margin_db=10.0, phase_margin_deg=45.0),
        Spec(noise_bound_db=-20.0, pole_radius=0.995),
    ],
)
def test_other_specs_are_met_when_reported_optimal(problem, spec):
    b = bound(problem, spec, n=8)
    assert b.status == OPTIMAL and b.meets_spec
    ev = b.evaluation
    if spec.gain_margin_db is not None:
        assert ev.gain_margin_db >= spec.gain_margin_db and abs(ev.phase_margin_deg) >= spec.phase_margin_deg
    if spec.pole_radius is not None:
        assert ev.pole_radius <= spec.pole_radius
    assert b.floor_db <= b.bound_db


def test_delay_problem_bound_is_certified():
    problem = PROBLEMS["delay1"]
    b = bound(problem, SPEC, n=8)
    assert b.status == OPTIMAL and b.meets_spec
    assert b.order == 8 + 2  # the delay raises the order by one


def test_sensitivity_integral_behind_the_floor_holds(default_report):
    """Bode's integral, the premise of ``bode_floor_db``, on a certified design's exact S."""
    loop = default_report.get("first-order").loop()
    # below 1e-6 rad |S| ~ theta^3: that piece adds ~ -5e-5, and dP(x) would round to zero
    theta = np.unique(np.r_[np.geomspace(1e-6, 1e-2, 20001), np.linspace(1e-2, math.pi, 200001)])
    ln_s = np.log(np.abs(loop.response(theta / TS).sensitivity))
    # K and P have no poles outside the unit circle: the integral is zero
    assert np.trapezoid(ln_s, theta) == pytest.approx(0.0, abs=INTEGRAL_ATOL)


def test_floor_lies_below_every_design(default_report, problem):
    floor = bode_floor_db(problem, SPEC)
    assert all(d.evaluation.disturbance_db >= floor for d in default_report.designs if d.meets_spec)
    # looser limits lower the floor
    assert bode_floor_db(problem, Spec(noise_bound_db=-20.0, ms=3.0)) < floor
    assert bode_floor_db(problem, Spec(noise_bound_db=-10.0)) < floor


@pytest.mark.parametrize("n", [0, -3, 2.5, True, "8"])
def test_bad_length_names_the_field(problem, n):
    with pytest.raises(ValueError, match="n = "):
        bound(problem, SPEC, n=n, nominal=Loop(problem, "conventional", PAPER_CONVENTIONAL))


def test_bad_nominal_is_refused(problem):
    loop = Loop(problem, "conventional", PAPER_CONVENTIONAL)
    num, den = loop.k_polys
    with pytest.raises(ValueError, match="does not stabilise"):
        nominal_controller(problem, SPEC, ([-c for c in num], den))
    with pytest.raises(ValueError, match="discrete"):
        nominal_controller(problem, SPEC, Loop(problem, "conventional", PAPER_CONVENTIONAL, discrete=False))
    with pytest.raises(ValueError, match="pole_radius"):
        nominal_controller(problem, Spec(pole_radius=0.9), loop)
    with pytest.raises(ValueError, match="another problem"):
        nominal_controller(PROBLEMS["delay1"], SPEC, loop)
    with pytest.raises(ValueError, match="nominal: give"):
        nominal_controller(problem, SPEC, 3.0)


def test_default_nominal_falls_back_to_the_paper_setting(problem):
    # Ms <= 1.01: no conventional design exists, the paper's setting still stabilises
    nom = nominal_controller(problem, Spec(noise_bound_db=-20.0, ms=1.01))
    assert nom.label.startswith("paper-conventional")
    assert_allclose(nom.num, Loop(problem, "conventional", PAPER_CONVENTIONAL).k_polys[0], rtol=1e-15)
    assert isinstance(nom, NominalController)


def test_result_to_dict_is_json(sweep):
    data = json.loads(json.dumps(sweep[0].to_dict()))
    keys = {"status", "n", "bound_db", "grid_objective_db", "floor_db", "order", "meets_spec", "solve_time_s"}
    assert keys <= set(data)
    assert {"name", "status", "time_s", "rounds", "grid_points"} <= set(data["solver"])
    assert data["solver"]["name"] == "CLARABEL" and data["status"] == OPTIMAL
    assert len(data["q"]) == 8 and data["order"] == len(data["controller"]["num"]) - 1
    loop = ControllerLoop(sweep[0].problem, data["controller"]["num"], data["controller"]["den"])
    assert loop.response([50.0]).db("disturbance")[0] <= data["bound_db"] + TOL_DB


def test_bound_is_the_optimum_of_an_independent_cone_program(sweep, problem):
    """The same problem built here from ControllerLoop responses, on the certifier's dense grid."""
    b = sweep[0]
    spec = SPEC.resolve(problem.implementation)
    nyq = problem.implementation.nyquist
    dist_w = np.geomspace(*spec.disturbance_band, 2000)
    noise_w = np.geomspace(*spec.noise_band, 2000)
    sens_w = np.unique(np.r_[np.geomspace(spec.disturbance_band[0] / 100, nyq, 4000), dist_w, noise_w])

    def affine(name, w):  # offset and one column per tap, from closed loops of K(e_k)
        base = ControllerLoop(problem, *youla_controller(problem, b.nominal, np.zeros(b.n)))
        off = getattr(base.response(w), name)
        cols = [
            getattr(ControllerLoop(problem, *youla_controller(problem, b.nominal, e)).response(w), name) - off
            for e in np.eye(b.n)
        ]
        return off, np.column_stack(cols)

    q, t = cp.Variable(b.n), cp.Variable()
    cons = []
    for name, w, level in (
        ("disturbance", dist_w, t),
        ("noise", noise_w, 10 ** (spec.noise_bound_db / 20)),
        ("sensitivity", sens_w, spec.ms),
    ):
        off, gain = affine(name, w)
        e_re, e_im = gain.real @ q + off.real, gain.imag @ q + off.imag
        cons.append(cp.norm(cp.vstack([e_re, e_im]), 2, axis=0) <= level)
    prob = cp.Problem(cp.Minimize(t), cons)
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    optimum_db = 20 * math.log10(t.value)
    # the bound's controller is feasible here (certified on this grid): the optimum is no worse ...
    assert optimum_db <= b.bound_db + TOL_DB
    # ... and not much better: the bound is the optimum, up to the 1e-3 dB back-off and the grid
    assert optimum_db >= b.bound_db - GRID_TOL_DB
