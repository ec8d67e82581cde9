"""The quantised discrete-time simulator against the frequency analysis and algebra."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from dobopt import Implementation, Loop, Problem
from dobopt.scenarios import PositionScenario, SineScenario, StepScenario, parse_scenarios, scenario_batch
from dobopt.simulate import Disturbance, Reference, Scenario, Windows, controller_realisation, simulate

GAIN_RTOL = 5e-3  # the 0.5 %
PHASE_ATOL_DEG = 1.0
EXACT_RTOL = 1e-9

DESIGNS = {
    "first-order": {"g_v": 767.2, "g_dis": 1034.0},
    "conventional": {"g_v": 1000.0, "g_dis": 600.0},
    "second-order": {"g_v": 500.0, "k1": 1e6, "k2": 1414.2},
    "velocity-based": {"g_v": 7854.0, "g_disv": 30.0, "d": 0.049},
}
IMPLEMENTATIONS = {
    "tustin": Implementation(),
    "backward": Implementation(method="backward"),
    "delay2": Implementation(delay=2),
    "previous": Implementation(dob_input="previous"),
}


def _problem(impl):
    return dataclasses.replace(Problem(), implementation=impl)


def _fit(t, y, omega):
    """Complex amplitude A of y = Im(A*exp(j*omega*t)) + c, least squares."""
    basis = np.column_stack([np.sin(omega * t), np.cos(omega * t), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(basis, y, rcond=None)
    return a + 1j * b


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
@pytest.mark.parametrize("family", DESIGNS)
def test_steady_sine_response_matches_the_frequency_analysis(family, impl):
    loop = Loop(_problem(IMPLEMENTATIONS[impl]), family, DESIGNS[family])
    assert loop.is_stable()
    freqs = 2 * np.pi * np.array([10.0, 40.0, 100.0])
    batch = [Scenario(loop, 25000, disturbance=Disturbance(sine=(0.01, w, 0.0)), quantise=False) for w in freqs]
    _, series = simulate(batch, range(len(batch)))
    expected = loop.response(freqs).disturbance
    for i, w in enumerate(freqs):
        s = series[i]
        late = s.time >= 3.0
        measured = _fit(s.time[late], s.theta[late], w) / 0.01
        assert abs(measured) == pytest.approx(abs(expected[i]), rel=GAIN_RTOL)
        assert abs(np.degrees(np.angle(measured / expected[i]))) < PHASE_ATOL_DEG


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_controller_realisation_is_k(impl):
    """Closing the observer's algebraic loop in the realisation gives exactly K(z)."""
    loop = Loop(_problem(IMPLEMENTATIONS[impl]), "second-order", DESIGNS["second-order"])
    a, b, c, d = controller_realisation(loop)
    omega = np.geomspace(1.0, 0.99 * loop.problem.implementation.nyquist, 50)
    z = np.exp(1j * omega * loop.problem.implementation.ts)
    eye = np.eye(a.shape[0])
    resolvent = np.array([c @ np.linalg.solve(zz * eye - a, b) for zz in z]) + d  # (n_omega, 5) transfer to u
    k_theta, k_udob = resolvent[:, 0], resolvent[:, 4]
    assert_allclose(-k_theta / (1.0 - k_udob), loop.response(omega).controller, rtol=1e-8)


def test_quantised_measurement_is_within_one_count():
    loop = Loop(Problem(), "first-order", DESIGNS["first-order"])
    (sc,) = [s for _, s in PositionScenario().scenarios(loop)]
    _, series = simulate([sc], [0])
    s = series[0]
    q = loop.problem.implementation.quantum
    assert np.all(s.theta - s.theta_m >= 0.0) and np.all(s.theta - s.theta_m < q)
    assert np.ptp(s.theta - s.theta_m) > 0.9 * q  # the quantiser is really active
    assert np.allclose(s.theta_m / q, np.round(s.theta_m / q), atol=1e-9)


