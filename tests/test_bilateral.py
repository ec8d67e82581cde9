"""Bilateral control: action equals reaction, the common-mode sign, exact plant update."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from dobopt import Loop, Plant, load_problem
from dobopt.bilateral import BilateralScenario, linearised_poles, simulate_bilateral
from dobopt.problems import parse_problem
from dobopt.scenarios import parse_scenarios

ROOT = Path(__file__).resolve().parents[1]
PF = load_problem(ROOT / "problems" / "paper-bilateral.toml")
PROBLEM, SCENARIO = PF.problem, PF.scenarios.bilateral
FAST = {"g_v": 2000.0, "g_dis": 4000.0}


def test_paper_table_one():
    c, im = PROBLEM.controller, PROBLEM.implementation
    assert (im.ts, c.kp, c.kv, SCENARIO.kf, im.counts_per_rev) == (1e-4, 2500.0, 100.0, 1.0, 2000)
    k_h, d_h, k_e, d_e = SCENARIO.torque_model()
    np.testing.assert_allclose([k_h, d_h, k_e, d_e], [400 * 0.06**2, 40 * 0.06**2, 12000 * 0.06**2, 100 * 0.06**2])
    assert PF.scenarios.validate == "bilateral"


def test_steady_contact_action_equals_reaction():
    """Ideal sensing, high cut-offs: force sum and position difference go to zero, and the
    contact torque is the static force balance of operator and environment springs."""
    scenario = dataclasses.replace(SCENARIO, duration=1.5)
    (r,), _ = simulate_bilateral([Loop(PROBLEM, "first-order", FAST)], scenario, quantise=False)
    assert not r.diverged and r.contact_time_s is not None
    assert abs(r.force_sum_nm) < 1e-6
    assert abs(r.final_difference_rad) < 1e-7
    k_h, _, k_e, _ = scenario.torque_model()
    theta = (k_h * scenario.target + k_e * scenario.contact) / (k_h + k_e)  # K_h(target - th) = K_e(th - contact)
    assert r.contact_torque_nm == pytest.approx(k_e * (theta - scenario.contact), rel=1e-6)


def test_free_motion_follows_the_operator():
    """Without an object the operator's spring takes both motors to its target: force control with
    the right sign is an admittance; with the sign flipped it is a negative stiffness and diverges."""
    scenario = dataclasses.replace(SCENARIO, contact=10.0, duration=2.0)
    (r,), series = simulate_bilateral([Loop(PROBLEM, "first-order", FAST)], scenario, quantise=False, series=True)
    assert not r.diverged and r.contact_time_s is None
    s = series[0]
    assert s.theta_master[-1] == pytest.approx(scenario.target, abs=1e-4)
    assert s.theta_slave[-1] == pytest.approx(scenario.target, abs=1e-4)


def test_plant_update_is_exact_without_control():
    """Controller off, no operator, no contact: each motor coasts (B = 0) or decays exactly (B > 0)."""
    scenario = dataclasses.replace(
        SCENARIO,
        controller=False,
        k_operator=0.0,
        d_operator=0.0,
        contact=1e6,
        initial_velocity=(3.0, -2.0),
        duration=0.5,
    )
    t = None
    for b in (0.0, 2e-4):
        problem = dataclasses.replace(PROBLEM, plant=dataclasses.replace(PROBLEM.plant, b=b))
        (r,), series = simulate_bilateral([Loop(problem, "first-order", FAST)], scenario, quantise=False, series=True)
        s = series[0]
        t = s.time + problem.implementation.ts  # positions are recorded after each step
        j = problem.plant.j
        for w0, theta in ((3.0, s.theta_master), (-2.0, s.theta_slave)):
            expected = w0 * t if b == 0 else w0 * j / b * (1 - np.exp(-b * t / j))
            np.testing.assert_allclose(theta, expected, rtol=1e-10, atol=1e-12)
            if b == 0:  # kinetic energy kept: the velocity between samples is constant
                np.testing.assert_allclose(np.diff(theta) / problem.implementation.ts, w0, rtol=1e-9)


@pytest.mark.parametrize(
    "params",
    [
        {"g_v": 500.0, "g_dis": 1000.0},
        {"g_v": 500.0, "g_dis": 4000.0},
        {"g_v": 40.0, "g_dis": 2000.0},
        {"g_v": 30.0, "g_dis": 500.0},
    ],
)
def test_analysis_and_simulation_agree_on_stability(params):
    """Free space (object out of reach): the bilateral loop's poles decide divergence.

    The single-axis Loop is not enough here: the operator's damper (0.144 Nm s/rad,
    50x the controller's jn*kv) acts on the master and couples the modes.
    """
    loop = Loop(PROBLEM, "first-order", params)
    stable = bool(np.all(np.abs(linearised_poles(loop, SCENARIO, in_contact=False)) < 1.0))
    free = dataclasses.replace(SCENARIO, contact=1e6, duration=3.0)
    (r,), _ = simulate_bilateral([loop], free, quantise=False)
    assert r.diverged == (not stable)
    # in steady contact the same designs are stable, and the paper's scenario holds contact
    assert np.all(np.abs(linearised_poles(loop, SCENARIO, in_contact=True)) < 1.0)
    (c,), _ = simulate_bilateral([loop], SCENARIO, quantise=False)
    assert not c.diverged and c.contact_time_s is not None


def test_linearised_free_poles_contain_the_differential_loop_without_operator():
    """With no operator impedance the differential mode is exactly the single-axis Loop."""
    loop = Loop(PROBLEM, "first-order", {"g_v": 500.0, "g_dis": 1000.0})
    bare = dataclasses.replace(SCENARIO, k_operator=0.0, d_operator=0.0)
    poles = linearised_poles(loop, bare, in_contact=False)
    for p in loop.poles():
        assert np.min(np.abs(poles - p)) < 1e-6 * max(1.0, abs(p))


def test_higher_g_dis_shrinks_the_difference_at_contact():
    """Paper Fig. 14: the master-slave difference at contact is set by g_dis, not g_v."""
    loops = [
        Loop(PROBLEM, "first-order", p)
        for p in (
            {"g_v": 500.0, "g_dis": 500.0},
            {"g_v": 500.0, "g_dis": 1000.0},
            {"g_v": 500.0, "g_dis": 4000.0},
            {"g_v": 1000.0, "g_dis": 1000.0},
        )
    ]
    res, _ = simulate_bilateral(loops, SCENARIO)
    peaks = [r.peak_error_rad for r in res]
    assert peaks[0] > peaks[1] > peaks[2]
    assert peaks[3] == pytest.approx(peaks[1], rel=0.15)  # same g_dis, doubled g_v


@pytest.mark.parametrize(
    "values, field",
    [
        ({"kf": -1.0}, "kf"),
        ({"arm": 0.0}, "arm"),
        ({"steady": 5.0}, "steady"),
        ({"substeps": 0}, "substeps"),
        ({"step_time": 2.0}, "step_time"),
        ({"initial_velocity": [1.0]}, "initial_velocity"),
    ],
)
def test_bad_bilateral_parameters(values, field):
    with pytest.raises(ValueError, match=field):
        BilateralScenario(**values)


def test_bad_bilateral_tables():
    with pytest.raises(ValueError, match="scenario.bilateral.k_env"):
        parse_scenarios({"bilateral": {"k_env": 1.0}})
    with pytest.raises(ValueError, match="scenario.validate"):
        parse_scenarios({"validate": "teleport"})
    with pytest.raises(ValueError, match="same problem"):
        other = dataclasses.replace(PROBLEM, plant=Plant(j=3e-5))
        simulate_bilateral([Loop(PROBLEM, "first-order", FAST), Loop(other, "first-order", FAST)], SCENARIO)
    parse_problem({"scenario": {"validate": "bilateral"}})


def test_the_pd_loop_alone_has_no_load_estimate_and_the_same_velocity_and_reaction_estimates():
    """The PD loop's observer is empty (a static zero): its realisation has no DOB states, tau_hat = 0,
    and w_hat and the RTOB's tau_ext_hat are those of any observer with the same g_v (python-control)."""
    import control

    from dobopt.bilateral import observer_realisation

    def frequency_response(loop):
        a, b, c, d = observer_realisation(loop, SCENARIO.g_reac)
        sys = control.ss(a, b, c, d, PROBLEM.implementation.ts)
        return sys(np.exp(1j * np.array([10.0, 300.0, 3000.0]) * PROBLEM.implementation.ts))

    pd = frequency_response(Loop(PROBLEM, "pd-only", {"g_v": FAST["g_v"]}))
    fo = frequency_response(Loop(PROBLEM, "first-order", FAST))
    assert np.all(pd[1] == 0)  # tau_hat: no observer, no load estimate
    np.testing.assert_allclose(pd[[0, 2]], fo[[0, 2]], rtol=1e-9)


