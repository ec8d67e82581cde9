"""Problem files: TOML describing the plant, controller, implementation and spec.

Sections ``[plant]``, ``[nominal]``, ``[controller]``, ``[implementation]``
hold the fields of the dataclasses in ``dobopt.model`` (SI units); ``[spec]``
and ``[bounds]`` hold specification values as users write them ("-20dB",
"3000rad/s:nyquist"); ``[scenario.position]``, ``[scenario.sine]`` and
``[scenario.step]`` the validation scenarios (``dobopt.scenarios``);
``[robust]`` a robust set (``dobopt.robust``); ``[montecarlo]`` the
variations of a Monte Carlo validation (``dobopt.montecarlo_settings``).
Unknown sections or keys are errors, so a typo never silently falls back to a
default.
"""

from __future__ import annotations

import dataclasses
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from .checks import check_type
from .model import Implementation, Nominal, Outer, Problem
from .montecarlo_settings import MonteCarloSettings, check_settings, parse_montecarlo
from .plants import plant_from_table
from .robust import RobustSet, parse_robust
from .scenarios import ScenarioSet, parse_scenarios
from .spec import SPEC_KEYS, Spec, spec_from_settings

__all__ = ["ProblemFile", "load_problem", "parse_problem", "problem_to_dict", "DEFAULT_PROBLEM_NAME"]

DEFAULT_PROBLEM_NAME = "paper-position (built in)"
SECTIONS = {"nominal": Nominal, "controller": Outer, "implementation": Implementation}


@dataclass(frozen=True)
class ProblemFile:
    """A parsed problem file: the problem and the spec settings it carries."""

    problem: Problem
    settings: dict = field(default_factory=dict)
    source: str = DEFAULT_PROBLEM_NAME
    scenarios: ScenarioSet = field(default_factory=ScenarioSet)
    robust: RobustSet | None = None
    montecarlo: MonteCarloSettings | None = None

    def spec(self, **overrides) -> Spec:
        """The file's spec with command-line values (not None) taking precedence."""
        merged = {**self.settings, **{k: v for k, v in overrides.items() if v is not None}}
        return spec_from_settings(merged, self.problem)


def parse_problem(data: dict, source: str = "<dict>") -> ProblemFile:
    """Problem and spec settings from a parsed TOML document."""
    check_type("data", data, Mapping, "a parsed TOML document (a mapping of sections)")
    unknown = sorted(set(data) - set(SECTIONS) - {"plant", "spec", "bounds", "scenario", "robust", "montecarlo"})
    if unknown:
        allowed = ", ".join(["plant", *SECTIONS, "spec", "bounds", "scenario", "robust", "montecarlo"])
        raise ValueError(f"{source}: unknown section [{', '.join(unknown)}]; allowed: {allowed}")
    for name in ("plant", *SECTIONS, "spec", "bounds", "scenario", "robust", "montecarlo"):
        if not isinstance(data.get(name, {}), dict):
            raise ValueError(f"{source}: {name} must be a table [{name}]")
    for name, table in data.get("scenario", {}).items():
        if name != "validate" and not isinstance(table, dict):
            raise ValueError(f"{source}: scenario.{name} must be a table [scenario.{name}]")
    parts = {"plant": plant_from_table(data.get("plant", {}), source)}
    for name, cls in SECTIONS.items():
        table = data.get(name, {})
        if not isinstance(table, dict):
            raise ValueError(f"{source}: {name} must be a table [{name}]")
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(table) - names)
        if bad:
            raise ValueError(f"{source}: unknown key {name}.{', '.join(bad)}; allowed: {', '.join(sorted(names))}")
        parts[name] = cls(**table)
    settings = dict(data.get("spec", {}))
    if "bounds" in data and "bounds" in settings:
        raise ValueError(f"{source}: the search box is given twice, as [bounds] and as spec.bounds: give one")
    if "bounds" in data:
        settings["bounds"] = data["bounds"]
    bad = sorted(set(settings) - set(SPEC_KEYS))
    if bad:
        raise ValueError(f"{source}: unknown key spec.{', '.join(bad)}; allowed: {', '.join(SPEC_KEYS)}")
    scenarios = parse_scenarios(data.get("scenario", {}), source)
    given = [n for n in data.get("scenario", {}) if n != "validate"]
    scenarios.check(parts["implementation"].ts, given)  # durations against the sampling period, before any work
    robust = parse_robust(data["robust"], source) if "robust" in data else None
    problem, mc = Problem(**parts), None
    spec_from_settings(settings, problem)  # validate now, so errors name the file
    if robust is not None:
        robust.members(problem)  # the ranges against this plant's model now, so errors name the file
    if "montecarlo" in data:
        mc = parse_montecarlo(data["montecarlo"], source)
        check_settings(mc, problem, scenarios.get(mc.scenario))
    return ProblemFile(problem, settings, source, scenarios, robust, mc)


def load_problem(path: str | Path | None = None) -> ProblemFile:
    """Read a problem file; ``None`` gives the built-in default (the paper's position control)."""
    if path is None:
        return ProblemFile(Problem(), {}, DEFAULT_PROBLEM_NAME)
    p = Path(check_type("path", path, (str, os.PathLike), "a file name (str or path) or None"))
    if str(path) == "":
        raise ValueError("problem file '': give a file name (or none, for the built-in problem)")
    if p.exists() and not p.is_dir() and not p.is_file():  # a FIFO would block the read, a device never end
        raise ValueError(f"problem file {str(p)!r}: not a regular file")
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"problem file {str(p)!r}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"problem file {str(p)!r}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at {exc.start})"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"problem file {str(p)!r}: malformed TOML ({exc})") from None
    if not data:  # likely the wrong file: the built-in problem is what no file at all gives
        raise ValueError(
            f"problem file {str(p)!r}: no tables in it; write [plant], [implementation], ... (as in problems/),"
            " or give no file for the built-in problem"
        )
    try:
        return parse_problem(data, str(p))
    except ValueError as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith(str(p)) else f"{p}: {msg}") from None
    except (TypeError, IndexError, KeyError) as exc:  # a value of the wrong shape deep in a table
        raise ValueError(f"{p}: a value has the wrong type or length ({exc})") from None


def problem_to_dict(problem: Problem) -> dict:
    """Every value of the problem, for JSON output."""
    return {"plant": problem.plant.to_dict(), **{name: dataclasses.asdict(getattr(problem, name)) for name in SECTIONS}}
