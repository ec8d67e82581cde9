"""The certified-solve core: a global scan, a local solve per basin, certification.

Every designing entry point (``dobopt.design``, ``dobopt.optimise``, the
trade-off sweep, robust designs, the nominal of the Youla bound) goes through
``Search.solve``:

1. **Scan** the whole box (``dobopt.scan``): exact maps on a frequency grid
   plus each point's pole frequencies, exact stability. The scan is computed
   once per search and serves every noise bound.
2. **Basins**: the feasible scan points' grid-local minima, best first; each
   is a start, as is every design the caller already knows (a neighbouring
   bound's optimum, a nested family's optimum).
3. **Local solves** (``dobopt.optimize.Nlp``, IPOPT) from every start, each
   on its own constraint grid (the default grid, the worst frequencies of a
   fixed set of scan points and the start's own), so that no start's solve
   depends on which other starts exist: more starts never make it worse.
4. **Certify and refine**: in order of the NLP objective, each accepted
   solution is certified (``dobopt.certify.evaluate``) and, where the dense
   check disagrees with the grid, the grid is refined at the worst
   frequencies and the solve repeated; a solution whose grid objective is
   already worse than the best certified design cannot beat it and is skipped.

Statuses (``Status``) are honest: ``optimal`` is the best certified local
optimum of all basins and of every known design; ``feasible`` a certified
design that is not an IPOPT optimum of this problem (a known design or a scan
point the local solver could not polish): reported whenever one is known, so
``solver-failure`` never hides a certified design; ``infeasible`` only when
neither the scan nor any start found a point within the limits. The evidence
is in ``SolverStats``. See ``docs/search.md``.

Nothing here prints or writes files.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from .certify import Evaluation, evaluate, judge, with_margins
from .loop import Loop
from .memo import freeze
from .model import Problem
from .observers import Family, contained_families, get_family
from .robust import worst_case
from .scan import Scan, scan_box
from .spec import Spec

__all__ = [
    "SEARCH_MODULES",
    "Status",
    "SolverSettings",
    "SolverStats",
    "Solution",
    "Search",
    "search_box",
    "certified_solve",
    "refine_until_certified",
    "evaluate_worst",
    "share_nested",
]


class Status(StrEnum):
    """What a result is; the one status vocabulary of dobopt."""

    OPTIMAL = "optimal"  # best certified local optimum over every basin and known design
    FEASIBLE = "feasible"  # certified, but not an IPOPT optimum of this problem
    INFEASIBLE = "infeasible"  # nothing within the limits: scan and every start agree
    SOLVER_FAILURE = "solver-failure"  # no certified design, yet the box may hold one
    FIXED = "fixed"  # a given design, only evaluated


# What a search imports on first use (``import dobopt`` stays light): imported once before workers are forked.
SEARCH_MODULES = ("dobopt.optimize",)

IPOPT_OPTIONS = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "ipopt.tol": 1e-7,  # 1e-9 spent the last third of the iterations on rounding noise (inf_du ~1e-10 in steps of 0.5)
    "ipopt.max_iter": 150,  # a well-posed solve takes 10-60; a start that needs more is in a poor basin
    "ipopt.mu_strategy": "monotone",  # on the corpus 15 % less CPU than "adaptive", fewer failed starts (Nlp.solve)
    "ipopt.warm_start_init_point": "yes",  # fewer iterations from scan starts
}

SQP_OPTIONS = {
    "qpsol": "qpoases",
    "qpsol_options": {"printLevel": "none", "sparse": False, "error_on_fail": False},
    "max_iter": 20,  # a solve takes 2-12 iterations; one past 20 is stalled (every line search failing): IPOPT's
    "max_iter_ls": 10,  # casadi's 3 backtracks of 0.8 took half steps the merit function refused: starts diverged
    "beta": 0.5,
    "print_time": False,
    "print_header": False,
    "print_iteration": False,
    "print_status": False,
    "error_on_fail": False,
    "show_eval_warnings": False,  # a step into NaN is a failed step (IPOPT, then), not a message on stderr
}


@dataclass(frozen=True)
class SolverSettings:
    """Every setting of the certified search, in one place.

    Parameters
    ----------
    scan_points : mapping of int to int
        Scan grid points per axis, by the number of free parameters.
    scan_frequencies : int
        Whole-band frequency points of the scan (the bands get a quarter and a
        half of it), besides each point's pole frequencies.
    basins : int
        Most basins given a local solve.
    slices : int
        For three free parameters, also a start at the best feasible scan
        point of each of this many log slices of the first parameter (0:
        none). Two-parameter scans are dense enough without (the corpus).
    near_basins : int
        Also a start at the best point of each of this many basins of the
        nearly feasible scan points (violating the spec by at most
        ``near_db``) that beat every feasible scan point: a basin thinner than
        a scan cell has no feasible scan point (0: none).
    near_db : float
        How far a nearly feasible scan point may violate the spec [dB].
    seed_basins, seed_slices : int
        The worst frequencies of the best points of this many basins (and,
        for three parameters, slices) seed every local solve's grid. Kept
        apart from ``basins`` and ``slices`` so that more starts change no
        start's grid: more starts never make the result worse.
    nlp_grid : (int, int, int)
        Initial NLP constraint points: disturbance band, noise band, whole band.
    rounds : int
        Most grid refinements per solution.
    agree_db : float
        Optima within this of each other agree [dB]; the certified figure may
        exceed the NLP's by this for ``optimal``.
    refine_gap_db : float
        Certified figure within this of the NLP's: stop refining [dB].
    same_point : float
        Local solves that end with every log-parameter within this of each
        other ended at one point: once one of them, in the NLP's objective
        order, has been refined until certified, the others are not (they
        would repeat its refinement, from their own grids, to the same
        design within the refinement's tolerance).
    ipopt : mapping
        Options passed to casadi's ``nlpsol('ipopt')``.
    ipopt_fallback : mapping
        Options on top of ``ipopt`` for a second run where the first fails
        (empty: none).
    sqp : mapping
        Options of casadi's ``nlpsol('sqpmethod')``, tried before IPOPT from
        every start (empty: IPOPT alone; ``dobopt.optimize.Nlp.solve``).
    stall_steps : int
        Stop an exact-Hessian SQP run after this many steps of one length in
        a row (a run whose line search keeps failing; ``dobopt.optimize._Stalled``),
        before its ``max_iter`` (0: never).
    sqp_fallback : mapping
        Options on top of ``sqp`` for a second SQP run where the first fails,
        before IPOPT (empty: none): a limited-memory BFGS Hessian, which
        finishes most of the starts where the exact Hessian's steps stall;
        run from the start and, where that fails, from where the exact run stopped.
    margin_polish : int
        With margin limits, at most this many distinct certified designs, best
        first, are polished on the spec as it is (``Search._polish``); only a
        polished design is a local optimum there (0: none, and no design is
        ``optimal``). Each polish costs 15-60 certifications (0.1-0.5 s); the
        default problem's searches certify 2 to 5 designs, and the best three
        reach the optimum the fifth would (second-order, -5.854 dB).
    """

    scan_points: Mapping[int, int] = field(default_factory=lambda: {1: 64, 2: 32, 3: 18})
    scan_frequencies: int = 192
    basins: int = 6
    slices: int = 4
    near_basins: int = 4
    near_db: float = 1.0
    seed_basins: int = 6
    seed_slices: int = 4
    nlp_grid: tuple[int, int, int] = (16, 32, 80)
    rounds: int = 12
    agree_db: float = 0.01
    refine_gap_db: float = 1e-3
    same_point: float = 1e-5
    ipopt: Mapping[str, object] = field(default_factory=lambda: dict(IPOPT_OPTIONS))
    ipopt_fallback: Mapping[str, object] = field(default_factory=lambda: {"ipopt.mu_strategy": "adaptive"})
    sqp: Mapping[str, object] = field(default_factory=lambda: dict(SQP_OPTIONS))
    sqp_fallback: Mapping[str, object] = field(default_factory=lambda: {"hessian_approximation": "limited-memory"})
    stall_steps: int = 3
    margin_polish: int = 3

    def __post_init__(self):
        counts = (
            "scan_frequencies", "basins", "rounds", "slices", "near_basins", "seed_basins", "seed_slices",
            "stall_steps", "margin_polish",
        )  # fmt: skip
        for name in counts:
            v = getattr(self, name)
            lo = 1 if name in ("scan_frequencies", "basins") else 0
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"settings.{name} = {v!r} is out of range: allowed integers >= {lo}")
        if self.stall_steps == 1:
            raise ValueError("settings.stall_steps = 1 is out of range: allowed 0 (never) or integers >= 2")
        pts = dict(self.scan_points)
        for dim, n in pts.items():
            if isinstance(n, bool) or not isinstance(n, int) or n < 2:
                raise ValueError(f"settings.scan_points[{dim}] = {n!r} is out of range: allowed integers >= 2")
        object.__setattr__(self, "scan_points", pts)
        grid = self.nlp_grid
        if len(grid) != 3 or any(isinstance(n, bool) or not isinstance(n, int) or n < 2 for n in grid):
            raise ValueError(f"settings.nlp_grid = {self.nlp_grid!r}: give three integers >= 2")
        for name in ("agree_db", "refine_gap_db", "near_db", "same_point"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v < math.inf):
                raise ValueError(f"settings.{name} = {v!r} is out of range: allowed (0, inf)")
        object.__setattr__(self, "ipopt", dict(self.ipopt))
        object.__setattr__(self, "ipopt_fallback", dict(self.ipopt_fallback))
        object.__setattr__(self, "sqp", dict(self.sqp))
        object.__setattr__(self, "sqp_fallback", dict(self.sqp_fallback))

    def points_per_axis(self, dimension: int) -> int:
        return self.scan_points.get(dimension, 8)


@dataclass(frozen=True)
class SolverStats:
    """The evidence behind a result.

    ``scan_points``/``scan_feasible``: size of the scan and its points within
    every limit; ``basins``: basins given a local solve; ``starts``: local
    solves in all (basins and known designs); ``accepted``: IPOPT accepted;
    ``agreeing``: certified local optima within ``agree_db`` of the result;
    ``best_scan_db``: the best feasible scan point's figure (scan grid, not
    certified); ``source``: where the result came from.
    """

    scan_points: int
    scan_feasible: int
    basins: int
    starts: int
    accepted: int
    agreeing: int
    best_scan_db: float | None
    rounds: int
    iterations: int
    return_status: str
    grid_points: int
    source: str = ""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Solution:
    """One family's certified result at one spec."""

    status: Status
    params: dict[str, float]
    evaluation: Evaluation | None
    stats: SolverStats | None
    message: str = ""
    achievable_noise_db: float | None = None
    solve_time_s: float = 0.0


