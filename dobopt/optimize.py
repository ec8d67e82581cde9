"""The design NLP of one observer family, in casadi, solved by SQP (qpOASES) or IPOPT.

Variables are the logarithms of the free parameters and an epigraph level t:

    minimise   t
    subject to 20*log10|theta/tau_l(w_i)| <= t           (disturbance grid)
               20*log10|noise map(w_j)|   <= bound        (noise grid)
               20*log10|S(w_k)|           <= Ms          (whole band)
               Routh column of the bilinear image of the
               characteristic polynomial > 0              (exact Schur stability)
               ||u/eps||_2^2, ||theta/eps||_2^2 <= budget (encoder chatter and
                                                          jitter, exact H2: smooth)
               log-parameter bounds and orderings.

Frequency responses are sums of coefficients times unit-circle points
``z^-k`` (well scaled, no powers of w), split into real and imaginary parts;
magnitudes are taken in dB. The plant enters as numbers, so any plant works.

Each start is solved by an SQP method with a dense QP (qpOASES) and, where
that does not succeed, by IPOPT (``Nlp.solve``); both take the derivative
functions made once per NLP structure (``_derivatives``).

The grid frequencies and the plant's response there are parameters of the
NLP, with spare slots in each band: refining the grid (adding the dense
grid's worst frequencies) re-solves the same NLP instead of building a new one.
Unused slots have infinite bounds.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import math
import os
import sys
import threading
from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .loop import bilinear_char_poly, char_poly, controller_polys, horner, plant_polys
from .memo import memoise
from .model import Problem, below_band
from .noise import budget_ratios
from .observers import Family
from .poly import routh_column
from .spec import Spec

__all__ = ["Grid", "Nlp", "RawSolution", "default_grid", "BANDS"]

ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
BACKOFF_DB = 1e-3  # the NLP keeps this far inside each dB bound
STABILITY_FLOOR = 1e-9  # Routh entries of the normalised polynomial must exceed this
SPARE = 12  # free grid slots per band: the starts' worst frequencies and refinements (at most 9 used, corpus)
# The epigraph level's start above the start's worst value [dB]: SQP's QPs stall less from 0.01 than from 1 (on
# the default problem's velocity-based sweep 14 of 62 stalled starts succeed, none is lost); IPOPT's start is kept.
SQP_KINDS = ("sqp", "sqp_fallback")  # casadi's sqpmethod: a new solver for every start (Nlp._solver)
EPIGRAPH_START_DB = {"sqp": 0.01, "sqp_fallback": 0.01, "ipopt": 1.0, "fallback": 1.0}
BANDS = ("disturbance", "noise", "sensitivity")
CROSSOVERS = ("phase_crossover", "gain_crossover")  # |1+L| >= r there is the gain / phase margin exactly
_DB = 10.0 / math.log(10.0)  # 10*log10(x) = _DB*log(x)
_LEAN = {"calc_lam_p": False, "no_nlp_grad": True}  # only x of a solution is read: no nlp_grad (most of an SQP build)

@dataclass(frozen=True)
class Grid:
    """Frequencies [rad/s] of the gridded constraints."""

    disturbance: np.ndarray
    noise: np.ndarray
    sensitivity: np.ndarray
    phase_crossover: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gain_crossover: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def refined(self, **extra) -> Grid:
        """The grid with extra frequencies per band added (sorted, unique)."""
        bands = BANDS + CROSSOVERS
        return Grid(*(np.unique(np.concatenate([getattr(self, b), np.atleast_1d(extra.get(b, []))])) for b in bands))

    @property
    def size(self) -> int:
        return sum(len(getattr(self, b)) for b in BANDS + CROSSOVERS)


def default_grid(spec: Spec, nyquist: float, n_disturbance=16, n_noise=32, n_sensitivity=80) -> Grid:
    """Log-spaced grids; band edges included."""
    lo, hi = spec.disturbance_band
    nlo, nhi = spec.noise_band
    nhi = nyquist if nhi is None else nhi
    return Grid(
        np.geomspace(lo, hi, n_disturbance),
        np.geomspace(nlo, nhi, n_noise),
        np.geomspace(below_band(lo, nyquist, 10.0), nyquist, n_sensitivity),
    )


def _abs2(re, im):
    return re * re + im * im


@dataclass(frozen=True)
class RawSolution:
    """One IPOPT run: where it ended and whether IPOPT accepted it."""

    params: dict[str, float]
    objective: float
    return_status: str
    success: bool
    iterations: int


@dataclass
class Nlp:
    """The casadi NLP of one family (built once, solved from many starts and grids).

    Parameters
    ----------
    problem, family, spec
        What to design.
    grid : Grid
        Constraint frequencies; ``set_grid`` changes them.
    bounds : mapping
        Search box of the free parameters.
    fixed : mapping
        Parameters held at given values.
    objective : str
        ``"disturbance"`` (the design problem) or ``"noise"`` (the tightest
        noise bound achievable under the margin; no noise constraint then).
        Margin limits: with ``exact_margins`` False (the default) through the
        sensitivity circle at every frequency (``Spec.effective_ms``,
        sufficient, not necessary); with ``exact_margins`` True, |S| <= Ms on
        the grid and the circle of each margin only at the grid's
        ``phase_crossover`` / ``gain_crossover`` frequencies, where it is the
        margin itself (set them to the crossovers of the design being polished).
    plants : tuple of plants
        A robust set: every constraint must hold for the problem's plant and
        each of these, and the worst objective is minimised.
    settings : SolverSettings, optional
        IPOPT's options (``dobopt.solve.SolverSettings.ipopt``).
    """

    problem: Problem
    family: Family
    spec: Spec
    grid: Grid
    bounds: Mapping[str, tuple[float, float]]
    fixed: Mapping[str, float] = field(default_factory=dict)
    objective: str = "disturbance"
    plants: tuple = ()
    settings: object = None

    def __post_init__(self):
        if self.settings is None:
            from .solve import SolverSettings

            self.settings = SolverSettings()
        self.free = tuple(p for p in self.family.params if p not in self.fixed)
        self.exact_margins = False
        self._bands = BANDS + tuple(
            b
            for b, limit in zip(CROSSOVERS, (self.spec.gain_margin_db, self.spec.phase_margin_deg), strict=True)
            if limit is not None
        )
        self.capacity = {b: len(getattr(self.grid, b)) + SPARE for b in self._bands}
        self._use_built()
        self.set_grid(self.grid)

    # -- construction ---------------------------------------------------------

    @property
    def problems(self) -> tuple[Problem, ...]:
        """The problem with each plant of the robust set (the nominal plant first)."""
        extra = tuple(dataclasses.replace(self.problem, plant=p) for p in self.plants)
        return (self.problem, *extra)

    def _use_built(self) -> None:
        """The casadi functions, derivatives and IPOPT solvers of the structure: built once a process (``_built``)."""
        spec = dataclasses.replace(self.spec, noise_bound_db=0.0)  # the bound enters the constraint bounds alone
        structure = (self.problem, self.family, spec, dict(self.bounds), dict(self.fixed), self.objective)
        self.__dict__.update(_built(*structure, tuple(self.plants), self.settings, dict(self.capacity)))

    def _build(self) -> None:
        x = ca.SX.sym("x", len(self.free))
        t = ca.SX.sym("t")
        params = {**dict(self.fixed), **{p: ca.exp(x[i]) for i, p in enumerate(self.free)}}
        logp = {**{p: math.log(v) for p, v in self.fixed.items()}, **{p: x[i] for i, p in enumerate(self.free)}}
        n_k, d_k = controller_polys(self.problem, self.family, params, True)
        ts = self.problem.implementation.ts
        k = ca.DM(np.arange(len(n_k))).T

        syms, units = [], {}
        for band in self._bands:  # the controller on each band's unit-circle points, shared by all plants
            w = ca.SX.sym(f"w_{band}", self.capacity[band])
            syms.append(w)
            angle = ca.mtimes(w, k) * ts
            cos, sin = ca.cos(angle), -ca.sin(angle)  # z^-k = cos(k w ts) - j sin(k w ts)
            units[band] = (
                ca.mtimes(cos, ca.vertcat(*n_k)),
                ca.mtimes(sin, ca.vertcat(*n_k)),
                ca.mtimes(cos, ca.vertcat(*d_k)),
                ca.mtimes(sin, ca.vertcat(*d_k)),
            )

        blocks, objectives = [], []  # (name, expression, epigraph?)
        for i, problem in enumerate(self.problems):
            maps = {}
            for band in self._bands:
                n = self.capacity[band]
                pr, pi, pd = (ca.SX.sym(f"{name}_{band}_{i}", n) for name in ("pe_re", "pe_im", "pd_db"))
                syms += [pr, pi, pd]
                nr, ni, dr, di = units[band]
                fr = dr + pr * nr - pi * ni  # D + z^-d*P*N
                fi = di + pr * ni + pi * nr
                log_den = ca.log(_abs2(fr, fi))
                log_d, log_n = ca.log(_abs2(dr, di)), ca.log(_abs2(nr, ni))
                maps[band] = {
                    "sensitivity": _DB * (log_d - log_den),
                    "disturbance": _DB * (log_d - log_den) + pd,
                    "position": _DB * (log_n - log_den + ca.log(_abs2(pr, pi))),
                    "torque": _DB * (log_n - log_den),
                }
            dist = maps["disturbance"]["disturbance"]
            noise = maps["noise"][self.spec.noise_channel]
            if self.objective == "disturbance":
                blocks += [("disturbance", dist - t, True), ("noise", noise, False)]
                objectives.append(dist)
            else:
                blocks.append(("noise", noise - t, True))
                objectives.append(noise)
            blocks.append(("sensitivity", maps["sensitivity"]["sensitivity"], False))
            blocks += [(b, maps[b]["sensitivity"], False) for b in self._bands if b in CROSSOVERS]
            blocks.append(("stability", self._stability(problem, n_k, d_k, x), False))
            blocks += self._budgets(problem, n_k, d_k)
        order = [logp[a] - logp[b] for a, b in self.family.ordering if a in self.free or b in self.free]
        if order:
            blocks.append(("ordering", ca.vertcat(*order), False))
        self._blocks = [(name, expr.shape[0], epi) for name, expr, epi in blocks]
        g = ca.vertcat(*[e for _, e, _ in blocks])
        p = ca.vertcat(*syms)

        obj = ca.mmax(ca.vertcat(*objectives))
        self._objective_fn = ca.Function("obj", [x, p], [obj])
        self._nlp = ca.Function("nlp", [ca.vertcat(x, t), p], [t, g], ["x", "p"], ["f", "g"])
        self._derivatives = _derivatives(self._nlp)
        self._sqp_derivatives = _sqp_derivatives(self._nlp, **self._derivatives)
        self._solvers = {}
        steps = self.settings.stall_steps
        self._stalled = _Stalled(len(self.free) + 1, g.shape[0], p.shape[0], steps) if steps else None
        lb = [math.log(self.bounds[q][0]) for q in self.free]
        ub = [math.log(self.bounds[q][1]) for q in self.free]
        self._lbx, self._ubx = lb + [-math.inf], ub + [math.inf]

    def _budgets(self, problem: Problem, n_k, d_k) -> list:
        """The encoder-noise budgets (``dobopt.noise.budget_ratios``) as blocks, over the budgets at build time.

        The exact squared H2 norm is a rational function of the controller's
        coefficients (the Astrom-Jury recursion), so the constraint is smooth;
        ``set_grid`` scales each limit to the spec's current budget.
        """
        self._budget_scale = {}
        out = []
        for name, ratio in budget_ratios(self.spec, problem, (n_k, d_k)).items():
            out.append((name, ca.vertcat(ratio), False))
            self._budget_scale[name] = getattr(self.spec, f"{name}_bound") ** 2
        return out

    @property
    def budgets(self) -> tuple[str, ...]:
        """The budgets the NLP was built with (a spec with others needs a new NLP)."""
        return tuple(self._budget_scale)

    def _stability(self, problem: Problem, n_k, d_k, x) -> ca.SX:
        """Routh column of the bilinear image, frequency- and gain-normalised."""
        c = char_poly(problem, (n_k, d_k), True)
        radius = self.spec.pole_radius
        if radius is not None:  # |z| < r  <=>  z' = z/r inside the unit circle
            c = [ck * radius ** (-k) for k, ck in enumerate(c)]
        p = bilinear_char_poly(c)
        # Normalise numerically at the centre of the box: a = w0*v with w0 the
        # geometric mean root magnitude there, scaled to a monic polynomial.
        f = ca.Function("p", [x], [ca.vertcat(*p)])
        centre = [0.5 * (math.log(self.bounds[q][0]) + math.log(self.bounds[q][1])) for q in self.free]
        p0 = np.abs(np.asarray(f(centre)).ravel())
        n = len(p) - 1
        w0 = (p0[0] / p0[n]) ** (1.0 / n) if p0[0] > 0 and p0[n] > 0 else 1.0
        scale = p0[n] * w0**n if p0[n] > 0 else 1.0
        return ca.vertcat(*routh_column([pk * w0**k / scale for k, pk in enumerate(p)]))

    # -- grid -----------------------------------------------------------------

    def set_grid(self, grid: Grid) -> None:
        """Use ``grid``; rebuilds the NLP only if a band outgrows its slots."""
        if any(len(getattr(grid, b)) > self.capacity[b] for b in self._bands):
            self.grid = grid
            self.capacity = {b: len(getattr(grid, b)) + SPARE for b in self._bands}
            self._use_built()
        self.grid = grid
        padded, used = {}, {}
        for band in self._bands:
            w = np.asarray(getattr(grid, band), float)
            used[band] = len(w)
            fill = w[0] if len(w) else self.problem.implementation.nyquist / 2
            padded[band] = np.concatenate([w, np.full(self.capacity[band] - len(w), fill)])  # spare: unbounded
        values = [padded[band] for band in self._bands]
        delay = self.problem.implementation.delay
        for problem in self.problems:
            polys = [np.asarray(c, float) for pair in plant_polys(problem, True) for c in pair]
            rows = np.zeros((4, max(len(c) for c in polys)))  # n_p, d_p, n_d, d_d: zeros on top change no value
            for i, c in enumerate(polys):
                rows[i, : len(c)] = c
            for band in self._bands:
                xz = np.exp(-1j * padded[band] * self.problem.implementation.ts)
                n_p, d_p, n_d, d_d = horner(rows, xz)  # numpy's polyval of each, bit for bit, in one pass
                pe = n_p / d_p * xz**delay
                values += [pe.real, pe.imag, 20 * np.log10(np.abs(n_d / d_d))]
        self._p = np.concatenate(values)
        spec = self.spec
        ms = spec.ms if self.exact_margins else spec.effective_ms()
        crossover = {  # |S| <= 1/r [dB]: r = 1 - 1/GM at a phase crossover, 2 sin(PM/2) at a gain crossover
            "phase_crossover": 20 * math.log10(1 / (1 - 10 ** (-spec.gain_margin_db / 20)))
            if spec.gain_margin_db is not None
            else math.inf,
            "gain_crossover": -20 * math.log10(2 * math.sin(math.radians(spec.phase_margin_deg) / 2))
            if spec.phase_margin_deg is not None
            else math.inf,
        }
        bounds = {
            "disturbance": (-math.inf, 0.0),
            "noise": (
                -math.inf,
                0.0
                if self.objective == "noise"
                else (math.inf if spec.noise_bound_db is None else spec.noise_bound_db - BACKOFF_DB),
            ),
            "sensitivity": (-math.inf, 20 * math.log10(ms) - BACKOFF_DB),
            "phase_crossover": (-math.inf, crossover["phase_crossover"] - BACKOFF_DB),
            "gain_crossover": (-math.inf, crossover["gain_crossover"] - BACKOFF_DB),
            "ordering": (-math.inf, 0.0),
            "stability": (STABILITY_FLOOR, math.inf),
            **{  # (budget now / budget at build)^2, kept BACKOFF_DB inside
                b: (-math.inf, getattr(spec, f"{b}_bound") ** 2 / scale * 10 ** (-BACKOFF_DB / 10))
                for b, scale in self._budget_scale.items()
            },
        }
        lbg, ubg = [], []
        for name, n, _ in self._blocks:
            lo, hi = bounds[name]
            k = used.get(name, n)
            lbg += [lo] * k + [-math.inf] * (n - k)
            ubg += [hi] * k + [math.inf] * (n - k)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)

    # -- solving --------------------------------------------------------------

    def _project(self, params: dict[str, float]) -> dict[str, float]:
        """Snap a solution onto its box and orderings (IPOPT meets them only to ~1e-8)."""
        out = {p: min(max(v, self.bounds[p][0]), self.bounds[p][1]) if p in self.free else v for p, v in params.items()}
        for a, b in self.family.ordering:
            if out[a] > out[b]:
                if a in self.free:
                    out[a] = out[b]
                else:
                    out[b] = out[a]
        return out

    def _solver(self, kind: str):
        """The solver ``kind`` of this NLP, given the structure's derivative functions (``_derivatives``).

        ``"ipopt"``: IPOPT with the settings' options; ``"fallback"``: with
        the fallback options on top; both built on first use and shared by
        the cached structure (``_built``, whose key holds the settings): a
        search whose starts all succeed by SQP builds no IPOPT. ``"sqp"``:
        casadi's ``sqpmethod`` with the settings' ``sqp`` options (a dense QP
        per step), a new one for every call (about 1 ms): qpOASES hot-starts each QP
        from the last QP the solver solved, also across calls, and once a QP
        has failed every later hot start fails (``Search_Direction_Becomes_Too_Small``
        at the first iteration, on every start after it), so a solver kept from
        call to call made a start's result depend on the starts solved before it.
        """
        if kind in self._solvers:  # IPOPT's, built before
            return self._solvers[kind]
        ipopt, sqp = self.settings.ipopt, self.settings.sqp
        options = {
            "sqp": sqp,
            "sqp_fallback": {**sqp, **self.settings.sqp_fallback},
            "ipopt": ipopt,
            "fallback": {**ipopt, **self.settings.ipopt_fallback},
        }
        functions = dict(self._sqp_derivatives if kind in SQP_KINDS else self._derivatives)
        nlp = functions.pop("nlp", self._nlp)
        if kind == "sqp" and self._stalled is not None:
            functions["iteration_callback"] = self._stalled
        with _quiet_stdout():  # qpOASES prints its licence on fd 1 whenever a solver is made
            plugin = "sqpmethod" if kind in SQP_KINDS else "ipopt"
            solver = ca.nlpsol(f"dobopt_{kind}", plugin, nlp, {**_LEAN, **options[kind], **functions})
        if kind not in SQP_KINDS:
            self._solvers[kind] = solver
        return solver

    def solve(self, start: Mapping[str, float]) -> RawSolution:
        """One local solve from ``start`` (free parameters, their units): SQP (twice), IPOPT, IPOPT's fallback.

        The first solver that succeeds ends it; ``iterations`` counts every
        try. **SQP** (``SolverSettings.sqp``: casadi's ``sqpmethod``, a dense
        qpOASES QP per step, a new solver for every start) suits an NLP of
        3-5 variables and ~200 rows: an iteration is ~1 ms, half of it the
        Hessian's evaluation, where IPOPT adds ~1.5 ms of its sparse KKT
        system (MUMPS). Only its ``Solve_Succeeded`` counts; anything else
        (a start whose line searches all fail, stopped at ``max_iter``) hands
        the start unchanged to the SQP method with a limited-memory Hessian
        (``SolverSettings.sqp_fallback``), then to that method from where the
        exact-Hessian run stopped (the limited-memory QP often cannot start at
        the start itself, and the stalled run has mostly got close; docs/nlp.md),
        and then to IPOPT from the start. IPOPT's default options use the monotone
        barrier update, the fallback the adaptive one. Monotone is the more
        robust (from a feasible start the adaptive update can end in
        ``Infeasible_Problem_Detected`` or the iteration limit) and, with the
        failed runs it saves, also the faster: over the default problem and the
        50 corpus problems, 297 s CPU against 351 s, the same optima to 1e-5 dB
        and the same statuses (``benchmarks/optima.py --write``, both orders
        run side by side).
        """
        start_x = [math.log(start[p]) for p in self.free]
        origins = {"start": start_x}  # where each try starts: the start, or where the exact-Hessian SQP run ended
        s = self.settings
        steps = [("sqp", "start")] if s.sqp else []
        if s.sqp and s.sqp_fallback:
            steps += [("sqp_fallback", "start"), ("sqp_fallback", "sqp")]
        steps += [("ipopt", "start"), ("fallback", "start")] if s.ipopt_fallback else [("ipopt", "start")]
        iterations, result = 0, None
        for kind, origin in steps:
            x0 = origins[origin]
            worst = float(self._objective_fn(x0, self._p))
            if origin != "start" and (x0 == start_x or not math.isfinite(worst)):
                continue  # the run did not move, or ended where the maps are not finite: nothing to restart from
            solver = self._solver(kind)
            # the solver may be shared (``_built``): its stats are those of the last call; qpOASES prints its
            # errors on fd 1 whatever its printLevel where a limited-memory QP cannot be initialised: only that
            # run is silenced (the redirect is process-wide: a library user's other threads lose output meanwhile)
            quiet = _quiet_stdout() if kind == "sqp_fallback" else contextlib.nullcontext()
            with self._lock, quiet, interruptible():
                if kind == "sqp" and self._stalled is not None:
                    self._stalled.reset()
                t0 = worst + EPIGRAPH_START_DB[kind]
                out = solver(x0=x0 + [t0], p=self._p, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
                stats = solver.stats()
            if stats["return_status"] == "NonIpopt_Exception_Thrown":  # casadi's Ctrl-C check inside IPOPT's loop
                raise KeyboardInterrupt
            iterations += int(stats.get("iter_count", 0))
            z = np.asarray(out["x"]).ravel()
            origins.setdefault(kind, [float(v) for v in z[:-1]])
            params = self._project({**dict(self.fixed), **{p: float(math.exp(z[i])) for i, p in enumerate(self.free)}})
            status = stats["return_status"]
            sqp_ok = bool(stats.get("success")) and status == ACCEPTED[0]
            success = sqp_ok if kind in SQP_KINDS else status in ACCEPTED
            result = RawSolution(params, float(z[-1]), status, success, iterations)
            if result.success:
                break
        return result


def _derivatives(nlp: ca.Function) -> dict:
    """IPOPT's derivative options (gradient, constraint Jacobian, upper triangle of the Lagrangian's Hessian).

    Made from the NLP function as IPOPT's own ``nlpsol`` makes them (most of
    its build, 0.1-0.2 s), once per structure: every solver of the NLP takes
    them, and IPOPT is built (5 ms then) only where a start needs it.
    """
    gamma = {"gamma": ["f", "g"]}
    return {
        "grad_f": nlp.factory("nlp_grad_f", ["x", "p"], ["f", "grad:f:x"]),
        "jac_g": nlp.factory("nlp_jac_g", ["x", "p"], ["g", "jac:g:x"]),
        "hess_lag": nlp.factory("nlp_hess_l", ["x", "p", "lam:f", "lam:g"], ["triu:hess:gamma:x:x"], gamma),
    }


def _sqp_derivatives(nlp: ca.Function, grad_f: ca.Function, jac_g: ca.Function, hess_lag: ca.Function) -> dict:
    """``sqpmethod``'s NLP and derivative options from IPOPT's functions: no second symbolic differentiation.

    ``sqpmethod`` takes the gradient and the Jacobian in one function
    (``jac_fg``) and the whole symmetric Hessian, IPOPT its upper triangle.
    The NLP is given as calls of ``nlp`` on MX symbols: from the SX function
    itself ``sqpmethod`` would rebuild the objective and constraints'
    expressions (2.7 ms a solver, 0.5 ms so, CPU, median).
    """
    x, p = ca.MX.sym("x", grad_f.sparsity_in(0)), ca.MX.sym("p", grad_f.sparsity_in(1))
    lam_f, lam_g = ca.MX.sym("lam_f", hess_lag.sparsity_in(2)), ca.MX.sym("lam_g", hess_lag.sparsity_in(3))
    f, df = grad_f(x, p)
    g, dg = jac_g(x, p)
    upper = hess_lag(x, p, lam_f, lam_g)
    full = upper + ca.triu(upper, False).T  # the strict upper triangle mirrored
    objective, constraints = nlp(x, p)
    return {
        "nlp": {"x": x, "p": p, "f": objective, "g": constraints},
        "jac_fg": ca.Function("nlp_jac_fg", [x, p], [f, df, g, dg], ["x", "p"], ["f", "grad_f_x", "g", "jac_g_x"]),
        "hess_lag": ca.Function(
            "nlp_hess_l", [x, p, lam_f, lam_g], [full], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]
        ),
    }


_libc = ctypes.CDLL(None)
_QUIET = threading.Lock()


@contextlib.contextmanager
def interruptible():
    """Ctrl-C inside a casadi call is a ``KeyboardInterrupt``, as in Python code.

    casadi checks for the signal in its loops and reports it as a ``RuntimeError`` naming
    ``KeyboardInterrupt`` (sqpmethod, function calls); inside IPOPT it ends the solve with
    ``NonIpopt_Exception_Thrown`` instead (``Nlp.solve`` raises on that status), which a search would
    otherwise take for a failed start and go on.
    """
    try:
        yield
    except RuntimeError as exc:
        if is_interrupt(exc):
            raise KeyboardInterrupt from None
        raise


def is_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` is casadi's report of a Ctrl-C (a ``RuntimeError`` naming ``KeyboardInterrupt``)."""
    return isinstance(exc, RuntimeError) and "KeyboardInterrupt" in str(exc)


