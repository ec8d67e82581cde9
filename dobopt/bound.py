"""Limits of performance: the best any LTI controller can do.

Every controller that stabilises the discrete loop is ``K(Q)`` for a stable
``Q`` around a stabilising nominal controller (the Youla-Kucera
parameterisation, ``dobopt.youla``), and the closed-loop maps are affine in
``Q``.

Here ``Q`` is an FIR filter ``sum_k q_k x^k`` of length ``n``, so the design
problem of ``dobopt design`` over the coefficients is a second-order cone
program (Boyd & Barratt): minimise the worst low-band ``|theta/tau_l|`` subject
to the noise bound on the noise band and ``|S| <= Ms`` on gridded frequencies,
solved by Clarabel through cvxpy. The recovered controller is certified on the
dense grid (``dobopt.certify.evaluate``); where that grid shows a violation its
frequencies are added and the program re-solved. (Why FIR: ``dobopt.youla``.)

The taps are nearly collinear on the grid, so the program is posed in
whitened coordinates (an SVD of the stacked cone rows); in the raw taps
Clarabel reports "optimal" 0.7-0.9 dB short of the optimum at ``n = 64``.

What the numbers mean. ``bound_db`` is the certified figure of an actual
controller (of order about ``n``): the limit is no worse than it. The FIR set
grows with ``n``, so it should not get worse as ``n`` grows. ``floor_db`` is
a lower bound over all LTI controllers, from Bode's sensitivity integral
(``dobopt.youla.bode_floor_db``): the limit lies in
``[floor_db, bound_db]``. ``convergence`` says whether a sweep has settled
(``CONVERGED_DB``); where it has not, each bound is what a controller of
that order reaches, and a family's gap is a gap at that order: it can be
negative (under the chatter budget the second-order optimum, -8.18 dB, beats
the ``n = 8`` bound, -7.43 dB; ``n = 16`` reaches -10.47 dB).

The chatter budget. ``chatter_bound`` [N*m RMS] adds
``sqrt(q_enc^2/12)*||u/eps||_2 <= chatter_bound``, the encoder's white-noise
torque ripple, as one exact second-order cone (``dobopt.youla.youla_h2``; no
frequency grid) and certifies the recovered controller's chatter exactly
(``chatter_rms``). A family's gap is reported only if the family meets the
same budget. A spec's ``jitter_bound`` adds the same cone on ``theta/eps``
(certified by ``dobopt.certify.evaluate``); a spec without a dB bound
(``noise_bound_db=None``) has no noise-band rows at all.

What does not converge (``benchmarks/bound_chatter.py``, the paper's problem
at -20 dB): without a budget the bound falls about 5-24 dB per doubling of
``n`` (-25 dB at ``n = 8``, -59 at 64, -83 at 128), and with the first-order
optimum's chatter as the budget (21.76 mNm) still -7.4, -10.5, -19.9, -30.0,
-40.5 dB at ``n = 8 .. 128``: a long ``Q`` builds loop gain below 100 rad/s,
where ``u/eps`` is about ``1/P`` (cheap in chatter) and ``|S|`` is far below
its limit, and pays for it with a conditionally stable loop (the lower gain
margin shrinks from -34 dB for the first-order optimum to -8 dB at
``n = 64`` and -5 dB at 128). None of the convex constraints examined stops
this (each still falls 6-10 dB from ``n = 64`` to 128): a disk margin for the gain spread of
``J/Jn`` in [0.5, 2] (``|S - 0.5| <= 1.5``), a peak limit on ``|u/eps|``
over the whole band, a position-jitter budget (H2 of ``theta/eps``), and all
three together. A pointwise disk around ``S = 0`` cannot: loop gain far
above 1 keeps ``S`` near 0 inside every such disk. A disk margin for a
lower gain margin (``k`` down to 0.5 or less) already rules out the first-
and second-order optima. What the long ``Q`` gives up, stability when the
gain drops (the exact lower gain margin, torque saturation), is not convex
in ``Q``. So the limit is reported against the controller order, which is
what firmware bounds, and ``convergence`` says so.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import cvxpy as cp
import numpy as np

from ._verbs import callable_module
from .certify import TOLERANCE_DB, Evaluation, dense_grid, evaluate, evaluation_dict
from .checks import MAX_FIR, check_int, check_range, check_type
from .loop import ControllerLoop
from .model import Problem
from .optimize import BACKOFF_DB, Grid, default_grid
from .result import Design
from .solve import Status, refine_until_certified
from .spec import Spec
from .youla import AffineMap as AffineMap
from .youla import NominalController as NominalController
from .youla import NormMap as NormMap
from .youla import YoulaMaps as YoulaMaps
from .youla import bode_floor_db as bode_floor_db
from .youla import chatter_rms as chatter_rms
from .youla import h2_norm as h2_norm
from .youla import noise_rms, youla_h2
from .youla import nominal_controller as nominal_controller
from .youla import youla_controller as youla_controller
from .youla import youla_maps as youla_maps

if TYPE_CHECKING:
    import control

__all__ = [
    "AffineMap",
    "YoulaMaps",
    "Bound",
    "Convergence",
    "NominalController",
    "NormMap",
    "bound",
    "bound_sweep",
    "convergence",
    "bode_floor_db",
    "chatter_rms",
    "gap_to_bound_db",
    "h2_norm",
    "nominal_controller",
    "youla_controller",
    "youla_maps",
    "SOLVER",
    "MAX_ROUNDS",
    "CONVERGED_DB",
    "CONVERGED_MIN_N",
]

SOLVER = "CLARABEL"
MAX_ROUNDS = 10  # grid refinements after the first solve
AGREE_DB = 5e-3  # the dense-grid objective may exceed the grid's by this (Clarabel's accuracy at -80 dB)
LINEAR_PER_TAP = 1  # linearly spaced grid points per FIR tap in each band (twice that for |S|)
RCOND = 1e-12  # relative singular value below which a direction of the taps is dropped
_INACCURATE = (cp.OPTIMAL_INACCURATE,)
_BACKOFF = 10 ** (-BACKOFF_DB / 20)  # gridded levels are kept this factor inside the spec
CONVERGED_DB = 0.1  # a sweep has converged when its two longest FIR lengths agree to this [dB]
CONVERGED_MIN_N = 8  # ... and the shorter is at least this long: two very short Q agree without being a limit
H2_BACKOFF = 1e-6  # the exact chatter cone is kept this share inside the budget (Clarabel's accuracy)
CHATTER_RANGE = (1e-9, 1e6)  # a chatter budget [N*m RMS]: positive and finite


# -- the result ------------------------------------------------------------------


@dataclass(frozen=True)
class Bound:
    """The limit of performance at one FIR length, certified.

    ``bound_db`` is the dense-grid (certified) worst low-band
    ``|theta/tau_l|`` of the recovered controller: set when a controller was
    recovered, whether or not it met the spec (``meets_spec`` says);
    ``grid_objective_db`` the program's optimum on its grid; ``floor_db``
    the Bode-integral lower bound over all LTI controllers. Status
    ``optimal`` only if the solver reported optimal and certification
    passed; ``infeasible`` if the solver proved the gridded program
    infeasible (for this ``n`` and nominal); ``solver-failure`` otherwise,
    with the reason in ``message``.
    """

    status: str
    n: int
    bound_db: float | None
    grid_objective_db: float | None
    floor_db: float
    order: int | None
    evaluation: Evaluation | None
    solve_time_s: float
    solver: str
    solver_status: str
    solver_time_s: float
    rounds: int
    grid_points: int
    message: str
    q: tuple[float, ...] = field(repr=False)
    num: tuple[float, ...] = field(repr=False)
    den: tuple[float, ...] = field(repr=False)
    nominal: NominalController
    problem: Problem = field(repr=False)
    spec: Spec = field(repr=False)
    basis: str = "fir"
    chatter_bound: float | None = None  # the budget [N*m RMS] the program kept, None without one
    chatter_rms: float | None = None  # the recovered controller's chatter, exact H2 [N*m RMS]

    @property
    def meets_spec(self) -> bool:
        """Certified within the spec and, with a budget, within the chatter budget."""
        if self.evaluation is None or not self.evaluation.meets_spec:
            return False
        return self.chatter_bound is None or (self.chatter_rms is not None and self.chatter_rms <= self.chatter_bound)

    def loop(self) -> ControllerLoop:
        """The recovered controller's closed loop."""
        if not self.num:
            raise ValueError(f"bound n={self.n} has no controller ({self.status}: {self.message})")
        return ControllerLoop(self.problem, self.num, self.den)

    def controller(self) -> control.TransferFunction:
        """The recovered K(z) as a python-control system (``u = -K*theta_m``), of order ``order``."""
        return self.loop().controller()

    def closed_loop(self) -> control.StateSpace:
        """Closed loop ``[tau_l, eps] -> [theta, u]`` as a python-control system."""
        return self.loop().closed_loop()

    def gap_db(self, design: Design) -> float | None:
        """``design``'s certified figure minus ``bound_db`` [dB]; see ``gap_to_bound_db``."""
        return gap_to_bound_db(design, self)

    def to_dict(self) -> dict:
        ev = self.evaluation
        return {
            **evaluation_dict(ev),  # the certified figures; the bound's own keys below take precedence
            "status": self.status,
            "basis": self.basis,
            "n": self.n,
            "bound_db": self.bound_db,
            "grid_objective_db": self.grid_objective_db,
            "floor_db": self.floor_db,
            "chatter_bound_nm": self.chatter_bound,
            "chatter_rms_nm": self.chatter_rms,
            "meets_spec": self.meets_spec,
            "order": self.order,
            "solve_time_s": self.solve_time_s,
            "solver": {
                "name": self.solver,
                "status": self.solver_status,
                "time_s": self.solver_time_s,
                "rounds": self.rounds,
                "grid_points": self.grid_points,
            },
            "message": self.message,
            "nominal": self.nominal.to_dict(),
            "q": list(self.q),
            "controller": {"variable": "z^-1", "num": list(self.num), "den": list(self.den)},
        }


