"""Problem files: the shipped default equals the built-in one; parsing round-trips."""

from pathlib import Path

import pytest

from dobopt import Problem, Spec, load_problem
from dobopt.problems import parse_problem, problem_to_dict

ROOT = Path(__file__).resolve().parents[1]


def test_builtin_default_equals_the_paper_position_file():
    from_file = load_problem(ROOT / "problems" / "paper-position.toml")
    builtin = load_problem(None)
    assert from_file.problem == builtin.problem == Problem()
    assert from_file.spec(noise_bound="-20dB") == builtin.spec(noise_bound="-20dB") == Spec(noise_bound_db=-20.0)


def test_paper_values():
    p = load_problem(ROOT / "problems" / "paper-position.toml").problem
    assert (p.plant.j, p.controller.kp, p.controller.kv) == (2.72e-5, 1600.0, 80.0)
    assert (p.implementation.ts, p.implementation.counts_per_rev) == (2e-4, 2000)


def test_every_problem_file_loads():
    files = sorted((ROOT / "problems").glob("*.toml"))
    assert files
    for f in files:
        load_problem(f)


def test_cli_values_override_the_file(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('[spec]\nnoise_bound = "-30dB"\nms = "6dB"\n[bounds]\ng_v = ["100rad/s", "2000rad/s"]\n')
    pf = load_problem(f)
    assert pf.spec().noise_bound_db == -30.0
    assert pf.spec(noise_bound="-10dB").noise_bound_db == -10.0
    assert pf.spec().ms == pytest.approx(10**0.3)
    assert pf.spec().bounds == {"g_v": (100.0, 2000.0)}


def test_malformed_toml_and_missing_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[plant\nj = 1")
    with pytest.raises(ValueError, match="malformed TOML"):
        load_problem(f)
    with pytest.raises(ValueError, match="cannot read"):
        load_problem(tmp_path / "absent.toml")


def test_problem_to_dict_has_every_field():
    d = problem_to_dict(Problem())
    assert d["implementation"]["method"] == "tustin"
    assert d["plant"] == {"model": "inertia", "j": 2.72e-5, "kt": 1.0, "b": 0.0, "current_lag": 0.0}
    assert parse_problem(d).problem == Problem()


def test_builtin_scenarios_equal_the_file():
    from dobopt.scenarios import ScenarioSet

    assert load_problem(ROOT / "problems" / "paper-position.toml").scenarios == ScenarioSet()
    p = ScenarioSet().position
    assert (p.offset, p.amplitude, p.omega, p.load, p.load_start, p.load_end, p.duration) == (
        -0.5,
        0.5,
        2.0,
        0.05,
        7.0,
        7.5,
        10.0,
    )
