"""The ``[montecarlo]`` table: which quantities vary from machine to machine, and how.

Each varied quantity is a ``Variation`` (uniform, normal or log-normal,
normal and log-normal truncated to bounds, drawn by the inverse distribution
function so that truncation is exact). ``check_settings`` holds them against
the problem and scenario: a quantity the plant or scenario does not have, a
range outside the quantity's domain, or bounds that exclude the problem's
own (nominal) value are errors naming the field.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .checks import check_range
from .model import MAX_DELAY, Problem
from .plants import Plant, TwoInertiaPlant
from .scenarios import SCENARIOS, PositionScenario, StepScenario

__all__ = [
    "VARIABLES",
    "DISTRIBUTIONS",
    "Variation",
    "MonteCarloSettings",
    "parse_montecarlo",
    "nominal_value",
    "check_settings",
    "vary_kind",
    "parse_limit",
]

VARIABLES = {
    "j_ratio": ("", (0.0, math.inf, True), "J/Jn: the plant's inertia (both inertias of a two-inertia plant)"),
    "kt_ratio": ("", (0.0, math.inf, True), "Kt/Ktn: the plant's torque constant"),
    "friction": ("Nm s/rad", (0.0, math.inf, False), "viscous friction (b; b_motor of a two-inertia plant)"),
    "stiffness": ("Nm/rad", (0.0, math.inf, True), "shaft stiffness of a two-inertia plant"),
    "damping": ("Nm s/rad", (0.0, math.inf, False), "shaft damping of a two-inertia plant"),
    "delay": ("samples", (0.0, float(MAX_DELAY), False), "computation delay, rounded to whole samples"),
    "load": ("Nm", (-math.inf, math.inf, True), "the scenario's load torque"),
    "load_time": ("s", (-math.inf, math.inf, True), "shift of the load's onset (and the error window)"),
    "encoder_offset": ("counts", (-math.inf, math.inf, True), "where the encoder's zero lies"),
}
DISTRIBUTIONS = ("uniform", "normal", "log-normal")
_KEYS = {"uniform": ("low", "high"), "normal": ("mean", "std", "bounds"), "log-normal": ("median", "sigma", "bounds")}


def _finite(name: str, v) -> float:
    return check_range(name, v, -math.inf, math.inf, lo_open=True, hi_open=True)


@dataclass(frozen=True)
class Variation:
    """How one quantity varies from machine to machine.

    Parameters
    ----------
    name : str
        One of ``VARIABLES`` (its unit there: J/Jn and Kt/Ktn are ratios,
        friction and damping Nm s/rad, stiffness Nm/rad, delay samples, load
        Nm, load_time s, encoder_offset counts).
    distribution : str
        ``"uniform"`` on ``[low, high]``; ``"normal"`` with ``mean`` (default:
        the nominal) and ``std`` >= 0; ``"log-normal"`` with ``median``
        (default: the nominal, > 0) and ``sigma`` >= 0, the standard deviation
        of the logarithm. Normal and log-normal are truncated to ``bounds``.
    """

    name: str
    distribution: str = "uniform"
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    median: float | None = None
    sigma: float | None = None
    bounds: tuple[float, float] | None = None

    def __post_init__(self):
        p = f"montecarlo.{self.name}"
        if self.name not in VARIABLES:
            raise ValueError(f"montecarlo.{self.name} is unknown: one of {', '.join(VARIABLES)}")
        if self.distribution not in DISTRIBUTIONS:
            raise ValueError(f"{p}.distribution = {self.distribution!r} is unknown: one of {', '.join(DISTRIBUTIONS)}")
        allowed = _KEYS[self.distribution]
        given = [k for k in ("low", "high", "mean", "std", "median", "sigma", "bounds") if getattr(self, k) is not None]
        bad = [k for k in given if k not in allowed]
        if bad:
            raise ValueError(
                f"{p}.{bad[0]} does not apply to a {self.distribution} distribution; allowed: {', '.join(allowed)}"
            )
        if self.distribution == "uniform":
            if self.low is None or self.high is None:
                raise ValueError(f"{p}: a uniform distribution needs low and high")
            object.__setattr__(self, "low", _finite(f"{p}.low", self.low))
            object.__setattr__(self, "high", check_range(f"{p}.high", self.high, self.low, math.inf, hi_open=True))
        else:
            spread = "std" if self.distribution == "normal" else "sigma"
            if getattr(self, spread) is None:
                raise ValueError(f"{p}: a {self.distribution} distribution needs {spread} (>= 0)")
            object.__setattr__(
                self, spread, check_range(f"{p}.{spread}", getattr(self, spread), 0, math.inf, hi_open=True)
            )
            if self.mean is not None:
                object.__setattr__(self, "mean", _finite(f"{p}.mean", self.mean))
            if self.median is not None:
                object.__setattr__(
                    self, "median", check_range(f"{p}.median", self.median, 0, math.inf, lo_open=True, hi_open=True)
                )
            if self.bounds is not None:
                if not isinstance(self.bounds, (list, tuple)) or len(self.bounds) != 2:
                    raise ValueError(f"{p}.bounds = {self.bounds!r} must be [low, high]")
                lo = check_range(f"{p}.bounds low", self.bounds[0], -math.inf, math.inf)
                hi = check_range(f"{p}.bounds high", self.bounds[1], lo, math.inf)
                object.__setattr__(self, "bounds", (lo, hi))

    def support(self, nominal: float) -> tuple[float, float]:
        """The interval the values lie in (the distribution's bounds)."""
        if self.distribution == "uniform":
            return self.low, self.high
        if self.bounds is not None:
            return self.bounds
        return (0.0 if self.distribution == "log-normal" else -math.inf), math.inf

    def check(self, nominal: float) -> None:
        """Raise ValueError unless the values stay in the quantity's domain and the bounds hold the nominal."""
        p = f"montecarlo.{self.name}"
        lo, hi = self.support(nominal)
        d_lo, d_hi, lo_open = VARIABLES[self.name][1]
        if lo < d_lo or (lo_open and lo == d_lo > -math.inf and self.distribution != "log-normal") or hi > d_hi:
            what = "low, high" if self.distribution == "uniform" else "bounds"
            left, right = "(" if lo_open else "[", ")" if d_hi == math.inf else "]"
            raise ValueError(
                f"{p}: {what} [{lo:g}, {hi:g}] leave the allowed range {left}{d_lo:g}, {d_hi:g}{right}"
                + ("" if self.distribution == "uniform" or self.bounds else "; give bounds")
            )
        if not lo <= nominal <= hi:
            what = "low, high" if self.distribution == "uniform" else "bounds"
            raise ValueError(
                f"{p}: {what} [{lo:g}, {hi:g}] exclude the nominal {nominal:g}: allowed low <= {nominal:g} <= high"
            )
        if self.distribution == "log-normal" and self.median is None and nominal <= 0:
            raise ValueError(f"{p}.median: the nominal {nominal:g} is not > 0; give a median > 0")

    def draw(self, u: np.ndarray, nominal: float) -> np.ndarray:
        """Values from uniforms ``u`` in (0, 1) by the inverse distribution function (exact truncation)."""
        from scipy.special import ndtr, ndtri

        lo, hi = self.support(nominal)
        if self.distribution == "uniform":
            return lo + (hi - lo) * u
        log = self.distribution == "log-normal"
        if log:
            centre = math.log(self.median if self.median is not None else nominal)
            lo, hi = (math.log(lo) if lo > 0 else -math.inf), math.log(hi)
        else:
            centre = self.mean if self.mean is not None else nominal
        scale = self.std if not log else self.sigma
        if scale == 0.0:
            x = np.full_like(u, min(max(centre, lo), hi))
        else:
            a, b = ndtr((lo - centre) / scale), ndtr((hi - centre) / scale)
            x = np.clip(centre + scale * ndtri(a + (b - a) * u), lo, hi)
        return np.exp(x) if log else x

    def to_dict(self) -> dict:
        return {
            "distribution": self.distribution,
            **{k: getattr(self, k) for k in _KEYS[self.distribution] if getattr(self, k) is not None},
        }


@dataclass(frozen=True)
class MonteCarloSettings:
    """A ``[montecarlo]`` table: the variations, the scenario, the chunk size.

    Parameters
    ----------
    variations : tuple of Variation
        At most one per quantity.
    scenario : str
        The problem's scenario the machines run: position, sine, step or bilateral.
    chunk : int or None
        Samples per chunk (one task, one kernel call, one file); None: about
        ``TARGET_CHUNK_STEPS`` scenario-steps (``auto_chunk``). Results depend
        on it, not on the number of workers.
    quantise : bool
        Quantise the encoder.
    """

    variations: tuple[Variation, ...] = ()
    scenario: str = "position"
    chunk: int | None = None
    quantise: bool = True

    def __post_init__(self):
        object.__setattr__(self, "variations", tuple(self.variations))
        names = [v.name for v in self.variations]
        if len(set(names)) != len(names):
            raise ValueError("montecarlo: a quantity is varied twice")
        if self.scenario not in SCENARIOS:
            raise ValueError(f"montecarlo.scenario = {self.scenario!r} is unknown: one of {', '.join(SCENARIOS)}")
        if self.chunk is not None and (
            isinstance(self.chunk, bool) or not isinstance(self.chunk, int) or not 1 <= self.chunk <= 100_000
        ):
            raise ValueError(f"montecarlo.chunk = {self.chunk!r} is out of range: allowed integers 1..100000")
        if not isinstance(self.quantise, bool):
            raise ValueError(f"montecarlo.quantise = {self.quantise!r} must be true or false")

    def to_dict(self) -> dict:
        return {
            "scenario": self.scenario,
            "chunk": self.chunk,
            "quantise": self.quantise,
            "variations": {v.name: v.to_dict() for v in self.variations},
        }


def parse_montecarlo(table: Mapping, source: str = "<dict>") -> MonteCarloSettings:
    """MonteCarloSettings from a ``[montecarlo]`` table: ``NAME = {distribution = ..., ...}`` per quantity."""
    if not isinstance(table, Mapping):
        raise ValueError(f"{source}: montecarlo must be a table [montecarlo]")
    table = dict(table)
    opts = {k: table.pop(k) for k in ("scenario", "chunk", "quantise") if k in table}
    variations = []
    for name, spec in table.items():
        if name not in VARIABLES:
            raise ValueError(
                f"{source}: unknown key montecarlo.{name}; allowed: scenario, chunk, quantise, {', '.join(VARIABLES)}"
            )
        if not isinstance(spec, Mapping):
            raise ValueError(
                f'{source}: montecarlo.{name} must be a table, e.g. {{distribution = "uniform", low = 0.8, high = 1.2}}'
            )
        spec = dict(spec)
        dist = spec.pop("distribution", None)
        if dist is None:
            raise ValueError(f"{source}: montecarlo.{name}.distribution is missing: one of {', '.join(DISTRIBUTIONS)}")
        bad = sorted(set(spec) - {"low", "high", "mean", "std", "median", "sigma", "bounds"})
        if bad:
            allowed = ", ".join(_KEYS.get(dist, ("low", "high", "mean", "std", "median", "sigma", "bounds")))
            raise ValueError(f"{source}: unknown key montecarlo.{name}.{bad[0]}; allowed: distribution, {allowed}")
        if isinstance(spec.get("bounds"), list):
            spec["bounds"] = tuple(spec["bounds"])
        variations.append(Variation(name, dist, **spec))
    return MonteCarloSettings(tuple(variations), **opts)


def nominal_value(name: str, problem: Problem, kind) -> float:
    """The problem's (and scenario's) own value of a quantity, with a ValueError where it has none."""
    plant, p = problem.plant, f"montecarlo.{name}"
    rigid = isinstance(plant, Plant)
    if name in ("j_ratio", "kt_ratio", "friction", "stiffness", "damping") and not isinstance(
        plant, (Plant, TwoInertiaPlant)
    ):
        raise ValueError(f"{p}: an LTI plant has no {name}; vary it in an inertia or two-inertia plant")
    if name in ("stiffness", "damping") and rigid:
        raise ValueError(f'{p}: an inertia plant has no shaft; use plant.model = "two-inertia"')
    if name in ("load", "load_time", "encoder_offset") and kind.name == "bilateral":
        raise ValueError(f"{p}: the bilateral scenario has no such input; vary j_ratio, kt_ratio, friction or delay")
    if name == "load_time" and kind.name == "sine":
        raise ValueError(f"{p}: the sine scenario's load has no onset; vary load")
    if name == "j_ratio":
        return plant.j / problem.nominal.jn
    if name == "kt_ratio":
        return plant.kt / problem.nominal.ktn
    if name == "friction":
        return plant.b if rigid else plant.b_motor
    if name in ("stiffness", "damping"):
        return getattr(plant, name)
    if name == "delay":
        return float(problem.implementation.delay)
    if name == "load":
        return kind.load
    return 0.0  # load_time, encoder_offset: shifts


def check_settings(settings: MonteCarloSettings, problem: Problem, kind) -> None:
    """Raise ValueError unless every variation applies to the problem and scenario and holds the nominal."""
    for v in settings.variations:
        v.check(nominal_value(v.name, problem, kind))
    for v in settings.variations:  # the scenario must stay valid at the ends of the ranges
        if v.name not in ("load", "load_time"):
            continue
        lo, hi = v.support(nominal_value(v.name, problem, kind))
        if v.name == "load" and kind.name == "sine" and (lo < 0 or lo == 0 and v.distribution != "log-normal"):
            raise ValueError("montecarlo.load: the sine scenario needs loads > 0; give bounds within (0, inf)")
        if v.name == "load_time" and not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError("montecarlo.load_time: give bounds (the shifted load must stay in the scenario)")
        for x in (lo, hi) if math.isfinite(lo) and math.isfinite(hi) else ():
            try:
                vary_kind(kind, {v.name: x})
            except ValueError as exc:
                raise ValueError(f"montecarlo.{v.name} = {x:g} at the end of its range: {exc}") from None


def vary_kind(kind, values: Mapping[str, float]):
    """The scenario with a sampled load and load onset."""
    changes = {}
    if "load" in values:
        changes["load"] = float(values["load"])
    shift = float(values.get("load_time", 0.0))
    if shift != 0.0 and isinstance(kind, PositionScenario):
        changes.update(
            load_start=kind.load_start + shift,
            load_end=kind.load_end + shift,
            error_window=(kind.error_window[0] + shift, kind.error_window[1] + shift),
        )
    elif shift != 0.0 and isinstance(kind, StepScenario):
        changes["start"] = kind.start + shift
    return dataclasses.replace(kind, **changes) if changes else kind


_LIMIT_UNITS = {
    "peak_error": ("peak_error_rad", {"rad": 1.0, "mrad": 1e-3, "urad": 1e-6}),
    "rms_error": ("rms_error_rad", {"rad": 1.0, "mrad": 1e-3, "urad": 1e-6}),
    "chatter": ("chatter_nm", {"Nm": 1.0, "mNm": 1e-3}),
}


def parse_limit(text: str) -> tuple[str, float]:
    """``"peak_error=20mrad"`` -> ``("peak_error_rad", 0.02)``: a metric and its limit in SI units (> 0)."""
    name, eq, value = (x.strip() for x in str(text).partition("="))
    usage = (
        f"--limit {text!r}: write METRIC=VALUE with METRIC one of {', '.join(_LIMIT_UNITS)} and VALUE > 0 in"
        " rad, mrad or urad (chatter: Nm or mNm), e.g. peak_error=20mrad"
    )
    if not eq or name not in _LIMIT_UNITS:
        raise ValueError(usage)
    column, units = _LIMIT_UNITS[name]
    unit = next((u for u in sorted(units, key=len, reverse=True) if value.endswith(u)), None)
    number = value[: -len(unit)] if unit else value
    try:
        x = float(number) * (units[unit] if unit else 1.0)
    except ValueError:
        raise ValueError(usage) from None
    if not (math.isfinite(x) and x > 0):
        raise ValueError(usage)
    return column, x
