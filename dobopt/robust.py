"""Robust designs: a set of plants, the worst case over it, and the J/Jn robustness interval.

A DOB tuned for the nominal model can lose its margin or its stability when
the real inertia differs from Jn (a payload, a gear). ``RobustSet`` describes
the plants every constraint must hold for (inertia and torque-constant ratios
as vertices and a grid of samples, or explicit plants); ``worst_case`` merges
the certified evaluations at each plant; ``j_ratio_interval`` finds the
interval of J/Jn around the nominal over which the loop stays stable and
within the Ms limit, with its end points located by bisection.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .certify import Evaluation
from .checks import check_int, check_pair, check_range, check_type
from .loop import Loop
from .model import Problem
from .plants import Plant, as_plant
from .spec import Spec

__all__ = ["RobustSet", "worst_case", "j_ratio_interval", "parse_robust"]


@dataclass(frozen=True)
class RobustSet:
    """Plants a robust design must satisfy.

    Parameters
    ----------
    j_ratio, kt_ratio : (float, float)
        Ranges of J/Jn and Kt/Ktn for an inertia plant.
    samples : int
        Points per range, log-spaced and including both ends (2: the vertices
        only; 3: vertices, edge midpoints and the centre; ...).
    plants : tuple
        Explicit plants (python-control systems or dobopt plants) instead of
        the ranges.
    """

    j_ratio: tuple[float, float] = (0.5, 2.0)
    kt_ratio: tuple[float, float] = (0.9, 1.1)
    samples: int = 3
    plants: tuple = ()

    def __post_init__(self):
        for name in ("j_ratio", "kt_ratio"):
            lo, hi = check_pair(f"robust.{name}", getattr(self, name))
            lo = check_range(f"robust.{name} lower", lo, 0, math.inf, lo_open=True, hi_open=True)
            hi = check_range(f"robust.{name} upper", hi, lo, math.inf, hi_open=True)
            object.__setattr__(self, name, (lo, hi))
        object.__setattr__(self, "samples", check_int("robust.samples", self.samples, 1, 20))
        check_type("robust.plants", self.plants, (list, tuple), "a list of plants")
        object.__setattr__(self, "plants", tuple(as_plant(p) for p in self.plants))

    def members(self, problem: Problem) -> tuple:
        """The plants of the set for a problem (its own plant excluded)."""
        if self.plants:
            return self.plants
        plant = problem.plant
        if not isinstance(plant, Plant):
            raise ValueError("robust: ratio ranges need an inertia plant; give the plants explicitly instead")
        jn, ktn = problem.nominal.jn, problem.nominal.ktn
        js = np.geomspace(*self.j_ratio, self.samples) if self.samples > 1 else [math.sqrt(math.prod(self.j_ratio))]
        ks = np.geomspace(*self.kt_ratio, self.samples) if self.samples > 1 else [math.sqrt(math.prod(self.kt_ratio))]
        out = []
        for rj in js:
            for rk in ks:
                p = dataclasses.replace(plant, j=float(jn * rj), kt=float(ktn * rk))
                if p != plant and p not in out:
                    out.append(p)
        return tuple(out)

    def to_dict(self) -> dict:
        return {
            "j_ratio": list(self.j_ratio),
            "kt_ratio": list(self.kt_ratio),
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


def _ok(loop: Loop, spec: Spec, ratio: float) -> bool:
    problem = loop.problem
    plant = dataclasses.replace(problem.plant, j=problem.nominal.jn * ratio)
    scaled = Loop(dataclasses.replace(problem, plant=plant), loop.family, loop.params)
    if not scaled.is_stable():
        return False
    omega = np.geomspace(spec.disturbance_band[0] / 100, problem.implementation.nyquist, 4000)
    return float(scaled.response(omega).db("sensitivity").max()) <= spec.ms_db + 1e-6


def j_ratio_interval(loop: Loop, spec: Spec, lo: float = 1e-2, hi: float = 1e2, rtol: float = 1e-6):
    """The interval of J/Jn around the nominal with a stable loop and |S| <= Ms.

    Scans ``[lo, hi]`` on a log grid outward from the nominal J/Jn, then
    bisects each edge to ``rtol``. Returns ``(low, high)``; an end at the scan
    limit means the property holds up to it (None if the nominal itself fails).
    Only for inertia plants (J is scaled, everything else kept).
    """
    if not isinstance(loop.problem.plant, Plant):
        raise ValueError("robust: the J/Jn interval needs an inertia plant")
    spec = spec.resolve(loop.problem.implementation)
    r0 = loop.problem.plant.j / loop.problem.nominal.jn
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
    """A RobustSet from a problem file's ``[robust]`` table."""
    check_type("robust", table, Mapping, "a table [robust]")
    names = {"j_ratio", "kt_ratio", "samples"}
    bad = sorted(set(table) - names)
    if bad:
        raise ValueError(f"{source}: unknown key robust.{', '.join(bad)}; allowed: {', '.join(sorted(names))}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
    return RobustSet(**values)
