"""The full closed loop with its reference inputs, against the simulator and the exported C header.

``Loop.closed_loop(reference=...)`` is a python-control interconnection; the
simulator (``dobopt.simulate``, without quantisation) and the exported header
(compiled with the C compiler, closed around the same exact-ZOH plant in C) are
two other realisations of the loop that runs. All three must step alike.
"""

import dataclasses
import math
import shutil
import subprocess

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from dobopt import Implementation, Loop, Problem, TwoInertiaPlant
from dobopt.export import export_design
from dobopt.simulate import Disturbance, Reference, Scenario, simulate
from dobopt.tracking import REFERENCES

RTOL = 1e-9  # of the largest |theta| (|u|) of the run: three realisations of one linear loop
FF_RTOL = 1e-9  # the controller's channels against the blocks' algebra
STEPS = 1000  # 0.2 s at the default 0.2 ms: the step settles, the load pulse comes and goes
PULSE = (0.05, 600, 800)  # Nm on samples 600..799
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-O1")


def _problem(plant=None, **impl) -> Problem:
    base = Problem() if plant is None else Problem(plant=plant)
    return dataclasses.replace(base, implementation=Implementation(**impl))


CASES = {
    "first-order-default": Loop(Problem(), "first-order", {"g_v": 767.2, "g_dis": 1034.0}),
    "second-order-backward-delay1": Loop(
        _problem(method="backward", delay=1), "second-order", {"g_v": 500.0, "k1": 1e6, "k2": 1414.2}
    ),
    "velocity-previous-delay2": Loop(
        _problem(dob_input="previous", delay=2), "velocity-based", {"g_v": 7854.0, "g_disv": 30.0, "d": 0.049}
    ),
    "conventional-two-inertia": Loop(
        _problem(TwoInertiaPlant(j_motor=1.36e-5, j_load=1.36e-5, stiffness=30.0, damping=5e-4)),
        "conventional",
        {"g_v": 1000.0, "g_dis": 600.0},
    ),
}
# a cosine reference starting at rest at theta = 0: theta_cmd = -a + a*cos(w*t)
COSINE = Reference(offset=-0.3, amplitude=0.3, omega=15.0)


def _inputs(loop: Loop, ref: Reference, n: int = STEPS, pulse=PULSE) -> np.ndarray:
    """``[theta_cmd, theta_cmd_dot, theta_cmd_ddot, tau_l, eps]`` sampled as the simulator forms them."""
    t = np.arange(n) * loop.dt
    cmd = ref.offset + ref.amplitude * np.cos(ref.omega * t)
    vel = -ref.amplitude * ref.omega * np.sin(ref.omega * t)
    acc = -ref.amplitude * ref.omega**2 * np.cos(ref.omega * t)
    tau = np.zeros(n)
    tau[pulse[1] : pulse[2]] = pulse[0]
    return np.vstack([cmd, vel, acc, tau, np.zeros(n)])


def _closed(loop: Loop, u: np.ndarray, reference: str = "exact") -> np.ndarray:
    """``[theta, u]`` of ``closed_loop(reference)`` driven by ``u`` (python-control)."""
    t = np.arange(u.shape[1]) * loop.dt
    return control.forced_response(loop.closed_loop(reference), t, u).outputs


def _simulated(loop: Loop, ref: Reference, pulse=PULSE) -> np.ndarray:
    sc = Scenario(loop, STEPS, ref, Disturbance(pulse=pulse), quantise=False)
    _, series = simulate([sc], series=[0])
    return np.vstack([series[0].theta, series[0].u])


def _assert_runs_equal(actual: np.ndarray, desired: np.ndarray) -> None:
    for a, d in zip(actual, desired, strict=True):
        assert_allclose(a, d, rtol=0, atol=RTOL * np.max(np.abs(d)))


@pytest.mark.parametrize("case", CASES)
def test_step_matches_the_unquantised_simulator(case):
    """A unit step of theta_cmd (derivatives zero, as the simulator's constant command) and a load pulse."""
    loop = CASES[case]
    step = Reference(offset=1.0)
    sim = _simulated(loop, step)
    u = _inputs(loop, step)
    _assert_runs_equal(_closed(loop, u), sim)
    _assert_runs_equal(_closed(loop, u[[0, 3, 4]], "position"), sim)  # a set point: the same step
    assert loop.is_stable() and np.max(sim[0]) > 0.1  # a stable loop that moves: not a trivial comparison


@pytest.mark.parametrize("case", CASES)
def test_cosine_with_exact_derivatives_matches_the_simulator(case):
    """Velocity and acceleration feedforward: the simulator's analytic derivatives as inputs."""
    loop = CASES[case]
    _assert_runs_equal(_closed(loop, _inputs(loop, COSINE)), _simulated(loop, COSINE))


def test_backward_differences_are_the_exact_loop_fed_with_differences():
    loop = CASES["second-order-backward-delay1"]
    u = _inputs(loop, COSINE)
    cmd = u[0]
    vel = np.diff(cmd, prepend=0.0) / loop.dt  # theta_cmd[-1] = theta_cmd[-2] = 0: the loop starts at rest
    acc = np.diff(vel, prepend=0.0) / loop.dt
    exact = _closed(loop, np.vstack([cmd, vel, acc, u[3], u[4]]))
    _assert_runs_equal(_closed(loop, u[[0, 3, 4]], "backward"), exact)
    # and they approximate the exact derivatives of the smooth command: within 2 % of the peak error
    err_exact = np.max(np.abs(_closed(loop, u)[0] - cmd))
    assert np.max(np.abs(exact[0] - cmd)) == pytest.approx(err_exact, rel=0.02)