@contextlib.contextmanager
def _quiet_stdout():
    """Standard output to /dev/null for the block: file descriptor 1 (C's stdio) and ``sys.stdout`` (casadi
    prints through Python's where Python has replaced it, as pytest does). Process-wide, like the file
    descriptor: one block at a time (two threads' blocks interleaved would restore each other's /dev/null)."""
    with _QUIET:
        sys.stdout.flush()
        saved = os.dup(1)
        try:
            with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
                os.dup2(null.fileno(), 1)
                try:
                    yield
                finally:
                    _libc.fflush(None)  # what C's stdio buffered goes to /dev/null too
        finally:
            os.dup2(saved, 1)
            os.close(saved)


class _Stalled(ca.Callback):
    """``sqpmethod``'s iteration callback: stop a run whose last steps were all of one length.

    Where the line search fails (every backtrack refused, ``max_iter_ls``)
    the method takes its least step, and from a stalled point the same
    step, to every digit, iteration after iteration (the velocity-based
    family's: 2.09e-3 in the log-parameters twelve times over, until
    ``max_iter``). ``steps`` equal steps in a row (relative 1e-12) stop the
    run as ``User_Requested_Stop``, a failed start like one that reached
    ``max_iter``. One callback per NLP structure (casadi builds one in ~5 ms),
    reset before each run; its state is guarded by the structure's lock. It
    reads raw buffers (``eval_buffer``): converting every argument to a DM,
    the constraints and multipliers too, cost ~100 us an iteration (a 2nd-order
    iteration is ~0.7 ms).
    """

    def __init__(self, n_x: int, n_g: int, n_p: int, steps: int):
        ca.Callback.__init__(self)
        self._sizes = {"f": 1, "x": n_x, "lam_x": n_x, "g": n_g, "lam_g": n_g, "lam_p": n_p}
        self.steps = steps
        self.reset()
        self.construct("dobopt_stalled", {})

    def reset(self) -> None:
        self._last, self._step, self._equal = None, None, 0

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._sizes[ca.nlpsol_out(i)], 1)

    def has_eval_buffer(self):
        return True  # raw buffers: no conversion of the constraints and multipliers, which are not read

    def eval_buffer(self, arg, res):
        x = np.frombuffer(arg[0], dtype=float)[:-1].copy()  # the log-parameters (the epigraph level last)
        step = float(np.max(np.abs(x - self._last))) if self._last is not None and x.size else None
        same = step is not None and self._step is not None and step > 0 and abs(step - self._step) <= 1e-12 * step
        self._equal = self._equal + 1 if same else 0
        self._last, self._step = x, step
        np.frombuffer(res[0], dtype=float)[0] = 1.0 if self._equal >= self.steps - 1 else 0.0
        return 0


