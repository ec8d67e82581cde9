"""The trade-off curve: best certified low-band suppression against the noise bound.

``tradeoff(problem, spec, bounds_db, families)`` solves the design problem of
each family at every noise bound of a sweep with the same code as
``dobopt.design``: ``dobopt.solve.Search.solve``, one search per family, whose
scan of the box serves every bound. Up the bounds, tightest first, the
previous bound's certified design (feasible for the looser bound) and the
designs of the families it contains (``conventional`` inside
``first-order``) at this bound are known designs of the search; then, down
the bounds, the looser neighbour's design is an extra start.

Two properties hold by construction, not by luck of the solver: a looser bound
never gives a worse optimum, and a family never does worse than a family it
contains. A known design is kept when it beats what the search found (status
``feasible`` unless a local optimum agrees with it), so the curve is monotone
and ``first-order <= conventional`` exactly. Every point is certified
(``dobopt.certify``) against its own bound.

Nothing here prints or writes files.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from . import parallel
from ._verbs import callable_module
from .checks import MAX_FIR, check_int
from .loop import Loop
from .model import Problem
from .observers import FAMILIES, Family, contained_families, get_family, nesting_groups
from .output import json_safe
from .solve import SEARCH_MODULES, Search, Solution, SolverSettings, Status, share_nested
from .spec import Spec, parse_db, parse_torque

__all__ = [
    "Curve",
    "Limit",
    "Tradeoff",
    "tradeoff",
    "parse_noise_bounds",
    "parse_chatter_bounds",
    "SWEPT",
]

# What a sweep may vary: the Spec field and how one of its values is written.
SWEPT = {
    "noise_bound_db": lambda b: f"{b:g} dB",
    "chatter_bound": lambda b: f"{1e3 * b:.4g} mNm",
}

MAX_BOUNDS = 1000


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
        return np.array([s in (Status.OPTIMAL, Status.FEASIBLE) for s in self.status])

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
    """The limit over all LTI controllers per swept bound (``dobopt.bound.bound``, FIR length ``n``).

    ``bound_db`` is the certified worst low-band ``|theta/tau_l|`` [dB] of
    the recovered controller (order about ``n + 1``), NaN where the status is
    not ``optimal``. It is a limit at that controller order: where the spec
    leaves the band between the disturbance and the noise band free it keeps
    falling as ``n`` grows (see ``dobopt.bound``). ``converged`` says, per
    bound, what ``dobopt.bound.convergence`` makes of the bounds at ``n // 2``
    and ``n`` (None where it was not computed: ``n = 1``).

    Attributes
    ----------
    bounds_db : ndarray
        The swept bounds, as the curves' (noise bounds [dB], or chatter budgets [N m RMS]).
    bound_db : ndarray
        Certified limit [dB]; NaN where ``status`` is not ``optimal``.
    status : tuple of str
        ``dobopt.bound.Bound.status`` per bound.
    n : int
        FIR length of the Youla parameter.
    nominal : tuple of str
        The nominal controller around which each bound was solved.
    messages : tuple of str
    order : tuple of int or None
        The recovered controller's order per bound.
    converged : tuple of bool or None
        Whether the bound at ``n`` agrees with the one at ``n // 2`` within
        ``dobopt.bound.CONVERGED_DB`` (False: what a controller of that order
        reaches, not a limit over all LTI controllers).
    convergence : tuple of str
        ``dobopt.bound.Convergence.text`` per bound.
    swept : str
        A key of ``SWEPT``: what ``bounds_db`` holds.
    """

    bounds_db: np.ndarray
    bound_db: np.ndarray
    status: tuple[str, ...]
    n: int
    nominal: tuple[str, ...] = ()
    messages: tuple[str, ...] = ()
    order: tuple[int | None, ...] = ()
    converged: tuple[bool | None, ...] = ()
    convergence: tuple[str, ...] = ()
    swept: str = "noise_bound_db"

    @property
    def label(self) -> str:
        """What the curve is, for a legend or a column: ``limit N=8 (not converged)`` and the like."""
        done = [c for c in self.converged if c is not None]
        state = (
            ""
            if not done
            else " (converged)"
            if all(c is True for c in self.converged)
            else " (not converged)"
            if not any(done)
            else " (converged at some bounds)"
        )
        return f"limit N={self.n}{state}"

    @property
    def verdict(self) -> str:
        """One sentence: has the curve converged in N (``converged``), plainly."""
        from .bound import CONVERGED_DB

        what = "budget" if self.swept == "chatter_bound" else "bound"
        done = [c for c in self.converged if c is not None]
        if not done:
            why = "N/2 and N need N >= 2" if self.n < 2 else "no certified bound to compare"
            return f"FIR N={self.n}: convergence in N not shown ({why})"
        if all(c is True for c in self.converged):
            return (
                f"converged in N at every {what} (N={self.n // 2} and N={self.n} agree within {CONVERGED_DB:g} dB): "
                "the limit over all LTI controllers"
            )
        off = sum(c is not True for c in self.converged)
        return (
            f"NOT converged in N at {off} of {len(self.converged)} {what}s (N={self.n // 2} against N={self.n}, "
            f"tolerance {CONVERGED_DB:g} dB): there each figure is what a controller of order about {self.n + 1} "
            "reaches, not a limit over all LTI controllers"
        )

    def to_dict(self) -> dict:
        key = "noise_bounds_db" if self.swept == "noise_bound_db" else "chatter_bounds_nm"
        return json_safe(
            {
                "n": self.n,
                key: [float(b) for b in self.bounds_db],
                "bound_db": [float(x) for x in self.bound_db],
                "status": list(self.status),
                "order": list(self.order),
                "converged": list(self.converged),
                "convergence": list(self.convergence),
                "verdict": self.verdict,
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
    swept: str = "noise_bound_db"  # a key of SWEPT: bounds_db holds chatter bounds [N m RMS] for "chatter_bound"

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
        del spec["noise_bound_db" if self.swept == "noise_bound_db" else "chatter_bound_nm"]
        key = "noise_bounds_db" if self.swept == "noise_bound_db" else "chatter_bounds_nm"
        out = {
            key: [float(b) for b in self.bounds_db],
            "spec": spec,
            "problem": problem_to_dict(self.problem),
            "families": {c.family: _rekey(c.to_dict(timing), key) for c in self.curves},
            "limit": self.limit.to_dict() if self.limit is not None else None,
        }
        if timing:
            out["solve_time_s"] = self.solve_time_s
        return json_safe(out)


def _rekey(curve: dict, key: str) -> dict:
    """A curve's dict with its bounds under the sweep's own key (``chatter_bounds_nm`` for a chatter sweep)."""
    return {(key if k == "noise_bounds_db" else k): v for k, v in curve.items()}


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


def parse_chatter_bounds(text: str | Iterable[float], name: str = "chatter_bounds") -> np.ndarray:
    """Chatter bounds [N m RMS] from ``"1mNm:50mNm:8"`` (LO:HI:N, N log-spaced, both ends) or ``"1mNm,5mNm"``.

    Returns them ascending (loosest last), without repeats; numbers are N m.
    """
    if not isinstance(text, str):
        values = [parse_torque(v, name) for v in text]
    elif m := _RANGE.match(text):
        lo, hi = (parse_torque(v.strip(), name) for v in m.groups()[:2])
        count = m.group(3).strip()
        if not count.isdigit() or not 1 <= int(count) <= MAX_BOUNDS:
            raise ValueError(f"{name} = {text!r}: write LO:HI:N with N an integer in [1, {MAX_BOUNDS}]")
        if hi < lo:
            raise ValueError(f"{name} = {text!r}: write LO:HI:N with LO <= HI")
        values = [float(v) for v in np.geomspace(lo, hi, int(count))]
    else:
        values = [parse_torque(v.strip(), name) for v in text.split(",") if v.strip()]
    if not values:
        raise ValueError(f"{name} = {text!r}: give at least one bound, e.g. 1mNm:50mNm:8 or 2mNm,5mNm")
    if len(values) > MAX_BOUNDS:
        raise ValueError(f"{name}: {len(values)} bounds; at most {MAX_BOUNDS}")
    return _readonly(sorted(set(values)))


# -- one family's sweep -----------------------------------------------------------


def _bound_text(b: float, swept: str = "noise_bound_db") -> str:
    return SWEPT[swept](b)


def _sweep(
    problem: Problem,
    family: Family,
    spec: Spec,
    bounds: np.ndarray,
    inner: Mapping[str, list[Solution]],
    settings: SolverSettings | None,
    tick: Callable[[], None],
    inner_searches: Iterable[Search] = (),
    swept: str = "noise_bound_db",
) -> tuple[list[Solution], Search]:
    """One family's curve: ``Search.solve`` at every bound, with the neighbours' optima known.

    Up the bounds, the tighter bound's certified design (feasible here) and
    the contained families' designs at this bound are known designs: kept if
    no better one is found, so the curve is monotone and never above a
    contained family's. Then down the bounds, the looser neighbour's design
    is an extra start (it may lie in a basin the scan ranked lower).
    """
    search = Search(problem, family, spec, settings=settings)
    any(search.share_scan(other) for other in inner_searches)
    specs = [dataclasses.replace(spec, **{swept: float(b)}) for b in bounds]
    points: list[Solution] = []
    for i in range(len(bounds)):
        known = []
        if points and points[-1].evaluation is not None and points[-1].status in (Status.OPTIMAL, Status.FEASIBLE):
            known.append((f"from {_bound_text(float(bounds[i - 1]), swept)}", points[-1].params, points[-1].evaluation))
        for name, pts in inner.items():
            if pts[i].status in (Status.OPTIMAL, Status.FEASIBLE):
                known.append((f"from {name}", pts[i].params, pts[i].evaluation))
        points.append(search.solve(specs[i], known=known))
        tick()
    for i in range(len(bounds) - 2, -1, -1):
        here, looser = points[i], points[i + 1]
        if looser.status not in (Status.OPTIMAL, Status.FEASIBLE) or looser.params == here.params:
            continue
        if here.status not in (Status.OPTIMAL, Status.FEASIBLE):
            continue
        local = here.status == Status.OPTIMAL and here.stats is not None and here.stats.source == "local solve"
        known = [(here.stats.source if here.stats else "", here.params, here.evaluation, local)]
        again = search.solve(specs[i], known=known, starts=[looser.params], basins=False)
        if again.evaluation is not None and again.evaluation.disturbance_db < here.evaluation.disturbance_db:
            source = f"from {_bound_text(float(bounds[i + 1]), swept)} (downwards)"
            stats = dataclasses.replace(again.stats, source=source)
            points[i] = dataclasses.replace(again, stats=stats, solve_time_s=here.solve_time_s + again.solve_time_s)
    return points, search


def _carry_up(points: list[Solution], bounds: np.ndarray, agree_db: float, swept: str) -> list[Solution]:
    """A tighter bound's design is feasible at every looser bound: keep it where it is better."""
    out = list(points)
    for i in range(1, len(out)):
        tighter, here = out[i - 1], out[i]
        if not _ok(tighter):
            continue
        if _ok(here) and here.evaluation.disturbance_db <= tighter.evaluation.disturbance_db + agree_db:
            continue
        source = f"carried from {_bound_text(float(bounds[i - 1]), swept)}"
        stats = dataclasses.replace(tighter.stats, source=source) if tighter.stats is not None else None
        message = f"the design of {_bound_text(float(bounds[i - 1]), swept)}, better than any found here"
        out[i] = dataclasses.replace(
            tighter, status=Status.FEASIBLE, stats=stats, message=message, solve_time_s=here.solve_time_s
        )
    return out