def test_unstable_design_diverges_and_stable_does_not():
    problem = Problem()
    unstable = Loop(problem, "first-order", {"g_v": 50.0, "g_dis": 1000.0})  # too little damping from w_hat
    stable = Loop(problem, "first-order", DESIGNS["first-order"])
    assert not unstable.is_stable() and stable.is_stable()
    kind = PositionScenario()
    results, series = simulate([kind.scenarios(unstable)[0][1], kind.scenarios(stable)[0][1]], [0])
    assert results[0].diverged and results[0].diverged_at_s > 0
    assert results[0].peak_error_rad is None
    assert not results[1].diverged and np.isfinite(results[1].peak_error_rad)
    k = int(round(results[0].diverged_at_s / problem.implementation.ts))
    assert np.all(np.isnan(series[0].theta[k:])) and np.all(np.isfinite(series[0].theta[:k]))


def test_batch_equals_one_by_one():
    problem = _problem(Implementation(delay=1))
    loops = [Loop(problem, f, p) for f, p in DESIGNS.items()]
    keys, batch = scenario_batch(SineScenario(frequencies_hz=(10.0, 50.0), duration=0.5, settle=0.2), loops)
    together, _ = simulate(batch)
    for sc, r in zip(batch, together, strict=True):
        (alone,), _ = simulate([sc])
        assert alone == r
    assert len(keys) == 2 * len(loops) and keys[1] == (0, {"frequency_hz": 50.0})


def test_load_step_is_rejected_at_steady_state():
    """Observer integral action: a constant load leaves no steady error but the quantiser's half count."""
    loop = Loop(Problem(), "first-order", DESIGNS["first-order"])
    (ideal,), _ = simulate([StepScenario().scenarios(loop, quantise=False)[0][1]])
    (quant,), _ = simulate([StepScenario().scenarios(loop, quantise=True)[0][1]])
    assert abs(ideal.steady_error_rad) < 1e-7
    assert ideal.peak_error_rad > 1e-3  # the step did disturb
    q = loop.problem.implementation.quantum
    assert abs(quant.steady_error_rad) < q


def test_torque_limit_saturates():
    problem = _problem(Implementation(torque_limit=0.02))
    loop = Loop(problem, "first-order", DESIGNS["first-order"])
    (sc,) = [s for _, s in PositionScenario().scenarios(loop)]
    _, series = simulate([sc], [0])
    u = series[0].u
    assert np.max(np.abs(u)) == pytest.approx(0.02)


def test_position_scenario_matches_the_papers_figures_12_and_13():
    """Fig. 12: same g_dis, lower g_v -> about the same error; Fig. 13: higher g_dis -> much smaller error."""
    problem = Problem()
    loops = [
        Loop(problem, "first-order", p)
        for p in ({"g_v": 500.0, "g_dis": 400.0}, {"g_v": 300.0, "g_dis": 400.0}, {"g_v": 500.0, "g_dis": 1000.0})
    ]
    _, batch = scenario_batch(PositionScenario(), loops)
    a, b, c = (r.peak_error_rad for r in simulate(batch)[0])
    assert b == pytest.approx(a, rel=0.1)
    assert c < 0.6 * a


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda loop: Scenario(loop, 0), "steps"),
        (lambda loop: Scenario(loop, 100, windows=Windows((0, 200), (0, 10), (0, 10))), "windows.error"),
        (lambda loop: Scenario(loop, 100, windows=Windows((0, 10), (5, 5), (0, 10))), "windows.chatter"),
        (lambda loop: Scenario(loop, 100, disturbance=Disturbance(pulse=(1.0, 50, 10))), "disturbance"),
        (lambda loop: Scenario(loop, 100, reference=Reference(amplitude=float("nan"))), "reference.amplitude"),
        (lambda loop: Scenario(Loop(loop.problem, loop.family, loop.params, discrete=False), 100), "discrete"),
        (lambda loop: SineScenario(frequencies_hz=(10.0, 9000.0)).scenarios(loop), "Nyquist"),
        (lambda loop: PositionScenario(load_start=8.0, load_end=7.0), "load_start"),
        (lambda loop: parse_scenarios({"position": {"lod": 1.0}}), "scenario.position.lod"),
        (lambda loop: parse_scenarios({"circle": {}}), "circle"),
    ],
)
def test_bad_scenario_input(make, message):
    loop = Loop(Problem(), "first-order", DESIGNS["first-order"])
    with pytest.raises(ValueError, match=message):
        make(loop)


