"""Margin limits imposed exactly: the optimum under a gain or phase margin is not the sensitivity circle's.

The circle ``|1+L| >= r`` at every frequency implies the margins (sufficient,
not necessary), so the circle's optimum is a feasible design under the margin
spec: the search's result must be at least as good. And an ``optimal`` result
is no worse than the independent brute force (``dobopt.reference``) under the
same spec.
"""

import dataclasses

import pytest

from dobopt import Loop, Spec, evaluate, optimise
from dobopt.corpus import random_problems
from dobopt.model import Implementation, Nominal, Outer, Problem
from dobopt.plants import TwoInertiaPlant
from dobopt.reference import brute_force
from dobopt.solve import Status

AGREE_DB = 0.01

# The belt axis of the global-search issue: two-inertia, one sample of delay, a current lag, Jn 20 % low.
BELT = Problem(
    TwoInertiaPlant(7.0e-5, 5.0e-5, 103.6, 2.2e-3, 1e-5, 2e-5, 1.0, 2e-4),
    Nominal(0.96e-4, 1.0),
    Outer(5625.0, 150.0),
    Implementation(ts=125e-6, method="tustin", delay=1, counts_per_rev=131072, torque_limit=1.9),
)
CASES = [
    ("belt, GM >= 10 dB", BELT, Spec(gain_margin_db=10.0)),
    ("belt, PM >= 40 deg", BELT, Spec(phase_margin_deg=40.0)),
    *(
        (c.label, c.problem, dataclasses.replace(c.spec, phase_margin_deg=35.0, gain_margin_db=8.0))
        for c in random_problems(12, seed=7)[:2]
    ),
]


@pytest.mark.parametrize("label, problem, spec", CASES, ids=[c[0].split(",")[0] for c in CASES])
def test_margin_optimum_beats_the_sensitivity_circle(label, problem, spec):
    d = optimise(problem, "first-order", spec)
    circle_spec = Spec(noise_bound_db=spec.noise_bound_db, ms=spec.effective_ms(), noise_band=spec.noise_band)
    circle = optimise(problem, "first-order", circle_spec)
    if circle.meets_spec:
        ev = evaluate(Loop(problem, "first-order", circle.params), spec)
        assert ev.meets_spec  # the circle implies the margins
        assert d.meets_spec and d.evaluation.disturbance_db <= ev.disturbance_db + AGREE_DB, label
    if d.meets_spec:
        assert evaluate(Loop(problem, "first-order", d.params), spec).meets_spec
        ref = brute_force(problem, "first-order", spec, points=32, frequencies=600)
        if d.status == Status.OPTIMAL and ref.evaluation is not None:
            assert d.evaluation.disturbance_db <= ref.disturbance_db + AGREE_DB, label


def test_the_belt_axis_gains_from_exact_margins():
    """The numbers of the issue's kind: under GM >= 10 dB the circle's optimum is far from the margin's."""
    spec = Spec(gain_margin_db=10.0)
    d = optimise(BELT, "first-order", spec)
    circle = optimise(BELT, "first-order", Spec(ms=spec.effective_ms()))
    assert d.meets_spec and circle.meets_spec
    assert d.evaluation.disturbance_db < circle.evaluation.disturbance_db - 3.0
    assert d.evaluation.gain_margin_db >= 10.0 - 1e-6