def test_design_of_the_bilateral_problem_validates_every_row(tmp_path, capsys):
    """`dobopt design problems/paper-bilateral.toml` (the README's command) simulates its rows, the PD loop too."""
    from dobopt.cli import main

    out = tmp_path / "d.json"
    argv = ["design", str(ROOT / "problems" / "paper-bilateral.toml"), "--family", "first-order", "--quiet"]
    assert main([*argv, "--noise-bound", "-20dB", "--json", str(out)]) in (0, 1)

    rows = {d["name"]: d for d in json.loads(out.read_text())["designs"]}
    assert rows["pd-only"]["sim_diverged"] is False
    # the observer holds the contact closer than the PD loop alone: |theta_m - theta_s| after contact
    assert 0 < rows["first-order"]["sim_peak_error_rad"] < rows["pd-only"]["sim_peak_error_rad"]


def test_the_window_must_fit_after_the_earliest_contact():
    """From rest short of the object, contact follows the operator's step: the window must fit after it; with the
    object at the start (or moving at t = 0) contact can come at once, so the whole run is the limit."""
    with pytest.raises(ValueError, match=r"window = 0.97 s must be shorter than the run after the earliest contact"):
        BilateralScenario(window=0.97)  # duration 1 s, step at 0.05 s
    assert BilateralScenario(window=0.97, contact=0.0).window == 0.97
    assert BilateralScenario(window=0.97, initial_velocity=(0.0, 1.0)).window == 0.97
    with pytest.raises(ValueError, match="after the earliest contact, 1 s"):
        BilateralScenario(window=1.0, contact=0.0)