@pytest.mark.parametrize("kind", ["inertia", "two-inertia", "lti"])
def test_start_at_an_offset_is_at_rest(kind):
    """Plant and controller start at rest at theta0 for any plant: without quantisation the
    error of a shifted command is exactly the unshifted one."""
    import control

    from dobopt import TwoInertiaPlant

    plant = {
        "inertia": None,
        "two-inertia": TwoInertiaPlant(j_motor=1.36e-5, j_load=1.36e-5, stiffness=30.0),
        "lti": control.tf([1.0], [2.72e-5, 0, 0]),
    }[kind]
    problem = Problem() if plant is None else Problem(plant=plant)
    loop = Loop(problem, "first-order", {"g_v": 300.0, "g_dis": 300.0})
    runs = [PositionScenario(offset=off).scenarios(loop, quantise=False)[0][1] for off in (-0.5, 0.0, 3.0)]
    _, series = simulate(runs, range(3))
    errors = [series[i].theta - series[i].theta_cmd for i in range(3)]
    assert series[2].theta[0] == pytest.approx(3.5)
    assert_allclose(errors[1], errors[0], atol=1e-12)
    assert_allclose(errors[2], errors[0], atol=1e-12)


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
def test_plant_matrices_are_the_numbers_of_plant_state_space(impl):
    """The simulator's ZOH is python-control's c2d (numpy's exponential, scipy's there): to 32 eps of the largest."""
    import control

    from dobopt import TwoInertiaPlant
    from dobopt.simulate import plant_matrices

    for plant in (Problem().plant, TwoInertiaPlant(current_lag=1e-4, b_load=1e-5)):
        problem = dataclasses.replace(_problem(IMPLEMENTATIONS[impl]), plant=plant)
        sys = control.c2d(plant.state_space(problem.nominal.ktn), problem.implementation.ts, "zoh")
        for ours, theirs in zip(plant_matrices(problem), (sys.A, sys.B, sys.C), strict=True):
            assert_allclose(ours, theirs, rtol=0, atol=32 * np.finfo(float).eps * np.abs(theirs).max())


def _ahead_batch():
    """Quantised and ideal runs over implementations, plants and designs (one diverges), every load, offsets."""
    from dobopt import TwoInertiaPlant

    batch = []
    for impl in ("tustin", "delay2", "previous"):
        for plant in (Problem().plant, TwoInertiaPlant(current_lag=1e-4, b_load=1e-5)):
            problem = dataclasses.replace(_problem(IMPLEMENTATIONS[impl]), plant=plant)
            for family, params in [*DESIGNS.items(), ("first-order", {"g_v": 5000.0, "g_dis": 15000.0})]:
                sc = PositionScenario(duration=1.0, load_start=0.5, load_end=0.6, error_window=(0.5, 0.8),
                                      chatter_window=(0.1, 0.5)).scenarios(Loop(problem, family, params))[0][1]
                batch.append(sc)
                batch.append(dataclasses.replace(sc, quantise=False, theta0=0.3,
                                                 disturbance=Disturbance(step=(0.02, 1000), sine=(0.01, 60.0, 0.3))))
    return batch  # fmt: skip


