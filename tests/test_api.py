"""The public surface: top-level verbs, properties, problem variation, the design notes the docstrings cite."""

import dataclasses
import importlib
import re
import sys
from pathlib import Path

import pytest

import dobopt
from dobopt import Implementation, Loop, Problem
from dobopt.simulate import Disturbance, Scenario

ROOT = Path(__file__).resolve().parents[1]
VERBS = {
    "design": "dobopt.designs.design",
    "simulate": "dobopt.simulate.simulate",
    "tradeoff": "dobopt.tradeoff.tradeoff",
    "bound": "dobopt.bound.bound",
    "write_report": "dobopt.report.write_report",
    "export": "dobopt.export.export_design",
}


def test_every_public_name_resolves():
    for name in dobopt.__all__:
        assert getattr(dobopt, name) is not None, name
    assert set(VERBS) <= set(dobopt.__all__) and set(VERBS) <= set(dir(dobopt))
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        dobopt.simulat  # noqa: B018


def test_verbs_are_callable_whatever_was_imported_first():
    """The import system sets ``dobopt.simulate`` to the module whenever it loads it; the lazy attribute
    gives the same module: so the verb must be the module itself, callable as the function."""
    for name, path in VERBS.items():
        module, _, attr = path.rpartition(".")
        fn = getattr(importlib.import_module(module), attr)
        verb = getattr(dobopt, name)
        if name in ("design", "write_report"):
            assert verb is fn
        else:
            assert verb is sys.modules[f"dobopt.{name}"] and callable(verb)
            assert verb.__call__.__doc__ == fn.__doc__
    assert dobopt.simulate.Scenario is Scenario


def test_simulate_verb_is_the_simulator():
    loop = Loop(Problem(), "first-order", {"g_v": 767.2, "g_dis": 1034.0})
    run = Scenario(loop, 300, disturbance=Disturbance(step=(0.05, 50)), quantise=False)
    assert dobopt.simulate([run])[0] == dobopt.simulate.simulate([run])[0]


@pytest.fixture(scope="module")
def baselines_only():
    """The paper's fixed designs, certified at a loose bound (no search: cheap)."""
    return dobopt.design(spec=dobopt.Spec(noise_bound_db=-15.0), families=[])


def test_best_and_best_conventional_are_properties(baselines_only):
    report = baselines_only
    feasible = [d for d in report.designs if d.meets_spec]
    conventional = [d for d in feasible if d.family == "conventional"]
    assert len(feasible) > len(conventional) >= 1
    assert report.best is min(feasible, key=lambda d: d.evaluation.disturbance_db)
    assert report.best_conventional is min(conventional, key=lambda d: d.evaluation.disturbance_db)
    assert report.best_conventional.name == "paper-conventional"
    assert report.best.name != report.best_conventional.name


def test_export_takes_a_design(baselines_only):
    d = baselines_only.best
    assert dobopt.export(d) == dobopt.export(d.loop())
    bad = dataclasses.replace(d, params={})
    with pytest.raises(ValueError, match="has no parameters"):
        dobopt.export(bad)


def test_replace_reaches_nested_fields_by_name():
    base = Problem()
    nested = dataclasses.replace(
        base,
        implementation=dataclasses.replace(base.implementation, counts_per_rev=2**20, delay=1),
        controller=dataclasses.replace(base.controller, kp=2500.0),
    )
    assert base.replace(counts_per_rev=2**20, delay=1, kp=2500.0) == nested
    assert base.replace({"implementation.counts_per_rev": 2**20, "implementation.delay": 1}, kp=2500.0) == nested
    # a whole part, then its fields; the fields of the new part's own type
    two = dobopt.TwoInertiaPlant(stiffness=10.0)
    changed = base.replace(plant=two, stiffness=30.0, implementation=Implementation(ts=1e-4), delay=2)
    assert changed.plant == dataclasses.replace(two, stiffness=30.0)
    assert changed.implementation == Implementation(ts=1e-4, delay=2)
    assert base == Problem()  # a copy: nothing changed in place


@pytest.mark.parametrize(
    "changes, error, message",
    [
        ({"encoder_counts": 2**20}, ValueError, r"unknown field 'encoder_counts'; allowed: .*counts_per_rev"),
        ({"stiffness": 30.0}, ValueError, r"unknown field 'stiffness'"),  # not a field of an inertia plant
        ({"nominal.kp": 1.0}, ValueError, r"unknown field 'nominal.kp'"),
        ({"counts_per_rev": 0}, ValueError, r"implementation.counts_per_rev = 0 is out of range"),
        ({"kp": -1.0}, ValueError, r"controller.kp = -1.0 is out of range"),
        ({"method": "euler"}, ValueError, r"implementation.method = 'euler' is not allowed: one of tustin, backward"),
    ],
)
def test_replace_names_the_bad_field(changes, error, message):
    with pytest.raises(error, match=message):
        Problem().replace(changes)


def test_replace_refuses_a_non_mapping():
    with pytest.raises(TypeError, match="changes must be a mapping"):
        Problem().replace([("kp", 1.0)])


def test_design_notes_are_in_the_repository():
    """Every docs/*.md cited in docstrings, tests, benchmarks or the README exists; the old notes file is not cited."""
    sources = [*ROOT.glob("dobopt/*.py"), *ROOT.glob("tests/*.py"), *ROOT.glob("benchmarks/*.py"), ROOT / "README.md"]
    cited = set()
    for path in sources:
        text = path.read_text(encoding="utf-8")
        assert "DESIGN" + ".md" not in text, path
        cited |= set(re.findall(r"docs/([\w-]+\.md)", text))
    assert {"model.md", "conventions.md", "nlp.md", "certification.md", "search.md"} <= cited
    for name in cited:
        assert (ROOT / "docs" / name).is_file(), name
