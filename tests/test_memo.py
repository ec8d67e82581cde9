"""The search's caches (``dobopt.memo``): keyed on every input that matters, never stale.

A cached scan or NLP must be exactly what a fresh computation gives for the
same inputs, and a different problem, spec or box must never get another's.
"""

import dataclasses

import control
import numpy as np
import pytest

from dobopt.memo import freeze, memoise
from dobopt.model import Problem
from dobopt.observers import get_family
from dobopt.optimize import Nlp, default_grid
from dobopt.scan import _scan, scan_box
from dobopt.solve import search_box
from dobopt.spec import Spec

FAMILY = get_family("first-order")
PROBLEM = Problem()
SPEC = Spec(noise_bound_db=-20).resolve(PROBLEM.implementation)
RTOL = 1e-12  # the same solver numbers: equal to rounding
OTHER = dataclasses.replace(PROBLEM, plant=dataclasses.replace(PROBLEM.plant, j=2 * PROBLEM.plant.j))


def test_freeze_keys_values_not_identities():
    assert freeze(Spec(bounds={"g_v": (1.0, 2.0), "g_dis": (3.0, 4.0)})) == freeze(
        Spec(bounds={"g_dis": (3.0, 4.0), "g_v": (1.0, 2.0)})
    )
    assert freeze(Problem()) == freeze(Problem())
    assert freeze(PROBLEM) != freeze(OTHER)
    assert freeze(np.array([1.0, 2.0])) == freeze(np.array([1.0, 2.0]))
    assert freeze(np.array([1.0, 2.0])) != freeze(np.array([1.0, 2.5]))
    assert freeze((1, 2)) != freeze([1, 2])


@pytest.mark.parametrize("value", [control.tf([1], [1, 1]), {"a": [object()]}, bytearray(b"x")])
def test_what_could_change_is_never_cached(value):
    calls = []

    @memoise(maxsize=4)
    def f(x):
        calls.append(x)
        return len(calls)

    with pytest.raises(TypeError):
        freeze(value)
    assert (f(value), f(value)) == (1, 2)  # computed each time
    assert (f(3.0), f(3.0), f(4.0)) == (3, 3, 4)


def _scan_of(problem, spec):
    box = search_box(FAMILY, problem, spec)
    return scan_box(problem, FAMILY, spec, box, 16, None, (), 96)


def _assert_same_scan(a, b):
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


def test_a_cached_scan_is_the_fresh_one_and_keyed_on_the_problem_and_spec():
    _scan.cache_clear()
    first = _scan_of(PROBLEM, SPEC)
    again = _scan_of(PROBLEM, dataclasses.replace(SPEC, noise_bound_db=-35.0))  # the bound is not used
    assert again is first and _scan.cache_info().hits == 1
    assert not first.disturbance_db.flags.writeable
    box = search_box(FAMILY, PROBLEM, SPEC)
    fresh = _scan.__wrapped__(PROBLEM, FAMILY, SPEC, box, 16, {}, (), 96)
    _assert_same_scan(first, fresh)
    for problem, spec in ((OTHER, SPEC), (PROBLEM, dataclasses.replace(SPEC, disturbance_band=(1.0, 50.0)))):
        other = _scan_of(problem, spec)
        assert other is not first
        box = search_box(FAMILY, problem, spec)
        _assert_same_scan(other, _scan.__wrapped__(problem, FAMILY, spec, box, 16, {}, (), 96))
        assert not np.array_equal(other.disturbance_db, first.disturbance_db)


def test_an_nlp_shares_its_solver_only_with_an_equal_structure():
    grid = default_grid(SPEC, PROBLEM.implementation.nyquist)
    box = search_box(FAMILY, PROBLEM, SPEC)
    a = Nlp(PROBLEM, FAMILY, SPEC, grid, box)
    b = Nlp(PROBLEM, FAMILY, dataclasses.replace(SPEC, noise_bound_db=-30.0), grid, box)
    assert a._solvers is b._solvers  # the bound enters the constraint bounds alone
    assert not np.array_equal(a._ubg, b._ubg)
    c = Nlp(OTHER, FAMILY, SPEC, grid, search_box(FAMILY, OTHER, SPEC))
    assert c._solvers is not a._solvers and c._nlp is not a._nlp
    # The shared solver gives what a solver built for this NLP alone gives.
    start = {"g_v": 800.0, "g_dis": 900.0}
    shared = b.solve(start)
    alone = Nlp(PROBLEM, FAMILY, dataclasses.replace(SPEC, noise_bound_db=-30.0), grid, box)
    alone._solvers = {}
    fresh = alone.solve(start)
    assert shared.return_status == fresh.return_status
    values = [[r.params[p] for p in alone.free] for r in (shared, fresh)]
    np.testing.assert_allclose(*values, rtol=RTOL)
