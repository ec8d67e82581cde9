"""Independent searches in worker processes: the same results as one after another, progress and errors back."""

import os
import subprocess
import sys
import types

import pytest

import dobopt
from dobopt import Problem, Spec, parallel
from dobopt.observers import FAMILIES, nesting_groups
from dobopt.solve import SolverSettings

FAMILIES_HERE = ["first-order", "conventional", "velocity-based"]  # two groups; the slow second-order left out


def _square(x, tick):
    tick(x)
    return x * x, os.getpid()


def _fail(tick):
    raise ValueError("spec.ms = 0.5 is out of range")


def test_jobs_run_in_other_processes_and_come_back_in_order():
    ticks = []
    jobs = [lambda tick, x=x: _square(x, tick) for x in range(5)]
    out = parallel.run(jobs, 2, ticks.append)
    assert [r[0] for r in out] == [x * x for x in range(5)]
    assert os.getpid() not in {r[1] for r in out}
    assert sorted(ticks) == list(range(5))


def test_one_worker_runs_the_jobs_here():
    out = parallel.run([lambda tick, x=x: _square(x, tick) for x in range(3)], 1)
    assert {r[1] for r in out} == {os.getpid()}


def test_an_error_in_a_job_is_raised_here():
    with pytest.raises(ValueError, match="spec.ms = 0.5"):
        parallel.run([_fail, lambda tick: _square(2, tick)], 2)


@pytest.mark.parametrize("why", ["daemon", "numba threads"])
def test_no_fork_where_it_is_unsafe(monkeypatch, why):
    if why == "daemon":
        monkeypatch.setattr(parallel.multiprocessing, "current_process", lambda: types.SimpleNamespace(daemon=True))
    else:
        monkeypatch.setitem(sys.modules, "numba.np.ufunc.parallel", types.SimpleNamespace(_is_initialized=True))
    out = parallel.run([lambda tick, x=x: _square(x, tick) for x in range(2)], 2)
    assert {r[1] for r in out} == {os.getpid()}


def test_nested_families_stay_in_one_group():
    groups = nesting_groups(list(FAMILIES))
    assert sorted(n for g in groups for n in g) == sorted(FAMILIES)
    assert ["conventional", "first-order"] in groups  # the contained family first: its optimum is a known design
    assert all(len(g) == 1 for g in groups if "conventional" not in g)
    assert groups[0] in (["second-order"], ["velocity-based"])  # three parameters: the longer searches first


def test_design_in_two_processes_is_the_design_in_one():
    spec = Spec(noise_bound_db=-20)
    stages = []
    one = dobopt.design(Problem(), spec, FAMILIES_HERE, include_baselines=False)
    two = dobopt.design(
        Problem(), spec, FAMILIES_HERE, include_baselines=False, settings=SolverSettings(workers=2),
        progress=lambda what, done, total: stages.append((what, done, total)),
    )  # fmt: skip
    assert [(d.name, d.status, d.params) for d in two.designs] == [(d.name, d.status, d.params) for d in one.designs]
    assert [d.evaluation.disturbance_db for d in two.designs] == [d.evaluation.disturbance_db for d in one.designs]
    assert [s[1] for s in stages] == [0, 1, 2] and all(s[2] == 3 for s in stages)


def test_tradeoff_in_two_processes_is_the_tradeoff_in_one():
    ticks = []
    one = dobopt.tradeoff(Problem(), Spec(), "-30dB,-20dB", FAMILIES_HERE)
    two = dobopt.tradeoff(
        Problem(), Spec(), "-30dB,-20dB", FAMILIES_HERE, settings=SolverSettings(workers=2),
        progress=lambda done, total: ticks.append((done, total)),
    )  # fmt: skip
    assert one.to_dict(timing=False) == two.to_dict(timing=False)
    assert ticks == [(k, 6) for k in range(1, 7)]


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, 10**6])
def test_bad_workers_name_the_setting(bad):
    with pytest.raises(ValueError, match="settings.workers"):
        SolverSettings(workers=bad)


def test_cli_bad_workers_is_one_line_and_exit_2():
    cmd = [sys.executable, "-m", "dobopt.cli", "design", "--noise-bound", "-20dB", "--workers", "0"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 2
    line = "dobopt: error: --workers = 0 is out of range: allowed integers in [1, 256]"
    assert out.stderr.strip().splitlines() == [line]