@pytest.mark.parametrize("case", CASES)
def test_controller_channels_are_k_and_the_feedforward(case):
    """theta_m -> u is -K(z) (the polynomial path); the reference enters as jn*(kp, kv, 1)*q_den/(q_den - a_num)."""
    loop = CASES[case]
    k = loop.controller("exact")
    assert k.input_labels == ["theta_m", "theta_cmd", "theta_cmd_dot", "theta_cmd_ddot"]
    omega = np.array([3.0, 100.0, 2000.0, 0.9 * loop.problem.implementation.nyquist])
    z = np.exp(1j * omega * loop.dt)
    resp = np.array([k(zi)[0] for zi in z])  # rows: frequencies, columns: inputs
    pv = np.polynomial.polynomial.polyval
    x = 1.0 / z
    minus_k = -pv(x, loop.k_polys[0]) / pv(x, loop.k_polys[1])
    b = loop.blocks
    f = pv(x, b.q_den) / (pv(x, b.q_den) - pv(x, b.a_num))
    jn, outer = loop.problem.nominal.jn, loop.problem.controller
    expected = np.column_stack([minus_k, jn * outer.kp * f, jn * outer.kv * f, jn * f])
    assert_allclose(resp, expected, rtol=FF_RTOL)


def _compiler() -> str:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler (gcc or cc) on PATH: the exported header is not replayed")
    return cc


def _c_array(values) -> str:
    return "{" + ", ".join(repr(float(v)) for v in np.ravel(values)) + "}"


def _harness(loop: Loop) -> str:
    """A C program: the exported step closed around the exact-ZOH plant, one sample per input line."""
    plant = loop.problem.plant_state_space(True)
    a, b, c = (np.asarray(m, float) for m in (plant.A, plant.B, plant.C))
    n, d = a.shape[0], loop.problem.implementation.delay
    applied = "ctrl_delay_output(&s, u)" if d else "u"
    return f"""#include <stdio.h>
#include "ctrl.h"
#define N {n}
static const double A[N * N] = {_c_array(a)};
static const double B[N * 2] = {_c_array(b)};
static const double C[N] = {_c_array(c)};
int main(void)
{{
    ctrl_state s;
    double x[N] = {{0}}, xn[N], pos, vel, acc, tau, theta, u, ua;
    int i, j;
    ctrl_init(&s);
    while (scanf("%lf %lf %lf %lf", &pos, &vel, &acc, &tau) == 4) {{
        theta = 0.0;
        for (i = 0; i < N; ++i) {{
            theta += C[i] * x[i];
        }}
        u = ctrl_step(&s, theta, pos, vel, acc);
        ua = {applied};
        for (i = 0; i < N; ++i) {{
            xn[i] = B[2 * i] * ua + B[2 * i + 1] * tau;
            for (j = 0; j < N; ++j) {{
                xn[i] += A[N * i + j] * x[j];
            }}
        }}
        for (i = 0; i < N; ++i) {{
            x[i] = xn[i];
        }}
        printf("%.17g %.17g\\n", theta, u);
    }}
    return 0;
}}
"""


@pytest.mark.parametrize("case", ["first-order-default", "second-order-backward-delay1", "conventional-two-inertia"])
def test_step_and_cosine_match_the_compiled_header(tmp_path, case):
    """The exported C header (double), compiled and run on the plant, steps like ``closed_loop``."""
    cc = _compiler()
    loop = CASES[case]
    (tmp_path / "ctrl.h").write_text(export_design(loop).c_header("double", "ctrl"))
    (tmp_path / "main.c").write_text(_harness(loop))
    proc = subprocess.run([cc, *CFLAGS, "main.c", "-o", "run"], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    for ref in (Reference(offset=1.0), COSINE):
        u = _inputs(loop, ref)
        lines = "\n".join(" ".join(repr(float(v)) for v in row) for row in u[:4].T)
        out = subprocess.run([str(tmp_path / "run")], input=lines, capture_output=True, text=True, check=True)
        replay = np.loadtxt(out.stdout.splitlines()).T
        _assert_runs_equal(_closed(loop, u), replay)


def test_the_readme_step_figures():
    """The default problem's step as the issue measured it through the header: 0.90 at 100 ms, no overshoot."""
    loop = CASES["first-order-default"]
    step = control.step_response(loop.closed_loop("position"), loop.dt * 500, input=0, output=0)
    theta = step.outputs
    assert theta[-1] == pytest.approx(1 - 5 * math.exp(-4), abs=0.01)  # the PD's critically damped step at 0.1 s
    assert theta.max() <= 1.0


@pytest.mark.parametrize("reference", [*REFERENCES, None])
def test_stable_loop_has_the_design_poles(reference):
    """Every form has the closed-loop poles of the design (plus the differences' two at z = 0)."""
    loop = CASES["velocity-previous-delay2"]
    poles = np.sort_complex(loop.closed_loop(reference).poles())
    base = np.sort_complex(loop.closed_loop_poles())
    if reference == "backward":
        assert np.sum(np.abs(poles) < 1e-9) - np.sum(np.abs(base) < 1e-9) == 2
        poles = poles[np.abs(poles) >= 1e-9]
        base = base[np.abs(base) >= 1e-9]
    assert_allclose(np.sort(np.abs(poles)), np.sort(np.abs(base)), rtol=1e-6, atol=1e-9)


def test_bad_reference_and_continuous_loop_are_refused():
    loop = CASES["first-order-default"]
    with pytest.raises(ValueError, match="reference = 'central' is not allowed: one of None, exact"):
        loop.closed_loop("central")
    with pytest.raises(ValueError, match="reference = 1 is not allowed"):
        loop.controller(1)
    continuous = Loop(Problem(), "first-order", {"g_v": 767.2, "g_dis": 1034.0}, discrete=False)
    with pytest.raises(ValueError, match="discrete"):
        continuous.closed_loop("exact")