def _ok(p: Solution) -> bool:
    return p.status in (Status.OPTIMAL, Status.FEASIBLE) and p.evaluation is not None


def _limit(
    problem: Problem,
    spec: Spec,
    bounds: np.ndarray,
    conventional: Curve | None,
    n: int,
    swept: str = "noise_bound_db",
) -> Limit:
    """``dobopt.bound.bound`` at each swept bound, around that bound's conventional optimum.

    Up the bounds, a point worse than the tighter bound's is solved again
    around the tighter bound's nominal: there the tighter optimum is feasible,
    so the looser one is no worse (up to Clarabel's accuracy); the better of
    the two is kept. With ``n >= 2`` each bound is also solved at ``n // 2``
    around the same nominal, and ``dobopt.bound.convergence`` of the two says
    whether the point is a limit over all LTI controllers or the best of order
    about ``n``.
    """
    from . import bound as bound_module  # cvxpy is slow to import

    results, checks = [], []
    for i, b in enumerate(bounds):
        spec_i = dataclasses.replace(spec, **{swept: float(b)})
        nominal = None
        if conventional is not None and conventional.status[i] in (Status.OPTIMAL, Status.FEASIBLE):
            nominal = Loop(problem, get_family("conventional"), conventional.params[i])
        try:
            res = bound_module.bound(problem, spec_i, n=n, nominal=nominal)
        except ValueError as err:  # no stabilising nominal
            results.append((Status.SOLVER_FAILURE, math.nan, "", str(err), None, None))
            checks.append((None, "no stabilising nominal"))
            continue
        prev = results[-1] if results else None
        if prev is not None and prev[4] is not None and math.isfinite(prev[1]) and not _limit_db(res) <= prev[1]:
            again = bound_module.bound(problem, spec_i, n=n, nominal=prev[4])
            if math.isfinite(_limit_db(again)) and not _limit_db(again) >= _limit_db(res):
                res = again
        results.append((res.status, _limit_db(res), res.nominal.label, res.message, res.nominal, res.order))
        if n >= 2:
            half = bound_module.bound(problem, spec_i, n=n // 2, nominal=res.nominal)
            verdict = bound_module.convergence([half, res])
            checks.append((verdict.converged if verdict.n_from is not None else None, verdict.text))
        else:
            checks.append((None, "one FIR length: convergence in N not shown"))
    return Limit(
        bounds_db=bounds,
        bound_db=_readonly([r[1] for r in results]),
        status=tuple(r[0] for r in results),
        n=n,
        nominal=tuple(r[2] for r in results),
        messages=tuple(r[3] for r in results),
        order=tuple(r[5] for r in results),
        converged=tuple(c[0] for c in checks),
        convergence=tuple(c[1] for c in checks),
        swept=swept,
    )


def _limit_db(res) -> float:
    return float(res.bound_db) if res.status == Status.OPTIMAL and res.bound_db is not None else math.nan


def tradeoff(
    problem: Problem | None = None,
    spec: Spec | None = None,
    bounds_db: str | Iterable[float] = "-40dB:0dB:2dB",
    families: Iterable[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
    limit_n: int | None = None,
    settings: SolverSettings | None = None,
    chatter_bounds: str | Iterable[float] | None = None,
    workers: int = 1,
) -> Tradeoff:
    """Best certified low-band suppression of each family against the noise bound (or the chatter budget).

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
    progress : callable, optional
        ``progress(done, total)`` after each point.
    limit_n : int, optional
        Also compute the limit over all LTI controllers at each bound
        (``dobopt.bound.bound`` with an FIR Youla parameter of this length,
        around that bound's certified conventional optimum if the
        ``conventional`` family is swept and has one, else ``bound``'s
        default nominal), and at half that length to say whether it has
        converged: ``Tradeoff.limit``. With ``chatter_bounds`` the limit is
        under each chatter budget (an exact H2 cone). Default: none.
    settings : SolverSettings, optional
        The search's settings (``dobopt.solve.SolverSettings``).
    chatter_bounds : str or iterable of float, optional
        Sweep the encoder chatter budget instead (``"1mNm:50mNm:8"``:
        log-spaced; N m RMS, ``dobopt.noise``), the spec's noise bound held
        (None: no dB bound); ``bounds_db`` is then ignored and the curves'
        ``bounds_db`` hold the chatter bounds [N m].
    workers : int
        Processes for the independent sweeps (``dobopt.parallel``; the
        groups of nested families): the same curves, in less wall time on
        several cores. Default 1; the command line uses every core.

    Returns
    -------
    Tradeoff
        One ``Curve`` per family, in the order given, bounds ascending;
        ``limit`` set if ``limit_n`` is given.

    Examples
    --------
    >>> import dobopt
    >>> t = dobopt.tradeoff(bounds_db="-30dB,-20dB", families=["conventional"])
    >>> curve = t.curve("conventional")
    >>> [f"{b:g} dB: {d:.2f} dB" for b, d in zip(curve.bounds_db, curve.disturbance_db)]
    ['-30 dB: -0.95 dB', '-20 dB: -5.93 dB']
    """
    problem = problem or Problem()
    spec = (spec or Spec()).resolve(problem.implementation)
    swept = "noise_bound_db" if chatter_bounds is None else "chatter_bound"
    bounds = parse_noise_bounds(bounds_db) if chatter_bounds is None else parse_chatter_bounds(chatter_bounds)
    names = list(dict.fromkeys(families)) if families is not None else list(FAMILIES)
    if not names:
        raise ValueError("tradeoff: give at least one family")
    for n in names:
        get_family(n)
    if limit_n is not None:
        limit_n = check_int("limit_n", limit_n, 1, MAX_FIR)
    total, done = len(names) * len(bounds), [0]

    def tick():
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    clock = time.perf_counter()

    def sweep_group(group: list[str], tick: Callable[[], None]) -> dict[str, list[Solution]]:
        """The curves of one group of nested families, the contained ones first (their designs are known)."""
        solved: dict[str, list[Solution]] = {}
        searches: dict[str, Search] = {}
        for name in group:
            fam = get_family(name)
            inner = {m: solved[m] for m in contained_families(fam, group) if m in solved}
            solved[name], searches[name] = _sweep(
                problem, fam, spec, bounds, inner, settings, tick, [searches[m] for m in inner], swept
            )
        return solved

    jobs = [functools.partial(sweep_group, group) for group in nesting_groups(names)]
    parts = parallel.run(jobs, workers, tick, SEARCH_MODULES)
    solved = {name: points for part in parts for name, points in part.items()}
    agree = (settings or SolverSettings()).agree_db
    for i in range(len(bounds)):
        shared = share_nested({n: solved[n][i] for n in names}, agree)
        for n in names:
            solved[n][i] = shared[n]
    for n in names:
        solved[n] = _carry_up(solved[n], bounds, agree, swept)
    curves = []
    for name in names:
        pts = solved[name]

        def col(f, pts=pts):
            return _readonly([f(p) for p in pts])

        curves.append(
            Curve(
                family=name,
                bounds_db=bounds,
                disturbance_db=col(lambda p: p.evaluation.disturbance_db if _ok(p) else math.nan),
                noise_db=col(lambda p: p.evaluation.noise_db if _ok(p) else math.nan),
                ms_db=col(lambda p: p.evaluation.ms_db if _ok(p) else math.nan),
                status=tuple(p.status for p in pts),
                source=tuple(p.stats.source if p.stats is not None else "" for p in pts),
                params=tuple(dict(p.params) if _ok(p) else {} for p in pts),
                solve_time_s=col(lambda p: p.solve_time_s),
                achievable_noise_db=min(
                    (p.achievable_noise_db for p in pts if p.achievable_noise_db is not None), default=None
                ),
                messages=tuple(p.message for p in pts),
            )
        )
    by_name = {c.family: c for c in curves}
    limit = None
    if limit_n is not None:
        limit = _limit(problem, spec, bounds, by_name.get("conventional"), int(limit_n), swept)
    return Tradeoff(problem, spec, bounds, tuple(curves), time.perf_counter() - clock, limit, swept)


callable_module(__name__, tradeoff)  # dobopt.tradeoff(...) is tradeoff(...)
