"""The scan of a family's search box: the global part of the certified search.

The box is covered by a log grid (``SolverSettings.scan_points`` a side). At
every point the closed-loop maps are evaluated exactly, from the same
polynomials as ``dobopt.loop`` (``controller_polys`` works on arrays of
parameters as on floats) and by the same Horner pass (``dobopt.loop.horner``),
vectorised over points, in blocks of points whose temporaries stay in the
cache:

* on a log grid of each band, and
* at the frequencies of the point's own closed-loop poles, ``|arg z|/ts``:
  a lightly damped pole puts a sharp peak there, which a fixed frequency grid
  steps over (a resonant plant moves these poles with every parameter).

Stability and the pole radius come from the eigenvalues of each point's
companion matrix, the classical margins from the loop gain's crossings on the
band grid (interpolated). The figures do not depend on the noise bound, so one
scan serves every bound of a sweep and both nested first-order families; the
spec only decides which points are feasible (``Scan.violation``).

The scan is a screen, not a certificate: a point it calls feasible is
certified by ``dobopt.certify.evaluate`` before it is reported. Its value is
global coverage: feasible points are grouped into basins (grid-local minima of
the objective over the feasible points) and every basin gets a local solve
(``dobopt.solve``). See ``docs/search.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .loop import char_poly, controller_polys, horner, plant_polys
from .memo import memoise
from .model import Problem, below_band
from .observers import Family
from .spec import Spec

__all__ = ["Scan", "scan_box"]

_BLOCK = 1 << 21  # points x frequencies per vectorised block (memory bound)
_ROWS = 256  # points per block of the band arithmetic (its temporaries stay in the cache: 2x faster than 4096)


@dataclass(frozen=True, eq=False)
class Scan:
    """Figures of every point of a log grid over a search box (worst over the plants).

    Attributes
    ----------
    free : tuple of str
        The scanned parameters, one grid axis each.
    shape : tuple of int
        Points per axis.
    log_points : ndarray, shape (n, len(free))
        Natural logarithms of the parameters, C order over ``shape``.
    disturbance_db, noise_db, ms_db : ndarray
        Worst ``|theta/tau_l|`` over the disturbance band, the noise map over the
        noise band and ``|S|`` over the whole band [dB]; NaN where undefined.
    disturbance_at, noise_at, ms_at : ndarray
        Where each worst case lies [rad/s].
    pole_radius : ndarray
        Largest closed-loop pole magnitude.
    gain_margin_db, phase_margin_deg : ndarray
        Upper gain margin and the phase margin of least magnitude (``inf``: no crossing).
    ordered : ndarray of bool
        The point meets the family's orderings (``g_dis <= g_v``).
    chatter_nm, jitter_rad : ndarray
        White-model encoder chatter [N m RMS] and jitter [rad RMS] from the
        exact H2 norms (``dobopt.noise``); ``inf`` where unstable.
    """

    free: tuple[str, ...]
    shape: tuple[int, ...]
    log_points: np.ndarray
    disturbance_db: np.ndarray
    disturbance_at: np.ndarray
    noise_db: np.ndarray
    noise_at: np.ndarray
    ms_db: np.ndarray
    ms_at: np.ndarray
    pole_radius: np.ndarray
    gain_margin_db: np.ndarray
    phase_margin_deg: np.ndarray
    ordered: np.ndarray
    chatter_nm: np.ndarray | None = None
    jitter_rad: np.ndarray | None = None

    @property
    def size(self) -> int:
        return len(self.log_points)

    def params(self, i: int, fixed: Mapping[str, float] | None = None) -> dict[str, float]:
        """The parameters of point ``i`` (with the fixed ones)."""
        return {**dict(fixed or {}), **{p: float(math.exp(self.log_points[i, k])) for k, p in enumerate(self.free)}}

    def ordered_for(self, family: Family, fixed: Mapping[str, float] | None = None) -> Scan:
        """The same scan with ``family``'s orderings (a family of the same blocks and parameters)."""
        values = {**{p: np.full(self.size, v) for p, v in dict(fixed or {}).items()}}
        values.update({p: np.exp(self.log_points[:, k]) for k, p in enumerate(self.free)})
        return dataclasses.replace(self, ordered=_ordered(family, values, self.size))

    def objective(self, objective: str) -> np.ndarray:
        """``disturbance_db`` or ``noise_db``."""
        return self.disturbance_db if objective == "disturbance" else self.noise_db

    def violation(self, spec: Spec, objective: str = "disturbance") -> np.ndarray:
        """How far each point is from meeting ``spec`` [dB-like]; <= 0 where it meets it.

        The noise bound counts only for the ``disturbance`` objective. An
        unstable point (or one outside the pole radius) is violated by at least
        100 plus its excess radius; a point with undefined figures by ``inf``.
        """
        parts = [self.ms_db - spec.ms_db]
        if objective == "disturbance" and spec.noise_bound_db is not None:
            parts.append(self.noise_db - spec.noise_bound_db)
        if spec.gain_margin_db is not None:
            parts.append(spec.gain_margin_db - self.gain_margin_db)
        if spec.phase_margin_deg is not None:
            parts.append((spec.phase_margin_deg - np.abs(self.phase_margin_deg)) / 10)
        parts += self._budget_violation(spec)
        with np.errstate(invalid="ignore"):
            v = np.max(np.vstack(parts), axis=0)
            limit = 1.0 if spec.pole_radius is None else spec.pole_radius
            v = np.where(self.pole_radius < limit, v, np.maximum(v, 0) + 100 + self.pole_radius - limit)
            v = np.where(self.ordered, v, np.maximum(v, 0) + 1000)
        bad = ~np.isfinite(v) | ~np.isfinite(self.objective(objective))
        return np.where(bad, np.inf, v)

    def _budget_violation(self, spec: Spec) -> list[np.ndarray]:
        """The encoder-noise budgets' excess [dB]: ``20*log10(figure/bound)``."""
        out = []
        for figure, bound in ((self.chatter_nm, spec.chatter_bound), (self.jitter_rad, spec.jitter_bound)):
            if bound is not None:
                with np.errstate(divide="ignore", invalid="ignore"):
                    out.append(20 * np.log10(figure / bound))
        return out

    def basins(self, spec: Spec, objective: str = "disturbance", count: int = 6, slack_db: float = 0.0) -> list[int]:
        """The best point of each basin of the feasible points, best first, at most ``count``.

        A basin's best point is a feasible point no feasible grid neighbour
        (diagonals included) improves on. With ``slack_db`` > 0 a point
        counts as feasible if it violates the spec by at most that [dB]: a
        basin whose feasible part is thinner than a grid cell has no feasible
        scan point, yet a local solve from its near-feasible points finds it.
        """
        feasible = (self.violation(spec, objective) <= slack_db).reshape(self.shape)
        f = np.where(feasible, self.objective(objective).reshape(self.shape), np.inf)
        padded = np.pad(f, 1, constant_values=np.inf)
        minimum = feasible.copy()
        for shift in np.ndindex(*(3,) * len(self.shape)):
            if all(s == 1 for s in shift):
                continue
            nbr = padded[tuple(slice(s, s + n) for s, n in zip(shift, self.shape, strict=True))]
            minimum &= f <= nbr
        idx = np.flatnonzero(minimum.ravel())
        return [int(i) for i in idx[np.argsort(f.ravel()[idx], kind="stable")][:count]]

    def slices(self, spec: Spec, objective: str = "disturbance", count: int = 4) -> list[int]:
        """The best feasible point in each of ``count`` log slices of the first axis (``g_v``).

        Basins seen as grid-local minima can merge along a constraint boundary;
        a start in every slice of the velocity cut-off keeps the search spread
        over the box.
        """
        feasible = self.violation(spec, objective) <= 0
        f = np.where(feasible, self.objective(objective), np.inf)
        first = self.log_points[:, 0]
        edges = np.linspace(first.min(), first.max(), count + 1)
        out = []
        for k, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
            inside = (first >= a) & ((first < b) if k < count - 1 else (first <= b)) & feasible
            if inside.any():
                out.append(int(np.flatnonzero(inside)[np.argmin(f[inside])]))
        return out

    def least_violating(self, spec: Spec, objective: str = "disturbance", count: int = 4) -> list[int]:
        """Points closest to feasibility (starts where the scan found no feasible point)."""
        v = self.violation(spec, objective)
        order = np.argsort(v, kind="stable")
        return [int(i) for i in order[:count] if np.isfinite(v[i])]