def search_box(family: Family, problem: Problem, spec: Spec, fixed: Mapping[str, float] = ()) -> dict:
    """The search box of the free parameters: the family's defaults, overridden by ``spec.bounds``."""
    box = family.default_bounds(problem.implementation, problem.nominal.jn)
    box.update({k: v for k, v in spec.bounds.items() if k in family.params})
    family.check_bounds(box, problem.implementation)
    return {k: v for k, v in box.items() if k not in dict(fixed)}


def evaluate_worst(problems: Sequence[Problem], family: Family, params: Mapping[str, float], spec: Spec) -> Evaluation:
    """Certified figures of one design, the worst over several problems (a robust set)."""
    return worst_case([evaluate(Loop(p, family, params), spec) for p in problems])


def refine_until_certified(
    solve: Callable[[object], object | None],
    certify: Callable[[object], tuple[bool, dict | None]],
    grid,
    rounds: int,
):
    """Solve on a grid, certify, refine the grid where the dense check disagrees, repeat.

    ``solve(grid)`` returns a candidate or None (failure); ``certify(candidate)``
    returns ``(done, extra)``: ``done`` when the candidate is certified and the
    grid agrees with the dense check, else the frequencies to add
    (``grid.refined(**extra)``; None or empty: nothing to add, stop).
    Returns ``(last candidate, done, refinements)``.
    """
    candidate, done, k = solve(grid), False, 0
    while candidate is not None:
        done, extra = certify(candidate)
        if done or not extra or k == rounds:
            break
        k += 1
        grid = grid.refined(**extra)
        nxt = solve(grid)
        if nxt is None:
            break
        candidate = nxt
    return candidate, done, k


