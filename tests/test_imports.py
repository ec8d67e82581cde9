"""What ``import dobopt`` and ``dobopt design`` load, and the numbers that let them skip python-control.

The import checks run in fresh interpreters (``sys.modules`` of the test
process holds everything the suite imported); they check which packages are
loaded, never how long it takes (``benchmarks/cli_speed.py`` times it).
"""

import json
import subprocess
import sys

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

import dobopt
from dobopt import Implementation, Problem
from dobopt.plants import TwoInertiaPlant

TS = 2e-4  # the default sampling period [s]
EPS = np.finfo(float).eps
ZOH_EPS = 32  # numpy's and scipy's ZOH exponentials: apart by at most this many eps of the largest entry (20 seen)
# Heavy packages, imported where they are used: python-control (with scipy.signal and matplotlib), the
# solvers, the simulator's compiler, the report's plotting and the Monte Carlo run's cluster and store.
HEAVY = ("control", "cvxpy", "casadi", "numba", "matplotlib", "dask", "distributed", "pyarrow", "scipy")
# What ``dobopt design`` without --bound and the report needs none of (it uses casadi, numpy and the
# simulator's kernel compiled ahead of time, or numba where that cannot be built).
NOT_FOR_DESIGN = ("control", "cvxpy", "matplotlib", "dask", "distributed", "pyarrow", "scipy")


