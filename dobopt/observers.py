"""Observer families: named parameters, bounds, and their blocks.

Each family builds the continuous prototypes of its blocks from its parameters
(paper eqs. 2-6, ``docs/model.md`` section 2). The blocks are polynomials in s whose
coefficients are plain arithmetic in the parameters, so they work on floats and
on casadi expressions; ``dobopt.loop`` discretises them and closes the loop.

The observer of every family has the form

    tau_hat = A(s)*u - B_theta(s)*theta_m - B_w(s)*w_hat,     w_hat = V(s)*theta_m

with ``A``, ``B_theta`` and ``B_w`` over one denominator ``q_den``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .checks import PHYSICAL, check_range, check_type
from .model import Implementation

__all__ = [
    "Blocks",
    "Family",
    "FAMILIES",
    "PD_ONLY",
    "get_family",
    "baselines",
    "Baseline",
    "contained_families",
    "nesting_order",
    "nesting_groups",
]


@dataclass(frozen=True)
class Blocks:
    """Continuous prototypes of one observer's blocks (ascending powers of s)."""

    v_num: list
    v_den: list
    q_den: list
    a_num: list
    btheta_num: list
    bw_num: list


def _velocity(g_v) -> tuple[list, list]:
    """Pseudo-derivative V(s) = g_v*s/(s+g_v) (paper eq. 3)."""
    return [0, g_v], [g_v, 1]


def _first_order(p: Mapping[str, Any], jn: float) -> Blocks:
    # tau_hat = Q*(u + jn*g*w) - jn*g*w = Q*u - jn*g*s/(s+g)*w,  Q = g/(s+g)  (paper Fig. 2)
    g = p["g_dis"]
    return Blocks(*_velocity(p["g_v"]), q_den=[g, 1], a_num=[g], btheta_num=[0], bw_num=[0, jn * g])


def _second_order(p: Mapping[str, Any], jn: float) -> Blocks:
    # tau_hat = k1/(s^2+k2 s+k1) * (u - jn*s^2*theta_m)  (paper eq. 5)
    k1, k2 = p["k1"], p["k2"]
    return Blocks(*_velocity(p["g_v"]), q_den=[k1, k2, 1], a_num=[k1], btheta_num=[0, 0, jn * k1], bw_num=[0])


def _pd_only(p: Mapping[str, Any], jn: float) -> Blocks:
    # no observer: tau_hat = 0, u = jn*a_ref (the outer PD loop alone)
    return Blocks(*_velocity(p["g_v"]), q_den=[1], a_num=[0], btheta_num=[0], bw_num=[0])


def _velocity_based(p: Mapping[str, Any], jn: float) -> Blocks:
    # tau_hat = g/(s+g) * (u - d*w_hat)  (paper eq. 6)
    g = p["g_disv"]
    return Blocks(*_velocity(p["g_v"]), q_den=[g, 1], a_num=[g], btheta_num=[0], bw_num=[p["d"] * g])


# Upper limits that no bound may reach, as functions of the Nyquist frequency.
_LIMITS: dict[str, Callable[[float], float]] = {
    "g_v": lambda nyq: nyq,
    "g_dis": lambda nyq: nyq,
    "g_disv": lambda nyq: nyq,
    "k1": lambda nyq: nyq**2,
    "k2": lambda nyq: 4 * nyq,
    "d": lambda nyq: math.inf,
}

_UNITS = {"g_v": "rad/s", "g_dis": "rad/s", "g_disv": "rad/s", "k1": "rad^2/s^2", "k2": "rad/s", "d": "Nm s/rad"}