def gap_to_bound_db(design: Design, bound: Bound) -> float | None:
    """How far a design lies above the bound [dB].

    ``design.evaluation.disturbance_db - bound.bound_db``: positive when the
    design is worse. None unless the design meets the spec (and, for a bound
    under a chatter budget, the budget: ``chatter_rms`` exact) and the bound
    is ``optimal``.
    """
    if not design.meets_spec or bound.status != Status.OPTIMAL or bound.bound_db is None:
        return None
    if bound.chatter_bound is not None and chatter_rms(design.loop()) > bound.chatter_bound:
        return None
    return design.evaluation.disturbance_db - bound.bound_db


# -- the cone program ------------------------------------------------------------


def _initial_grid(spec: Spec, nyquist: float, n: int) -> Grid:
    """``default_grid`` (denser) plus ``LINEAR_PER_TAP*n`` linear points per band.

    An FIR filter of length ``n`` has features about ``2*pi/(n*ts)`` rad/s
    wide; the linear points put a few on each where the log grid thins out,
    and refinement adds the peaks between them.
    """
    g = default_grid(spec, nyquist, 32, 64, 160)
    lo, hi = spec.disturbance_band
    nlo, nhi = spec.noise_band
    m = LINEAR_PER_TAP * n
    return Grid(
        np.unique(np.r_[g.disturbance, np.linspace(lo, hi, m)]),
        np.unique(np.r_[g.noise, np.linspace(nlo, nhi, m)]),
        np.unique(np.r_[g.sensitivity, np.geomspace(lo / 100, lo / 10, 8), np.linspace(lo, nyquist, 2 * m)]),
    )


