"""The paper's validation scenarios, and their metrics.

- ``position`` (paper section V-B): ``theta_cmd = offset + amplitude*cos(omega*t)``
  with acceleration feedforward, a load pulse ``load`` Nm for
  ``load_start <= t < load_end``; peak and RMS error in the disturbance window,
  chatter (RMS torque noise) before the pulse.
- ``sine`` (paper Fig. 11): a sinusoidal load at each of ``frequencies_hz``;
  peak and RMS error after ``settle`` seconds.
- ``step``: a load step; peak error after it, steady-state error at the end.
- ``bilateral`` (paper section V-C): master and slave, ``dobopt.bilateral``.

Times are given in seconds and turned into integer step indices once
(``round(t/ts)``), so float time cannot move a window's edge.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from .bilateral import BilateralScenario
from .checks import check_fields, check_pair, check_range
from .loop import Loop
from .simulate import Disturbance, Reference, Scenario, Windows, duration_steps, simulate

__all__ = ["PositionScenario", "SineScenario", "StepScenario", "ScenarioSet", "SCENARIOS", "parse_scenarios"]


MAX_FREQUENCIES = 100  # sine runs per design: bounds the work with the duration


def _steps(t: float, ts: float) -> int:
    return int(round(t / ts))


def _positive(obj, *names, prefix):
    for n in names:
        check_range(f"{prefix}.{n}", getattr(obj, n), 0, math.inf, lo_open=True, hi_open=True)


class _Timed:
    """What every scenario shares: its number of samples, with the duration checked against the work limit."""

    def steps(self, ts: float) -> int:
        """Samples of the scenario at ``ts``; ValueError naming the duration and its range if too many."""
        return duration_steps(f"scenario.{self.name}.duration", self.duration, ts)

    def window(self, name: str, ts: float) -> tuple[int, int]:
        """The window ``name`` [s] as sample indices; ValueError naming it if it holds no sample at ``ts``."""
        a, b = getattr(self, name)
        first, end = _steps(a, ts), _steps(b, ts)
        if first >= end:
            raise ValueError(
                f"scenario.{self.name}.{name} = [{a:g}, {b:g}] s holds no sample at ts = {ts:g} s:"
                f" make it at least {ts:g} s long"
            )
        return first, end


@dataclass(frozen=True)
class PositionScenario(_Timed):
    """Position control with a load pulse (paper section V-B) [rad, rad/s, Nm, s]."""

    offset: float = -0.5
    amplitude: float = 0.5
    omega: float = 2.0
    load: float = 0.05
    load_start: float = 7.0
    load_end: float = 7.5
    error_window: tuple[float, float] = (7.0, 8.0)
    chatter_window: tuple[float, float] = (1.0, 7.0)
    duration: float = 10.0

    name = "position"

    def __post_init__(self):
        check_fields(self, "scenario.position")
        _positive(self, "duration", prefix="scenario.position")
        for w in ("error_window", "chatter_window"):
            check_pair(f"scenario.position.{w}", getattr(self, w))
        if not 0 <= self.load_start <= self.load_end <= self.duration:
            raise ValueError("scenario.position: need 0 <= load_start <= load_end <= duration")
        for w in ("error_window", "chatter_window"):
            a, b = getattr(self, w)
            if not 0 <= a < b <= self.duration:
                raise ValueError(f"scenario.position.{w} = [{a}, {b}] must satisfy 0 <= start < end <= duration")

    def steps(self, ts: float) -> int:
        """Samples at ``ts``; ValueError naming the duration if too many, or a window that holds no sample."""
        n = super().steps(ts)
        for w in ("error_window", "chatter_window"):
            self.window(w, ts)
        return n

    def describe(self, quantise: bool = True, twins: bool = False) -> str:
        """One line saying what the figures of a run mean; ``twins``: the run had an ideal-sensing twin, so its
        chatter is the encoder's (against the twin), not the sample-to-sample figure."""
        sensing = "quantised" if quantise else "ideal-sensing"
        window = f"{self.chatter_window[0]:g}-{self.chatter_window[1]:g}"
        return (
            f"{sensing} position control, {self.load:g} Nm load for {self.load_start:g} <= t < {self.load_end:g} s;"
            f" peak/RMS error of the true angle over {self.error_window[0]:g}-{self.error_window[1]:g} s;"
            + (
                f" the encoder's chatter and jitter over {window} s, against the same run with ideal sensing"
                if twins
                else f" chatter = RMS torque noise over {window} s (sample-to-sample change of u / sqrt 2)"
            )
        )

    def run(self, loops: Sequence[Loop], quantise: bool = True, series: bool = False):
        """Simulate each loop; ``([(loop index, labels, SimResult)], {run: Series})``."""
        return _run(self, loops, quantise, series)

    def scenarios(self, loop: Loop, quantise: bool = True) -> list[tuple[dict, Scenario]]:
        ts = loop.problem.implementation.ts
        n = self.steps(ts)
        win = Windows(
            self.window("error_window", ts),
            self.window("chatter_window", ts),
            (max(n - _steps(0.5, ts), 0), n),
        )
        load = Disturbance(pulse=(self.load, _steps(self.load_start, ts), _steps(self.load_end, ts)))
        ref = Reference(self.offset, self.amplitude, self.omega)
        return [({}, Scenario(loop, n, ref, load, win, quantise, theta0=self.offset + self.amplitude))]