@dataclass(frozen=True)
class Family:
    """An observer family: its parameters, their bounds and its blocks.

    Parameters
    ----------
    name : str
        Family name as used on the command line.
    params : tuple of str
        Parameter names, in the order the optimiser sees them.
    build : callable
        ``build(params, jn) -> Blocks``: the continuous prototypes.
    ordering : tuple of (str, str)
        Pairs ``(a, b)`` constrained to ``params[a] <= params[b]``.
    summary : str
        One line for the output.
    """

    name: str
    params: tuple[str, ...]
    build: Callable[[Mapping[str, Any], float], Blocks]
    ordering: tuple[tuple[str, str], ...] = ()
    summary: str = ""

    def admits(self, params: Mapping[str, float]) -> bool:
        """``params`` meet the family's orderings."""
        return all(params[a] <= params[b] for a, b in self.ordering)

    def check_ordering(self, params: Mapping[str, float], where: str) -> None:
        """ValueError naming ``where`` if ``params`` break an ordering by more than a 4-digit rounding (1e-3).

        For designs a user or a file gives (a search keeps its orderings as
        constraints): ``conventional:g_v=600,g_dis=1000`` is not conventional.
        """
        for a, b in self.ordering:
            if a in params and b in params and params[a] > params[b] * (1 + 1e-3):
                raise ValueError(
                    f"{where}: {self.name} needs {a} <= {b} ({a} = {params[a]:g} > {b} = {params[b]:g});"
                    " first-order takes any g_dis"
                )

    def units(self, name: str) -> str:
        """Unit of a parameter."""
        return _UNITS[name]

    def default_bounds(self, impl: Implementation, jn: float) -> dict[str, tuple[float, float]]:
        """Search box of each parameter for an implementation [units of the parameter]."""
        nyq = impl.nyquist
        box = {
            "g_v": (10.0, nyq / 2),
            "g_dis": (10.0, nyq / 2),
            "g_disv": (10.0, nyq / 2),
            "k1": (1e2, (nyq / 2) ** 2),
            "k2": (1.0, 2 * nyq),
            "d": (jn * 1.0, jn * nyq),
        }
        return {p: box[p] for p in self.params}

    def check_params(self, params: Mapping[str, float], impl: Implementation) -> dict[str, float]:
        """Validate a full parameter set: names, positivity, Nyquist limits."""
        unknown = set(params) - set(self.params)
        missing = set(self.params) - set(params)
        if unknown or missing:
            raise ValueError(
                f"family {self.name!r} takes parameters {', '.join(self.params)}"
                + (f"; unknown {', '.join(sorted(unknown))}" if unknown else "")
                + (f"; missing {', '.join(sorted(missing))}" if missing else "")
            )
        nyq = impl.nyquist
        return {  # the physical range (1e-300 wrote a C constant that underflows a float), at most the Nyquist limit
            p: check_range(f"{self.name}.{p}", params[p], PHYSICAL[0], min(_LIMITS[p](nyq), PHYSICAL[1]), hi_open=True)
            for p in self.params
        }

    def at_edges(
        self, params: Mapping[str, float], box: Mapping[str, tuple[float, float]], impl: Implementation
    ) -> list[tuple[str, bool]]:
        """Each parameter of ``params`` on an edge of the search ``box``: ``(phrase, widenable)``.

        An optimum there is the box's, not the family's: ``("g_v = 7854 rad/s
        (upper edge)", True)``; an upper edge at the parameter's Nyquist limit
        cannot be widened. "On" is within 1e-3 (relative): designs are rounded
        to 4 digits, which moves them up to 5e-4 (outside, too). A parameter
        pinned by the box (``lo == hi``) is the user's choice: not listed.
        """
        out = []
        for p, (lo, hi) in box.items():
            v = params.get(p)
            if v is None or lo == hi:
                continue
            side = next((side for edge, side in ((lo, "lower"), (hi, "upper")) if abs(v - edge) <= 1e-3 * edge), None)
            if side is None:
                continue
            limit = _LIMITS[p](impl.nyquist)
            stuck = side == "upper" and hi >= limit * (1 - 1e-3)
            where = f"{side} edge, its Nyquist limit" if stuck else f"{side} edge"
            out.append((f"{p} = {v:.4g} {self.units(p)} ({where})", not stuck))
        return out

    def check_bounds(self, bounds: Mapping[str, tuple[float, float]], impl: Implementation) -> None:
        """Validate a search box: 0 < lo <= hi < the parameter's Nyquist limit."""
        nyq = impl.nyquist
        for p, (lo, hi) in bounds.items():
            if p not in self.params:
                raise ValueError(f"bounds.{p}: family {self.name!r} has no parameter {p!r}")
            limit = _LIMITS[p](nyq)
            check_range(f"bounds.{p} lower", lo, 0, limit, lo_open=True, hi_open=True)
            check_range(f"bounds.{p} upper", hi, lo, limit, hi_open=True)