def _loaded(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; it ends by printing ``json.dumps(result)``."""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True)
    return json.loads(run.stdout.strip().splitlines()[-1])


_PACKAGES = "sorted(m for m in sys.modules if m in names or m.split('.')[0] in names)"


def test_import_dobopt_loads_no_heavy_package():
    out = _loaded(
        f"import json, sys\nimport dobopt\nnames = {HEAVY!r}\n"
        "ours = [m for m in sys.modules if m.split('.')[0] == 'dobopt']\n"
        f"print(json.dumps({{'loaded': {_PACKAGES}, 'dobopt': sorted(ours)}}))"
    )
    assert out["loaded"] == []
    assert out["dobopt"] == ["dobopt"]  # no submodule either: each is imported on first use of its names


def test_public_names_resolve_lazily_and_completely():
    assert set(dobopt.__all__) == set(dobopt._LAZY)
    assert set(dobopt.__all__) <= set(dir(dobopt))
    for name in dobopt.__all__:
        value = getattr(dobopt, name)
        module, attr = dobopt._LAZY[name]
        defining = sys.modules[f"dobopt.{module}"]
        assert (defining if attr is None else getattr(defining, attr)) is value
    with pytest.raises(AttributeError, match="no_such_name"):
        dobopt.no_such_name  # noqa: B018


def test_design_command_loads_only_what_it_needs():
    """A whole first-order design with its simulation: no python-control, cvxpy, plotting or dask, nor numba.

    One worker, so that the simulation runs in this process too (with more and no kernel compiled ahead of
    time, it runs in a standby child). The kernel compiled ahead of time (``dobopt.ahead``) loads no numba.
    """
    from dobopt import ahead

    assert ahead.kernel() is not None  # built (by this test if no other did)
    code = f"""
import contextlib, io, json, sys
from dobopt.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    code = main(["design", "--noise-bound", "-20dB", "--family", "first-order", "--no-baselines", "--workers", "1"])
names = {NOT_FOR_DESIGN!r}
loaded = {_PACKAGES}
numba = sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite'))
import dobopt.montecarlo  # the submodule, loaded before its public name is looked up
import dobopt
same = dobopt.montecarlo is sys.modules["dobopt.montecarlo"].montecarlo
print(json.dumps({{"code": code, "text": out.getvalue(), "loaded": loaded, "numba": numba, "same": same}}))
"""
    out = _loaded(code)
    assert out["code"] == 0
    assert "first-order" in out["text"] and "sim peak" in out["text"]
    assert out["numba"] == []  # the simulation ran ("sim peak"), in the kernel compiled ahead of time
    assert out["loaded"] == []
    assert out["same"]  # ``dobopt.montecarlo`` is the function, as when __init__ imported it eagerly


def test_commands_that_never_simulate_load_no_numba():
    """The trade-off and bound commands' modules (problem files included) import the simulator's compiler nowhere."""
    out = _loaded(
        "import json, sys\nimport dobopt.cli, dobopt.problems, dobopt.tradeoff, dobopt.bound, dobopt.simulate\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite'))))"
    )
    assert out == []


PLANTS = {
    "inertia": Problem(),
    "two-inertia, lag": Problem(plant=TwoInertiaPlant(current_lag=1e-4, b_load=1e-5)),
    "lti continuous": Problem(plant=control.tf([3.0e4], [1.0, 20.0, 0.0])),
    "lti discrete, one input": Problem(plant=control.c2d(control.tf([3.0e4], [1.0, 20.0, 0.0]), TS)),
    "backward, delay": Problem(implementation=Implementation(method="backward", delay=2)),
}


@pytest.mark.parametrize("name", PLANTS)
def test_plant_numbers_are_python_controls(name):
    """The realisation and the ZOH those of control.c2d (to ZOH_EPS), the transfer functions control.ss2tf's.

    The ZOH's exponential is numpy's (``dobopt.model.expm``), not scipy's: the two agree to about 1 eps of
    the largest entry, not bit for bit. The transfer functions are ``control.ss2tf`` of the same matrices,
    bit for bit.
    """
    problem = PLANTS[name]
    sys_c = problem.plant.state_space(problem.nominal.ktn)
    for discrete in (True, False) if not sys_c.dt else (True,):
        ours = problem.plant_realisation(discrete)
        ref = control.c2d(sys_c, problem.implementation.ts, "zoh") if discrete and not sys_c.dt else sys_c
        for m in "AB":
            theirs = getattr(ref, m)
            assert_allclose(getattr(ours, m), theirs, rtol=0, atol=ZOH_EPS * EPS * np.abs(theirs).max(), err_msg=m)
        for m in "CD":
            assert np.array_equal(getattr(ours, m), getattr(ref, m)), m
        assert ours.dt == ref.dt
        cols = ((slice(0, 1), 1.0), (slice(1, 2), -1.0))  # theta/u and theta/(-tau_l)
        for (num, den), (col, sign) in zip(problem.plant_polys(discrete), cols, strict=True):
            tf = control.ss2tf(control.ss(ours.A, sign * ours.B[:, col], ours.C, sign * ours.D[:, col], ours.dt))
            assert np.array_equal(num, tf.num[0][0]) and np.array_equal(den, tf.den[0][0])


def test_expm_is_scipys_over_the_corpus():
    """numpy's matrix exponential of every corpus plant's ZOH matrix, at ts and ts/4, is scipy's to ZOH_EPS."""
    from scipy.linalg import expm as scipy_expm

    from dobopt.corpus import random_problems, resonant_problems
    from dobopt.model import expm

    cases = [cp.problem for cp in (*random_problems(50, 2026), *resonant_problems(20))]
    for problem in cases:
        sys_c = problem.plant.realisation(problem.nominal.ktn)
        n, m = sys_c.B.shape
        em = np.vstack((np.hstack((sys_c.A, sys_c.B)), np.zeros((m, n + m))))
        for dt in (problem.implementation.ts, problem.implementation.ts / 4):
            theirs = scipy_expm(dt * em)
            assert_allclose(expm(dt * em), theirs, rtol=0, atol=ZOH_EPS * EPS * np.abs(theirs).max())


def test_expm_of_an_inertia_is_the_closed_form():
    """A rigid inertia's ZOH is the exact series (the matrix is nilpotent): every entry to 4 eps."""
    from dobopt.model import expm

    rng = np.random.default_rng(13)
    for _ in range(500):
        j, kt, ts = 10 ** rng.uniform(-6, -2), 10 ** rng.uniform(-1.5, 0.5), 10 ** rng.uniform(-5, -2)
        em = np.zeros((4, 4))
        em[0, 1], em[1, 2], em[1, 3] = 1.0, kt / j, -1.0 / j
        exact = np.array([[1.0, ts, kt * ts**2 / (2 * j), -(ts**2) / (2 * j)], [0.0, 1.0, kt * ts / j, -ts / j]])
        assert_allclose(expm(ts * em)[:2], exact, rtol=4 * EPS, atol=0)