@dataclass(frozen=True)
class SineScenario(_Timed):
    """Sinusoidal load torque at several frequencies (paper Fig. 11) [Nm, Hz, s]."""

    load: float = 0.05
    frequencies_hz: tuple[float, ...] = (10.0, 20.0, 30.0, 50.0, 70.0, 100.0)
    settle: float = 1.0
    duration: float = 2.0

    name = "sine"

    def __post_init__(self):
        check_fields(self, "scenario.sine")
        _positive(self, "duration", "load", prefix="scenario.sine")
        if not 1 <= len(self.frequencies_hz) <= MAX_FREQUENCIES:
            raise ValueError(
                f"scenario.sine.frequencies_hz lists {len(self.frequencies_hz)} frequencies: "
                f"allowed 1 to {MAX_FREQUENCIES}"
            )
        for f in self.frequencies_hz:
            check_range("scenario.sine.frequencies_hz", f, 0, math.inf, lo_open=True, hi_open=True)
        if not 0 <= self.settle < self.duration:
            raise ValueError("scenario.sine: need 0 <= settle < duration")

    def describe(self, quantise: bool = True, twins: bool = False) -> str:
        """One line saying what the figures of a run mean (``twins``: as for the position scenario; no chatter here)."""
        sensing = "quantised" if quantise else "ideal-sensing"
        return (
            f"{sensing}, sinusoidal load {self.load:g} Nm at {', '.join(f'{f:g}' for f in self.frequencies_hz)} Hz;"
            f" peak/RMS error after {self.settle:g} s"
        )

    def run(self, loops: Sequence[Loop], quantise: bool = True, series: bool = False):
        """Simulate each loop; ``([(loop index, labels, SimResult)], {run: Series})``."""
        return _run(self, loops, quantise, series)

    def scenarios(self, loop: Loop, quantise: bool = True) -> list[tuple[dict, Scenario]]:
        ts = loop.problem.implementation.ts
        n = self.steps(ts)
        nyq_hz = loop.problem.implementation.nyquist / (2 * math.pi)
        out = []
        for f in self.frequencies_hz:
            if f >= nyq_hz:
                raise ValueError(
                    f"scenario.sine.frequencies_hz: {f:g} Hz is not below the Nyquist frequency {nyq_hz:g} Hz"
                )
            k0 = _steps(self.settle, ts)
            win = Windows((k0, n), (k0, n), (k0, n))
            dist = Disturbance(sine=(self.load, 2 * math.pi * f, 0.0))
            out.append(({"frequency_hz": f}, Scenario(loop, n, Reference(), dist, win, quantise)))
        return out


@dataclass(frozen=True)
class StepScenario(_Timed):
    """A load-torque step [Nm, s]; steady state over the last ``steady`` seconds."""

    load: float = 0.05
    start: float = 0.5
    steady: float = 0.5
    duration: float = 2.0

    name = "step"

    def __post_init__(self):
        check_fields(self, "scenario.step")
        _positive(self, "duration", "steady", prefix="scenario.step")
        if not 0 <= self.start < self.duration - self.steady:
            raise ValueError("scenario.step: need 0 <= start < duration - steady")

    def describe(self, quantise: bool = True, twins: bool = False) -> str:
        """One line saying what the figures of a run mean (``twins``: as for the position scenario; no chatter here)."""
        sensing = "quantised" if quantise else "ideal-sensing"
        return (
            f"{sensing}, load step {self.load:g} Nm at {self.start:g} s; peak/RMS error after it;"
            f" steady-state error over the last {self.steady:g} s"
        )

    def run(self, loops: Sequence[Loop], quantise: bool = True, series: bool = False):
        """Simulate each loop; ``([(loop index, labels, SimResult)], {run: Series})``."""
        return _run(self, loops, quantise, series)

    def scenarios(self, loop: Loop, quantise: bool = True) -> list[tuple[dict, Scenario]]:
        ts = loop.problem.implementation.ts
        n = self.steps(ts)
        k0 = _steps(self.start, ts)
        win = Windows((k0, n), (0, k0) if k0 > 1 else (0, n), (n - _steps(self.steady, ts), n))
        return [({}, Scenario(loop, n, Reference(), Disturbance(step=(self.load, k0)), win, quantise))]