FAMILIES: dict[str, Family] = {
    f.name: f
    for f in (
        Family("first-order", ("g_v", "g_dis"), _first_order, (), "1st-order DOB, g_dis free (proposed)"),
        Family("conventional", ("g_v", "g_dis"), _first_order, (("g_dis", "g_v"),), "1st-order DOB with g_dis <= g_v"),
        Family("second-order", ("g_v", "k1", "k2"), _second_order, (), "2nd-order position-based DOB"),
        Family("velocity-based", ("g_v", "g_disv", "d"), _velocity_based, (), "velocity-based compensator"),
    )
}


# The loop without observer: the reference every observer design must beat
# (``dobopt.designs.design``); not an observer family, so not in FAMILIES.
PD_ONLY = Family("pd-only", ("g_v",), _pd_only, (), "the PD loop alone, no observer (reference)")


def get_family(name: str) -> Family:
    """Family by name (or ``pd-only``, the loop without observer); ValueError listing the known ones otherwise."""
    known = {**FAMILIES, PD_ONLY.name: PD_ONLY}
    check_type("family", name, str, f"a family name ({', '.join(known)})")
    try:
        return known[name]
    except KeyError:
        raise ValueError(f"family {name!r} is unknown: one of {', '.join(known)}") from None


def contained_families(family: Family, among: Iterable[str]) -> tuple[str, ...]:
    """Families among ``among`` whose every design is a design of ``family``.

    Same parameters and blocks, and every ordering of ``family`` also one of
    theirs (``conventional`` is contained in ``first-order``).
    """
    out = []
    for name in among:
        other = get_family(name)
        if other.name == family.name or other.build is not family.build or set(other.params) != set(family.params):
            continue
        if set(family.ordering) <= set(other.ordering):
            out.append(other.name)
    return tuple(out)


def nesting_order(names: Sequence[str]) -> list[str]:
    """``names`` with contained families before the families that contain them."""
    done: list[str] = []
    pending = list(names)
    while pending:
        for n in pending:
            if all(m in done for m in contained_families(get_family(n), pending)):
                done.append(n)
                pending.remove(n)
                break
        else:  # a cycle (two families containing each other): keep the given order
            done += pending
            break
    return done


def nesting_groups(names: Sequence[str]) -> list[list[str]]:
    """``names`` split into groups that share no containment, each in ``nesting_order``.

    Families in different groups can be solved independently (in parallel,
    ``dobopt.parallel``). Groups with more free parameters (the longer
    searches) come first, then in the order given.
    """

    def nested(a: str, b: str) -> bool:
        return bool(contained_families(get_family(a), [b]) or contained_families(get_family(b), [a]))

    groups: list[list[str]] = []
    for n in names:
        linked = [g for g in groups if any(nested(n, m) for m in g)]
        groups = [g for g in groups if g not in linked] + [[m for g in linked for m in g] + [n]]
    size = {n: len(get_family(n).params) for n in names}
    first = {n: i for i, n in enumerate(names)}
    groups.sort(key=lambda g: (-max(size[n] for n in g), min(first[n] for n in g)))
    return [nesting_order(g) for g in groups]


@dataclass(frozen=True)
class Baseline:
    """A fixed design from the paper.

    ``free`` names parameters left to the optimiser (the velocity-based
    baseline's d); ``from_optimum`` maps a parameter to the first-order
    optimum's parameter it copies.
    """

    name: str
    family: str
    params: dict[str, float]
    free: tuple[str, ...] = ()
    from_optimum: tuple[tuple[str, str], ...] = ()


def baselines() -> tuple[Baseline, ...]:
    """The paper's fixed settings (section IV-A)."""
    wc = 1000.0
    return (
        Baseline("paper-conventional", "conventional", {"g_v": 1000.0, "g_dis": 600.0}),
        Baseline("paper-proposed", "first-order", {"g_v": 500.0, "g_dis": 1200.0}),
        Baseline("paper-butterworth", "second-order", {"g_v": 500.0, "k1": wc**2, "k2": math.sqrt(2) * wc}),
        Baseline(
            "paper-velocity-based",
            "velocity-based",
            {},
            free=("d",),
            from_optimum=(("g_v", "g_v"), ("g_disv", "g_dis")),
        ),
    )