@dataclass
class _Found:
    params: dict
    evaluation: Evaluation
    value: float
    source: str
    local: bool  # an IPOPT optimum of this problem (refined until the grid agreed)


class Search:
    """The certified search of one family on one problem, reusable across noise bounds.

    Parameters
    ----------
    problem, family
        What to design.
    spec : Spec
        Bands, margins, channel and box; ``solve`` may change only the noise bound.
    fixed : mapping, optional
        Parameters held at given values.
    plants : tuple, optional
        A robust set: every constraint at every plant, the worst objective.
    settings : SolverSettings, optional
    """

    def __init__(
        self,
        problem: Problem,
        family: str | Family,
        spec: Spec,
        fixed: Mapping[str, float] | None = None,
        plants: Sequence = (),
        settings: SolverSettings | None = None,
    ):
        self.problem = problem
        self.family = get_family(family) if isinstance(family, str) else family
        self.spec = spec.resolve(problem.implementation)
        self.fixed = dict(fixed or {})
        unknown = sorted(set(self.fixed) - set(self.family.params))
        if unknown:
            raise ValueError(f"fixed: family {self.family.name!r} has no parameter {', '.join(unknown)}")
        impl = problem.implementation
        for p, value in self.fixed.items():
            try:
                checked = self.family.check_params({**{q: 1.0 for q in self.family.params}, p: value}, impl)
            except ValueError as err:
                raise ValueError(f"fixed: {err}") from None
            self.fixed[p] = checked[p]
        self.plants = tuple(plants)
        self.settings = settings or SolverSettings()
        self.box = search_box(self.family, problem, self.spec, self.fixed)
        if not self.box:
            raise ValueError(
                f"fixed: every parameter of family {self.family.name!r} is fixed; nothing to search "
                "(dobopt.evaluate certifies a given design)"
            )
        self.problems = (problem, *(dataclasses.replace(problem, plant=p) for p in self.plants))
        self._scan: Scan | None = None
        self._nlps: dict = {}
        self._least_noisy: Solution | None = None  # the noise objective's result: the same at every bound
        self._evaluated: dict = {}  # (params, spec but its noise bound) -> each plant's complete evaluation
        self._unmargined: dict = {}  # the same, evaluated without the margins (candidates not reported)

    # -- pieces ---------------------------------------------------------------

    @property
    def scan(self) -> Scan:
        """The scan of the box (computed on first use)."""
        if self._scan is None:
            n = self.settings.points_per_axis(len(self.box))
            self._scan = scan_box(
                self.problem,
                self.family,
                self.spec,
                self.box,
                n,
                self.fixed,
                self.plants,
                self.settings.scan_frequencies,
            )
        return self._scan

    def _scan_key(self) -> tuple:
        """Everything the scan depends on but the family's orderings."""
        spec = self.spec
        margins = spec.gain_margin_db is not None or spec.phase_margin_deg is not None
        bands = (spec.disturbance_band, spec.noise_band, spec.noise_channel, margins)
        return (self.problem, self.box, self.fixed, self.plants, self.settings, bands)

    def share_scan(self, other: Search) -> bool:
        """Take ``other``'s scan if it covers the same box with the same blocks (a nested family's); True if so."""
        same = other.family.build is self.family.build and other._scan_key() == self._scan_key()
        if same and self._scan is None:
            self._scan = other.scan.ordered_for(self.family, self.fixed)
        return same

    def _nlp(self, objective: str, spec: Spec, grid):
        from .optimize import Nlp  # casadi: only where a local solve runs

        nlp = self._nlps.get(objective)
        budgets = tuple(b for b in ("chatter", "jitter") if getattr(spec, f"{b}_bound") is not None)
        if nlp is None or nlp.budgets != budgets:  # the budgets are blocks of the NLP: another set, another NLP
            args = (self.box, self.fixed, objective, self.plants, self.settings)
            nlp = Nlp(self.problem, self.family, spec, grid, *args)
            self._nlps[objective] = nlp
        else:
            nlp.spec = spec  # only the noise bound and the budgets' levels differ: they enter the constraint bounds
            nlp.set_grid(grid)
        return nlp

    def evaluate(
        self, params: Mapping[str, float], spec: Spec, screen: Sequence[str] = (), margins: bool = True
    ) -> Evaluation:
        """Certified figures, the worst over the plants of a robust set (``screen``, ``margins``:
        ``dobopt.certify.evaluate``; ``with_margins`` adds them later).

        Each plant's evaluation stops at its own screen. A design's complete
        evaluations (with or without the margins) are kept and judged again
        under another noise bound, whose value their figures do not depend on
        (a trade-off sweep meets the same design at several bounds): the same
        evaluation, bit for bit, as computed again.
        """
        key = self._key(params, spec)
        evs = self._evaluated.get(key) or (None if margins else self._unmargined.get(key))
        if evs is None:
            evs = [evaluate(Loop(p, self.family, params), spec, screen=screen, margins=margins) for p in self.problems]
            if not any(kind in screen for ev in evs for kind, _ in ev.violated):  # none stopped at the screen
                (self._evaluated if margins else self._unmargined)[key] = evs
            return worst_case(evs)
        return worst_case([judge(ev, spec) for ev in evs])

    def with_margins(self, params: Mapping[str, float], spec: Spec) -> Evaluation:
        """``evaluate(params, spec)`` of a design evaluated before with ``margins=False``: only its margins computed."""
        key = self._key(params, spec)
        if key not in self._evaluated:
            loops = [Loop(p, self.family, params) for p in self.problems]
            pairs = zip(loops, self._unmargined[key], strict=True)
            self._evaluated[key] = [with_margins(lp, ev, spec) for lp, ev in pairs]
        return worst_case([judge(ev, spec) for ev in self._evaluated[key]])

    @staticmethod
    def _key(params: Mapping[str, float], spec: Spec) -> tuple:
        return tuple(sorted(params.items())), freeze(dataclasses.replace(spec, noise_bound_db=None))

    def in_box(self, params: Mapping[str, float]) -> bool:
        ok = all(lo * (1 - 1e-9) <= params[p] <= hi * (1 + 1e-9) for p, (lo, hi) in self.box.items())
        return ok and all(params[p] == v for p, v in self.fixed.items())

    # -- the search -----------------------------------------------------------

    def solve(
        self,
        spec: Spec | None = None,
        objective: str = "disturbance",
        known: Iterable[tuple] = (),
        starts: Iterable[Mapping[str, float]] = (),
        basins: bool = True,
    ) -> Solution:
        """The certified optimum at ``spec`` (default: the search's own).

        Parameters
        ----------
        spec : Spec, optional
            Differs from the search's spec at most in the noise bound and the
            chatter and jitter budgets.
        objective : str
            ``"disturbance"`` (the design problem) or ``"noise"`` (the
            tightest noise bound under the other limits).
        known : iterable of (label, params), (label, params, evaluation) or (label, params, evaluation, local)
            Designs the caller knows (a tighter bound's optimum, a nested
            family's): certified here (or their evaluation, from a spec that
            differs at most in the noise bound, judged again), kept if
            better, and starts. ``local`` true: a certified local optimum of
            this search at this very spec (the trade-off's second pass down
            the bounds gives the bound's own optimum): a candidate that
            counts as a local optimum, not solved again, and a start that
            ends at it is not refined again (``SolverSettings.same_point``).
        starts : iterable of params
            Extra starts (a looser bound's optimum), not candidates themselves.
        basins : bool
            Also start from every basin of the scan (False: only from
            ``known`` and ``starts``, a polish).
        """
        clock = time.perf_counter()
        spec = self.spec if spec is None else spec.resolve(self.problem.implementation)
        known = list(known)
        if objective == "disturbance" and basins and not known and (low := self._least_noisy) is not None:
            bound = math.inf if spec.noise_bound_db is None else spec.noise_bound_db
            below = low.achievable_noise_db is not None and bound < low.achievable_noise_db
            if below and not np.any(self.scan.violation(spec) <= 0):
                stats = dataclasses.replace(low.stats, scan_feasible=0) if low.stats is not None else None
                sol = self._infeasible(spec, low, stats, "below achievable")
                return dataclasses.replace(sol, solve_time_s=time.perf_counter() - clock)
        sol = self._solve(spec, objective, known, list(starts), basins)
        if basins and objective == "disturbance" and sol.status not in (Status.OPTIMAL, Status.FEASIBLE):
            sol = self._unsolved(spec, sol, list(known))
        return dataclasses.replace(sol, solve_time_s=time.perf_counter() - clock)

    def _meets(self, ev: Evaluation, objective: str) -> bool:
        return ev.meets_spec if objective == "disturbance" else ev.meets_all_but("noise")

    def _value(self, ev: Evaluation, objective: str) -> float:
        return ev.disturbance_db if objective == "disturbance" else ev.noise_db

    def _scan_starts(self, spec: Spec, objective: str, basins: int, slices: int, near: int = 0) -> list[int]:
        """Scan points to start from: the best points of ``basins`` basins, of ``slices`` log slices of ``g_v``
        (three parameters) and of ``near`` basins of the nearly feasible points that beat every feasible one.

        Basins seen as grid-local minima can merge along a constraint
        boundary; the slices keep the starts spread over the box. A basin
        whose feasible part is thinner than a scan cell has no feasible scan
        point at all: its nearly feasible points (within
        ``SolverSettings.near_db``) are starts if they beat the best feasible
        point.
        """
        scan = self.scan
        idx = scan.basins(spec, objective, basins) if basins else []
        if idx and slices and len(scan.free) >= 3:
            idx += [i for i in scan.slices(spec, objective, slices) if i not in idx]
        if near:
            values, violation = scan.objective(objective), scan.violation(spec, objective)
            best = values[violation <= 0].min() if np.any(violation <= 0) else math.inf
            near_idx = scan.basins(spec, objective, 4 * near, self.settings.near_db)
            idx += [i for i in near_idx if violation[i] > 0 and values[i] < best][:near]
        return idx

    def _solve(self, spec: Spec, objective: str, known: list, extra_starts: list, basins: bool = True) -> Solution:
        from .optimize import default_grid

        s = self.settings
        scan = self.scan
        violation = scan.violation(spec, objective)
        feasible = violation <= 0
        values = scan.objective(objective)
        best_scan = float(values[feasible].min()) if feasible.any() else None
        basin_idx = self._scan_starts(spec, objective, s.basins, s.slices) if basins else []
        scan_starts = basin_idx
        if basins and not basin_idx and objective == "noise":
            # Nothing within the margin on the scan's grid: the least violating points, where the grid may be coarse.
            # (For the design objective the least-noisy search decides whether the bound is reachable at all.)
            scan_starts = scan.least_violating(spec, objective, 2)
        if basins and s.near_basins:
            near = self._scan_starts(spec, objective, 0, 0, s.near_basins)
            scan_starts = scan_starts + [i for i in near if i not in scan_starts]
        # The worst frequencies that seed every start's grid: those of a fixed set of scan points, whatever the
        # starts (more basins or slices, known designs, extra starts must not change another start's grid).
        seeding = (s.seed_basins, s.seed_slices)
        if not basins:
            seeds = []
        elif seeding == (s.basins, s.slices):
            seeds = list(basin_idx)  # the same points (the default settings): not searched for again
        else:
            seeds = self._scan_starts(spec, objective, *seeding)
        if basins and not seeds and objective == "noise":
            seeds = scan.least_violating(spec, objective, 2)

        found: list[_Found] = []
        for label, params, *given in known:
            params = {p: float(params[p]) for p in self.family.params}
            if not self.in_box(params):
                continue
            ev = judge(given[0], spec) if given and given[0] is not None else self.evaluate(params, spec)
            if self._meets(ev, objective):
                local = len(given) > 1 and bool(given[1])
                found.append(_Found(params, ev, self._value(ev, objective), label, local))

        # Starts: the known designs first, then a looser neighbour's, then each basin's best point. Each start is
        # solved and refined on its own grid: the default grid, the seeds' worst frequencies and its own. What one
        # start finds does not depend on which other starts exist, so more starts or known designs never make the
        # result worse (tests/test_global.py).
        base = default_grid(spec, self.problem.implementation.nyquist, *s.nlp_grid)
        if seeds:
            hints = [_worst_at(scan, i) for i in seeds]
            base = base.refined(**{b: np.concatenate([h[b] for h in hints]) for b in hints[0]})
        starts = [(f.params, _worst_at(f.evaluation)) for f in found if not f.local]
        starts += [(dict(p), None) for p in extra_starts if self.in_box(p)]
        starts += [(scan.params(i, self.fixed), _worst_at(scan, i)) for i in scan_starts]
        grids = [base.refined(**hint) if hint else base for _, hint in starts]
        grid = base
        nlp = self._nlp(objective, spec, base) if starts else None
        runs = []
        for (start, _), own in zip(starts, grids, strict=True):
            nlp.set_grid(own)
            runs.append(nlp.solve({p: start[p] for p in nlp.free}))
        iterations = sum(r.iterations for r in runs)
        accepted = sorted((k for k, r in enumerate(runs) if r.success), key=lambda k: runs[k].objective)
        rounds_used = 0

        # Certify in order of the NLP objective; one that is already worse than a certified design is skipped.
        # With margin limits the starts' solves impose them through the sensitivity circle (sufficient); each is
        # then polished with the margins imposed exactly, at its own crossovers (Nlp.exact_margins).
        margins = spec.gain_margin_db is not None or spec.phase_margin_deg is not None
        # the log-parameters of the runs whose refinement ended certified, and of the local optima known
        free = [p for p in self.family.params if p not in self.fixed]
        refined = [np.log([f.params[p] for p in free]) for f in found if f.local]
        # A round's certification stops where its poles or peaks already fail (a round that fails is read only for
        # where its worst values lie); with margin limits every round's crossovers are read, so only instability.
        # Without margin limits the margins decide nothing: only the reported design's are computed (at the end).
        peak_kinds = ("pole_radius", "ms", "noise") if objective == "disturbance" else ("pole_radius", "ms")
        screen = ("stability",) if margins else ("stability", *peak_kinds)

        def seen(params) -> bool:  # within same_point of a run refined until certified, or of a known local optimum
            point = np.log([params[p] for p in free])
            return any(np.max(np.abs(point - other)) <= s.same_point for other in refined)

        for k_run in accepted:
            run = runs[k_run]
            incumbent = min((f.value for f in found), default=math.inf)
            if run.objective > incumbent + s.agree_db and not margins:
                break
            if seen(run.params):
                continue  # a run that ended where an earlier one did: its refinement would repeat that one's
            last = {}

            def solve_on(grid, run=run, last=last):
                nonlocal iterations
                if "run" in last:
                    if margins:
                        nlp.exact_margins = True
                        grid = dataclasses.replace(grid, **last["crossovers"])
                    nlp.set_grid(grid)
                    r = nlp.solve(last["run"].params)
                    iterations += r.iterations
                    if not r.success or seen(r.params):  # a refined round that reaches a certified optimum: stop
                        return None
                    if not margins and r.objective > min((f.value for f in found), default=math.inf) + s.agree_db:
                        return None  # certify's stop, ahead of its evaluation: what it would add cannot be the best
                else:
                    r = run
                last["run"] = r
                return r

            def certify(r, last=last):
                ev = self.evaluate(r.params, spec, screen, margins)
                if not ev.stable:
                    return False, None
                last["crossovers"] = {
                    "phase_crossover": np.asarray(ev.phase_crossovers_rad_s),
                    "gain_crossover": np.asarray(ev.gain_crossovers_rad_s),
                }
                gap = self._value(ev, objective) - r.objective
                exact = not margins or nlp.exact_margins  # the NLP solved this problem, not the circle's
                if self._meets(ev, objective):  # every certified round is kept: a later one may fail
                    value = self._value(ev, objective)
                    # with margin limits the NLP holds them at the last round's crossovers, not at its own: its
                    # point is no local optimum of the spec (the crossovers move with it); the polish decides
                    local = exact and gap <= s.agree_db and not margins
                    found.append(_Found(dict(r.params), ev, value, "local solve", local))
                if not margins and r.objective > min((f.value for f in found), default=math.inf) + s.agree_db:
                    return False, None  # this refinement cannot beat a certified design any more: stop it
                done = self._meets(ev, objective) and gap <= s.refine_gap_db and exact
                return done, _worst_at(ev)

            try:
                end, done, k = refine_until_certified(solve_on, certify, grids[k_run], s.rounds)
            finally:
                nlp.exact_margins = False
            rounds_used += k
            if done:  # where the run ended and where its refinement did
                refined += [np.log([r.params[p] for p in free]) for r in (run, end)]

        # No certified design from any start, or none as good as the best scan point: certify the best scan points
        # (the scan may be right where IPOPT is not; with margin limits the local solves start from the circle and
        # may not get out of its basin). The same points whatever the starts found, so that more starts cannot
        # lose a scan point's design.
        incumbent = min((f.value for f in found), default=math.inf)
        if basins and feasible.any() and best_scan < incumbent - s.agree_db:
            order = np.argsort(np.where(feasible, values, np.inf), kind="stable")
            for i in [*basin_idx, *order[: 2 * s.basins]][: 2 * s.basins]:
                params = scan.params(int(i), self.fixed)
                ev = self.evaluate(params, spec)
                if self._meets(ev, objective):
                    found.append(_Found(params, ev, self._value(ev, objective), "scan point", False))
                    break

        if margins and objective == "disturbance":  # the margins as they are, at the crossovers that move
            starts_polished: list[np.ndarray] = []
            for f in sorted(found, key=lambda f: f.value):
                if len(starts_polished) == s.margin_polish:
                    break
                point = np.log([f.params[p] for p in free])
                if any(np.max(np.abs(point - other)) <= 1e-3 for other in starts_polished):
                    continue  # the same start within a 4-digit rounding: the same polish
                starts_polished.append(point)
                if (polished := self._polish(f.params, spec)) is not None:
                    found.append(polished)

        status_text = runs[accepted[0]] if accepted else (runs[0] if runs else None)
        return_status = status_text.return_status if status_text is not None else "no start"

        def stats(agreeing: int, source: str) -> SolverStats:
            return SolverStats(
                scan.size,
                int(np.count_nonzero(feasible)),
                len(basin_idx),
                len(starts),
                len(accepted),
                agreeing,
                best_scan,
                rounds_used,
                iterations,
                return_status,
                nlp.grid.size if nlp is not None else grid.size,
                source,
            )

        if not found:
            reasons = sorted({r.return_status for r in runs})
            return Solution(Status.SOLVER_FAILURE, {}, None, stats(0, ""), ", ".join(reasons) or "no start")
        best = min(found, key=lambda f: (f.value, not f.local))
        if best.source == "local solve" and not margins:  # certified without its margins, which are reported
            best = dataclasses.replace(best, evaluation=self.with_margins(best.params, spec))
        agreeing = sum(f.local and f.value - best.value <= s.agree_db for f in found)
        status = Status.OPTIMAL if agreeing else Status.FEASIBLE
        source = best.source
        if not best.local and agreeing:
            source = f"{best.source} (= a local optimum)"
        message = ""
        if status == Status.FEASIBLE:
            message = (
                f"certified {best.source}; the local solver found no optimum as good"
                f" ({', '.join(sorted({r.return_status for r in runs})) or 'no start'})"
            )
        return Solution(status, best.params, best.evaluation, stats(agreeing, source), message)

    def _unsolved(self, spec: Spec, sol: Solution, known: list) -> Solution:
        """No certified design: is the spec reachable at all? (the tightest noise bound, itself certified)."""
        if self._least_noisy is None:
            low = self._solve(spec, "noise", known, [])
            achievable = low.evaluation.noise_db if low.evaluation is not None and low.params else None
            self._least_noisy = dataclasses.replace(low, achievable_noise_db=achievable)
        low = self._least_noisy
        achievable = low.achievable_noise_db
        bound = math.inf if spec.noise_bound_db is None else spec.noise_bound_db
        if achievable is not None and achievable <= bound + 1e-9:
            # Reachable after all: the least-noisy design is itself certified within the spec; start from it.
            again = self._solve(spec, "disturbance", [("least-noisy design", low.params)], [])
            if again.status in (Status.OPTIMAL, Status.FEASIBLE):
                return again
            ev = self.evaluate(low.params, spec)
            if ev.meets_spec:
                return Solution(Status.FEASIBLE, low.params, ev, low.stats, "certified least-noisy design")
            msg = (
                f"the least-noisy design reaches {achievable:.4f} dB, at the noise bound, "
                "yet no design within the bound was certified"
            )
            return Solution(Status.SOLVER_FAILURE, {}, None, sol.stats, msg, achievable)
        return self._infeasible(spec, low, sol.stats, sol.message)

    def _polish(self, params: Mapping[str, float], spec: Spec) -> _Found | None:
        """A certified design under margin limits, moved to a local optimum of the spec as it is.

        The NLP holds a phase or gain margin at fixed crossover frequencies,
        which move with the design: its point can lie far from any optimum
        (on the default problem at -20 dB, 6 dB and 45 deg: 2.3 dB short, the
        phase margin 10 deg above its limit). COBYLA (scipy, derivative-free,
        in the log-parameters) minimises the certified disturbance figure
        under every limit's certified slack (``_slacks``), each kept
        ``BACKOFF_DB`` inside; the end point is certified again. None where it
        does not meet the spec; ``local`` where COBYLA converged.
        """
        from scipy.optimize import minimize

        from .optimize import BACKOFF_DB

        free = [p for p in self.family.params if p not in self.fixed]
        lo, hi = (np.log([self.box[p][k] for p in free]) for k in (0, 1))
        memo: dict[bytes, Evaluation] = {}

        def design(u) -> dict[str, float]:
            return {**self.fixed, **dict(zip(free, np.exp(np.clip(u, lo, hi)).tolist(), strict=True))}

        def at(u) -> Evaluation:
            key = np.asarray(u, float).tobytes()
            if key not in memo:
                memo[key] = self.evaluate(design(u), spec)
            return memo[key]

        def objective(u) -> float:
            d = at(u).disturbance_db
            return d if math.isfinite(d) else 1e3

        def slacks(u) -> np.ndarray:
            box = np.concatenate([u - lo, hi - u]) * 20  # dB-like: 20 per neper
            order = [20 * (u[free.index(b)] - u[free.index(a)]) for a, b in self.family.ordering]
            return np.concatenate([_slacks(at(u), spec), box, order]) - BACKOFF_DB

        u0 = np.log([params[p] for p in free])
        r = minimize(objective, u0, method="COBYLA", constraints=[{"type": "ineq", "fun": slacks}],
                     options={"rhobeg": 0.05, "tol": 1e-4, "maxiter": 100 * len(free)})  # fmt: skip
        out = design(r.x)
        ev = self.evaluate(out, spec)
        if not self.family.admits(out) or not ev.meets_spec:
            return None
        return _Found(out, ev, ev.disturbance_db, "margin polish", bool(r.success))

    def _reachable(self, spec: Spec) -> str:
        """What each limit could reach with the others: for every limit of ``spec``, the best value among the scan's
        points that meet all the other limits (not the noise bound), certified there; "" where none is found.

        A limit is listed only where it alone stands in the way at some scan
        point. Each figure is an upper bound on the best this family reaches,
        and each is its own design: two limits listed are not met by one.
        """
        base = dataclasses.replace(spec, noise_bound_db=None)
        scan = self.scan
        limits = [  # (name, the spec without this limit, the scan's figure to minimise, whether the spec sets it)
            ("|S|", {"ms": 1e12}, scan.ms_db, True),
            ("gain margin", {"gain_margin_db": None}, -scan.gain_margin_db, spec.gain_margin_db is not None),
            (
                "phase margin",
                {"phase_margin_deg": None},
                -np.abs(scan.phase_margin_deg),
                spec.phase_margin_deg is not None,
            ),
            ("pole radius", {"pole_radius": None}, scan.pole_radius, spec.pole_radius is not None),
            ("chatter", {"chatter_bound": None}, scan.chatter_nm, spec.chatter_bound is not None),
            ("jitter", {"jitter_bound": None}, scan.jitter_rad, spec.jitter_bound is not None),
        ]
        out = []
        for name, relax, values, given in limits:
            if not given or values is None:
                continue
            others = dataclasses.replace(base, **relax)
            ok = np.flatnonzero((scan.violation(others, "disturbance") <= 0) & ~np.isnan(values))
            if not ok.size:
                continue
            params = scan.params(int(ok[np.argmin(values[ok])]))
            ev = self.evaluate(params, others)
            if ev.meets_spec:
                out.append(f"{name} {_limit_figure(name, ev)} at {_params_text(params)}")
        if not out:
            return ""
        alone = " (each alone)" if len(out) > 1 else ""
        return f"; reachable with the other limits{alone} (the scan's best, certified): {', '.join(out)}"

    def _infeasible(self, spec: Spec, low: Solution, stats: SolverStats | None, reason: str) -> Solution:
        """The verdict when no design was certified: ``low`` is the least-noisy search's result."""
        achievable = low.achievable_noise_db
        if stats is not None and stats.scan_feasible > 0:  # the scan saw designs within the spec: not a proof
            msg = f"no certified design ({reason}), though {stats.scan_feasible} scan points are within the limits"
            return Solution(Status.SOLVER_FAILURE, {}, None, stats, msg, achievable)
        if achievable is not None and spec.noise_bound_db is not None:
            channel = "theta/eps" if spec.noise_channel == "position" else "u/eps"
            edges = [e for e, _ in self.family.at_edges(low.params, self.box, self.problem.implementation)]
            msg = (
                f"noise bound {spec.noise_bound_db:g} dB is not reachable with |S| <= {spec.ms:g}: "
                f"the tightest {channel} bound this family achieves in the search box is {achievable:.2f} dB"
                f" (at {_params_text(low.params)}"
                + (f"; on the box's edge, {', '.join(edges)}: a wider [bounds] may reach further)" if edges else ")")
            )
            if stats is not None and reason == "below achievable":
                stats = dataclasses.replace(stats, source=reason)
            ev = judge(low.evaluation, spec)
            return Solution(Status.INFEASIBLE, low.params, ev, stats, msg, achievable)
        limits = [f"|S| <= {spec.ms:g}", "stability"]
        if spec.gain_margin_db is not None:
            limits.append(f"gain margin >= {spec.gain_margin_db:g} dB")
        if spec.phase_margin_deg is not None:
            limits.append(f"phase margin >= {spec.phase_margin_deg:g} deg")
        if spec.pole_radius is not None:
            limits.append(f"pole radius <= {spec.pole_radius:g}")
        if spec.chatter_bound is not None:
            limits.append(f"chatter <= {1e3 * spec.chatter_bound:.4g} mNm RMS")
        if spec.jitter_bound is not None:
            limits.append(f"jitter <= {1e6 * spec.jitter_bound:.4g} urad RMS")
        box = ", ".join(f"{p} in [{lo:.4g}, {hi:.4g}]" for p, (lo, hi) in self.box.items())
        held = ", ".join(f"{p}={v:.4g}" for p, v in self.fixed.items())
        without = " even without the noise bound" if spec.noise_bound_db is not None else ""
        msg = f"no design meets {' and '.join(limits)}{without} (search box {box}{'; fixed ' + held if held else ''})"
        if low.stats is not None and low.stats.scan_feasible == 0:
            msg += f"; no feasible point among {low.stats.scan_points} scan points"
            msg += f" and none from {low.stats.starts} starts"
            return Solution(Status.INFEASIBLE, {}, None, stats, msg + self._reachable(spec))
        msg = f"no certified design ({reason}), though the scan found points within the limits"
        return Solution(Status.SOLVER_FAILURE, {}, None, stats, msg)


