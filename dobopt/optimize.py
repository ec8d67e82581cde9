"""The design NLP of one observer family, in casadi, solved by IPOPT.

Variables are the logarithms of the free parameters and an epigraph level t:

    minimise   t
    subject to 20*log10|theta/tau_l(w_i)| <= t           (disturbance grid)
               20*log10|noise map(w_j)|   <= bound        (noise grid)
               20*log10|S(w_k)|           <= Ms          (whole band)
               Routh column of the bilinear image of the
               characteristic polynomial > 0              (exact Schur stability)
               log-parameter bounds and orderings.

Frequency responses are sums of coefficients times unit-circle points
``z^-k`` (well scaled, no powers of w), split into real and imaginary parts;
magnitudes are taken in dB. The plant enters as numbers, so any plant works.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .loop import bilinear_char_poly, char_poly, controller_polys, plant_polys
from .model import Problem
from .observers import Family
from .poly import routh_column
from .spec import Spec

__all__ = ["Grid", "Nlp", "RawSolution", "default_grid", "solve_nlp", "starts"]

ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
BACKOFF_DB = 1e-3  # the NLP keeps this far inside each dB bound
STABILITY_FLOOR = 1e-9  # Routh entries of the normalised polynomial must exceed this
_DB = 10.0 / math.log(10.0)  # 10*log10(x) = _DB*log(x)

IPOPT_OPTIONS = {
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "ipopt.tol": 1e-9,
    "ipopt.max_iter": 300,
    "ipopt.mu_strategy": "adaptive",
}


@dataclass(frozen=True)
class Grid:
    """Frequencies [rad/s] of the gridded constraints."""

    disturbance: np.ndarray
    noise: np.ndarray
    sensitivity: np.ndarray

    def refined(self, disturbance=(), noise=(), sensitivity=()) -> Grid:
        """The grid with extra frequencies added (sorted, unique)."""
        return Grid(
            *(
                np.unique(np.concatenate([g, np.asarray(e, float)]))
                for g, e in ((self.disturbance, disturbance), (self.noise, noise), (self.sensitivity, sensitivity))
            )
        )


def default_grid(spec: Spec, nyquist: float, n_disturbance=16, n_noise=32, n_sensitivity=80) -> Grid:
    """Log-spaced grids; band edges included."""
    lo, hi = spec.disturbance_band
    nlo, nhi = spec.noise_band
    nhi = nyquist if nhi is None else nhi
    ms = np.geomspace(lo / 10, nyquist, n_sensitivity)
    return Grid(np.geomspace(lo, hi, n_disturbance), np.geomspace(nlo, nhi, n_noise), ms)


def starts(bounds: Mapping[str, tuple[float, float]], free: tuple[str, ...]) -> list[dict[str, float]]:
    """Deterministic multi-start points in log space.

    The centre of the box and, for each parameter, the points a quarter of the
    log range to either side of it: ``1 + 2n`` starts for ``n`` parameters.
    """
    logs = {p: (math.log(bounds[p][0]), math.log(bounds[p][1])) for p in free}
    centre = {p: 0.5 * (a + b) for p, (a, b) in logs.items()}
    points = [dict(centre)]
    for p, (a, b) in logs.items():
        for side in (-0.25, 0.25):
            pt = dict(centre)
            pt[p] = centre[p] + side * (b - a)
            points.append(pt)
    return [{p: math.exp(v) for p, v in pt.items()} for pt in points]


def _unit_circle(omega: np.ndarray, ts: float, n: int) -> tuple[ca.DM, ca.DM]:
    """Real and imaginary parts of z^-k = exp(-j*k*w*ts), k = 0..n-1, as matrices."""
    e = np.exp(-1j * np.outer(omega, np.arange(n)) * ts)
    return ca.DM(e.real), ca.DM(e.imag)


def _evaluate(coeffs: list, omega: np.ndarray, ts: float):
    re, im = _unit_circle(omega, ts, len(coeffs))
    c = ca.vertcat(*coeffs)
    return ca.mtimes(re, c), ca.mtimes(im, c)


def _plant_response(problem: Problem, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(z^-d*P, Pd)`` at omega, numeric."""
    (n_p, d_p), (n_d, d_d) = plant_polys(problem, True)
    x = np.exp(-1j * omega * problem.implementation.ts)
    pv = np.polynomial.polynomial.polyval
    return pv(x, n_p) / pv(x, d_p) * x**problem.implementation.delay, pv(x, n_d) / pv(x, d_d)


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
    """The casadi NLP of one family on one grid (built once, solved from many starts).

    Parameters
    ----------
    problem, family, spec
        What to design.
    grid : Grid
        Constraint frequencies.
    bounds : mapping
        Search box of the free parameters.
    fixed : mapping
        Parameters held at given values.
    objective : str
        ``"disturbance"`` (the design problem) or ``"noise"`` (the tightest
        noise bound achievable under the margin; no noise constraint then).
    """

    problem: Problem
    family: Family
    spec: Spec
    grid: Grid
    bounds: Mapping[str, tuple[float, float]]
    fixed: Mapping[str, float] = field(default_factory=dict)
    objective: str = "disturbance"

    def __post_init__(self):
        self.free = tuple(p for p in self.family.params if p not in self.fixed)
        x = ca.SX.sym("x", len(self.free))
        t = ca.SX.sym("t")
        params = {**dict(self.fixed), **{p: ca.exp(x[i]) for i, p in enumerate(self.free)}}
        logp = {**{p: math.log(v) for p, v in self.fixed.items()}, **{p: x[i] for i, p in enumerate(self.free)}}
        ts = self.problem.implementation.ts
        n_k, d_k = controller_polys(self.problem, self.family, params, True)

        def maps(omega):
            nr, ni = _evaluate(n_k, omega, ts)
            dr, di = _evaluate(d_k, omega, ts)
            pe, pd = _plant_response(self.problem, omega)
            fr = dr + pe.real * nr - pe.imag * ni
            fi = di + pe.real * ni + pe.imag * nr
            log_den = ca.log(_abs2(fr, fi))
            log_d, log_n = ca.log(_abs2(dr, di)), ca.log(_abs2(nr, ni))
            return {
                "sensitivity": _DB * (log_d - log_den),
                "disturbance": _DB * (log_d - log_den) + 20 * np.log10(np.abs(pd)),
                "position": _DB * (log_n - log_den) + 20 * np.log10(np.abs(pe)),
                "torque": _DB * (log_n - log_den),
            }

        dist = maps(self.grid.disturbance)["disturbance"]
        noise = maps(self.grid.noise)[self.spec.noise_channel]
        sens = maps(self.grid.sensitivity)["sensitivity"]
        ms_db = 20 * math.log10(self.spec.effective_ms()) - BACKOFF_DB

        g, lbg, ubg = [], [], []

        def add(expr, lo, hi):
            g.append(expr)
            n = expr.shape[0]
            lbg.extend([lo] * n)
            ubg.extend([hi] * n)

        if self.objective == "disturbance":
            add(dist - t, -math.inf, 0.0)
            add(noise, -math.inf, self.spec.noise_bound_db - BACKOFF_DB)
        else:
            add(noise - t, -math.inf, 0.0)
        add(sens, -math.inf, ms_db)
        for a, b in self.family.ordering:
            if a in self.free or b in self.free:
                add(ca.SX(logp[a] - logp[b]), -math.inf, 0.0)
        add(self._stability(n_k, d_k, x, params), STABILITY_FLOOR, math.inf)

        obj = ca.mmax(dist if self.objective == "disturbance" else noise)
        self._objective_fn = ca.Function("obj", [x], [obj])
        # Largest violation of the constraints other than the epigraph ones.
        gv = ca.vertcat(*g[1:])
        lo, hi = ca.DM(lbg[g[0].shape[0] :]), ca.DM(ubg[g[0].shape[0] :])
        hi_part = ca.mmax(ca.fmax(gv - ca.fmin(hi, 1e300), -1e300))
        lo_part = ca.mmax(ca.fmax(ca.fmax(lo, -1e300) - gv, -1e300))
        self._scan_fn = ca.Function("scan", [x], [obj, ca.fmax(hi_part, lo_part)])
        nlp = {"x": ca.vertcat(x, t), "f": t, "g": ca.vertcat(*g)}
        self._solver = ca.nlpsol("dobopt", "ipopt", nlp, IPOPT_OPTIONS)
        self._lbg, self._ubg = lbg, ubg
        lb = [math.log(self.bounds[p][0]) for p in self.free]
        ub = [math.log(self.bounds[p][1]) for p in self.free]
        self._lbx, self._ubx = lb + [-math.inf], ub + [math.inf]

    def _stability(self, n_k, d_k, x, params) -> ca.SX:
        """Routh column of the bilinear image, frequency- and gain-normalised."""
        c = char_poly(self.problem, (n_k, d_k), True)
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
        q = [pk * w0**k / scale for k, pk in enumerate(p)]
        return ca.vertcat(*routh_column(q))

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

    def solve(self, start: Mapping[str, float]) -> RawSolution:
        """One IPOPT run from ``start`` (free parameters, their units)."""
        x0 = [math.log(start[p]) for p in self.free]
        t0 = float(self._objective_fn(x0)) + 1.0
        out = self._solver(x0=x0 + [t0], lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg)
        stats = self._solver.stats()
        z = np.asarray(out["x"]).ravel()
        params = self._project({**dict(self.fixed), **{p: float(math.exp(z[i])) for i, p in enumerate(self.free)}})
        status = stats["return_status"]
        return RawSolution(params, float(z[-1]), status, status in ACCEPTED, int(stats.get("iter_count", -1)))

    def scan(self, per_axis: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Objective and constraint violation on a log grid of the box.

        Returns ``(points, objective, violation)``; ``points`` are in log
        space, one row each; NaN (an undefined Routh entry) counts as violated.
        """
        axes = [np.linspace(math.log(self.bounds[p][0]), math.log(self.bounds[p][1]), per_axis) for p in self.free]
        pts = np.array(np.meshgrid(*axes, indexing="ij")).reshape(len(self.free), -1)
        obj, viol = self._scan_fn.map(pts.shape[1])(pts)
        obj, viol = np.asarray(obj).ravel(), np.asarray(viol).ravel()
        viol = np.where(np.isfinite(viol) & np.isfinite(obj), viol, np.inf)
        return pts.T, obj, viol

    def starts(self, per_axis: int = 12, count: int = 4) -> list[dict[str, float]]:
        """Deterministic starts from a coarse scan of the box.

        The best feasible scan points that lie at least two grid cells apart
        (in every direction), up to ``count``; where no scan point is
        feasible, the least violating ones.
        """
        pts, obj, viol = self.scan(per_axis)
        feasible = viol <= 0
        order = np.argsort(np.where(feasible, obj, np.inf)) if feasible.any() else np.argsort(viol)
        cell = np.array(
            [(math.log(self.bounds[p][1]) - math.log(self.bounds[p][0])) / (per_axis - 1) for p in self.free]
        )
        chosen: list[np.ndarray] = []
        for i in order:
            if feasible.any() and not feasible[i]:
                break
            if all(np.max(np.abs(pts[i] - c) / np.maximum(cell, 1e-300)) >= 2 for c in chosen):
                chosen.append(pts[i])
            if len(chosen) == count:
                break
        return [{p: math.exp(c[k]) for k, p in enumerate(self.free)} for c in chosen]


def solve_nlp(nlp: Nlp, points: list[Mapping[str, float]]) -> list[RawSolution]:
    """Solve from each start point, in order."""
    return [nlp.solve(p) for p in points]


def _clock() -> float:
    return time.perf_counter()