SCENARIOS = {
    "position": PositionScenario,
    "sine": SineScenario,
    "step": StepScenario,
    "bilateral": BilateralScenario,
}


@dataclass(frozen=True)
class ScenarioSet:
    """The scenarios of a problem (defaults: the paper's); ``validate`` names the one `design` uses."""

    position: PositionScenario = field(default_factory=PositionScenario)
    sine: SineScenario = field(default_factory=SineScenario)
    step: StepScenario = field(default_factory=StepScenario)
    bilateral: BilateralScenario = field(default_factory=BilateralScenario)
    validate: str = "position"

    def __post_init__(self):
        self.get(self.validate)

    def check(self, ts: float, names=tuple(SCENARIOS)) -> None:
        """Refuse, before any work, a scenario with more samples at ``ts`` than a simulation may take."""
        for name in names:
            self.get(name).steps(ts)

    def get(self, name: str):
        if not isinstance(name, str) or name not in SCENARIOS:
            raise ValueError(f"scenario {name!r} is unknown: one of {', '.join(SCENARIOS)}")
        return getattr(self, name)

    @property
    def validation(self):
        """The scenario ``dobopt design`` validates its designs in."""
        return self.get(self.validate)

    def to_dict(self) -> dict:
        return {"validate": self.validate, **{n: dataclasses.asdict(getattr(self, n)) for n in SCENARIOS}}


def parse_scenarios(table: Mapping, source: str = "<dict>") -> ScenarioSet:
    """ScenarioSet from a problem file's ``[scenario.*]`` tables."""
    if not isinstance(table, Mapping):
        raise ValueError(f"{source}: scenario must be a table of [scenario.NAME] tables")
    table = dict(table)
    validate = table.pop("validate", "position")
    if not isinstance(validate, str) or validate not in SCENARIOS:
        raise ValueError(f"{source}: scenario.validate = {validate!r} is unknown: one of {', '.join(SCENARIOS)}")
    unknown = sorted(set(table) - set(SCENARIOS))
    if unknown:
        raise ValueError(f"{source}: unknown scenario [{', '.join(unknown)}]; allowed: {', '.join(SCENARIOS)}")
    parts = {}
    for name, cls in SCENARIOS.items():
        values = dict(table.get(name, {}))
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(values) - names)
        if bad:
            raise ValueError(
                f"{source}: unknown key scenario.{name}.{', '.join(bad)}; allowed: {', '.join(sorted(names))}"
            )
        defaults = {f.name: f.default for f in dataclasses.fields(cls)}
        for k, v in values.items():
            if isinstance(defaults[k], tuple):
                if not isinstance(v, list):
                    raise ValueError(f"{source}: scenario.{name}.{k} = {v!r} must be a list")
                if k != "frequencies_hz" and len(v) != len(defaults[k]):
                    raise ValueError(f"{source}: scenario.{name}.{k} must have {len(defaults[k])} values, got {len(v)}")
                values[k] = tuple(v)
        parts[name] = cls(**values)
    return ScenarioSet(**parts, validate=validate)


def _run(kind, loops: Sequence[Loop], quantise: bool, series: bool):
    keys, batch = scenario_batch(kind, loops, quantise)
    results, ser = simulate(batch, range(len(batch)) if series else ())
    return [(i, labels, r) for (i, labels), r in zip(keys, results, strict=True)], ser


def scenario_batch(kind, loops: Sequence[Loop], quantise: bool = True) -> tuple[list[tuple[int, dict]], list[Scenario]]:
    """Scenarios of one kind for several loops: ``(index of loop, labels)`` and the scenarios."""
    keys, batch = [], []
    for i, loop in enumerate(loops):
        for labels, sc in kind.scenarios(loop, quantise):
            keys.append((i, labels))
            batch.append(sc)
    return keys, batch
