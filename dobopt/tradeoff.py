"""The trade-off curve: best certified low-band suppression against the noise bound.

``tradeoff(problem, spec, bounds_db, families)`` solves the design problem of
each family at every noise bound of a sweep. Up the bounds, tightest first,
each solve starts from the previous bound's optimum, which is feasible for the
looser bound (warm start: one IPOPT run of a few iterations instead of a
multi-start scan); a family whose designs are also designs of another
(``conventional`` inside ``first-order``: the same blocks without the
ordering) also starts from that family's optimum at the same bound. Every
``multistart_every``-th bound, the loosest one, and any bound where no warm
start gives a certified optimum are also solved cold by ``dobopt.optimise``
(multi-start; it also says whether a bound is reachable at all): continuation
follows one basin and a better one can open up as the bound loosens. Then,
down the bounds, each bound is solved again from the looser neighbour's
design, which carries a better basin back to tighter bounds. Every point is
certified on the dense grid (``dobopt.certify.evaluate``) against its own bound.

Two properties hold by construction, not by luck of the solver: a looser bound
never gives a worse optimum, and a family never does worse than a family it
contains. The certified design of the tighter bound (of the contained family)
is a candidate at every point; if it beats what the solver found, it is kept
with status ``feasible`` (certified, but not an IPOPT optimum of that bound),
so the curve is monotone and ``first-order <= conventional`` exactly.

Nothing here prints or writes files.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .certify import Evaluation, evaluate
from .designs import INFEASIBLE, MAX_ROUNDS, OPTIMAL, SOLVER_FAILURE, _bounds, optimise
from .loop import Loop
from .model import Problem
from .observers import FAMILIES, Family, get_family
from .optimize import Nlp, default_grid
from .output import json_safe
from .spec import Spec, parse_db

__all__ = [
    "FEASIBLE",
    "STATUSES",
    "Curve",
    "Limit",
    "Tradeoff",
    "tradeoff",
    "parse_noise_bounds",
    "contained_families",
]

FEASIBLE = "feasible"  # certified, taken over from a tighter bound or a contained family
STATUSES = (OPTIMAL, FEASIBLE, INFEASIBLE, SOLVER_FAILURE)
AGREE_DB = 0.01  # a carried design this close to a solver optimum counts as that optimum (as dobopt.designs)
MAX_BOUNDS = 1000
REFINE_GAP_DB = 1e-3  # certified figure within this of the NLP's: stop refining (as dobopt.designs)


def _readonly(values, dtype=float) -> np.ndarray:
    a = np.array(values, dtype=dtype)
    a.setflags(write=False)
    return a


def _none_if_nan(x: float) -> float | None:
    return None if not math.isfinite(x) else float(x)


@dataclass(frozen=True, eq=False)
class Curve:
    """One family's trade-off: per noise bound, the certified optimum.

    Arrays are aligned with ``bounds_db`` (ascending); figures are NaN and
    ``params`` empty where the family has no design at that bound.

    Attributes
    ----------
    family : str
    bounds_db : ndarray
        Noise bounds [dB].
    disturbance_db : ndarray
        Certified max |theta/tau_l| over the disturbance band [dB re rad/Nm].
    noise_db, ms_db : ndarray
        Certified worst noise map over the noise band and max |S| [dB].
    status : tuple of str
        ``optimal``, ``feasible``, ``infeasible`` or ``solver-failure`` per bound.
    source : tuple of str
        Where the point came from: ``multistart``, ``warm from -22 dB``,
        ``warm from conventional``, ``carried from -22 dB``, ...
    params : tuple of dict
        The design's parameters per bound.
    solve_time_s : ndarray
        Wall time spent on each bound [s].
    achievable_noise_db : float or None
        For a family infeasible at some bound: the tightest noise bound it
        reaches under the margin (from ``dobopt.optimise``).
    messages : tuple of str
    """

    family: str
    bounds_db: np.ndarray
    disturbance_db: np.ndarray
    noise_db: np.ndarray
    ms_db: np.ndarray
    status: tuple[str, ...]
    source: tuple[str, ...]
    params: tuple[dict, ...]
    solve_time_s: np.ndarray
    achievable_noise_db: float | None = None
    messages: tuple[str, ...] = ()

    @property
    def feasible(self) -> np.ndarray:
        """Where the family has a certified design."""
        return np.array([s in (OPTIMAL, FEASIBLE) for s in self.status])

    def to_dict(self, timing: bool = True) -> dict:
        out = {
            "family": self.family,
            "noise_bounds_db": [float(b) for b in self.bounds_db],
            "disturbance_db": [_none_if_nan(x) for x in self.disturbance_db],
            "noise_db": [_none_if_nan(x) for x in self.noise_db],
            "ms_db": [_none_if_nan(x) for x in self.ms_db],
            "status": list(self.status),
            "source": list(self.source),
            "params": [dict(p) for p in self.params],
            "achievable_noise_db": self.achievable_noise_db,
            "messages": list(self.messages),
        }
        if timing:
            out["solve_time_s"] = [float(t) for t in self.solve_time_s]
        return out


@dataclass(frozen=True, eq=False)
class Limit:
    """The limit over all LTI controllers per noise bound (``dobopt.bound.bound``, FIR length ``n``).

    ``bound_db`` is the certified worst low-band ``|theta/tau_l|`` [dB] of
    the recovered controller (order about ``n + 1``), NaN where the status is
    not ``optimal``. It is a limit at that controller order: where the spec
    leaves the band between the disturbance and the noise band free it keeps
    falling as ``n`` grows (see ``dobopt.bound``).

    Attributes
    ----------
    bounds_db : ndarray
        Noise bounds [dB], as the curves'.
    bound_db : ndarray
        Certified limit [dB]; NaN where ``status`` is not ``optimal``.
    status : tuple of str
        ``dobopt.bound.Bound.status`` per bound.
    n : int
        FIR length of the Youla parameter.
    nominal : tuple of str
        The nominal controller around which each bound was solved.
    messages : tuple of str
    """

    bounds_db: np.ndarray
    bound_db: np.ndarray
    status: tuple[str, ...]
    n: int
    nominal: tuple[str, ...] = ()
    messages: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return json_safe(
            {
                "n": self.n,
                "noise_bounds_db": [float(b) for b in self.bounds_db],
                "bound_db": [float(x) for x in self.bound_db],
                "status": list(self.status),
                "nominal": list(self.nominal),
                "messages": list(self.messages),
            }
        )


@dataclass(frozen=True, eq=False)
class Tradeoff:
    """The trade-off of several families over one sweep of noise bounds.

    ``spec`` is the specification every point shares; its own noise bound is
    replaced by each point's.
    """

    problem: Problem = field(repr=False)
    spec: Spec
    bounds_db: np.ndarray
    curves: tuple[Curve, ...]
    solve_time_s: float = 0.0
    limit: Limit | None = None

    def curve(self, family: str) -> Curve:
        """The curve of one family."""
        for c in self.curves:
            if c.family == family:
                return c
        raise ValueError(f"tradeoff: no curve for family {family!r}; have {', '.join(c.family for c in self.curves)}")

    def advantage_db(self, family: str = "first-order", over: str = "conventional") -> np.ndarray:
        """How much lower ``family``'s optimum is than ``over``'s, per bound [dB] (NaN where either has none)."""
        return self.curve(over).disturbance_db - self.curve(family).disturbance_db

    def to_dict(self, timing: bool = True) -> dict:
        """Everything, JSON-ready (non-finite as None); ``timing=False`` leaves wall times out (reproducible)."""
        from .problems import problem_to_dict

        spec = self.spec.to_dict()
        del spec["noise_bound_db"]
        out = {
            "noise_bounds_db": [float(b) for b in self.bounds_db],
            "spec": spec,
            "problem": problem_to_dict(self.problem),
            "families": {c.family: c.to_dict(timing) for c in self.curves},
            "limit": self.limit.to_dict() if self.limit is not None else None,
        }
        if timing:
            out["solve_time_s"] = self.solve_time_s
        return json_safe(out)


# -- bounds as users write them ---------------------------------------------------

_RANGE = re.compile(r"^\s*([^:]+):([^:]+):([^:]+)\s*$")


def parse_noise_bounds(text: str | Iterable[float], name: str = "noise_bounds") -> np.ndarray:
    """Noise bounds [dB] from ``"-40dB:0dB:2dB"`` (LO:HI:STEP, both ends included) or ``"-40dB,-20dB"``.

    Returns the bounds sorted ascending, without repeats; a sequence of
    numbers is taken as dB.
    """
    if not isinstance(text, str):
        values = [parse_db(v, name) for v in text]
    elif m := _RANGE.match(text):
        lo, hi, step = (parse_db(v, name) for v in m.groups())
        if step <= 0:
            raise ValueError(f"{name} = {text!r}: the step must be positive")
        if hi < lo:
            raise ValueError(f"{name} = {text!r}: write LO:HI:STEP with LO <= HI")
        count = math.floor((hi - lo) / step + 1e-9) + 1
        if count > MAX_BOUNDS:
            raise ValueError(f"{name} = {text!r} gives {count} bounds; at most {MAX_BOUNDS}")
        values = [round(lo + k * step, 9) for k in range(count)]
    else:
        values = [parse_db(v, name) for v in text.split(",") if v.strip()]
    if not values:
        raise ValueError(f"{name} = {text!r}: give at least one bound, e.g. -40dB:0dB:2dB or -30dB,-20dB")
    if len(values) > MAX_BOUNDS:
        raise ValueError(f"{name}: {len(values)} bounds; at most {MAX_BOUNDS}")
    return _readonly(sorted(set(values)))


# -- which families contain which -----------------------------------------------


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


def _solve_order(names: Sequence[str]) -> list[str]:
    """Contained families before the families that contain them."""
    done: list[str] = []
    pending = list(names)
    while pending:
        for n in pending:
            inner = contained_families(get_family(n), pending)
            if not [m for m in inner if m not in done]:
                done.append(n)
                pending.remove(n)
                break
        else:  # a cycle (two families containing each other): keep the given order
            done += pending
            break
    return done


# -- one family's sweep -----------------------------------------------------------


@dataclass(frozen=True)
class _Point:
    status: str
    source: str
    params: dict
    evaluation: Evaluation | None
    elapsed: float = 0.0
    message: str = ""

    @property
    def disturbance_db(self) -> float:
        return self.evaluation.disturbance_db if self.evaluation is not None else math.inf


class _Sweep:
    """Warm-started solves of one family, reusing one NLP across bounds."""

    def __init__(self, problem: Problem, family: Family, spec: Spec):
        self.problem, self.family = problem, family
        self.box = _bounds(family, problem, spec, {})
        self.nlp: Nlp | None = None

    def _nlp(self, spec: Spec, hint: Evaluation | None) -> Nlp:
        """The NLP at this bound, on the default grid plus the start's worst frequencies."""
        grid = default_grid(spec, self.problem.implementation.nyquist)
        if hint is not None:
            grid = grid.refined(disturbance=hint.disturbance_at, noise=hint.noise_at, sensitivity=hint.ms_at)
        if self.nlp is None:
            self.nlp = Nlp(self.problem, self.family, spec, grid, self.box, {}, "disturbance")
        else:
            # The noise bound enters only the constraint bounds, which set_grid
            # recomputes from nlp.spec: retarget the built NLP instead of building anew.
            self.nlp.spec = spec
            self.nlp.set_grid(grid)
        return self.nlp

    def in_box(self, params: Mapping[str, float]) -> bool:
        return all(lo <= params[p] <= hi for p, (lo, hi) in self.box.items())

    def warm(self, spec: Spec, start: _Point) -> _Point | None:
        """IPOPT from a design, certify, refine the grid where the dense grid disagrees.

        Returns the best certified design found, or None.
        """
        nlp = self._nlp(spec, start.evaluation)
        run = nlp.solve({p: start.params[p] for p in nlp.free})
        best: tuple[float, dict, Evaluation] | None = None
        for rounds in range(MAX_ROUNDS + 1):
            loop = Loop(self.problem, self.family, run.params)
            if not (run.success and loop.is_stable()):
                break
            ev = evaluate(loop, spec)
            if ev.meets_spec and (best is None or ev.disturbance_db < best[0]):
                best = (ev.disturbance_db, dict(run.params), ev)
            if (ev.meets_spec and ev.disturbance_db - run.objective <= REFINE_GAP_DB) or rounds == MAX_ROUNDS:
                break
            nlp.set_grid(nlp.grid.refined(disturbance=ev.disturbance_at, noise=ev.noise_at, sensitivity=ev.ms_at))
            run = nlp.solve(run.params)
        if best is None:
            return None
        return _Point(OPTIMAL, "", best[1], best[2])


