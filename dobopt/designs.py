"""Design every observer family and compare with the paper's baselines.

``design(problem, spec)`` optimises each family (``dobopt.optimize``), certifies
each optimum (``dobopt.certify``), refines the constraint grid where the dense
grid shows a violation and re-solves, evaluates the fixed baselines, and returns
a ``DesignReport``. Nothing here prints or writes files.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import control

from .certify import Evaluation, evaluate, evaluation_dict
from .loop import Loop
from .model import Plant, Problem
from .observers import FAMILIES, Family, baselines, get_family
from .optimize import Nlp, RawSolution, default_grid
from .robust import RobustSet, j_ratio_interval, worst_case
from .spec import Spec

__all__ = [
    "OPTIMAL",
    "INFEASIBLE",
    "SOLVER_FAILURE",
    "FIXED",
    "SolverStats",
    "Design",
    "DesignReport",
    "optimise",
    "design",
    "validate",
]

OPTIMAL = "optimal"
INFEASIBLE = "infeasible"
SOLVER_FAILURE = "solver-failure"
FIXED = "fixed"

MAX_ROUNDS = 6  # grid refinements after the first solve
AGREE_DB = 0.01  # starts whose optimum lies within this of the best agree


@dataclass(frozen=True)
class SolverStats:
    """How the optimum was found."""

    starts: int
    accepted: int
    agreeing: int
    rounds: int
    iterations: int
    return_status: str
    grid_points: int
    scan_feasible: int = -1  # feasible points in the coarse scan of the box

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Design:
    """One design: parameters, certified figures, status.

    ``evaluation`` holds the certified figures (None when there is no design
    to evaluate); ``achievable_noise_db`` is set for an infeasible family: the
    tightest noise bound it reaches under the margin and stability limits.
    """

    name: str
    family: str
    kind: str
    status: str
    params: dict[str, float]
    evaluation: Evaluation | None
    problem: Problem = field(repr=False)
    solve_time_s: float = 0.0
    stats: SolverStats | None = None
    message: str = ""
    achievable_noise_db: float | None = None
    simulation: Any = None  # SimResult or BilateralResult

    @property
    def meets_spec(self) -> bool:
        return self.evaluation is not None and self.evaluation.meets_spec

    def loop(self, discrete: bool = True) -> Loop:
        """The closed loop of this design."""
        if not self.params:
            raise ValueError(f"design {self.name!r} has no parameters ({self.status})")
        return Loop(self.problem, self.family, self.params, discrete)

    def controller(self) -> control.TransferFunction:
        """Discrete controller K(z) as a python-control system (``u = -K*theta_m``)."""
        return self.loop().controller()

    def closed_loop(self) -> control.StateSpace:
        """Discrete closed loop ``[tau_l, eps] -> [theta, u]`` as a python-control system."""
        return self.loop().closed_loop()

    def to_dict(self) -> dict:
        ev = self.evaluation
        out: dict[str, Any] = {
            "name": self.name,
            "family": self.family,
            "kind": self.kind,
            "status": self.status,
            "params": dict(self.params),
            **evaluation_dict(ev),
            "meets_spec": self.meets_spec,
            "solve_time_s": self.solve_time_s,
            "message": self.message,
        }
        sim = self.simulation
        out.update(
            {
                "sim_peak_error_rad": sim.peak_error_rad if sim else None,
                "sim_rms_error_rad": sim.rms_error_rad if sim else None,
                "sim_chatter_nm": sim.chatter_nm if sim else None,
                "sim_diverged": sim.diverged if sim else None,
                "sim_diverged_at_s": sim.diverged_at_s if sim else None,
            }
        )
        if self.achievable_noise_db is not None:
            out["achievable_noise_db"] = self.achievable_noise_db
        if self.stats is not None:
            out["solver"] = self.stats.to_dict()
        return out


def _bounds(family: Family, problem: Problem, spec: Spec, fixed: Mapping[str, float]) -> dict:
    box = family.default_bounds(problem.implementation, problem.nominal.jn)
    box.update({k: v for k, v in spec.bounds.items() if k in family.params})
    family.check_bounds(box, problem.implementation)
    return {k: v for k, v in box.items() if k not in fixed}


def _stable(problems: tuple[Problem, ...], family: Family, params: Mapping[str, float]) -> bool:
    return all(Loop(p, family, params).is_stable() for p in problems)


def _evaluate(problems: tuple[Problem, ...], family: Family, params: Mapping[str, float], spec: Spec) -> Evaluation:
    """Certified figures, the worst over the plants of a robust set."""
    return worst_case([evaluate(Loop(p, family, params), spec) for p in problems])


def _certified_best(
    problems: tuple[Problem, ...], family: Family, runs: list[RawSolution]
) -> tuple[RawSolution | None, int]:
    """Best accepted run whose loop is stable (at every plant), and how many runs agree with it."""
    ok = [r for r in runs if r.success and _stable(problems, family, r.params)]
    if not ok:
        return None, 0
    best = min(ok, key=lambda r: r.objective)
    return best, sum(abs(r.objective - best.objective) <= AGREE_DB for r in ok)


def _solve(
    problem: Problem,
    family: Family,
    spec: Spec,
    fixed: Mapping[str, float],
    objective: str,
    warm: Mapping[str, float] | None = None,
    plants: tuple = (),
) -> tuple[RawSolution | None, Evaluation | None, SolverStats, list[RawSolution]]:
    """Multi-start solve, then certify-and-refine until the dense grid agrees."""
    bounds = _bounds(family, problem, spec, fixed)
    grid = default_grid(spec, problem.implementation.nyquist)
    nlp = Nlp(problem, family, spec, grid, bounds, fixed, objective, plants)
    problems = nlp.problems
    points = nlp.starts()
    if warm is not None:
        points = [{p: warm[p] for p in nlp.free}] + points
    runs = [nlp.solve(p) for p in points]
    best, agreeing = _certified_best(problems, family, runs)
    iterations = sum(r.iterations for r in runs)
    rounds, ev = 0, None
    while best is not None:
        ev = _evaluate(problems, family, best.params, spec)
        gap = ev.disturbance_db - best.objective if objective == "disturbance" else ev.noise_db - best.objective
        done = ev.meets_spec if objective == "disturbance" else ev.meets_all_but("noise")
        if done and gap <= AGREE_DB / 10:
            break
        if rounds == MAX_ROUNDS:
            break
        rounds += 1
        grid = grid.refined(disturbance=ev.disturbance_at, noise=ev.noise_at, sensitivity=ev.ms_at)
        nlp.set_grid(grid)
        run = nlp.solve(best.params)
        iterations += run.iterations
        runs.append(run)
        if not (run.success and _stable(problems, family, run.params)):
            break
        best = run
    n_grid = grid.size
    status = best.return_status if best else (runs[0].return_status if runs else "no start")
    stats = SolverStats(
        len(points),
        sum(r.success for r in runs[: len(points)]),
        agreeing,
        rounds,
        iterations,
        status,
        n_grid,
        nlp.scan_feasible,
    )
    return best, ev, stats, runs


def optimise(
    problem: Problem,
    family: str | Family,
    spec: Spec,
    fixed: Mapping[str, float] | None = None,
    name: str | None = None,
    kind: str = "optimal",
    robust: RobustSet | None = None,
) -> Design:
    """Optimal, certified design of one family (some parameters may be fixed).

    Status ``optimal`` only if IPOPT accepted the solution and the dense-grid
    certification confirms every constraint; ``infeasible`` if the tightest
    achievable noise bound (itself certified) is above the requested one;
    ``solver-failure`` otherwise, with the reason in ``message``. With a
    ``robust`` set every constraint must hold at every plant of it, the worst
    disturbance figure is minimised, and the figures are the worst case.
    """
    fam = get_family(family) if isinstance(family, str) else family
    fixed = dict(fixed or {})
    spec = spec.resolve(problem.implementation)
    plants = robust.members(problem) if robust is not None else ()
    clock = time.perf_counter()
    best, ev, stats, runs = _solve(problem, fam, spec, fixed, "disturbance", plants=plants)
    name = name or fam.name
    if best is not None and ev is not None and ev.meets_spec:
        return Design(name, fam.name, kind, OPTIMAL, best.params, ev, problem, time.perf_counter() - clock, stats)

    # No certified optimum: is the specification achievable at all?
    low, low_ev, low_stats, low_runs = _solve(problem, fam, spec, fixed, "noise", plants=plants)
    certified_low = low is not None and low_ev is not None and low_ev.meets_all_but("noise")
    achievable = low_ev.noise_db if certified_low else None
    if achievable is not None and achievable <= spec.noise_bound_db:
        # Feasible after all: start the design from the least-noisy design.
        best, ev, stats, _ = _solve(problem, fam, spec, fixed, "disturbance", warm=low.params, plants=plants)
        if best is not None and ev is not None and ev.meets_spec:
            return Design(name, fam.name, kind, OPTIMAL, best.params, ev, problem, time.perf_counter() - clock, stats)
    elapsed = time.perf_counter() - clock
    channel = "theta/eps" if spec.noise_channel == "position" else "u/eps"
    if achievable is None:
        limits = [f"|S| <= {spec.effective_ms():.3g}", "stability"]
        if spec.pole_radius is not None:
            limits.append(f"pole radius <= {spec.pole_radius:g}")
        box = ", ".join(f"{p} in [{lo:.4g}, {hi:.4g}]" for p, (lo, hi) in _bounds(fam, problem, spec, fixed).items())
        held = ", ".join(f"{p}={v:.4g}" for p, v in fixed.items())
        msg = (
            f"no design meets {' and '.join(limits)} even without the noise bound "
            f"(search box {box}{'; fixed ' + held if held else ''})"
        )
        # The verdict says what it rests on: IPOPT's proof from every start, or a scan of the box
        # with no feasible point and no start finding one; otherwise it is a solver failure.
        statuses = sorted({r.return_status for r in (*runs, *low_runs)})
        n_runs = len(runs) + len(low_runs)
        if statuses == ["Infeasible_Problem_Detected"]:
            msg += f"; IPOPT reported infeasibility from all {n_runs} starts"
        elif stats.scan_feasible == 0 and low_stats.scan_feasible == 0:
            msg += f"; no feasible point on the scan of the box and none from {n_runs} starts ({', '.join(statuses)})"
        else:
            msg = f"IPOPT found no certified design ({', '.join(statuses)}), though the box may hold one"
            return Design(name, fam.name, kind, SOLVER_FAILURE, {}, None, problem, elapsed, stats, msg)
        return Design(name, fam.name, kind, INFEASIBLE, {}, None, problem, elapsed, stats, msg)
    if achievable > spec.noise_bound_db:
        msg = (
            f"noise bound {spec.noise_bound_db:g} dB is not reachable with |S| <= {spec.effective_ms():.3g}: "
            f"the tightest {channel} bound this family achieves is {achievable:.2f} dB"
            f" (at {_params_text(low.params)})"
        )
        return Design(
            name,
            fam.name,
            kind,
            INFEASIBLE,
            low.params,
            low_ev,
            problem,
            elapsed,
            stats,
            msg,
            achievable_noise_db=achievable,
        )
    reason = "; ".join(ev.violations) if ev is not None else stats.return_status
    msg = f"certification rejected the optimum ({reason})"
    return Design(
        name,
        fam.name,
        kind,
        SOLVER_FAILURE,
        best.params if best else {},
        ev,
        problem,
        elapsed,
        stats,
        msg,
        achievable_noise_db=achievable,
    )


def _params_text(params: Mapping[str, float]) -> str:
    return ", ".join(f"{k}={v:.4g}" for k, v in params.items())


def _fixed(problem: Problem, name: str, family: str, params: dict, spec: Spec, plants: tuple = ()) -> Design:
    clock = time.perf_counter()
    problems = (problem, *(dataclasses.replace(problem, plant=p) for p in plants))
    ev = _evaluate(problems, get_family(family), params, spec)
    return Design(name, family, "baseline", FIXED, dict(params), ev, problem, time.perf_counter() - clock)


@dataclass(frozen=True)
class DesignReport:
    """Everything ``dobopt design`` shows: spec, designs, best, comparison."""

    problem: Problem = field(repr=False)
    spec: Spec
    designs: tuple[Design, ...]
    validation: Any = None  # the scenario the designs were simulated in
    robust: RobustSet | None = None
    robust_j_ratio_interval: tuple[float, float] | None = None  # of the best design

    @property
    def best(self) -> Design | None:
        """The feasible design with the lowest certified disturbance figure."""
        ok = [d for d in self.designs if d.meets_spec]
        return min(ok, key=lambda d: d.evaluation.disturbance_db) if ok else None

    def get(self, name: str) -> Design | None:
        return next((d for d in self.designs if d.name == name), None)

    def best_conventional(self) -> Design | None:
        """The feasible conventional design (g_dis <= g_v) with the lowest disturbance figure."""
        ok = [d for d in self.designs if d.meets_spec and d.family == "conventional"]
        return min(ok, key=lambda d: d.evaluation.disturbance_db) if ok else None

    def advantage_db(self) -> float | None:
        """By how much the first-order optimum's low-band figure is below the best conventional one [dB]."""
        fo, conv = self.get("first-order"), self.best_conventional()
        if fo is None or conv is None or not fo.meets_spec:
            return None
        return conv.evaluation.disturbance_db - fo.evaluation.disturbance_db

    def to_dict(self) -> dict:
        from .problems import problem_to_dict

        best = self.best
        return {
            "spec": self.spec.to_dict(),
            "problem": problem_to_dict(self.problem),
            "designs": [d.to_dict() for d in self.designs],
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
    runs, _ = scenario.run([designs[i].loop() for i in with_params], quantise)
    if len(runs) != len(with_params):
        raise ValueError(f"validate: scenario {scenario.name!r} gives several runs per design; need one")
    out = list(designs)
    for i, (_, _, result) in zip(with_params, runs, strict=True):
        out[i] = dataclasses.replace(out[i], simulation=result)
    return tuple(out)


def design(
    problem: Problem | None = None,
    spec: Spec | None = None,
    families: Iterable[str] | None = None,
    include_baselines: bool = True,
    validation=None,
    plant=None,
    robust: RobustSet | None = None,
    robustness: bool | None = None,
) -> DesignReport:
    """Optimise the observer families and compare them with the baselines.

    Parameters
    ----------
    problem : Problem, optional
        Default: the paper's position-control problem.
    spec : Spec, optional
        Default: ``Spec()`` (-20 dB noise bound, DESIGN.md defaults).
    families : iterable of str, optional
        Families to optimise; default all.
    include_baselines : bool
        Also evaluate the paper's fixed settings.
    validation : scenario, optional
        Simulate every design in it (``dobopt.scenarios.PositionScenario()``
        for the paper's position control); None: no simulation.
    plant : python-control system or dobopt plant, optional
        The actual plant, replacing the problem's (u -> theta; a single input
        takes the load at its input).
    robust : RobustSet, optional
        Design every family for all its plants (worst case).
    robustness : bool, optional
        Compute the best design's J/Jn robustness interval (inertia plants);
        default: when ``robust`` is given.
    """
    problem = problem or Problem()
    if plant is not None:
        problem = dataclasses.replace(problem, plant=plant)
    spec = (spec or Spec()).resolve(problem.implementation)
    names = list(families) if families is not None else list(FAMILIES)
    for n in names:
        get_family(n)
    for p in spec.bounds:
        if not any(p in FAMILIES[n].params for n in names):
            raise ValueError(f"bounds.{p}: no selected family has a parameter {p!r}")
    designs = [optimise(problem, n, spec, robust=robust) for n in names]
    if include_baselines:
        first = next((d for d in designs if d.family == "first-order" and d.status == OPTIMAL), None)
        for b in baselines():
            if b.free:
                if first is None:
                    continue
                fixed = {**b.params, **{mine: first.params[theirs] for mine, theirs in b.from_optimum}}
                designs.append(optimise(problem, b.family, spec, fixed, name=b.name, kind="baseline", robust=robust))
            else:
                plants = robust.members(problem) if robust is not None else ()
                designs.append(_fixed(problem, b.name, b.family, b.params, spec, plants))
    if validation is not None:
        designs = validate(designs, validation)
    interval = None
    report = DesignReport(problem, spec, tuple(designs), validation, robust)
    if robustness is None:
        robustness = robust is not None
    if robustness and report.best is not None and isinstance(problem.plant, Plant):
        interval = j_ratio_interval(report.best.loop(), spec)
    return dataclasses.replace(report, robust_j_ratio_interval=interval)
