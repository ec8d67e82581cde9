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

import dobopt
from dobopt import Implementation, Problem
from dobopt.plants import TwoInertiaPlant

TS = 2e-4  # the default sampling period [s]
# Heavy packages, imported where they are used: python-control (with scipy.signal and matplotlib), the
# solvers, the simulator's compiler, the report's plotting and the Monte Carlo run's cluster and store.
HEAVY = ("control", "cvxpy", "casadi", "numba", "matplotlib", "dask", "distributed", "pyarrow", "scipy")
# What ``dobopt design`` without --bound and the report needs none of (it uses casadi, scipy.linalg and the
# simulator's kernel compiled ahead of time, or numba where that cannot be built).
NOT_FOR_DESIGN = ("control", "cvxpy", "matplotlib", "dask", "distributed", "pyarrow", "scipy.signal", "scipy.optimize")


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
    """The realisation, the ZOH and the transfer functions, bit for bit those of control.c2d and control.ss2tf."""
    problem = PLANTS[name]
    sys_c = problem.plant.state_space(problem.nominal.ktn)
    for discrete in (True, False) if not sys_c.dt else (True,):
        ours = problem.plant_realisation(discrete)
        ref = control.c2d(sys_c, problem.implementation.ts, "zoh") if discrete and not sys_c.dt else sys_c
        for m in "ABCD":
            assert np.array_equal(getattr(ours, m), getattr(ref, m)), m
        assert ours.dt == ref.dt
        cols = ((slice(0, 1), 1.0), (slice(1, 2), -1.0))  # theta/u and theta/(-tau_l)
        for (num, den), (col, sign) in zip(problem.plant_polys(discrete), cols, strict=True):
            tf = control.ss2tf(control.ss(ref.A, sign * ref.B[:, col], ref.C, sign * ref.D[:, col], ref.dt))
            assert np.array_equal(num, tf.num[0][0]) and np.array_equal(den, tf.den[0][0])