def _choose(candidates: list[_Point]) -> _Point | None:
    """The lowest certified figure; ``optimal`` if a solver optimum agrees with it."""
    ok = [c for c in candidates if c.evaluation is not None and c.evaluation.meets_spec]
    if not ok:
        return None
    best = min(ok, key=lambda c: (c.disturbance_db, c.status != OPTIMAL))
    if best.status != OPTIMAL:
        agree = [c for c in ok if c.status == OPTIMAL and c.disturbance_db - best.disturbance_db <= AGREE_DB]
        if agree:
            best = dataclasses.replace(best, status=OPTIMAL, source=f"{agree[0].source} (= {best.source})")
    return best


def _bound_text(b: float) -> str:
    return f"{b:g} dB"


def _sweep(
    problem: Problem,
    family: Family,
    spec: Spec,
    bounds: np.ndarray,
    inner: Mapping[str, list[_Point]],
    every: int,
    tick: Callable[[], None],
) -> tuple[list[_Point], float | None]:
    """One family's curve: a continuation up the bounds, one back down, then the monotone carry."""
    sweep = _Sweep(problem, family, spec)
    specs = [dataclasses.replace(spec, noise_bound_db=float(b)) for b in bounds]
    points: list[_Point] = []
    achievable: float | None = None
    prev: tuple[float, _Point] | None = None  # last bound with a certified design
    last = len(bounds) - 1
    for i, bound in enumerate(bounds):
        clock = time.perf_counter()
        candidates: list[_Point] = []
        # Designs known to be feasible here: the tighter bound's optimum and the
        # contained families' optima at this bound. Their certified figures
        # carry over unchanged (only the noise bound differs, and it is looser).
        known: list[tuple[str, _Point]] = []
        if prev is not None:
            known.append((f"from {_bound_text(prev[0])}", prev[1]))
        for name, pts in inner.items():
            if pts[i].status in (OPTIMAL, FEASIBLE) and sweep.in_box(pts[i].params):
                known.append((f"from {name}", pts[i]))
        for label, point in known:
            solved = sweep.warm(specs[i], point)
            if solved is not None:
                candidates.append(dataclasses.replace(solved, source=f"warm {label}"))
            candidates.append(_Point(FEASIBLE, f"carried {label}", dict(point.params), point.evaluation))
        message = ""
        status = SOLVER_FAILURE
        below = achievable is not None and bound < achievable and not known
        anchor = i % every == 0 or i == last  # multi-start here too: continuation can miss a better basin
        if (anchor or not any(c.status == OPTIMAL for c in candidates)) and not below:
            d = optimise(problem, family, specs[i])
            if d.status == OPTIMAL:
                candidates.append(_Point(OPTIMAL, "multistart", dict(d.params), d.evaluation))
            else:
                status, message = d.status, d.message
                if d.achievable_noise_db is not None:
                    achievable = d.achievable_noise_db if achievable is None else min(achievable, d.achievable_noise_db)
        elif below:
            status = INFEASIBLE
            message = f"noise bound {bound:g} dB is below the tightest bound this family reaches, {achievable:.2f} dB"
        best = _choose(candidates)
        elapsed = time.perf_counter() - clock
        if best is None:
            points.append(_Point(status, "multistart" if not below else "below achievable", {}, None, elapsed, message))
        else:
            points.append(dataclasses.replace(best, elapsed=elapsed))
            prev = (float(bound), best)
        tick()
    # Back down: a looser bound's design may lie in a better basin; start the tighter bound there.
    for i in range(last - 1, -1, -1):
        here, looser = points[i], points[i + 1]
        if looser.status not in (OPTIMAL, FEASIBLE) or looser.params == here.params:
            continue
        clock = time.perf_counter()
        solved = sweep.warm(specs[i], looser)
        if solved is not None and (here.evaluation is None or solved.disturbance_db < here.disturbance_db):
            source = f"warm from {_bound_text(float(bounds[i + 1]))} (downwards)"
            points[i] = dataclasses.replace(solved, source=source, elapsed=here.elapsed)
        points[i] = dataclasses.replace(points[i], elapsed=points[i].elapsed + time.perf_counter() - clock)
    # Up again without solving: a tighter bound's design is feasible for every looser bound.
    for i in range(1, last + 1):
        tighter, here = points[i - 1], points[i]
        if tighter.status in (OPTIMAL, FEASIBLE) and tighter.disturbance_db < here.disturbance_db:
            carried = _Point(
                FEASIBLE,
                f"carried from {_bound_text(float(bounds[i - 1]))}",
                dict(tighter.params),
                tighter.evaluation,
                here.elapsed,
            )
            points[i] = _choose([carried, here] if here.evaluation is not None else [carried])
    return points, achievable