def share_nested(found: Mapping[str, Solution], agree_db: float) -> dict[str, Solution]:
    """Results of nested families made consistent.

    ``found`` maps family names to their results. Where a family's certified
    design meets the orderings of a family it contains (the first-order
    optimum with ``g_dis <= g_v``) and beats that family's result (by any
    margin: the two are then one design), it is that family's result too: the
    optimum over the larger set, inside the smaller. An ``optimal`` result is
    kept against a merely ``feasible`` one within ``agree_db``.
    """
    out = dict(found)
    for name, outer in found.items():
        if outer.evaluation is None or outer.status not in (Status.OPTIMAL, Status.FEASIBLE):
            continue
        for m in contained_families(get_family(name), found):
            inner = out[m]
            if not get_family(m).admits(outer.params):
                continue
            ok = inner.evaluation is not None and inner.status in (Status.OPTIMAL, Status.FEASIBLE)
            if ok:
                inner_db, outer_db = inner.evaluation.disturbance_db, outer.evaluation.disturbance_db
                better = inner.params == outer.params or inner_db < outer_db
                # an optimum is not replaced by a design that is only feasible and no better than agree_db
                only_feasible = inner.status == Status.OPTIMAL and outer.status != Status.OPTIMAL
                if better or (only_feasible and inner_db <= outer_db + agree_db):
                    continue
            note = f"the {name} optimum, which meets {m}'s ordering"
            stats = dataclasses.replace(outer.stats, source=note) if outer.stats is not None else None
            out[m] = dataclasses.replace(outer, stats=stats)
    return out