def _coefficients(polys: Sequence, n: int) -> np.ndarray:
    """Rows of coefficients, one per point, from a list of per-coefficient arrays or scalars."""
    return np.stack([np.broadcast_to(np.asarray(c, dtype=float), (n,)) for c in polys], axis=1)


def _band_grids(spec: Spec, nyquist: float, points: int) -> dict[str, np.ndarray]:
    lo, hi = spec.disturbance_band
    nlo, nhi = spec.noise_band
    return {
        "disturbance": np.geomspace(lo, hi, max(points // 4, 8)),
        "noise": np.geomspace(nlo, nhi, max(points // 2, 8)),
        "sensitivity": np.geomspace(below_band(lo, nyquist), nyquist, points),
    }


def _margins(ell: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upper gain margin [dB] and least-magnitude phase margin [deg] per row of ``ell`` (ascending omega)."""
    a, b = ell[:, :-1], ell[:, 1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = a.imag / (a.imag - b.imag)
        cross = (np.sign(a.imag) * np.sign(b.imag) < 0) & np.isfinite(t)
        re = a.real + t * (b.real - a.real)
        upper = cross & (re < 0) & (re > -1)
        gm = np.where(upper, -20 * np.log10(np.abs(re)), np.inf).min(axis=1)
        ma, mb = np.abs(a) - 1, np.abs(b) - 1
        s = ma / (ma - mb)
        gain_cross = (np.sign(ma) * np.sign(mb) < 0) & np.isfinite(s)
        at = a + s * (b - a)
        pm = np.degrees(np.angle(at)) + 180.0
        pm = np.where(pm > 180.0, pm - 360.0, pm)
        pm = np.where(gain_cross, pm, np.inf)
    i = np.argmin(np.abs(pm), axis=1)
    return gm, pm[np.arange(len(pm)), i]


def _maps(band: str, channel: str, nk, dk, pe, pdist):
    """``(|map|^2, pe*nk)`` of one band from the controller's and the plant's values at ``x``.

    ``pe*nk`` is the loop gain's numerator over ``dk``: the margins reuse it.
    """
    pn = pe * nk
    den = dk + pn
    if band == "disturbance":
        top = pdist * dk
    elif band == "noise":
        top = pn if channel == "position" else nk
    else:
        top = dk
    return _abs2(top) / _abs2(den), pn


def _largest_db(g2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the first index of the largest ``10*log10(g2)`` and that value [dB]; undefined or zero: ``inf``.

    The logarithm is taken only at each row's largest value, and where other
    values lie within 1e-9 of it (more than 1e-9 below is more than 4e-9 dB
    below, and the logarithm is monotonic) at those too, the first largest
    dB among them: the same index and value as over the whole row.
    """
    with np.errstate(all="ignore"):
        g2 = np.where(np.isfinite(g2) & (g2 > 0), g2, np.inf)  # where the dB would not be finite
        i = np.argmax(g2, axis=1)
        top = g2[np.arange(len(g2)), i]
        db = 10 * np.log10(top)
        near = g2 >= (top * (1 - 1e-9))[:, None]
        tied = np.flatnonzero(np.count_nonzero(near, axis=1) > 1)
        if tied.size:
            near = near[tied]
            d = np.full(near.shape, -np.inf)
            d[near] = 10 * np.log10(g2[tied][near])
            j = np.argmax(d, axis=1)
            i[tied], db[tied] = j, d[np.arange(tied.size), j]
    return i, db


def _abs2(z):
    return z.real * z.real + z.imag * z.imag


def _figures(problem: Problem, family: Family, spec: Spec, params: Mapping[str, np.ndarray], n: int, points: int):
    """Figures of ``n`` parameter points on one plant (see ``Scan``); margins only if ``spec`` limits them."""
    impl = problem.implementation
    ts, delay = impl.ts, impl.delay
    n_k, d_k = controller_polys(problem, family, params, True)
    cn, cd = _coefficients(n_k, n), _coefficients(d_k, n)
    char = _coefficients(char_poly(problem, (n_k, d_k), True), n)
    (n_p, d_p), (n_d, d_d) = plant_polys(problem, True)
    pv = np.polynomial.polynomial.polyval

    # Poles: roots z of sum c[k] z^(m-k), c[0] = 1 (companion matrices, batched).
    m = char.shape[1] - 1
    comp = np.zeros((n, m, m))
    comp[:, 0, :] = -char[:, 1:] / char[:, :1]
    comp[:, np.arange(1, m), np.arange(m - 1)] = 1.0
    poles = np.full((n, m), np.nan, dtype=complex)
    with np.errstate(all="ignore"):
        finite = np.all(np.isfinite(comp), axis=(1, 2))
    if finite.any():
        poles[finite] = np.linalg.eigvals(comp[finite])
    radius = np.max(np.abs(poles), axis=1)
    pole_w = np.abs(np.angle(poles)) / ts  # (n, m): per-point peak frequencies

    grids = _band_grids(spec, impl.nyquist, points)
    margins = spec.gain_margin_db is not None or spec.phase_margin_deg is not None
    gm, pm = np.full(n, np.inf), np.full(n, np.inf)
    out = {}
    rows = np.arange(n)
    for band, w in grids.items():
        lo, hi = w[0], w[-1]
        x = np.exp(-1j * w * ts)  # the band grid, shared by all points
        db, i = np.empty(n), np.empty(n, int)
        with np.errstate(all="ignore"):
            pe = pv(x, n_p) / pv(x, d_p) * x**delay
            pdist = pv(x, n_d) / pv(x, d_d)
            # each point's pole frequencies inside the band
            wp = np.where((pole_w >= lo) & (pole_w <= hi), pole_w, lo)
            xp = np.exp(-1j * wp * ts)
            nkp, dkp = horner(cn, xp), horner(cd, xp)
            pep = pv(xp, n_p) / pv(xp, d_p) * xp**delay
            g2p = _maps(band, spec.noise_channel, nkp, dkp, pep, pv(xp, n_d) / pv(xp, d_d))[0]
            for start in range(0, n, _ROWS):  # row by row, in blocks whose temporaries stay in the cache
                sl = slice(start, start + _ROWS)
                nk, dk = horner(cn[sl], x), horner(cd[sl], x)
                g2, pn = _maps(band, spec.noise_channel, nk, dk, pe, pdist)
                if band == "sensitivity" and margins:
                    gm[sl], pm[sl] = _margins(pn / dk)
                i[sl], db[sl] = _largest_db(np.concatenate([g2, g2p[sl]], axis=1))
        on_grid = i < len(w)
        at = np.where(on_grid, w[np.where(on_grid, i, 0)], wp[rows, np.where(on_grid, 0, i - len(w))])
        out[band] = (db, at)
    return out, radius, gm, pm, _budgets(problem, (n_k, d_k), radius, n)


def _budgets(problem: Problem, k_polys, radius: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """White-model chatter [N m] and jitter [rad] of ``n`` points, exact H2 (``dobopt.noise``); inf if unstable."""
    from .noise import h2_squared, noise_polys

    sigma = problem.implementation.quantum / math.sqrt(12.0)
    polys = noise_polys(problem, k_polys)
    out = []
    for name in ("torque_noise", "noise"):
        with np.errstate(all="ignore"):
            h2 = np.broadcast_to(np.asarray(h2_squared(*polys[name]), float), (n,))
            value = sigma * np.sqrt(np.where(h2 >= 0, h2, np.inf))
        out.append(np.where((radius < 1.0) & np.isfinite(value), value, np.inf))
    return out[0], out[1]


def _ordered(family: Family, params: Mapping[str, np.ndarray], n: int) -> np.ndarray:
    ordered = np.ones(n, dtype=bool)
    for a, b in family.ordering:
        ordered &= params[a] <= params[b] * (1 + 1e-12)
    return ordered


def scan_box(
    problem: Problem,
    family: Family,
    spec: Spec,
    bounds: Mapping[str, tuple[float, float]],
    points: int,
    fixed: Mapping[str, float] | None = None,
    plants: Sequence = (),
    frequencies: int = 256,
) -> Scan:
    """Scan the box ``bounds`` of ``family`` on a log grid of ``points`` a side.

    Parameters
    ----------
    problem, family, spec
        What to design; ``spec`` must be resolved (its noise bound is not used).
    bounds : mapping
        ``{name: (lo, hi)}`` of the free parameters (their units).
    points : int
        Grid points per axis.
    fixed : mapping, optional
        Parameters held at given values.
    plants : sequence, optional
        A robust set: every figure is the worst over the problem's plant and these.
    frequencies : int
        Points of the whole-band frequency grid (the disturbance and noise
        bands get a quarter and a half of it), besides each point's pole frequencies.
    """
    spec = dataclasses.replace(spec, noise_bound_db=0.0)  # not used: equal for every bound of a sweep
    return _scan(problem, family, spec, dict(bounds), points, dict(fixed or {}), tuple(plants), frequencies)


@memoise(maxsize=32)
def _scan(problem, family, spec, bounds, points, fixed, plants, frequencies) -> Scan:
    """``scan_box``, computed once per process for equal inputs (the arrays are read-only)."""
    fixed = dict(fixed or {})
    free = tuple(p for p in family.params if p not in fixed)
    axes = [np.linspace(math.log(bounds[p][0]), math.log(bounds[p][1]), points) for p in free]
    shape = (points,) * len(free)
    log_points = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
    n = len(log_points)
    values = {p: np.exp(log_points[:, k]) for k, p in enumerate(free)}
    all_params = {**{p: np.full(n, v) for p, v in fixed.items()}, **values}
    ordered = _ordered(family, all_params, n)

    per_block = max(1, _BLOCK // (2 * frequencies))
    problems = (problem, *(dataclasses.replace(problem, plant=p) for p in plants))
    worst: dict[str, np.ndarray] = {}
    for prob in problems:
        cols: list[list[np.ndarray]] = [[] for _ in range(11)]
        for start in range(0, n, per_block):
            sl = slice(start, min(start + per_block, n))
            chunk = {p: v[sl] for p, v in all_params.items()}
            bands, radius, gm, pm, budgets = _figures(prob, family, spec, chunk, sl.stop - sl.start, frequencies)
            parts = (*bands["disturbance"], *bands["noise"], *bands["sensitivity"], radius, gm, pm, *budgets)
            for col, part in zip(cols, parts, strict=True):
                col.append(part)
        got = dict(
            zip(
                ("disturbance_db", "disturbance_at", "noise_db", "noise_at", "ms_db", "ms_at", "pole_radius",
                 "gain_margin_db", "phase_margin_deg", "chatter_nm", "jitter_rad"),
                (np.concatenate(c) for c in cols),
                strict=True,
            )
        )
        if not worst:
            worst = got
            continue
        for key in ("disturbance", "noise", "ms"):
            take = got[f"{key}_db"] > worst[f"{key}_db"]
            for suffix in ("_db", "_at"):
                worst[key + suffix] = np.where(take, got[key + suffix], worst[key + suffix])
        worst["pole_radius"] = np.fmax(worst["pole_radius"], got["pole_radius"])
        for key in ("chatter_nm", "jitter_rad"):
            worst[key] = np.fmax(worst[key], got[key])
        worst["gain_margin_db"] = np.fmin(worst["gain_margin_db"], got["gain_margin_db"])
        take = np.abs(got["phase_margin_deg"]) < np.abs(worst["phase_margin_deg"])
        worst["phase_margin_deg"] = np.where(take, got["phase_margin_deg"], worst["phase_margin_deg"])
    for a in (log_points, ordered, *worst.values()):
        a.setflags(write=False)
    return Scan(free, shape, log_points, ordered=ordered, **worst)