def _limit(problem: Problem, spec: Spec, bounds: np.ndarray, conventional: Curve | None, n: int) -> Limit:
    """``dobopt.bound.bound`` at each noise bound, around that bound's conventional optimum.

    Up the bounds, a point worse than the tighter bound's is solved again
    around the tighter bound's nominal: there the tighter optimum is feasible,
    so the looser one is no worse (up to Clarabel's accuracy); the better of
    the two is kept.
    """
    from . import bound as bound_module  # cvxpy is slow to import

    results = []
    for i, b in enumerate(bounds):
        spec_i = dataclasses.replace(spec, noise_bound_db=float(b))
        nominal = None
        if conventional is not None and conventional.status[i] in (OPTIMAL, FEASIBLE):
            nominal = Loop(problem, get_family("conventional"), conventional.params[i])
        try:
            res = bound_module.bound(problem, spec_i, n=n, nominal=nominal)
        except ValueError as err:  # no stabilising nominal
            results.append((SOLVER_FAILURE, math.nan, "", str(err), None))
            continue
        here = (res.status, _limit_db(res), res.nominal.label, res.message, res.nominal)
        prev = results[-1] if results else None
        if prev is not None and prev[4] is not None and math.isfinite(prev[1]) and not here[1] <= prev[1]:
            again = bound_module.bound(problem, spec_i, n=n, nominal=prev[4])
            if math.isfinite(_limit_db(again)) and not _limit_db(again) >= here[1]:
                here = (again.status, _limit_db(again), again.nominal.label, again.message, again.nominal)
        results.append(here)
    return Limit(
        bounds_db=bounds,
        bound_db=_readonly([r[1] for r in results]),
        status=tuple(r[0] for r in results),
        n=n,
        nominal=tuple(r[2] for r in results),
        messages=tuple(r[3] for r in results),
    )


