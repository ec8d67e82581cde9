"""Robust designs: a set of plants, the worst case over it, and the J/Jn robustness interval.

A DOB tuned for the nominal model can lose its margin or its stability when
the real plant differs from the model (a payload, a gear, a shaft). A
``RobustSet`` describes the plants every constraint must hold for: ranges of
the plant's own parameters sampled on a grid, or explicit plants;
``worst_case`` merges the certified evaluations at each plant;
``j_ratio_interval`` finds the interval of J/Jn around the nominal over which
the loop stays stable and within the Ms limit, its end points located by
bisection.

What each plant model can vary (``RobustSet.members``):

- ``inertia`` (``dobopt.plants.Plant``): ``j_ratio`` = J/Jn and ``kt_ratio`` =
  Kt/Ktn (to the observer's nominal model), and ``ratio`` ranges of any of
  ``j``, ``kt``, ``b``, ``current_lag`` (to the plant's own value). Default:
  J/Jn in [0.5, 2] and Kt/Ktn in [0.9, 1.1].
- ``two-inertia`` (``dobopt.plants.TwoInertiaPlant``): ``j_ratio`` = J/Jn of
  the total inertia J = j_motor + j_load, the change put into the load
  inertia (a payload; it must leave j_load > 0, so J/Jn > j_motor/Jn),
  ``kt_ratio`` = Kt/Ktn, and ``ratio`` ranges of any of ``j_motor``,
  ``j_load``, ``stiffness``, ``damping``, ``b_motor``, ``b_load``, ``kt``,
  ``current_lag``. Default: j_load in [0.5, 2] times its value and Kt/Ktn
  in [0.9, 1.1].
- ``lti`` (``dobopt.plants.LtiPlant``, a python-control system): no named
  parameters; give the plants explicitly (``plants``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .certify import TOLERANCE_DB, Evaluation, dense_grid, peaks
from .checks import check_int, check_pair, check_range, check_type
from .loop import Loop
from .model import Problem
from .plants import Plant, TwoInertiaPlant, as_plant, plant_from_table
from .spec import Spec

__all__ = ["RobustSet", "worst_case", "with_j_ratio", "j_ratio_interval", "parse_robust", "MAX_MEMBERS", "TOML_FORM"]

MAX_MEMBERS = 243  # plants in one set (3 samples over 5 parameters); each adds its constraints to the NLP
DEFAULT_RANGES = {  # by plant model: (J/Jn, Kt/Ktn, ratio ranges) when a [robust] table gives none
    "inertia": ((0.5, 2.0), (0.9, 1.1), ()),
    "two-inertia": (None, (0.9, 1.1), (("j_load", (0.5, 2.0)),)),
}
TOML_FORM = (
    "[robust] takes j_ratio = [lo, hi] (J/Jn), kt_ratio = [lo, hi] (Kt/Ktn), samples = n, a table "
    "[robust.ratio] of [lo, hi] ranges of the plant's own parameters (value / the [plant] value, e.g. "
    "j_load = [0.5, 2.0], stiffness = [0.8, 1.25]), or explicit plants as [[robust.plant]] tables (each like "
    "[plant]) instead of ranges"
)


def _ranges(name: str, value) -> tuple[float, float]:
    lo, hi = check_pair(name, value)
    lo = check_range(f"{name} lower", lo, 0, math.inf, lo_open=True, hi_open=True)
    hi = check_range(f"{name} upper", hi, lo, math.inf, hi_open=True)
    return lo, hi


@dataclass(frozen=True)
class RobustSet:
    """Plants a robust design must satisfy.

    Each range is sampled at ``samples`` log-spaced points including both ends
    and the set is the full grid over every range given (the problem's own
    plant excluded); with no range and no plant, the plant model's default
    (see the module docstring).

    Parameters
    ----------
    j_ratio : (float, float), optional
        Range of J/Jn, the plant's rigid-body inertia over the observer's
        nominal Jn (inertia and two-inertia plants; a two-inertia plant's
        change goes into its load inertia).
    kt_ratio : (float, float), optional
        Range of Kt/Ktn, the torque constant over the nominal Ktn.
    samples : int
        Points per range, 1 to 20 (1: the geometric centre; 2: the vertices
        only; 3: vertices, edge midpoints and the centre; ...).
    plants : tuple
        Explicit plants (python-control systems or dobopt plants) instead of
        the ranges.
    ratio : mapping of str to (float, float)
        Ranges of the plant's own parameters as multiples of their values in
        the problem, keyed by the plant's field names (``j_load``,
        ``stiffness``, ``damping``, ... for a two-inertia plant). Stored as a
        tuple of ``(name, (lo, hi))`` pairs in the order given.
    """

    j_ratio: tuple[float, float] | None = None
    kt_ratio: tuple[float, float] | None = None
    samples: int = 3
    plants: tuple = ()
    ratio: tuple = ()

    def __post_init__(self):
        for name in ("j_ratio", "kt_ratio"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _ranges(f"robust.{name}", getattr(self, name)))
        object.__setattr__(self, "samples", check_int("robust.samples", self.samples, 1, 20))
        check_type("robust.plants", self.plants, (list, tuple), "a list of plants")
        object.__setattr__(self, "plants", tuple(as_plant(p) for p in self.plants))
        ratio = list(self.ratio.items()) if isinstance(self.ratio, Mapping) else self.ratio
        check_type("robust.ratio", ratio, (list, tuple), "a mapping of plant parameter name to [lo, hi]")
        pairs = []
        for item in ratio:
            name, value = check_pair("robust.ratio item", item)
            check_type("robust.ratio key", name, str, "a plant parameter name")
            if any(name == n for n, _ in pairs):
                raise ValueError(f"robust.ratio.{name} is given twice")
            pairs.append((name, _ranges(f"robust.ratio.{name}", value)))
        object.__setattr__(self, "ratio", tuple(pairs))
        if self.plants and (self.j_ratio or self.kt_ratio or self.ratio):
            raise ValueError("robust: give either explicit plants or parameter ranges (j_ratio, kt_ratio, ratio)")

    def axes(self, problem: Problem) -> tuple[tuple[str, np.ndarray], ...]:
        """The varied parameters of the problem's plant and their sampled values [the plant's units].

        Returns ``(field, values)`` pairs: ``j_ratio`` as ``j`` (inertia plant)
        or ``j_load`` (two-inertia plant), ``kt_ratio`` as ``kt``, each
        ``ratio`` entry as its own field. Raises ValueError naming the field
        for a parameter the plant model does not have, one given twice, a
        ratio of a parameter that is zero, or a J/Jn that leaves no load
        inertia.
        """
        plant = problem.plant
        model = getattr(plant, "model", None)
        if model not in DEFAULT_RANGES:
            raise ValueError(
                f"robust: a plant of model {model!r} has no named parameters to vary; give the plants explicitly: "
                "RobustSet(plants=[...]) in Python, [[robust.plant]] tables in a problem file"
            )
        j_ratio, kt_ratio, ratio = self.j_ratio, self.kt_ratio, self.ratio
        if j_ratio is None and kt_ratio is None and not ratio:
            j_ratio, kt_ratio, ratio = DEFAULT_RANGES[model]
        nominal = problem.nominal
        fields = [f.name for f in dataclasses.fields(plant)]
        out: dict[str, np.ndarray] = {}
        by: dict[str, str] = {}

        def add(field: str, given: str, values) -> None:
            if field in out:
                raise ValueError(f"{given} and {by[field]} both vary plant.{field}; give one of them")
            out[field], by[field] = np.unique(np.asarray(values, float)), given

        if j_ratio is not None:
            ratios = self._grid(j_ratio)
            if isinstance(plant, TwoInertiaPlant):
                least = plant.j_motor / nominal.jn
                if ratios[0] <= least:
                    raise ValueError(
                        f"robust.j_ratio lower = {j_ratio[0]:g} leaves no load inertia: a two-inertia plant's "
                        f"J/Jn must exceed j_motor/Jn = {least:.4g} (or vary [robust.ratio] j_load instead)"
                    )
                add("j_load", "robust.j_ratio", ratios * nominal.jn - plant.j_motor)
            else:
                add("j", "robust.j_ratio", ratios * nominal.jn)
        if kt_ratio is not None:
            add("kt", "robust.kt_ratio", self._grid(kt_ratio) * nominal.ktn)
        for name, rng in ratio:
            if name not in fields:
                raise ValueError(
                    f"robust.ratio.{name}: a {model} plant has no parameter {name!r}; allowed: {', '.join(fields)}"
                )
            value = getattr(plant, name)
            if value == 0:
                raise ValueError(f"robust.ratio.{name}: plant.{name} is 0, so a ratio of it varies nothing")
            add(name, f"robust.ratio.{name}", self._grid(rng) * value)
        return tuple(out.items())

    def _grid(self, rng: tuple[float, float]) -> np.ndarray:
        return np.geomspace(*rng, self.samples) if self.samples > 1 else np.array([math.sqrt(rng[0] * rng[1])])

    def members(self, problem: Problem) -> tuple:
        """The plants of the set for a problem (its own plant excluded), at most ``MAX_MEMBERS``."""
        if self.plants:
            return self.plants
        axes = self.axes(problem)
        count = math.prod(len(v) for _, v in axes)
        if count > MAX_MEMBERS:
            raise ValueError(
                f"robust: {count} plants ({' x '.join(str(len(v)) for _, v in axes)} over "
                f"{', '.join(n for n, _ in axes)}) exceed {MAX_MEMBERS}; lower robust.samples or vary fewer parameters"
            )
        names = [n for n, _ in axes]
        out = []
        for values in itertools.product(*(v for _, v in axes)):
            p = dataclasses.replace(problem.plant, **dict(zip(names, map(float, values), strict=True)))
            if p != problem.plant and p not in out:
                out.append(p)
        return tuple(out)

    def describe(self, problem: Problem) -> str:
        """What the set varies, e.g. ``j_load x[0.5, 2], Kt/Ktn [0.9, 1.1], 3 per axis``, or the plant count."""
        if self.plants:
            return f"{len(self.plants)} explicit plants"
        j_ratio, kt_ratio, ratio = self.j_ratio, self.kt_ratio, self.ratio
        if j_ratio is None and kt_ratio is None and not ratio:
            j_ratio, kt_ratio, ratio = DEFAULT_RANGES.get(problem.plant.model, (None, None, ()))
        parts = [f"J/Jn in [{j_ratio[0]:g}, {j_ratio[1]:g}]"] if j_ratio else []
        parts += [f"Kt/Ktn in [{kt_ratio[0]:g}, {kt_ratio[1]:g}]"] if kt_ratio else []
        parts += [f"{n} x[{lo:g}, {hi:g}]" for n, (lo, hi) in ratio]
        return ", ".join(parts) + f", {self.samples} per axis"

    def to_dict(self) -> dict:
        return {
            "j_ratio": list(self.j_ratio) if self.j_ratio else None,
            "kt_ratio": list(self.kt_ratio) if self.kt_ratio else None,
            "ratio": {n: list(r) for n, r in self.ratio},
            "samples": self.samples,
            "plants": [p.to_dict() for p in self.plants],
        }


def worst_case(evaluations: Sequence[Evaluation]) -> Evaluation:
    """One evaluation holding the worst figure of each kind over several plants.

    Violations are kept with the index of the plant they occur at (0: the
    problem's own plant).
    """
    evs = list(evaluations)
    if len(evs) == 1:
        return evs[0]

    def worst(attr, at):
        i = int(np.argmax([getattr(e, attr) for e in evs]))
        return getattr(evs[i], attr), getattr(evs[i], at)

    dist, noise, ms = worst("disturbance_db", "disturbance_at"), worst("noise_db", "noise_at"), worst("ms_db", "ms_at")
    violated = tuple((kind, f"plant {i}: {msg}") for i, e in enumerate(evs) for kind, msg in e.violated)
    return Evaluation(
        dist[0],
        dist[1],
        noise[0],
        noise[1],
        ms[0],
        ms[1],
        min(e.gain_margin_db for e in evs),
        max(e.gain_margin_low_db for e in evs),
        min((e.phase_margin_deg for e in evs), key=abs),
        all(e.stable for e in evs),
        max(e.pole_radius for e in evs),
        violated,
        tuple(sorted({w for e in evs for w in e.phase_crossovers_rad_s})),
        tuple(sorted({w for e in evs for w in e.gain_crossovers_rad_s})),
        *(max(getattr(e, k) for e in evs) for k in ("chatter_nm", "jitter_rad", "jitter_offset_rad")),
    )


def with_j_ratio(problem: Problem, ratio: float) -> Problem:
    """The problem with the plant's rigid-body inertia at ``ratio * Jn``.

    An inertia plant's J is set; a two-inertia plant's load inertia takes the
    change (``j_load = ratio*Jn - j_motor``, > 0). ValueError for other plants.
    """
    plant, jn = problem.plant, problem.nominal.jn
    if isinstance(plant, TwoInertiaPlant):
        return dataclasses.replace(problem, plant=dataclasses.replace(plant, j_load=ratio * jn - plant.j_motor))
    if isinstance(plant, Plant):
        return dataclasses.replace(problem, plant=dataclasses.replace(plant, j=ratio * jn))
    raise ValueError(f"robust: J/Jn needs an inertia or two-inertia plant, not a {plant.model!r} one")


def _ok(loop: Loop, spec: Spec, ratio: float) -> bool:
    """Stable, and the certified |S| peak (``dobopt.certify.peaks``) within Ms, at J/Jn = ``ratio``."""
    scaled = Loop(with_j_ratio(loop.problem, ratio), loop.family, loop.params, loop.discrete)
    poles = scaled.closed_loop_poles()
    if not (np.max(np.abs(poles)) < 1.0 if scaled.discrete else np.max(poles.real) < 0.0):
        return False
    w_all = dense_grid(spec, loop.problem.implementation.nyquist, scaled.discrete)[2]
    ((_, ms_db),) = peaks(scaled, [("sensitivity", (0.0, w_all[-1]), w_all)], poles)
    return ms_db <= spec.ms_db + TOLERANCE_DB


def j_ratio_interval(loop: Loop, spec: Spec, lo: float = 1e-2, hi: float = 1e2, rtol: float = 1e-6):
    """The interval of J/Jn around the nominal with a stable loop and a certified |S| <= Ms.

    Scans ``[lo, hi]`` on a log grid outward from the plant's J/Jn, then
    bisects each edge to ``rtol``. Returns ``(low, high)``; an end at the scan
    limit means the property holds up to it (None if the plant itself fails).
    J is varied as ``with_j_ratio`` does: an inertia plant's J, a two-inertia
    plant's load inertia (its scan starts above ``j_motor/Jn``, at a load
    inertia of 1e-3 j_motor). ValueError for an LTI plant.
    """
    plant = loop.problem.plant
    if not isinstance(plant, (Plant, TwoInertiaPlant)):
        raise ValueError("robust: the J/Jn interval needs an inertia or two-inertia plant")
    spec = spec.resolve(loop.problem.implementation)
    jn = loop.problem.nominal.jn
    r0 = plant.j / jn
    if isinstance(plant, TwoInertiaPlant):
        lo = max(lo, 1.001 * plant.j_motor / jn)
    if not _ok(loop, spec, r0):
        return None
    edges = []
    for limit in (lo, hi):
        grid = np.geomspace(r0, limit, 60)[1:]
        inside = r0
        outside = None
        for r in grid:
            if _ok(loop, spec, r):
                inside = r
            else:
                outside = r
                break
        if outside is None:
            edges.append(float(limit))
            continue
        while abs(outside - inside) > rtol * inside:
            mid = math.sqrt(inside * outside)
            if _ok(loop, spec, mid):
                inside = mid
            else:
                outside = mid
        edges.append(float(inside))
    return edges[0], edges[1]


def parse_robust(table: dict, source: str = "<dict>") -> RobustSet:
    """A RobustSet from a problem file's ``[robust]`` table (``TOML_FORM`` says what it takes)."""
    check_type("robust", table, Mapping, "a table [robust]")
    names = {"j_ratio", "kt_ratio", "samples", "ratio", "plant"}
    bad = sorted(set(table) - names)
    if bad:
        raise ValueError(f"{source}: unknown key robust.{', '.join(bad)}; {TOML_FORM}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items() if k not in ("ratio", "plant")}
    if "ratio" in table:
        ratio = table["ratio"]
        if not isinstance(ratio, Mapping):
            raise ValueError(f"{source}: robust.ratio must be a table [robust.ratio] of name = [lo, hi]; {TOML_FORM}")
        values["ratio"] = tuple(ratio.items())
    if "plant" in table:
        plants = table["plant"]
        if not isinstance(plants, list) or not all(isinstance(p, Mapping) for p in plants):
            raise ValueError(f"{source}: robust.plant must be [[robust.plant]] tables, each like [plant]")
        values["plants"] = tuple(plant_from_table(p, f"{source}: robust.plant[{i}]") for i, p in enumerate(plants))
        empty = [i for i, p in enumerate(plants) if not set(p) - {"model"}]
        if empty:  # a table of no parameters would silently be a default plant, not the variant meant
            raise ValueError(
                f"{source}: robust.plant[{empty[0]}] gives no parameters; give them as in [plant] (j, kt, ...)"
            )
    return RobustSet(**values)