def test_kernel_compiled_ahead_is_numbas_kernel_bit_for_bit(monkeypatch):
    """The serial kernel compiled ahead of time (no numba loaded) gives numba's kernel's every figure and series."""
    from dobopt import ahead

    compiled = ahead.kernel()
    assert compiled is not None, "dobopt.ahead could not build its module: see the .failed file beside it"
    used = []
    monkeypatch.setattr(ahead, "kernel", lambda: used.append(1) or compiled)
    batch = _ahead_batch()
    wanted = range(len(batch))
    mine, my_series = simulate(batch, wanted, threads=1)
    assert used  # the compiled module ran the batch
    monkeypatch.setattr(ahead, "kernel", lambda: None)  # none built: numba's kernel
    theirs, their_series = simulate(batch, wanted, threads=1)
    assert any(r.diverged for r in mine) and not all(r.diverged for r in mine)
    assert mine == theirs  # exactly equal floats, divergence times included
    for i in wanted:
        for name in ("theta", "theta_m", "theta_cmd", "u", "tau_l"):
            a, b = getattr(my_series[i], name), getattr(their_series[i], name)
            assert np.array_equal(a, b, equal_nan=True), (i, name)


def test_a_small_batch_loads_no_numba_and_a_large_one_threads():
    """Below SERIAL_WORK scenario-steps the default runs the compiled module: numba is never imported.

    Above it numba's threads share the batch, with the same results.
    """
    import json
    import subprocess
    import sys

    from dobopt import ahead

    assert ahead.kernel() is not None  # built (by this test if no other did)
    code = (
        "import json, sys, dobopt\nfrom dobopt.scenarios import PositionScenario\n"
        "loop = dobopt.Loop(dobopt.Problem(), 'first-order', {'g_v': 767.2, 'g_dis': 1034.0})\n"
        "batch = [PositionScenario().scenarios(loop)[0][1], PositionScenario(load=0.1).scenarios(loop)[0][1]]\n"
        "small = [r.to_dict() for r in dobopt.simulate(batch)[0]]\n"
        "loaded = 'numba' in sys.modules\n"
        "sys.modules['dobopt.simulate'].SERIAL_WORK = 2  # as if the batch were large\n"
        "large = [r.to_dict() for r in dobopt.simulate(batch)[0]]\n"
        "threads = sys.modules['dobopt.kernels'].kernel_parallel.signatures != []\n"
        "print(json.dumps([small, loaded, large, threads, sys.modules['numba'].get_num_threads()]))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    small, loaded, large, threads, cores = json.loads(done.stdout.splitlines()[-1])
    assert loaded is False and threads is (cores > 1)
    assert small == large and small[0]["peak_error_rad"] < small[1]["peak_error_rad"]  # two runs, not one twice


def test_what_the_compiled_module_cannot_read_is_refused():
    """``fits``: another dtype, dimension, layout or scalar type would be read wrongly by the module."""
    from dobopt.ahead import KERNEL_ARGS, fits

    good = [
        np.zeros((1,) * ndim, np.float64 if code == "f8" else np.int64) if ndim else (1.0 if code == "f8" else 1)
        for code, ndim in KERNEL_ARGS
    ]
    assert fits(tuple(good))
    for i, bad in [(15, np.zeros(1, np.int64)), (0, np.zeros((1, 2, 4))[:, :, ::2]), (0, np.zeros((1, 1))),
                   (12, np.int64(1)), (13, 1)]:  # fmt: skip
        args = list(good)
        args[i] = bad
        assert not fits(tuple(args)), i
    assert not fits(tuple(good[:-1]))


def test_a_failed_build_is_written_down_and_numbas_kernel_serves(monkeypatch, tmp_path):
    """Where the module cannot be built (no compiler), the failure is kept beside it and not tried again."""
    from dobopt import ahead

    def fail(name, path):
        calls.append(name)
        raise RuntimeError("no C compiler")

    calls = []
    loop = Loop(Problem(), "first-order", DESIGNS["first-order"])
    sc = PositionScenario(duration=0.5, load_start=0.1, load_end=0.2, error_window=(0.1, 0.3),
                          chatter_window=(0.0, 0.1)).scenarios(loop)[0][1]  # fmt: skip
    with monkeypatch.context() as patch:
        patch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
        patch.setattr(ahead, "_build", fail)
        ahead.kernel.cache_clear()
        try:
            assert ahead.kernel() is None and not ahead.compiled()
            ahead.kernel.cache_clear()
            assert ahead.kernel() is None and len(calls) == 1  # the .failed file stopped the second try
            (failed,) = tmp_path.glob("*.failed")
            assert "RuntimeError: no C compiler" in failed.read_text()
            with_numba = simulate([sc])[0][0]
        finally:
            ahead.kernel.cache_clear()
    assert ahead.kernel() is not None  # the suite's module again
    assert with_numba == simulate([sc])[0][0]


def test_runs_ahead_counts_every_run_of_a_validation_with_its_twin(monkeypatch):
    """The sine scenario runs each design at 6 frequencies, and validate adds an ideal-sensing twin to each:
    the batch that decides numba or not is 12 runs a design, not 1 (report used to count 1)."""
    import dobopt.simulate as sim

    monkeypatch.setattr(sim._ahead, "compiled", lambda: True)
    problem, kind = Problem(), SineScenario()
    runs = kind.scenarios(Loop(problem, "first-order", {"g_v": 500.0, "g_dis": 1000.0}))
    per_design = 2 * sum(sc.steps for _, sc in runs)
    assert len(runs) == 6
    most = (sim.SERIAL_WORK - 1) // per_design  # the most designs whose batch stays below SERIAL_WORK
    assert sim.runs_ahead(kind, problem, most) and not sim.runs_ahead(kind, problem, most + 1)


def test_designs_simulated_one_by_one_are_the_batch():
    """``design`` simulates each design in its own job: the figures of one batch of every family, bit for bit.

    A batch pads each controller and plant to its largest (the velocity-based controller has the most
    states, the lag adds a plant state); one design alone is not padded. The unstable design diverges.
    """
    from dobopt import Spec, TwoInertiaPlant
    from dobopt.designs import _fixed, validate

    for plant in (Problem().plant, TwoInertiaPlant(current_lag=1e-4, b_load=1e-5)):
        problem = dataclasses.replace(Problem(), plant=plant)
        designs = [_fixed(problem, f, f, p, Spec()) for f, p in [*DESIGNS.items(), ("first-order", {"g_v": 5000.0,
                   "g_dis": 15000.0})]]  # fmt: skip
        scenario = PositionScenario(duration=1.0, load_start=0.5, load_end=0.6, error_window=(0.5, 0.8),
                                    chatter_window=(0.1, 0.5))  # fmt: skip
        batch = [d.simulation for d in validate(designs, scenario)]
        alone = [validate([d], scenario)[0].simulation for d in designs]
        assert alone == batch
        assert any(r.diverged for r in batch) and not all(r.diverged for r in batch)
        assert all(r.encoder_chatter_nm is not None for r in batch if not r.diverged)  # the twins ran


def test_the_position_scenario_says_which_chatter_its_table_shows(capsys):
    """Quantised, simulate's first table has no chatter column (the encoder's table, against an ideal-sensing twin,
    has the figure the spec bounds) and the note says so; with ideal sensing its chatter column is the
    sample-to-sample figure the note describes."""
    from dobopt.cli import main

    for flags, has_column in (([], False), (["--no-quantise"], True)):
        assert main(["simulate", "--design", "first-order:g_v=500,g_dis=1200", *flags]) == 0
        out = capsys.readouterr().out
        header = out.splitlines()[1]
        note = next(line for line in out.splitlines() if line.startswith("sim: "))
        assert ("chatter" in header) == has_column, header
        assert ("sample-to-sample" in note) == has_column, note
        assert ("against the same run with ideal sensing" in note) == (not has_column), note