def _limit_db(res) -> float:
    return float(res.bound_db) if res.status == OPTIMAL and res.bound_db is not None else math.nan


def tradeoff(
    problem: Problem | None = None,
    spec: Spec | None = None,
    bounds_db: str | Iterable[float] = "-40dB:0dB:2dB",
    families: Iterable[str] | None = None,
    multistart_every: int = 5,
    progress: Callable[[int, int], None] | None = None,
    limit_n: int | None = None,
) -> Tradeoff:
    """Best certified low-band suppression of each family against the noise bound.

    Parameters
    ----------
    problem : Problem, optional
        Default: the paper's position-control problem.
    spec : Spec, optional
        Everything but the noise bound (which each point sets); default ``Spec()``.
    bounds_db : str or iterable of float
        Noise bounds [dB]: ``"-40dB:0dB:2dB"``, ``"-30dB,-20dB"`` or numbers.
    families : iterable of str, optional
        Default: every family.
    multistart_every : int
        Also solve every n-th bound (and the loosest) by multi-start
        (``dobopt.optimise``): continuation follows one basin, and a better
        one can open up as the bound loosens. 1: every bound (slowest).
    progress : callable, optional
        ``progress(done, total)`` after each point.
    limit_n : int, optional
        Also compute the limit over all LTI controllers at each bound
        (``dobopt.bound.bound`` with an FIR Youla parameter of this length,
        around that bound's certified conventional optimum if the
        ``conventional`` family is swept and has one, else ``bound``'s
        default nominal): ``Tradeoff.limit``. Default: none.

    Returns
    -------
    Tradeoff
        One ``Curve`` per family, in the order given, bounds ascending;
        ``limit`` set if ``limit_n`` is given.
    """
    problem = problem or Problem()
    spec = (spec or Spec()).resolve(problem.implementation)
    bounds = parse_noise_bounds(bounds_db)
    names = list(dict.fromkeys(families)) if families is not None else list(FAMILIES)
    if not names:
        raise ValueError("tradeoff: give at least one family")
    for n in names:
        get_family(n)
    for p in spec.bounds:
        if not any(p in FAMILIES[n].params for n in names):
            raise ValueError(f"bounds.{p}: no selected family has a parameter {p!r}")
    if isinstance(multistart_every, bool) or not isinstance(multistart_every, int) or multistart_every < 1:
        raise ValueError(f"multistart_every = {multistart_every!r} must be an integer >= 1")
    if limit_n is not None and (isinstance(limit_n, bool) or not isinstance(limit_n, (int, np.integer)) or limit_n < 1):
        raise ValueError(f"limit_n = {limit_n!r} is out of range: allowed integers >= 1")
    every = multistart_every
    total, done = len(names) * len(bounds), [0]

    def tick():
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    clock = time.perf_counter()
    solved: dict[str, list[_Point]] = {}
    achievable: dict[str, float | None] = {}
    for name in _solve_order(names):
        fam = get_family(name)
        inner = {m: solved[m] for m in contained_families(fam, names) if m in solved}
        solved[name], achievable[name] = _sweep(problem, fam, spec, bounds, inner, every, tick)
    curves = []
    for name in names:
        pts = solved[name]

        def col(f, pts=pts):
            return _readonly([f(p) for p in pts])

        curves.append(
            Curve(
                family=name,
                bounds_db=bounds,
                disturbance_db=col(lambda p: p.evaluation.disturbance_db if p.evaluation else math.nan),
                noise_db=col(lambda p: p.evaluation.noise_db if p.evaluation else math.nan),
                ms_db=col(lambda p: p.evaluation.ms_db if p.evaluation else math.nan),
                status=tuple(p.status for p in pts),
                source=tuple(p.source for p in pts),
                params=tuple(dict(p.params) for p in pts),
                solve_time_s=col(lambda p: p.elapsed),
                achievable_noise_db=achievable[name],
                messages=tuple(p.message for p in pts),
            )
        )
    by_name = {c.family: c for c in curves}
    limit = None if limit_n is None else _limit(problem, spec, bounds, by_name.get("conventional"), int(limit_n))
    return Tradeoff(problem, spec, bounds, tuple(curves), time.perf_counter() - clock, limit)