def _worst_at(figures, i: int | None = None) -> dict[str, np.ndarray]:
    """Where a design's (an ``Evaluation``'s) or scan point ``i``'s worst cases lie, per NLP band [rad/s]."""
    out = {}
    for band, name in (("disturbance", "disturbance_at"), ("noise", "noise_at"), ("sensitivity", "ms_at")):
        w = np.atleast_1d(np.asarray(getattr(figures, name) if i is None else getattr(figures, name)[i], float))
        out[band] = w[np.isfinite(w)]
    return out


def _params_text(params: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in params.items())


def _slacks(ev: Evaluation, spec: Spec) -> np.ndarray:
    """Every limit's slack at a certified evaluation, >= 0 within it, dB-like (``Search._polish``'s constraints).

    As ``judge`` reads them: |S|, the noise bound, the margins (a phase
    margin in tens of degrees), the pole radius (hundredths), the budgets.
    An unstable loop is 100 outside every limit.
    """
    parts = [lambda: spec.ms_db - ev.ms_db]
    if spec.noise_bound_db is not None:
        parts.append(lambda: spec.noise_bound_db - ev.noise_db)
    if spec.gain_margin_db is not None:
        parts.append(lambda: min(ev.gain_margin_db, 100.0) - spec.gain_margin_db)
    if spec.phase_margin_deg is not None:
        parts.append(lambda: (min(abs(ev.phase_margin_deg), 180.0) - spec.phase_margin_deg) / 10)
    if spec.pole_radius is not None:
        parts.append(lambda: 100 * (spec.pole_radius - ev.pole_radius))
    if spec.chatter_bound is not None:
        parts.append(lambda: 20 * math.log10(spec.chatter_bound / ev.chatter_nm))
    if spec.jitter_bound is not None:
        parts.append(lambda: 20 * math.log10(spec.jitter_bound / ev.jitter_rad))
    if not ev.stable:
        return np.full(len(parts), -100.0)
    with np.errstate(all="ignore"):
        values = np.array([f() for f in parts], float)
    return np.where(np.isfinite(values), values, -100.0)


def _limit_figure(name: str, ev: Evaluation) -> str:
    """One certified figure of ``ev`` in the units its limit is written in (``Search._reachable``)."""
    if name == "|S|":
        return f"{10 ** (ev.ms_db / 20):.4g} ({ev.ms_db:.2f} dB)"
    if name == "gain margin":
        return f"{ev.gain_margin_db:.2f} dB"
    if name == "phase margin":
        return f"{abs(ev.phase_margin_deg):.1f} deg"
    if name == "pole radius":
        return f"{ev.pole_radius:.4g}"
    return f"{1e3 * ev.chatter_nm:.4g} mNm RMS" if name == "chatter" else f"{1e6 * ev.jitter_rad:.4g} urad RMS"


def certified_solve(
    problem: Problem,
    family: str | Family,
    spec: Spec,
    fixed: Mapping[str, float] | None = None,
    plants: Sequence = (),
    known: Iterable[tuple[str, Mapping[str, float]]] = (),
    settings: SolverSettings | None = None,
) -> Solution:
    """``Search(problem, family, spec, fixed, plants, settings).solve(known=known)``."""
    return Search(problem, family, spec, fixed, plants, settings).solve(known=known)
