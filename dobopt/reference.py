"""An independent reference search: a fine grid, local polish, certification.

``brute_force(problem, family, spec)`` is slow and simple, and shares nothing
with the design search (``dobopt.scan``, ``dobopt.solve``, the casadi NLP) but
the loop model itself:

1. a fine log grid over the box (64 a side for two parameters, 20 for three);
   every point's maps on ``dobopt.certify.dense_grid`` (no pole frequencies,
   no coarse grid), the grid maxima taken as figures;
2. the grid points within the noise bound and the Ms limit, best first, are
   checked for stability (``Loop.is_stable``) and certified
   (``dobopt.certify.evaluate``) until ``polish`` of them pass;
3. each is polished by zooming: a local grid of +-1.5 cells around the best
   stable point, shrinking each round, and the polished point is certified
   again.

The best certified point is the reference a search's optimum must match. It
says nothing about margins in the screen (step 1 ignores them; step 2 checks
them). Nothing here prints or writes files.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .certify import Evaluation, dense_grid, evaluate
from .loop import Loop, controller_polys, plant_polys
from .model import Problem
from .observers import Family, get_family
from .solve import search_box
from .spec import Spec

__all__ = ["Reference", "brute_force"]

POINTS = {1: 256, 2: 64, 3: 20}  # grid points per axis, by the number of parameters
ZOOM_POINTS = {1: 31, 2: 15, 3: 7}  # per axis of each local grid
ZOOM_ROUNDS = 6
ZOOM_BACKOFF_DB = 1e-4  # local grids keep this inside the bounds: a peak may lie a hair above its grid


@dataclass(frozen=True)
class Reference:
    """The brute-force optimum: ``params`` and its certified ``evaluation`` (None if nothing passed)."""

    params: dict[str, float]
    evaluation: Evaluation | None
    grid_points: int
    screened: int  # grid points within the noise bound and Ms on the dense grid
    certified: int  # grid points certified before polishing
    time_s: float

    @property
    def disturbance_db(self) -> float:
        return self.evaluation.disturbance_db if self.evaluation is not None else math.inf


def _grid_figures(
    problem: Problem, family: Family, spec: Spec, params: Mapping[str, np.ndarray], points: int, extra=((), (), ())
):
    """Dense-grid maxima (dB) of the three maps for arrays of parameters, and where they lie [rad/s].

    ``extra`` adds frequencies to each band's grid (disturbance, noise, whole band), clipped to the band.
    """
    impl = problem.implementation
    bands = dense_grid(spec, impl.nyquist, True, points)
    w_dist, w_noise, w_all = (
        np.union1d(w, np.clip(np.asarray(e, float), w[0], w[-1])) for w, e in zip(bands, extra, strict=True)
    )
    n_k, d_k = controller_polys(problem, family, params, True)
    n = len(next(iter(params.values())))
    cn = np.array([np.broadcast_to(np.asarray(c, float), (n,)) for c in n_k])  # (order+1, n)
    cd = np.array([np.broadcast_to(np.asarray(c, float), (n,)) for c in d_k])
    (n_p, d_p), (n_d, d_d) = plant_polys(problem, True)
    pv = np.polynomial.polynomial.polyval
    out = []
    for w, which in ((w_dist, "disturbance"), (w_noise, spec.noise_channel), (w_all, "sensitivity")):
        x = np.exp(-1j * w * impl.ts)
        k_num, k_den = pv(x, cn, tensor=True), pv(x, cd, tensor=True)  # (n, len(w))
        p = pv(x, n_p) / pv(x, d_p) * x**impl.delay
        s = 1.0 / (1.0 + p * k_num / k_den)
        if which == "disturbance":
            g = pv(x, n_d) / pv(x, d_d) * s
        elif which == "position":
            g = (1.0 - s)
        elif which == "torque":
            g = k_num / k_den * s
        else:
            g = s
        with np.errstate(divide="ignore", invalid="ignore"):
            db = 20 * np.log10(np.abs(g))
        db = np.where(np.isfinite(db), db, np.inf)
        out.append((db.max(axis=1), w[np.argmax(db, axis=1)]))
    return out


def brute_force(
    problem: Problem,
    family: str | Family,
    spec: Spec,
    points: int | None = None,
    polish: int = 3,
    frequencies: int = 1500,
) -> Reference:
    """The best certified design of a fine grid over the box, polished (see the module docstring).

    Parameters
    ----------
    problem, family, spec
        What to design (no robust set; margins only in the certification).
    points : int, optional
        Grid points per axis; default 256, 64 or 20 for 1, 2 or 3 parameters.
    polish : int
        How many certified grid points (two cells apart at least) to polish.
    frequencies : int
        Points of the dense frequency grid (``dobopt.certify.dense_grid``).
    """
    clock = time.perf_counter()
    fam = get_family(family) if isinstance(family, str) else family
    spec = spec.resolve(problem.implementation)
    box = search_box(fam, problem, spec)
    free = tuple(box)
    lo, hi = (np.log([box[p][k] for p in free]) for k in (0, 1))

    def screen(axes, backoff=0.0, extra=((), (), ())):
        """Grid points (log), their dense-grid objective, which meet the bounds (with a backoff, dB), peaks."""
        pts = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
        params = {p: np.exp(pts[:, k]) for k, p in enumerate(free)}
        (dist, w_d), (noise, w_n), (ms, w_s) = _grid_figures(problem, fam, spec, params, frequencies, extra)
        ok = (noise <= spec.noise_bound_db - backoff) & (ms <= spec.ms_db - backoff)
        for a, b in fam.ordering:
            ok &= params[a] <= params[b]
        return pts, dist, ok, (w_d, w_n, w_s)

    def loop_at(x):
        return Loop(problem, fam, {p: float(math.exp(v)) for p, v in zip(free, x, strict=True)})

    def certified(x):
        ev = evaluate(loop_at(x), spec)
        return ev if ev.meets_spec else None

    n_axis = points or POINTS[len(free)]
    cell = (hi - lo) / (n_axis - 1)
    pts, dist, ok, _ = screen([np.linspace(a, b, n_axis) for a, b in zip(lo, hi, strict=True)])
    order = np.flatnonzero(ok)[np.argsort(dist[ok], kind="stable")]
    starts: list[tuple[np.ndarray, Evaluation]] = []
    tried = 0
    for i in order:
        if len(starts) == polish or tried == 60:
            break
        if any(np.max(np.abs(pts[i] - x) / cell) < 2 for x, _ in starts) or not loop_at(pts[i]).is_stable():
            continue
        tried += 1
        ev = certified(pts[i])
        if ev is not None:
            starts.append((pts[i], ev))
    n_certified = len(starts)

    # Polish: zoom into each start, a local grid of +-1.5 cells, shrinking, stable points only; each round's
    # frequency grid also holds a fine grid around the previous round's peaks (they move little).
    found = [(ev.disturbance_db, x, ev) for x, ev in starts]
    m = ZOOM_POINTS[len(free)]
    for x, ev in starts:
        centre, span, path = x, 1.5 * cell, []
        peaks = ((ev.disturbance_at,), (ev.noise_at,), (ev.ms_at,))
        for _ in range(ZOOM_ROUNDS):
            edges = zip(centre - span, centre + span, lo, hi, strict=True)
            axes = [np.linspace(max(a, a0), min(b, b0), m) for a, b, a0, b0 in edges]
            extra = tuple(np.concatenate([np.geomspace(w / 1.02, w * 1.02, 64) for w in ws]) for ws in peaks)
            zp, zd, zok, at = screen(axes, ZOOM_BACKOFF_DB, extra)
            for j in np.flatnonzero(zok)[np.argsort(zd[zok], kind="stable")][:5]:
                if loop_at(zp[j]).is_stable():
                    centre = zp[j]
                    peaks = tuple((float(w[j]),) for w in at)
                    path.append(centre)
                    break
            span = span * 3 / (m - 1)
        for point in path[::-1][:3]:  # the last round's point, or the one before if a peak was missed
            ev = certified(point)
            if ev is not None:
                found.append((ev.disturbance_db, point, ev))
                break
    elapsed = time.perf_counter() - clock
    if not found:
        return Reference({}, None, len(dist), len(order), n_certified, elapsed)
    _, best, ev = min(found, key=lambda c: c[0])
    params = {p: float(math.exp(v)) for p, v in zip(free, best, strict=True)}
    return Reference(params, ev, len(dist), len(order), n_certified, elapsed)
