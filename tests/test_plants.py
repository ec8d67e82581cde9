"""Plants other than the pure inertia: python-control systems, two-inertia, current lag."""

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from dobopt import Implementation, Loop, Problem, Spec, design, optimise
from dobopt.plants import LtiPlant, Plant, TwoInertiaPlant, plant_from_table

RTOL = 1e-9
J = 2.72e-5


def _response(problem, omega, discrete=False):
    pu, pd = problem.plant_systems(discrete)
    x = 1j * omega if not discrete else np.exp(1j * omega * problem.implementation.ts)
    return pu(x), pd(x)


def test_python_control_double_integrator_gives_the_builtin_design():
    spec = Spec(noise_bound_db=-20.0)
    builtin = design(Problem(), spec, families=["first-order"], include_baselines=False)
    given = design(
        Problem(), spec, families=["first-order"], include_baselines=False, plant=control.tf([1.0], [J, 0, 0])
    )
    a, b = builtin.get("first-order"), given.get("first-order")
    assert b.status == "optimal"
    for k in a.params:
        assert b.params[k] == pytest.approx(a.params[k], rel=1e-6)
    assert b.evaluation.disturbance_db == pytest.approx(a.evaluation.disturbance_db, abs=1e-6)


def test_discrete_python_control_plant_equals_its_continuous_origin():
    p_c = Problem(plant=control.tf([1.0], [J, 0, 0]))
    p_d = Problem(plant=control.c2d(control.tf([1.0], [J, 0, 0]), 2e-4, "zoh"))
    params = {"g_v": 767.2, "g_dis": 1034.0}
    omega = np.geomspace(1, 15000, 40)
    assert_allclose(
        Loop(p_d, "first-order", params).response(omega).sensitivity,
        Loop(p_c, "first-order", params).response(omega).sensitivity,
        rtol=1e-8,
    )
    with pytest.raises(ValueError, match="continuous-time analysis"):
        Loop(p_d, "first-order", params, discrete=False).response(omega)


def test_two_inertia_response_is_the_textbook_one():
    pl = TwoInertiaPlant(j_motor=2e-5, j_load=3e-5, stiffness=20.0, damping=2e-4)
    problem = Problem(plant=pl)
    s = 1j * np.geomspace(10, 1e4, 30)
    jm, jl, k, c = pl.j_motor, pl.j_load, pl.stiffness, pl.damping
    expected = (jl * s**2 + c * s + k) / (s**2 * (jm * jl * s**2 + c * (jm + jl) * s + k * (jm + jl)))
    pu, _ = _response(problem, s.imag)
    assert_allclose(pu, expected, rtol=1e-7)
    w_ar, w_r = pl.resonance()
    assert w_r == pytest.approx(np.sqrt(k * (jm + jl) / (jm * jl)))
    # the load torque acts on the load: theta_m/(-tau_l) = (c s + k)/(s^2 (...))
    _, pd = _response(problem, s.imag)
    assert_allclose(pd, (c * s + k) / (s**2 * (jm * jl * s**2 + c * (jm + jl) * s + k * (jm + jl))), rtol=1e-7)


def test_current_lag_and_friction():
    pl = Plant(j=J, b=1e-4, kt=1.2, current_lag=1e-4)
    pu, pd = _response(Problem(plant=pl), np.array([100.0, 3000.0]))
    s = 1j * np.array([100.0, 3000.0])
    assert_allclose(pu, 1.2 / ((J * s**2 + 1e-4 * s) * (1e-4 * s + 1)), rtol=1e-7)
    assert_allclose(pd, 1.0 / (J * s**2 + 1e-4 * s), rtol=1e-7)


def test_resonant_plant_design_is_certified():
    problem = Problem(plant=TwoInertiaPlant(j_motor=1.36e-5, j_load=1.36e-5, stiffness=30.0, damping=5e-4))
    d = optimise(problem, "first-order", Spec(noise_bound_db=-20.0))
    assert d.status == "optimal" and d.meets_spec
    assert np.max(np.abs(d.closed_loop().poles())) < 1.0


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: LtiPlant(control.tf([1.0, 0, 0, 0], [1.0, 1.0])), "improper"),
        (lambda: LtiPlant(control.ss([[0.0]], [[1.0]], [[1.0], [1.0]], [[0.0], [0.0]])), "1 output"),
        (lambda: LtiPlant(control.tf([np.nan], [1.0, 0, 0])), "non-finite"),
        (lambda: LtiPlant(control.tf([1.0, 0.0], [1.0, 1.0])), "strictly proper"),
        (lambda: LtiPlant("J s^2"), "python-control"),
        (lambda: Problem(plant=control.c2d(control.tf([1.0], [J, 0, 0]), 1e-4, "zoh")), "dt"),
        (lambda: Problem(plant=TwoInertiaPlant(stiffness=0.0)), r"plant\.stiffness"),
        (lambda: plant_from_table({"model": "three-inertia"}), "three-inertia"),
        (lambda: plant_from_table({"model": "two-inertia", "j": 1.0}), r"plant\.j"),
    ],
)
def test_bad_plants(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_discrete_plant_cannot_be_substepped():
    plant = control.c2d(control.tf([1.0], [J, 0, 0]), 1e-4, "zoh")
    problem = Problem(plant=plant, implementation=Implementation(ts=1e-4))
    with pytest.raises(ValueError, match="resampled"):
        problem.plant_state_space(True, 1e-5)