_BUILT = (
    "_blocks", "_objective_fn", "_nlp", "_derivatives", "_sqp_derivatives", "_solvers", "_lbx", "_ubx", "_budget_scale",
    "_stalled",
)


@memoise(maxsize=32)
def _built(problem, family, spec, bounds, fixed, objective, plants, settings, capacity) -> dict:
    """``Nlp._build``'s products for one structure, shared by every equal NLP.

    Building the casadi expressions (~0.1 s) and the derivative functions
    (``_derivatives``, 0.06-0.1 s) is most of a cold solve; they depend on the problem,
    the family, the spec but for its dB noise bound (its budgets scale the
    constraints, so they are part of the structure), the box, the fixed
    parameters, the objective, the robust set, the settings and the grid's slot
    counts, not on the grid's frequencies or the bound (parameters and
    constraint bounds). A trade-off sweep, ``design`` and ``report`` reuse them.
    """
    nlp = object.__new__(Nlp)  # the structure alone: no grid values yet
    nlp.__dict__.update(
        problem=problem, family=family, spec=spec, bounds=bounds, fixed=fixed, objective=objective,
        plants=plants, settings=settings, capacity=capacity, exact_margins=False,
        free=tuple(p for p in family.params if p not in fixed),
    )
    nlp._bands = BANDS + tuple(b for b in CROSSOVERS if b in capacity)
    nlp._build()
    return {**{name: getattr(nlp, name) for name in _BUILT}, "_lock": threading.Lock()}
