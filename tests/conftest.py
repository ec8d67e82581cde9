"""Shared fixtures: the default problem and one design run reused by many tests."""

import pytest

from dobopt import Problem, Spec, design


@pytest.fixture(scope="session")
def problem():
    return Problem()


@pytest.fixture(scope="session")
def default_report(problem):
    """``dobopt.design`` on the built-in problem at -20 dB, computed once."""
    return design(problem, Spec(noise_bound_db=-20.0))
