"""Design every observer family and compare with the paper's baselines.

``design(problem, spec)`` optimises each family (``dobopt.optimize``), certifies
each optimum (``dobopt.certify``), refines the constraint grid where the dense
grid shows a violation and re-solves, evaluates the fixed baselines (by default
on the paper's problems only) and, on request, the reference loop without
observer, and returns a ``DesignReport``. ``rounded`` re-certifies a report's
designs at short parameter values (what the command line prints and writes);
``design_from_file`` reads one back from a design JSON file. Nothing here
prints or writes files.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from . import parallel
from .checks import check_int, check_type
from .model import Implementation, Nominal, Outer, Plant, Problem, TwoInertiaPlant
from .observers import (
    FAMILIES,
    PD_ONLY,
    Family,
    baselines,
    contained_families,
    get_family,
    nesting_groups,
)
from .result import Design
from .robust import RobustSet, j_ratio_interval
from .solve import SEARCH_MODULES, Search, Solution, SolverSettings, Status, evaluate_worst, share_nested
from .spec import Spec

__all__ = [
    "Design",
    "DesignReport",
    "optimise",
    "design",
    "validate",
    "rounded",
    "compare",
    "is_paper_problem",
    "design_from_file",
    "FileDesign",
    "REFERENCE_KIND",
    "PARAM_DIGITS",
]

REFERENCE_KIND = "reference"  # Design.kind of the loop without observer
PARAM_DIGITS = 4  # significant digits of the parameters rounded() tries first
ROUNDING_DB = 1e-3  # rounded(): the largest change of the certified disturbance figure [dB]


def optimise(
    problem: Problem,
    family: str | Family,
    spec: Spec,
    fixed: Mapping[str, float] | None = None,
    name: str | None = None,
    kind: str = "optimal",
    robust: RobustSet | None = None,
    known: Iterable[tuple[str, Mapping[str, float]]] = (),
    settings: SolverSettings | None = None,
) -> Design:
    """Certified global optimum of one family (some parameters may be fixed).

    The search (``dobopt.solve.Search``) scans the whole box, solves locally
    from every basin and from every ``known`` design, and certifies the
    result. Status ``optimal``: the best certified local optimum;
    ``feasible``: a certified design the local solver could not improve to an
    optimum; ``infeasible``: no design within the limits (the message says
    what is achievable); ``solver-failure``: none certified though the box may
    hold one, with the reason in ``message``. With a ``robust`` set every
    constraint must hold at every plant of it, the worst disturbance figure
    is minimised, and the figures are the worst case.
    """
    fam = get_family(family) if isinstance(family, str) else family
    plants = robust.members(problem) if robust is not None else ()
    sol = Search(problem, fam, spec, fixed, plants, settings).solve(known=known)
    return _from_solution(sol, name or fam.name, fam.name, kind, problem)


def _from_solution(sol: Solution, name: str, family: str, kind: str, problem: Problem) -> Design:
    return Design(
        name,
        family,
        kind,
        sol.status,
        dict(sol.params),
        sol.evaluation,
        problem,
        sol.solve_time_s,
        sol.stats,
        sol.message,
        sol.achievable_noise_db,
    )


def _nested(
    problem: Problem,
    spec: Spec,
    names: list[str],
    robust: RobustSet | None,
    settings: SolverSettings | None,
    workers: int = 1,
    stage: Callable[[str], None] = lambda what: None,
    beside: Sequence[tuple[str, Callable[[], list[Design]]]] = (),
    after: Mapping[str, Callable[[Solution], list[Design]]] | None = None,
    finish: Callable[[Design], Any] = lambda d: d,
) -> tuple[list, list, list]:
    """Every family's optimum; nested families share results (``dobopt.solve.share_nested``).

    A contained family (``conventional`` in ``first-order``) is solved first
    and its optimum is a known design of the family containing it. The groups
    of nested families are independent jobs (``dobopt.parallel``, up to
    ``workers`` processes), and so is each ``(what, make)`` of ``beside``
    (``make()``: the reference design, the fixed baselines); ``stage`` is
    called as each family and each ``what`` starts. ``after[name](solution)``, designs that depend on
    family ``name``'s optimum (the paper's velocity-based baseline on the
    first-order optimum's cut-offs), runs in that family's job once it is
    solved; ``name`` must be contained in no other family (its solution is
    then final: ``share_nested`` changes only contained families'). Nested
    families are all in one group, so each job makes its own group's results
    consistent and ``finish``es each final design there (rounding, the noise
    prediction: beside the other jobs). Returns ``finish`` of the families'
    designs, of ``beside``'s (a list per entry) and of ``after``'s.
    """
    plants = robust.members(problem) if robust is not None else ()
    settings = settings or SolverSettings()

    after = after or {}

    def solve_group(group: list[str], tick: Callable[[str], None]) -> tuple[dict[str, Any], list]:
        found: dict[str, Solution] = {}
        searches: dict[str, Search] = {}
        then: list[Design] = []
        for name in group:
            tick(f"family {name}")
            inner = [m for m in contained_families(get_family(name), group) if m in found]
            known = [(f"{m} optimum", found[m].params, found[m].evaluation) for m in inner if found[m].evaluation]
            searches[name] = search = Search(problem, name, spec, None, plants, settings)
            any(search.share_scan(searches[m]) for m in inner)
            found[name] = search.solve(known=known)
            if name in after:
                then += after[name](found[name])
        found = share_nested(found, settings.agree_db)
        return {n: finish(_from_solution(sol, n, n, "optimal", problem)) for n, sol in found.items()}, [
            finish(d) for d in then
        ]

    def solve_beside(what: str, make: Callable[[], list[Design]], tick: Callable[[str], None]) -> list:
        tick(what)
        return [finish(d) for d in make()]

    # A group's searches run one after another: the group with the most free parameters over its families
    # starts first (conventional + first-order, 4, takes longer than second-order alone, 3), beside's last.
    nested = sorted(nesting_groups(names), key=lambda group: -sum(len(get_family(n).params) for n in group))
    groups = [functools.partial(solve_group, group) for group in nested]
    jobs = groups + [functools.partial(solve_beside, what, make) for what, make in beside]
    parts = parallel.run(jobs, workers, stage, SEARCH_MODULES)
    parts, others = parts[: len(groups)], parts[len(groups) :]
    found = {n: d for part, _ in parts for n, d in part.items()}
    return [found[n] for n in names], others, [d for _, then in parts for d in then]


def _fixed(problem: Problem, name: str, family: str, params: dict, spec: Spec, plants: tuple = ()) -> Design:
    clock = time.perf_counter()
    problems = (problem, *(dataclasses.replace(problem, plant=p) for p in plants))
    ev = evaluate_worst(problems, get_family(family), params, spec)
    return Design(name, family, "baseline", Status.FIXED, dict(params), ev, problem, time.perf_counter() - clock)


@dataclass(frozen=True)
class DesignReport:
    """Everything ``dobopt design`` shows: spec, designs, best, comparison."""

    problem: Problem = field(repr=False)
    spec: Spec
    designs: tuple[Design, ...]
    validation: Any = None  # the scenario the designs were simulated in
    robust: RobustSet | None = None
    robust_j_ratio_interval: tuple[float, float] | None = None  # of the best design
    noise: tuple = ()  # per design: dobopt.noise.NoisePrediction in the validation scenario, or None

    @property
    def best(self) -> Design | None:
        """The feasible observer design with the lowest certified disturbance figure (not the reference)."""
        ok = [d for d in self.designs if d.meets_spec and d.kind != REFERENCE_KIND]
        return min(ok, key=lambda d: d.evaluation.disturbance_db) if ok else None

    @property
    def reference(self) -> Design | None:
        """The loop without observer (``design(..., reference=True)``), or None."""
        return next((d for d in self.designs if d.kind == REFERENCE_KIND), None)

    def no_better_than_reference(self, d: Design) -> bool:
        """``d`` rejects the load no better than the PD loop alone.

        True when the reference is stable and ``d``'s certified disturbance
        figure is not below the reference's by more than ``ROUNDING_DB``, or
        both were simulated and ``d``'s peak error is not below the
        reference's (a diverged run is never better).
        """
        ref = self.reference
        if ref is None or d is ref or d.evaluation is None or ref.evaluation is None or not ref.evaluation.stable:
            return False
        if d.evaluation.disturbance_db >= ref.evaluation.disturbance_db - ROUNDING_DB:
            return True
        a, b = d.simulation, ref.simulation
        if a is None or b is None or b.diverged:
            return False
        return a.diverged or a.peak_error_rad >= b.peak_error_rad

    def get(self, name: str) -> Design | None:
        return next((d for d in self.designs if d.name == name), None)

    @property
    def best_conventional(self) -> Design | None:
        """The feasible conventional design (g_dis <= g_v) with the lowest disturbance figure."""
        ok = [d for d in self.designs if d.meets_spec and d.family == "conventional"]
        return min(ok, key=lambda d: d.evaluation.disturbance_db) if ok else None

    def advantage_db(self) -> float | None:
        """By how much the first-order optimum's low-band figure is below the best conventional one [dB]."""
        fo, conv = self.get("first-order"), self.best_conventional
        if fo is None or conv is None or not fo.meets_spec:
            return None
        return conv.evaluation.disturbance_db - fo.evaluation.disturbance_db

    def first_order_verdict(self) -> str | None:
        """What the first-order optimum says about g_dis above g_v, in one sentence (None: no such optimum).

        The advantage over the best conventional design is stated only when
        the first-order optimum has ``g_dis > g_v``; otherwise it is a
        conventional design, and the two optima coincide.
        """
        fo = self.get("first-order")
        if fo is None or not fo.meets_spec:
            return None
        ratio = fo.params["g_dis"] / fo.params["g_v"]
        text = f"first-order optimum: g_dis/g_v = {ratio:.2f}"
        if ratio <= 1:
            return text + " (g_dis <= g_v): it is a conventional design, so the two optima coincide"
        conv, adv = self.best_conventional, self.advantage_db()
        if adv is None and not any(d.family == "conventional" for d in self.designs):
            return text + " (g_dis > g_v); no conventional design was run to compare (--family conventional)"
        if adv is None:
            return text + " (g_dis > g_v); no conventional design meets the spec"
        return text + f" (g_dis > g_v); {adv:.2f} dB better than the best conventional design ({conv.name})"

    def noise_columns(self, i: int) -> dict:
        """Design ``i``'s encoder noise, predicted and simulated (``dobopt.noise.noise_columns``)."""
        from .noise import noise_columns

        return noise_columns(self.noise[i] if i < len(self.noise) else None, self.designs[i].simulation)

    def to_dict(self) -> dict:
        from .problems import problem_to_dict

        best = self.best
        return {
            "spec": self.spec.to_dict(),
            "problem": problem_to_dict(self.problem),
            "designs": [
                {**d.to_dict(), **self.noise_columns(i), "no_better_than_reference": self.no_better_than_reference(d)}
                for i, d in enumerate(self.designs)
            ],
            "best": best.name if best else None,
            "first_order_advantage_db": self.advantage_db(),
            "robust": self.robust.to_dict() if self.robust is not None else None,
            "robust_j_ratio_interval": list(self.robust_j_ratio_interval) if self.robust_j_ratio_interval else None,
            "validation": (
                {"scenario": self.validation.name, **dataclasses.asdict(self.validation)}
                if self.validation is not None
                else None
            ),
        }


def validate(designs: Iterable[Design], scenario, quantise: bool = True) -> tuple[Design, ...]:
    """Simulate every design that has parameters in ``scenario`` (one batch).

    ``scenario`` is one of ``dobopt.scenarios.SCENARIOS`` that gives one run
    per design (position, step, bilateral); the figures go into
    ``Design.simulation``.
    """
    designs = tuple(designs)
    with_params = [i for i, d in enumerate(designs) if d.params]
    loops = [designs[i].loop() for i in with_params]
    if hasattr(scenario, "scenarios"):  # one-axis scenarios: with ideal-sensing twins, the encoder's own figures
        from .scenarios import scenario_batch
        from .simulate import simulate

        keys, batch = scenario_batch(scenario, loops, quantise)
        results, _ = simulate(batch, twins=quantise)
        runs = [(i, labels, r) for (i, labels), r in zip(keys, results, strict=True)]
    else:
        runs, _ = scenario.run(loops, quantise)
    if len(runs) != len(with_params):
        raise ValueError(f"validate: scenario {scenario.name!r} gives several runs per design; need one")
    out = list(designs)
    for i, (_, _, result) in zip(with_params, runs, strict=True):
        out[i] = dataclasses.replace(out[i], simulation=result)
    return tuple(out)


def noise_predictions(designs: Iterable[Design], scenario) -> tuple:
    """``dobopt.noise.predict`` of every design with parameters in a one-run scenario (None elsewhere)."""
    return tuple(_prediction(d, scenario) for d in designs)


def _prediction(d: Design, scenario):
    from .noise import predict

    runs = scenario.scenarios(d.loop()) if d.params and hasattr(scenario, "scenarios") else []
    return predict(runs[0][1]) if len(runs) == 1 else None


def is_paper_problem(problem: Problem) -> bool:
    """The paper's position-control problem, whatever the encoder and torque limit.

    The paper's fixed settings (``dobopt.observers.baselines``) were tuned for
    this plant, nominal model, PD and implementation; on any other problem
    they are settings of a different machine.
    """
    im, paper = problem.implementation, Implementation()
    return (
        problem.plant == Plant()
        and problem.nominal == Nominal()
        and problem.controller == Outer()
        and all(getattr(im, f) == getattr(paper, f) for f in ("ts", "method", "delay", "dob_input"))
    )


def design(
    problem: Problem | None = None,
    spec: Spec | None = None,
    families: Iterable[str] | None = None,
    include_baselines: bool | None = None,
    validation=None,
    plant=None,
    robust: RobustSet | None = None,
    robustness: bool | None = None,
    settings: SolverSettings | None = None,
    reference: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
    digits: int | None = None,
    workers: int = 1,
) -> DesignReport:
    """Optimise the observer families and compare them with the baselines.

    Parameters
    ----------
    problem : Problem, optional
        Default: the paper's position-control problem.
    spec : Spec, optional
        Default: ``Spec()`` (-20 dB noise bound, the defaults of ``docs/conventions.md``).
    families : iterable of str, optional
        Families to optimise; default all.
    include_baselines : bool, optional
        Also evaluate the paper's fixed settings; default (None): on the
        paper's problems only (``is_paper_problem``).
    validation : scenario, optional
        Simulate every design in it (``dobopt.scenarios.PositionScenario()``
        for the paper's position control); None: no simulation.
    plant : python-control system or dobopt plant, optional
        The actual plant, replacing the problem's (u -> theta; a single input
        takes the load at its input).
    robust : RobustSet, optional
        Design every family for all its plants (worst case).
    robustness : bool, optional
        Compute the best design's J/Jn robustness interval (inertia and
        two-inertia plants, ``dobopt.robust.j_ratio_interval``);
        default: when ``robust`` is given.
    settings : SolverSettings, optional
        The search's settings (``dobopt.solve.SolverSettings``).
    reference : bool
        Also design the loop without observer (family ``pd-only``: the PD
        alone, its velocity filter ``g_v`` optimised under the same spec),
        kind ``"reference"``: ``DesignReport.no_better_than_reference`` flags
        the designs that do not beat it. It is never ``best``.
    progress : callable, optional
        ``progress(what, done, total)`` as each stage starts (``done`` stages
        started before it, of ``total``): ``"family NAME"`` for each family and
        ``"reference"``, in the order they start (side by side with
        ``workers`` > 1), then ``"baselines"`` (the fixed ones: the paper's
        velocity-based baseline, set from the first-order optimum, is solved
        in that family's stage), ``"rounding"`` (of the fixed baselines: every
        other design is rounded in its own stage), ``"simulation"`` (each
        design's is run in its stage, unless numba must run them: ``workers``).
    digits : int, optional
        Report each design at this many significant digits where that keeps
        its figures (``rounded``), before the simulation; default: as found.
    workers : int
        Processes for the independent searches (``dobopt.parallel``): the
        groups of nested families and the reference. With ``validation``,
        each design is simulated in its search's process by the kernel
        compiled ahead of time (``dobopt.ahead``); where that cannot serve,
        one more process loads numba meanwhile and simulates them all at the
        end (``dobopt.parallel.standby``). The same results as with one, in less
        wall time on several cores. Default 1; the command line uses every
        core.

    Returns
    -------
    DesignReport
        Every design (``designs``), ``best`` and ``best_conventional``
        (properties), ``to_dict()`` (what ``--json`` writes).

    Examples
    --------
    >>> import dobopt
    >>> report = dobopt.design(spec=dobopt.Spec(noise_bound_db=-20.0), families=["conventional"],
    ...                        include_baselines=False)
    >>> best = report.best
    >>> print(best.name, best.status, {k: round(v, 1) for k, v in best.params.items()})
    conventional optimal {'g_v': 889.8, 'g_dis': 889.8}
    >>> ev = best.evaluation  # certified: the worst cases found exactly, not read off a grid
    >>> print(f"dist {ev.disturbance_db:.2f} dB, noise {ev.noise_db:.2f} dB, Ms {ev.ms_db:.2f} dB")
    dist -5.93 dB, noise -20.00 dB, Ms 5.03 dB
    >>> report.best_conventional is best
    True
    """
    problem = Problem() if problem is None else check_type("problem", problem, Problem, "a dobopt.Problem")
    spec = None if spec is None else check_type("spec", spec, Spec, "a dobopt.Spec")
    if plant is not None:
        problem = dataclasses.replace(problem, plant=plant)
    spec = (spec or Spec()).resolve(problem.implementation)
    if isinstance(families, str):
        raise TypeError(f"families must be a list of family names, got str {families!r} (write [{families!r}])")
    names = list(families) if families is not None else list(FAMILIES)
    for n in names:
        get_family(n)
    if robust is not None:
        check_type("robust", robust, RobustSet, "a dobopt.robust.RobustSet")
    if settings is not None:
        check_type("settings", settings, SolverSettings, "a dobopt.SolverSettings")
    if include_baselines is None:
        include_baselines = is_paper_problem(problem)
    total = len(names) + reference + include_baselines + (digits is not None) + (validation is not None)
    started = iter(range(total))

    def stage(what: str) -> None:
        if progress is not None:
            progress(what, next(started), total)

    from .simulate import prepare, runs_ahead

    # numba gets ready in a child while the families are solved, unless the simulation needs none (dobopt.ahead)
    designs_at_most = len(names) + reference + (len(baselines()) if include_baselines else 0)
    here = validation is None or runs_ahead(validation, problem, designs_at_most)
    ready = functools.partial(prepare, problem) if workers > 1 and not here else None
    if validation is not None and here:
        prepare(problem)  # the compiled kernel loaded once, before the jobs fork: not in each (8 ms a process)
    with parallel.standby(ready) as later:
        plants = robust.members(problem) if robust is not None else ()
        problems = (problem, *(dataclasses.replace(problem, plant=p) for p in plants))
        beside = []  # independent of the families: solved beside them
        if reference:
            pd_only = functools.partial(optimise, problem, PD_ONLY, spec, name=PD_ONLY.name, kind=REFERENCE_KIND,
                                        robust=robust, settings=settings)  # fmt: skip
            beside.append(("reference", lambda: [pd_only()]))
        fixed = [b for b in baselines() if not b.free] if include_baselines else []
        if fixed:
            evaluated = [functools.partial(_fixed, problem, b.name, b.family, b.params, spec, plants) for b in fixed]
            beside.append(("baselines", lambda: [make() for make in evaluated]))

        def on_first_order(first: Solution) -> list[Design]:  # the baselines set from the first-order optimum
            if first.evaluation is None or not first.evaluation.meets_spec:
                return []
            return [
                optimise(problem, b.family, spec, {**b.params, **{mine: first.params[theirs] for mine, theirs in
                         b.from_optimum}}, b.name, "baseline", robust, settings=settings)
                for b in baselines() if b.free
            ]  # fmt: skip

        def finish(d: Design) -> tuple[Design, Any]:  # each design as soon as it is final: in its job
            if digits is not None:
                d = _round(d, problems, spec, digits)
            if validation is None:
                return d, None
            if here:  # the kernel compiled ahead of time runs it: beside the other jobs, not after them
                d = validate([d], validation)[0]
            return d, _prediction(d, validation)

        after = {"first-order": on_first_order} if include_baselines else {}
        done, others, free = _nested(problem, spec, names, robust, settings, workers, stage, beside, after, finish)
        made = dict(zip((what for what, _ in beside), others, strict=True))
        if include_baselines:
            if not fixed:
                stage("baselines")
            by_name = {d.name: (d, noise) for d, noise in [*free, *made.get("baselines", [])]}
            done += [by_name[b.name] for b in baselines() if b.name in by_name]
        if reference:
            done += made["reference"]
        if digits is not None:
            stage("rounding")  # done in each design's job, as soon as it was final
        designs, noise = [d for d, _ in done], tuple(p for _, p in done) if validation is not None else ()
        if validation is not None:
            stage("simulation")  # done in each design's job where the kernel compiled ahead of time runs it
            designs = designs if here else later(validate, designs, validation)
    interval = None
    report = DesignReport(problem, spec, tuple(designs), validation, robust, noise=noise)
    if robustness is None:
        robustness = robust is not None
    if robustness and report.best is not None and isinstance(problem.plant, (Plant, TwoInertiaPlant)):
        interval = j_ratio_interval(report.best.loop(), spec)
    return dataclasses.replace(report, robust_j_ratio_interval=interval)


def compare(
    problem: Problem,
    spec: Spec,
    given: Iterable[tuple[str, str, Mapping[str, float]]],
    robust: RobustSet | None = None,
    reference: bool = True,
    settings: SolverSettings | None = None,
    progress: Callable[[str, int, int], None] | None = None,
) -> DesignReport:
    """Certified figures of given designs under a spec, as ``design`` reports them (nothing optimised).

    Parameters
    ----------
    problem : Problem
    spec : Spec
    given : iterable of (name, family, params)
        The designs, kind ``"given"``, status ``fixed``; names must differ.
    robust : RobustSet, optional
        Every figure the worst over its plants.
    reference : bool
        Also design the PD loop alone (``design``'s ``reference``).
    settings, progress
        As for ``design`` (stages ``"given designs"``, ``"reference"``).
    """
    check_type("problem", problem, Problem, "a dobopt.Problem")
    spec = check_type("spec", spec, Spec, "a dobopt.Spec").resolve(problem.implementation)
    given = list(given)
    names = [g[0] for g in given]
    if len(set(names)) != len(names):
        raise ValueError(f"designs: every name must differ; got {', '.join(names)}")
    stages = ["given designs", *(("reference",) if reference else ())]
    if progress is not None:
        progress(stages[0], 0, len(stages))
    plants = robust.members(problem) if robust is not None else ()
    designs = [
        dataclasses.replace(_fixed(problem, name, family, dict(params), spec, plants), kind="given")
        for name, family, params in given
    ]
    if reference:
        if progress is not None:
            progress("reference", 1, len(stages))
        ref = optimise(problem, PD_ONLY, spec, name=PD_ONLY.name, kind=REFERENCE_KIND, robust=robust, settings=settings)
        designs.append(rounded(DesignReport(problem, spec, (ref,), None, robust)).designs[0])  # only the reference
    return DesignReport(problem, spec, tuple(designs), None, robust)


def _short(params: Mapping[str, float], digits: int) -> dict[str, float]:
    return {k: float(f"{v:.{digits}g}") for k, v in params.items()}


def _round(d: Design, problems: tuple, spec: Spec, digits: int) -> Design:
    """``d`` at the fewest significant digits from ``digits`` on that keep its figures (``rounded``), else ``d``."""
    if not d.params or d.evaluation is None:
        return d
    for n in range(digits, 18):
        short = _short(d.params, n)
        if short == d.params:
            break
        ev = evaluate_worst(problems, get_family(d.family), short, spec)
        same = ev.meets_spec == d.meets_spec and ev.stable == d.evaluation.stable
        if same and abs(ev.disturbance_db - d.evaluation.disturbance_db) <= ROUNDING_DB:
            return dataclasses.replace(d, params=short, evaluation=ev, simulation=None)
    return d


def rounded(report: DesignReport, digits: int = PARAM_DIGITS) -> DesignReport:
    """The report with each design's parameters at the fewest significant digits that keep its figures.

    For each design with parameters, ``digits``, ``digits + 1``, ... 17
    significant digits are tried; the first whose re-certified evaluation
    (``dobopt.solve.evaluate_worst``, over the robust set if any) keeps
    whether it meets the spec and moves the disturbance figure by at most
    ``ROUNDING_DB`` replaces the design, with its figures. So the printed
    parameters, the JSON and a ``--design`` pasted from either are one
    design. A report that was simulated is simulated again at the new
    parameters (only the designs that changed).
    """
    digits = check_int("digits", digits, 1, 17)
    plants = report.robust.members(report.problem) if report.robust is not None else ()
    problems = (report.problem, *(dataclasses.replace(report.problem, plant=p) for p in plants))
    out = [_round(d, problems, report.spec, digits) for d in report.designs]
    changed = [i for i, (d, was) in enumerate(zip(out, report.designs, strict=True)) if d is not was]
    if report.validation is not None and changed:
        again = validate([out[i] for i in changed], report.validation)
        for i, d in zip(changed, again, strict=True):
            out[i] = d
    return dataclasses.replace(report, designs=tuple(out))


class FileDesign(NamedTuple):
    """One design read from a design JSON file, with the problem it was designed for."""

    name: str
    family: str
    params: dict[str, float]
    problem_source: str | None  # the file's "problem_source"
    problem: dict | None  # the file's "problem" (``dobopt.problems.problem_to_dict``)


def design_from_file(path: str | os.PathLike, pick: str | None = None) -> FileDesign:
    """One design of a design JSON file (``dobopt design --json``).

    ``pick`` is a design's name or ``"best"`` (the default: the file's best
    design). ValueError naming ``--from`` for a file that is missing or not a
    design file, naming ``--pick`` with the choices for an unknown name.
    """
    where = f"--from {str(path)!r}"
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{where}: no such file (write one with dobopt design --json FILE)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{where}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"{where}: not JSON ({exc})") from None
    entries = data.get("designs") if isinstance(data, dict) else None
    ok = isinstance(entries, list) and all(
        isinstance(d, dict) and isinstance(d.get("name"), str) and isinstance(d.get("family"), str)
        and (d.get("params") is None or isinstance(d["params"], dict))
        for d in entries
    )  # fmt: skip
    if not ok or not entries:
        raise ValueError(f"{where}: not a dobopt design file (no list of designs with name, family and params)")
    designs = {d["name"]: d for d in entries}
    usable = [n for n, d in designs.items() if d.get("params")]
    choices = f"choices: {', '.join(['best', *usable])}"
    name = data.get("best") if pick in (None, "best") else pick
    if name is None:
        raise ValueError(f"--pick best: no design of {str(path)!r} meets the spec; {choices}")
    if name not in designs:
        raise ValueError(f"--pick {pick!r}: no such design in {str(path)!r}; {choices}")
    entry = designs[name]
    if not entry.get("params"):
        raise ValueError(f"--pick {name!r}: the design has no parameters ({entry.get('status')}); {choices}")
    params = entry["params"]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in params.values()):
        raise ValueError(f"{where}: design {name!r} has a parameter that is not a finite number")
    get_family(entry["family"]).check_ordering(params, f"{where}: design {name!r}")
    problem = data.get("problem") if isinstance(data.get("problem"), dict) else None
    source = data.get("problem_source") if isinstance(data.get("problem_source"), str) else None
    return FileDesign(name, entry["family"], {k: float(v) for k, v in params.items()}, source, problem)