def _dense_grid(spec: Spec, nyquist: float) -> Grid:
    """The frequencies ``dobopt.certify.evaluate`` checks (its own construction)."""
    return Grid(*dense_grid(spec, nyquist, True))


@dataclass(frozen=True)
class _Solution:
    status: str
    solver: str
    solve_time_s: float
    q: np.ndarray | None
    objective: float | None  # |theta/tau_l| on the grid, absolute [rad/Nm]


def _rows(m: AffineMap, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Real rows ``[re; im]`` of offset and gain, divided by ``scale``."""
    off = np.concatenate([m.offset.real, m.offset.imag]) / scale
    gain = np.vstack([m.gain.real, m.gain.imag]) / scale
    return off, gain


def _whitening(gain: np.ndarray) -> np.ndarray:
    """``W`` with orthonormal columns of ``gain @ W``: the program's variables are ``z``, ``q = W @ z``.

    The FIR taps ``x^k`` are nearly collinear on the grid (a Vandermonde
    matrix); in those coordinates Clarabel stops "optimal" well short of the
    optimum. Directions the grid does not see (singular values below
    ``RCOND`` of the largest) are dropped.
    """
    _, sv, vt = np.linalg.svd(gain, full_matrices=False)
    keep = sv > RCOND * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.shape, bool)
    return vt[keep].T / sv[keep]


def _blocks(problem: Problem, spec: Spec, nominal: NominalController, grid: Grid, n: int, scale: float) -> list:
    """Real cone rows ``(offset, gain)`` per band, each divided by its level (O(1) data).

    The disturbance rows, then ``|S|``, then (with a dB noise bound) the noise band's.
    """
    noise_map = "noise" if spec.noise_channel == "position" else "torque_noise"
    dist = youla_maps(problem, nominal, grid.disturbance, n).disturbance
    sens = youla_maps(problem, nominal, grid.sensitivity, n).sensitivity
    levels = [(dist, scale), (sens, spec.effective_ms())]
    if spec.noise_bound_db is not None:
        noise = getattr(youla_maps(problem, nominal, grid.noise, n), noise_map)
        levels.append((noise, 10 ** (spec.noise_bound_db / 20)))
    return [_rows(m, level) for m, level in levels]


def _solve(blocks: list, white: np.ndarray, options: dict, norms: tuple = (), pointwise: tuple = ()) -> _Solution:
    """The SOCP in whitened taps ``q = white @ z``; objective level relative to the rows' scale.

    ``norms``: ``(offset, gain)`` rows of exact H2 cones, each divided by its
    budget (``||offset + gain @ q|| <= 1``); ``pointwise``: more ``(offset,
    gain)`` blocks like ``blocks``' (real rows ``[re; im]``), each response
    ``<= 1`` at every row.
    """
    z, t = cp.Variable(white.shape[1]), cp.Variable()
    cons = []
    for (off, gain), level in zip(blocks, (t, *[_BACKOFF] * (len(blocks) - 1)), strict=True):
        m = len(off) // 2
        expr = (gain @ white) @ z + off
        cons.append(cp.norm(cp.vstack([expr[:m], expr[m:]]), 2, axis=0) <= level)
    for off, gain in norms:
        cons.append(cp.norm((gain @ white) @ z + off, 2) <= 1.0 - H2_BACKOFF)
    for off, gain in pointwise:
        m = len(off) // 2
        expr = (gain @ white) @ z + off
        cons.append(cp.norm(cp.vstack([expr[:m], expr[m:]]), 2, axis=0) <= _BACKOFF)
    prob = cp.Problem(cp.Minimize(t), cons)
    try:
        with warnings.catch_warnings():  # the status says it: no "may be inaccurate" warning
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=SOLVER, **options)
    except cp.error.SolverError as err:
        return _Solution(f"error: {err}", SOLVER, 0.0, None, None)
    stats = prob.solver_stats
    solve_time = float(stats.solve_time) if stats is not None and stats.solve_time is not None else 0.0
    name = stats.solver_name if stats is not None else SOLVER
    if prob.status not in (cp.OPTIMAL, *_INACCURATE) or z.value is None or t.value is None:
        return _Solution(prob.status, name, solve_time, None, None)
    return _Solution(prob.status, name, solve_time, white @ z.value, float(t.value))


def _local_peaks(values: np.ndarray, level: float) -> np.ndarray:
    """Indices of local maxima of ``values`` above ``level``."""
    v = np.r_[-np.inf, values, -np.inf]
    peak = (v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:]) & (values > level)
    return np.nonzero(peak)[0]


def _refinement(loop: ControllerLoop, spec: Spec, dense: Grid, objective_db: float) -> dict[str, np.ndarray]:
    """Dense-grid frequencies where the controller exceeds its gridded levels."""
    noise_map = "noise" if spec.noise_channel == "position" else "torque_noise"
    ms_db = 20 * math.log10(spec.effective_ms())
    checks = [
        ("disturbance", "disturbance", objective_db + AGREE_DB / 2),
        ("sensitivity", "sensitivity", ms_db - BACKOFF_DB / 2),
    ]
    if spec.noise_bound_db is not None:
        checks.append(("noise", noise_map, spec.noise_bound_db - BACKOFF_DB / 2))
    out = {}
    for band, name, level in checks:
        w = getattr(dense, band)
        idx = _local_peaks(loop.response(w).db(name), level)
        if idx.size:
            out[band] = w[idx]
    return out


def _violated_peaks(ev: Evaluation) -> dict[str, np.ndarray]:
    """The certified worst frequencies of the limits ``ev`` breaks (noise, |S|), to add to the grid.

    ``evaluate`` locates true maxima between the dense grid's points; a peak
    there can break a limit the grid points all meet (seen at N = 64: noise
    -20.000 dB at 15290 rad/s, 4e-4 dB over).
    """
    kinds = {kind for kind, _ in ev.violated}
    out = {}
    if "noise" in kinds:
        out["noise"] = np.array([ev.noise_at])
    if "ms" in kinds:
        out["sensitivity"] = np.array([ev.ms_at])
    return out


def bound(
    problem: Problem,
    spec: Spec,
    n: int = 32,
    nominal: Any = None,
    solver_options: Mapping[str, Any] | None = None,
    chatter_bound: float | None = None,
) -> Bound:
    """Limit of performance with an FIR Youla parameter of length n.

    Minimises the worst ``|theta/tau_l|`` over the disturbance band subject
    to the noise bound over the noise band (if the spec has one), the
    encoder budgets (chatter, jitter: exact H2 cones) and ``|S| <= Ms`` (tightened for
    margin limits as in ``dobopt design``) over every controller
    ``K(Q)``, ``Q`` FIR of length ``n`` in z^-1; certifies the optimum on the
    dense grid, refining the constraint grid up to ``MAX_ROUNDS`` times.

    Parameters
    ----------
    problem : Problem
    spec : Spec
    n : int
        FIR length (number of Youla coefficients), in [1, MAX_FIR = 256]. The controller has
        order about ``n + `` the nominal's order.
    nominal : optional
        See ``nominal_controller``; default the conventional optimum.
    solver_options : mapping, optional
        Passed to Clarabel through ``cvxpy.Problem.solve`` (e.g.
        ``tol_gap_rel``, ``max_iter``).
    chatter_bound : float, optional
        Budget on the RMS torque-reference noise the encoder causes [N*m RMS],
        in ``CHATTER_RANGE``: ``sqrt(q_enc^2/12)*||u/eps||_2 <= chatter_bound``,
        an exact second-order cone in the coefficients (``dobopt.youla.youla_h2``).
        Default: the spec's ``chatter_bound`` if it has one, else no budget.

    Returns
    -------
    Bound
        Never raises for an infeasible spec or a solver failure: see
        ``Bound.status``.

    Examples
    --------
    >>> import dobopt
    >>> b = dobopt.bound(dobopt.Problem(), dobopt.Spec(noise_bound_db=-20.0), n=4)
    >>> print(b.status, f"{b.bound_db:.1f} dB", b.meets_spec)
    optimal -9.3 dB True
    """
    check_type("problem", problem, Problem, "a dobopt.Problem")
    check_type("spec", spec, Spec, "a dobopt.Spec")
    n = check_int("n", n, 1, MAX_FIR)
    chatter = _chatter_budget(spec, chatter_bound)
    spec = spec.resolve(problem.implementation)
    clock = time.perf_counter()
    nom = nominal_controller(problem, spec, nominal)
    return _bound(problem, spec, n, nom, clock, dict(solver_options or {}), chatter)


def _chatter_budget(spec: Spec, chatter_bound: float | None) -> float | None:
    """The chatter budget [N*m RMS]: the argument, else the spec's field (once ``Spec`` has one)."""
    if chatter_bound is None:
        chatter_bound = getattr(spec, "chatter_bound", None)
    if chatter_bound is None:
        return None
    return check_range("chatter_bound [N*m RMS]", chatter_bound, *CHATTER_RANGE)


def _bound(
    problem: Problem,
    spec: Spec,
    n: int,
    nom: NominalController,
    clock: float,
    options: dict,
    chatter: float | None = None,
    extra=None,
) -> Bound:
    # ``extra(grid) -> (norms, pointwise)``: more cones for ``_solve`` (benchmarks/bound_chatter.py
    # examines candidate constraints with it; the result is not certified against them)
    nyq = problem.implementation.nyquist
    floor = bode_floor_db(problem, spec)
    grid, dense = _initial_grid(spec, nyq, n), _dense_grid(spec, nyq)
    # The objective rows keep the nominal's scale in every round: rescaling
    # them to the current optimum triples Clarabel's iterations on re-solves.
    scale = float(np.max(np.abs(youla_maps(problem, nom, grid.disturbance, 0).disturbance.offset)))
    first = _blocks(problem, spec, nom, grid, n, scale)
    norms = []
    # sqrt(q^2/12)*||u/eps||_2 <= chatter budget, sqrt(q^2/12)*||theta/eps||_2 <= jitter budget: rows divided by
    # the budget over the encoder's RMS error (Nm/rad, rad/rad)
    for name, budget in (("torque_noise", chatter), ("noise", spec.jitter_bound)):
        if budget is not None:
            h2 = youla_h2(problem, nom, n, name)
            level = budget / noise_rms(problem)
            norms.append((h2.offset / level, h2.gain / level))
    more_norms, pointwise = extra(grid) if extra is not None else ((), ())
    norms = (*norms, *more_norms)
    white = _whitening(np.vstack([g for _, g in (*first, *norms, *pointwise)]))  # first grid; refinement adds few
    solver_time = 0.0

    def solve_on(g):
        nonlocal solver_time
        rows = first if g is grid else _blocks(problem, spec, nom, g, n, scale)
        sol = _solve(rows, white, options, norms, extra(g)[1] if extra is not None else ())
        solver_time += sol.solve_time_s
        loop = ControllerLoop(problem, *youla_controller(problem, nom, sol.q)) if sol.q is not None else None
        return g, sol, loop

    def certify(candidate):
        _, sol, loop = candidate
        if loop is None or sol.status != cp.OPTIMAL:
            return False, None
        extra = _refinement(loop, spec, dense, 20 * math.log10(sol.objective * scale))
        if not extra:  # the dense grid agrees: a true peak between its points may still break a limit
            extra = _violated_peaks(evaluate(loop, spec))
        return not extra, extra

    (grid, sol, loop), _, rounds = refine_until_certified(solve_on, certify, grid, MAX_ROUNDS)
    q = sol.q
    objective = sol.objective * scale if q is not None else None

    def result(status, message, evaluation=None, grid_db=None):
        num, den = (loop.num, loop.den) if loop is not None and evaluation is not None else ((), ())
        order = len(num) - 1 if num else None
        measured = chatter_rms(loop) if num else None
        return Bound(
            status,
            n,
            evaluation.disturbance_db if evaluation is not None else None,
            grid_db,
            floor,
            order,
            evaluation,
            time.perf_counter() - clock,
            sol.solver,
            sol.status,
            solver_time,
            rounds,
            grid.size,
            message,
            tuple(float(c) for c in q) if q is not None and evaluation is not None else (),
            tuple(num),
            tuple(den),
            nom,
            problem,
            spec,
            "fir",
            chatter,
            measured,
        )

    if sol.q is None:
        if sol.status == cp.INFEASIBLE:
            where = f" after {rounds} grid refinements" if rounds else ""
            return result(
                Status.INFEASIBLE,
                f"no controller K(Q) with Q FIR of length {n} around {nom.label} meets the spec on the grid{where} "
                "(a longer Q or another nominal may; the limit over all LTI controllers is not decided)",
            )
        return result(Status.SOLVER_FAILURE, f"{sol.solver} ended with status {sol.status!r}")
    objective_db = 20 * math.log10(objective)
    ev = evaluate(loop, spec)
    if sol.status != cp.OPTIMAL:
        msg = (
            f"{sol.solver} ended with status {sol.status!r}: the recovered controller certifies at "
            f"{ev.disturbance_db:.4f} dB ({'meets' if ev.meets_spec else 'fails'} the spec), not a verified optimum"
        )
        return result(Status.SOLVER_FAILURE, msg, ev, objective_db)
    if not ev.meets_spec:
        msg = f"certification rejected the optimum after {rounds} refinements ({'; '.join(ev.violations)})"
        return result(Status.SOLVER_FAILURE, msg, ev, objective_db)
    if chatter is not None and chatter_rms(loop) > chatter:
        got = chatter_rms(loop) * 1e3
        msg = f"the recovered controller's chatter {got:.6g} mNm exceeds the budget {chatter * 1e3:.6g} mNm"
        return result(Status.SOLVER_FAILURE, msg, ev, objective_db)
    if ev.disturbance_db > objective_db + AGREE_DB + TOLERANCE_DB:
        msg = f"certified {ev.disturbance_db:.4f} dB, grid optimum {objective_db:.4f} dB (grid refinement capped)"
        return result(Status.OPTIMAL, msg, ev, objective_db)
    return result(Status.OPTIMAL, "", ev, objective_db)


def bound_sweep(
    problem: Problem,
    spec: Spec,
    ns: Iterable[int] = (8, 16, 32, 64),
    nominal: Any = None,
    solver_options: Mapping[str, Any] | None = None,
    chatter_bound: float | None = None,
) -> tuple[Bound, ...]:
    """``bound`` for each FIR length in ``ns``, around one nominal.

    Parameters as for ``bound``. ``solve_time_s`` of each Bound excludes
    resolving the nominal.
    """
    ns = list(ns)
    for n in ns:
        check_int("ns: n", n, 1, MAX_FIR)
    chatter = _chatter_budget(spec, chatter_bound)
    spec = spec.resolve(problem.implementation)
    nom = nominal_controller(problem, spec, nominal)
    options = dict(solver_options or {})
    return tuple(_bound(problem, spec, int(n), nom, time.perf_counter(), options, chatter) for n in ns)


# -- convergence in N ------------------------------------------------------------


@dataclass(frozen=True)
class Convergence:
    """Whether a sweep's bound has settled as N grows.

    ``converged`` when the bounds at the two longest FIR lengths (both
    ``optimal``, the shorter at least ``CONVERGED_MIN_N`` taps) agree within
    ``tol_db``; ``change_db`` is the later minus
    the earlier (negative: still falling); ``order`` the controller order of
    the last one. ``text`` says what the figures mean either way.
    """

    converged: bool
    tol_db: float
    n_from: int | None
    n_to: int | None
    change_db: float | None
    order: int | None
    text: str

    def to_dict(self) -> dict:
        return {
            "converged": self.converged,
            "tol_db": self.tol_db,
            "n_from": self.n_from,
            "n_to": self.n_to,
            "change_db": self.change_db,
            "order": self.order,
            "text": self.text,
        }


def convergence(bounds: Iterable[Bound], tol_db: float = CONVERGED_DB) -> Convergence:
    """Has the bound converged in N? From a sweep (``bound_sweep``).

    Parameters
    ----------
    bounds : iterable of Bound
        One spec and nominal, any order of N.
    tol_db : float
        Largest change [dB] between the two longest FIR lengths that counts
        as converged, in (0, 100].

    Returns
    -------
    Convergence
        Not converged with fewer than two ``optimal`` bounds: one N cannot
        show convergence.
    """
    tol_db = check_range("tol_db", tol_db, 0.0, 100.0, lo_open=True)
    done = sorted((b for b in bounds if b.status == Status.OPTIMAL and b.bound_db is not None), key=lambda b: b.n)
    floor = f"; no LTI controller beats {done[0].floor_db:.1f} dB (Bode integral)" if done else ""
    if len(done) < 2:
        one = f" (N={done[0].n}: {done[0].bound_db:.2f} dB, controller order {done[0].order})" if done else ""
        text = f"convergence in N not shown: fewer than two certified bounds{one}{floor}"
        last = done[0] if done else None
        return Convergence(False, tol_db, None, last and last.n, None, last and last.order, text)
    a, b = done[-2], done[-1]
    change = b.bound_db - a.bound_db
    if abs(change) <= tol_db and a.n < CONVERGED_MIN_N:
        text = (
            f"convergence in N not shown: N={a.n} and N={b.n} agree ({change:+.3f} dB), but a Q of fewer than "
            f"{CONVERGED_MIN_N} taps says nothing of longer ones (order {b.order} at N={b.n}){floor}"
        )
        return Convergence(False, tol_db, a.n, b.n, change, b.order, text)
    if abs(change) <= tol_db:
        text = (
            f"the bound has converged: {b.bound_db:.2f} dB at N={b.n}, {change:+.3f} dB from N={a.n} "
            f"(tolerance {tol_db:g} dB): the limit over all LTI controllers, within the FIR basis"
        )
    else:
        text = (
            f"the bound has NOT converged: {change:+.2f} dB from N={a.n} to N={b.n} (tolerance {tol_db:g} dB); "
            f"each row is what a controller of that order reaches (order {b.order} at N={b.n}), not a limit over "
            f"all LTI controllers{floor}"
        )
    return Convergence(abs(change) <= tol_db, tol_db, a.n, b.n, change, b.order, text)


callable_module(__name__, bound)  # dobopt.bound(...) is bound(...)
