"""Independent check of a design against a specification.

Every reported figure comes from here, not from the optimiser: the worst
cases of the maps computed exactly (below), the closed-loop poles from the
state-space interconnection of plant, delay and controller
(``Loop.closed_loop_poles``, checked against python-control's), and the margins
from the exact frequency response with every crossing found as a root of a
polynomial on the axis (``Loop.margins``).

How a peak is computed (``peak``). A map is a ratio ``G = N/D`` of
polynomials in ``x = z^-1`` (``x = s`` in continuous time), so on the unit
circle ``|G|^2 = A(c)/B(c)`` with ``A = |N|^2``, ``B = |D|^2`` polynomials in
``c = cos(wT)`` (Chebyshev series; polynomials in ``w`` on the imaginary
axis). The maximum over a band is at a band edge or at a stationary point,
a real root of ``A'*B - A*B'`` in the band. The candidates are

- the band edges;
- the near-real roots of ``A'*B - A*B'`` (eigenvalues of the colleague or
  companion matrix);
- a stencil across every pole of G within 1e-2 (relative) of the axis, a
  lightly damped resonance whose peak is narrower than any grid (the roots
  of D, the plant's poles from its realisation and, in ``evaluate``, the
  closed loop's from python-control: near ``z = 1`` the roots of a
  polynomial in x are inaccurate);
- the dense grid's (``dense_grid``) local maxima, the 32 largest within
  20 dB of its largest value (a peak hidden deeper between grid points is
  narrower than the grid's spacing, so it has a pole within 1e-2 of the
  axis and a stencil);

and each is polished on the exact response (``Loop.response``) by a
vectorised zoom that keeps its best point, so a candidate never gets worse.
The reported peak is the largest value over the grid and the polished
candidates: a lower bound by construction, and the true maximum whenever the
roots are within a peak's width of the stationary points (the tests check it
against a brute-force search to 1e-6 dB on lightly damped plants).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Collection
from dataclasses import asdict, dataclass, fields

import numpy as np

from .checks import check_int, check_type
from .loop import ControllerLoop, Loop
from .memo import memoise
from .model import below_band
from .spec import Spec

__all__ = [
    "Evaluation",
    "evaluate",
    "with_margins",
    "judge",
    "evaluation_dict",
    "dense_grid",
    "peak",
    "peaks",
    "DENSE_POINTS",
    "TOLERANCE_DB",
    "KINDS",
    "SCREENS",
]

KINDS = ("stability", "pole_radius", "noise", "ms", "gain_margin", "phase_margin", "chatter", "jitter")

DENSE_POINTS = 4000
TOLERANCE_DB = 1e-6  # float slack on a dB bound; the optimiser keeps 1e-3 dB inside


@dataclass(frozen=True)
class Evaluation:
    """Certified figures of one design under one spec (dense grid, python-control).

    ``*_at`` are the frequencies [rad/s] where each worst case occurs.
    """

    disturbance_db: float
    disturbance_at: float
    noise_db: float
    noise_at: float
    ms_db: float
    ms_at: float
    gain_margin_db: float
    gain_margin_low_db: float
    phase_margin_deg: float
    stable: bool
    pole_radius: float
    violated: tuple[tuple[str, str], ...]  # (kind, message): kind in KINDS
    phase_crossovers_rad_s: tuple = ()  # L on (-1, 0): where the upper gain margin is read
    gain_crossovers_rad_s: tuple = ()  # |L| = 1: where the phase margin is read
    chatter_nm: float = math.nan  # white-model encoder chatter, exact H2 [N m RMS] (dobopt.noise)
    jitter_rad: float = math.nan  # white-model encoder jitter (fluctuation), exact H2 [rad RMS]
    jitter_offset_rad: float = math.nan  # the encoder's mean angle offset q/2*T(1) [rad]

    @property
    def violations(self) -> tuple[str, ...]:
        """Messages of the violated constraints."""
        return tuple(m for _, m in self.violated)

    @property
    def meets_spec(self) -> bool:
        """Stable and within every constraint of the spec."""
        return not self.violated

    def meets_all_but(self, *kinds: str) -> bool:
        """Within every constraint except those of the given kinds."""
        return all(k in kinds for k, _ in self.violated)

    def to_dict(self) -> dict:
        d = asdict(self)
        del d["violated"]
        d["violations"] = list(self.violations)
        d["meets_spec"] = self.meets_spec
        return d


def evaluation_dict(ev: Evaluation | None) -> dict:
    """``ev.to_dict()``, or the same keys with no values when there is no evaluation."""
    if ev is not None:
        return ev.to_dict()
    keys = [f.name for f in fields(Evaluation) if f.name != "violated"]
    return {**dict.fromkeys(keys), "violations": [], "meets_spec": False}


def dense_grid(
    spec: Spec, nyquist: float, discrete: bool = True, points: int = DENSE_POINTS
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frequencies [rad/s] certification checks: ``(disturbance, noise, whole band)``.

    Log-spaced, band edges included; the whole band runs from a hundredth of
    the disturbance band's lower edge (not below ``dobopt.model.LOWEST_WTS``)
    to Nyquist (100x Nyquist in continuous time) and contains the other two. ``spec`` must be resolved.
    """
    top = nyquist if discrete else 100 * nyquist
    n_lo, n_hi = spec.noise_band
    d_lo, d_hi = spec.disturbance_band
    start = below_band(d_lo, nyquist) if discrete else d_lo / 100
    return _dense_grid(d_lo, d_hi, n_lo, n_hi if discrete else top, start, top, points)


@memoise(maxsize=16)
def _dense_grid(d_lo, d_hi, n_lo, n_hi, start, top, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``dense_grid``'s arrays, computed once per bands and size (read-only)."""
    w_dist = np.geomspace(d_lo, d_hi, points // 2)
    w_noise = np.geomspace(n_lo, n_hi, points // 2)
    w_all = np.unique(np.concatenate([np.geomspace(start, top, points), w_dist, w_noise]))
    return _read_only(w_dist, w_noise, w_all)


def _read_only(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.setflags(write=False)
    return arrays


_STENCIL = np.linspace(-1.0, 1.0, 65)  # the zoom: 65 points across +-h, then +-h/32 around the best
_SHRINK = 32.0
_RESOLUTION = 1e-13  # relative half-width at which the zoom stops
_GRID_SEEDS = 32  # grid maxima polished (the largest; narrow peaks have their own seeds)
_GRID_DEPTH_DB = 20.0  # ... within this of the grid's largest value


def _db(values: np.ndarray) -> np.ndarray:
    """A map's values in dB; NaN (0*inf at a pole) counts as -inf."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        v = 20 * np.log10(np.abs(values))
    return np.where(np.isnan(v), -np.inf, v)


def _values(loop, omega: np.ndarray, names, where=None) -> tuple[np.ndarray, ...]:
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return loop.map_values(omega, names, where)


def _zoom(loop, names: list, centre: np.ndarray, half: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Polish maxima: around each centre, the best of 65 points over +-half, then shrink by 32.

    Seed ``i`` is a maximum of map ``names[i]`` within ``[lo[i], hi[i]]``.
    The centre is one of the points, so no value gets worse. Every seed of
    every map is polished in one evaluation of the maps per round, each seed
    on its own map only; a seed whose stencil no longer moves its centre
    (``c +- h == c`` in floating point: every point is the centre) is left
    out of the later rounds, which could not change it. Returns
    ``(omega, dB)`` per seed.
    """
    c = np.clip(centre, lo, hi)
    h = np.minimum(np.maximum(half, 0.0), 0.5 * c)
    ratio = float(np.max(h / c)) if c.size else 0.0
    rounds = min(int(math.ceil(math.log(ratio / _RESOLUTION, _SHRINK))), 16) if ratio > _RESOLUTION else 0
    wanted = list(dict.fromkeys(names))
    which = np.array([wanted.index(n) for n in names], int)
    order = np.argsort(which, kind="stable")  # the seeds grouped by map: each map's rows are contiguous
    which, c, h, lo, hi = which[order], c[order], h[order], lo[order], hi[order]

    def values(w, seeds):
        """dB of each seed's own map on its row of ``w``."""
        maps, first = np.unique(which[seeds], return_index=True)
        edges = [*(w.shape[1] * first), w.size]
        where = [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]
        return _db(np.concatenate(_values(loop, w.ravel(), [wanted[m] for m in maps], where))).reshape(w.shape)

    def moving(seeds):
        return seeds[(c[seeds] + h[seeds] != c[seeds]) | (c[seeds] - h[seeds] != c[seeds])]

    active = moving(np.arange(c.size))
    still = np.setdiff1d(np.arange(c.size), active) if rounds else np.arange(c.size)
    value = np.empty(c.size)
    if still.size:  # the seeds no round moves: their centres' values (the others' are in the first round)
        value[still] = values(c[still, None], still)[:, 0]
    for _ in range(rounds):
        if not active.size:
            break
        w = np.clip(c[active, None] + h[active, None] * _STENCIL, lo[active, None], hi[active, None])
        v = values(w, active)
        j = np.argmax(v, axis=1)
        rows = np.arange(active.size)
        c[active], value[active] = w[rows, j], v[rows, j]
        h = h / _SHRINK
        active = moving(active)
    back = np.empty_like(order)
    back[order] = np.arange(order.size)
    c, value = c[back], value[back]
    return c, value


def _seeds(loop, name: str, lo: float, hi: float, grid: np.ndarray, values: np.ndarray, poles: np.ndarray, memo: dict):
    """``(centre, half-width)`` of the candidates for the maximum of one map (module docstring).

    ``memo`` keeps what maps of one loop share (the characteristic
    polynomial's square on the axis and its roots) across calls.
    """
    num, den = loop.map_polys(name)
    scale = math.sqrt(max(lo, 1e-6 * hi) * hi)
    axis = loop.axis_polynomials(scale)

    def shared(kind, p, make):
        key = (kind, p.tobytes(), scale if kind == "square" and not loop.discrete else None)
        if key not in memo:
            memo[key] = make(p)
        return memo[key]

    a, b = axis.square(num), shared("square", den, axis.square)
    roots = axis.roots(axis.stationary(a, b), lo, hi)
    w_p, sigma = (np.concatenate(x) for x in zip(shared("poles", den, axis.poles), axis.place(poles), strict=True))
    keep = (w_p >= lo) & (w_p <= hi) & (sigma <= 1e-2 * w_p)
    interior = np.flatnonzero((values[1:-1] >= values[:-2]) & (values[1:-1] >= values[2:])) + 1
    interior = interior[values[interior] >= values.max() - _GRID_DEPTH_DB]
    interior = interior[np.argsort(values[interior])[::-1][:_GRID_SEEDS]]
    step = np.diff(grid)
    centre = np.concatenate([[grid[0], hi], roots, w_p[keep], grid[interior]])
    half = np.concatenate(
        [
            [0.0, 0.0],
            1e-6 * roots,
            np.maximum(4.0 * sigma[keep], 1e-12 * w_p[keep]),
            np.maximum(step[interior - 1], step[interior]),
        ]
    )
    return centre, half


def peaks(loop: Loop | ControllerLoop, requests, poles=None) -> list[tuple[float, float]]:
    """``peak`` for several maps at once, all polished in one zoom.

    Parameters
    ----------
    loop : Loop or ControllerLoop
    requests : sequence of (str, (float, float), array or None)
        ``(name, band, grid)`` as the arguments of ``peak``.
    poles : array, optional
        The closed loop's poles if known (z, or s in continuous time;
        ``evaluate`` passes python-control's); the plant's come from its
        realisation. Near ``z = 1`` they are far more accurate than the roots
        of the maps' polynomials, so a lightly damped resonance at low
        frequency still gets its stencil.

    Returns
    -------
    list of (float, float)
        ``(frequency [rad/s], dB)`` per request, in order.
    """
    return _peaks(loop, requests, poles)[0]


def _peaks(loop, requests, poles=None, extra=()) -> tuple[list, tuple]:
    """``peaks``, and the values of the maps ``extra`` (``(name, omega)`` each) from the same evaluation."""
    known = np.concatenate([loop.plant_poles, np.zeros(0) if poles is None else np.ravel(poles)])
    grids, bands = [], []
    for _, band, grid in requests:
        lo, hi = float(band[0]), float(band[1])
        if not (0.0 <= lo < hi and math.isfinite(hi)):
            raise ValueError(f"band: need 0 <= lo < hi < inf, got {tuple(band)!r}")
        if loop.discrete:
            hi = min(hi, loop.problem.implementation.nyquist)
        floor = lo if lo > 0 else hi * 1e-12  # where an open band is evaluated
        grids.append(np.geomspace(floor, hi, DENSE_POINTS // 2) if grid is None else np.asarray(grid, float))
        bands.append((lo, hi, floor))
    extra_grids = tuple(np.asarray(w, float) for _, w in extra)
    grids, union, where = _layout(tuple(b[1:] for b in bands), tuple(grids), extra_grids)
    asked = [name for name, _, _ in requests] + [name for name, _ in extra]
    maps = _values(loop, union, asked, where)
    names, centres, halves, los, his, best, memo = [], [], [], [], [], [], {}
    for (name, _, _), grid, (lo, hi, floor), on_grid in zip(requests, grids, bands, maps[: len(requests)], strict=True):
        values = _db(on_grid)
        i = int(np.argmax(values))
        best.append((float(grid[i]), float(values[i])))
        centre, half = _seeds(loop, name, lo, hi, grid, values, known, memo)
        names += [name] * centre.size
        centres.append(centre)
        halves.append(half)
        los.append(np.full(centre.size, floor))
        his.append(np.full(centre.size, hi))
    w, v = _zoom(loop, names, *(np.concatenate(x) for x in (centres, halves, los, his)))
    out, start = [], 0
    for r, centre in enumerate(centres):
        k = start + int(np.argmax(v[start : start + centre.size]))
        out.append((float(w[k]), float(v[k])) if v[k] > best[r][1] else best[r])
        start += centre.size
    return out, maps[len(requests) :]


@memoise(maxsize=16)
def _layout(edges: tuple, grids: tuple, extra: tuple) -> tuple:
    """``peaks``' grids (band edges ``(hi, floor)`` added, what lies outside dropped), their union with ``extra``
    and each one's indices in the union, computed once per grids (read-only).

    The grids overlap (evaluate's whole band holds the others): the maps'
    shared factors are evaluated once on the union.
    """
    grids = [
        np.unique(np.concatenate([[floor, hi], g[(g >= floor) & (g <= hi)]]))
        for (hi, floor), g in zip(edges, grids, strict=True)
    ]
    at = [*grids, *extra]
    union = np.unique(np.concatenate(at))
    return _read_only(*grids), _read_only(union)[0], _read_only(*(np.searchsorted(union, w) for w in at))


def peak(loop: Loop | ControllerLoop, name: str, band: tuple[float, float], grid: np.ndarray | None = None):
    """``(frequency [rad/s], dB)`` of the largest value of a map over a band, exactly.

    See the module docstring for the method: band edges, the stationary
    points of ``|G|^2`` as roots of a polynomial on the axis, stencils across
    lightly damped poles and the grid's local maxima, each polished on the
    exact response; the largest of these and of the grid.

    Parameters
    ----------
    loop : Loop or ControllerLoop
        Discrete (the unit circle) or continuous (the imaginary axis).
    name : str
        A map of ``loop.response`` (``dobopt.loop.MAP_NAMES``).
    band : (float, float)
        ``(lo, hi)`` [rad/s], ``0 <= lo < hi``; a lower edge of 0 is open.
        In discrete time ``hi`` is at most Nyquist.
    grid : array, optional
        Frequencies in the band to seed the search and bound it from below
        (default: 2000 log-spaced points, edges included).
    """
    return peaks(loop, [(name, band, grid)])[0]


SCREENS = ("stability", "pole_radius", "noise", "ms")  # the kinds judged before the margins are computed


def evaluate(
    loop: Loop | ControllerLoop,
    spec: Spec,
    points: int = DENSE_POINTS,
    screen: Collection[str] = (),
    margins: bool = True,
) -> Evaluation:
    """Certify ``loop`` against ``spec`` (bands resolved against Nyquist).

    ``margins`` False (only where ``spec`` limits no margin, which would be
    judged): the margins and their crossovers are left out (NaN, none) for
    ``with_margins`` to add, the same then bit for bit (a search certifies
    many candidates and reports one).

    ``screen`` (kinds of ``SCREENS``): stop as soon as the poles or the peaks
    break a limit of one of these kinds, before the margins and the encoder
    figures (then NaN, no crossovers; ``violated`` holds the violations of
    ``SCREENS`` found so far: an unstable loop's poles', its peaks NaN). What a failed
    evaluation is read for (where a design's worst values lie, for a
    refinement) is the full evaluation's, bit for bit; the evaluation of a
    design that passes the screen is the full one.
    """
    check_type("loop", loop, (Loop, ControllerLoop), "a dobopt.Loop or ControllerLoop")
    check_type("spec", spec, Spec, "a dobopt.Spec")
    points = check_int("points", points, 100, 10**6)
    unknown = sorted(set(screen) - set(SCREENS))
    if unknown:
        raise ValueError(f"screen: {', '.join(unknown)} cannot be judged before the margins (one of {SCREENS})")
    impl = loop.problem.implementation
    spec = spec.resolve(impl)
    if not margins and (spec.gain_margin_db is not None or spec.phase_margin_deg is not None):
        raise ValueError("margins=False: the spec limits a margin, which must be judged")
    w_dist, w_noise, w_all = dense_grid(spec, impl.nyquist, loop.discrete, points)

    noise_map = "noise" if spec.noise_channel == "position" else "torque_noise"

    poles = loop.closed_loop_poles()  # of the state-space interconnection (well conditioned near z = 1)
    radius = float(np.max(np.abs(poles))) if loop.discrete else float(np.max(poles.real))
    stable = radius < 1.0 if loop.discrete else radius < 0.0

    def screened(*figures: float) -> Evaluation | None:  # the figures so far, if they already fail the screen
        nan = math.nan
        ev = Evaluation(*figures, *(nan,) * (6 - len(figures)), nan, nan, nan, stable, radius, ())
        ev = judge(ev, spec, loop.discrete)
        ev = dataclasses.replace(ev, violated=tuple(v for v in ev.violated if v[0] in SCREENS))
        return ev if any(kind in screen for kind, _ in ev.violated) else None

    if screen and not stable and (ev := screened()) is not None:
        return ev
    ((dist_at, dist_db), (noise_at, noise_db), (ms_at, ms_db)), (gain,) = _peaks(
        loop,
        [
            ("disturbance", (w_dist[0], w_dist[-1]), w_dist),
            (noise_map, (w_noise[0], w_noise[-1]), w_noise),
            ("sensitivity", (0.0, w_all[-1]), w_all),  # |S| over (0, top]
        ],
        poles,
        [("loop", w_all)],  # L on the margins' grid, from the same evaluation
    )
    figures = (dist_db, dist_at, noise_db, noise_at, ms_db, ms_at)
    if screen and (ev := screened(*figures)) is not None:
        return ev
    ev = Evaluation(*figures, math.nan, math.nan, math.nan, stable, radius, ())
    if loop.discrete:
        ev = dataclasses.replace(ev, **_noise_figures(loop, spec, stable))
    return with_margins(loop, ev, spec, points, gain) if margins else judge(ev, spec, loop.discrete)


def with_margins(
    loop: Loop | ControllerLoop, ev: Evaluation, spec: Spec, points: int = DENSE_POINTS, gain=None
) -> Evaluation:
    """``ev``, an evaluation of ``loop`` under ``spec`` (``evaluate(..., margins=False)``), with its margins.

    ``gain`` is L on the whole band's dense grid if known (``evaluate``
    has it from the peaks' evaluation; the same values bit for bit).
    """
    impl = loop.problem.implementation
    spec = spec.resolve(impl)
    m = loop.margins(dense_grid(spec, impl.nyquist, loop.discrete, points)[2], gain)
    ev = dataclasses.replace(
        ev,
        gain_margin_db=m.gain_margin_db,
        gain_margin_low_db=m.gain_margin_low_db,
        phase_margin_deg=m.phase_margin_deg,
        phase_crossovers_rad_s=m.phase_crossovers_rad_s,
        gain_crossovers_rad_s=m.gain_crossovers_rad_s,
    )
    return judge(ev, spec, loop.discrete)


def _noise_figures(loop, spec: Spec, stable: bool) -> dict:
    """The encoder's chatter, jitter and offset (white model, exact H2: ``dobopt.noise.noise_figures``).

    Where the spec sets a budget the closed form is checked by another
    algorithm on the same polynomials (``dobopt.noise.map_h2``: the Gramian
    of a realisation), which guards against lost digits, and the larger
    figure kept; the polynomials themselves are checked against
    python-control's interconnection in the tests.
    """
    from .noise import budget_h2, noise_figures

    q = loop.problem.implementation.quantum
    if not stable:
        return {"chatter_nm": math.inf, "jitter_rad": math.inf, "jitter_offset_rad": math.nan}
    nf = noise_figures(loop, check=bool(budget_h2(spec, q)))
    return {"chatter_nm": nf.chatter_nm, "jitter_rad": nf.jitter_rad, "jitter_offset_rad": nf.jitter_offset_rad}


def judge(ev: Evaluation, spec: Spec, discrete: bool = True) -> Evaluation:
    """``ev`` with its violations judged against ``spec`` (figures unchanged).

    The figures do not depend on the noise bound or the limits, only on the
    bands and the noise channel: a design certified under one noise bound is
    judged under another without evaluating it again.
    """
    v = []
    radius = ev.pole_radius
    if not ev.stable:
        v.append(("stability", f"unstable: pole {'radius' if discrete else 'real part'} {radius:.6g}"))
    if spec.pole_radius is not None and discrete and radius > spec.pole_radius:
        v.append(("pole_radius", f"pole radius {radius:.6g} > {spec.pole_radius:g}"))
    if spec.noise_bound_db is not None and ev.noise_db > spec.noise_bound_db + TOLERANCE_DB:
        v.append(("noise", f"noise {ev.noise_db:.3f} dB > {spec.noise_bound_db:g} dB at {ev.noise_at:.4g} rad/s"))
    v += _budget_violations(ev, spec)
    if ev.ms_db > spec.ms_db + TOLERANCE_DB:
        v.append(("ms", f"Ms {ev.ms_db:.3f} dB > {spec.ms_db:.3f} dB at {ev.ms_at:.4g} rad/s"))
    gm, pm = ev.gain_margin_db, ev.phase_margin_deg
    if spec.gain_margin_db is not None and gm < spec.gain_margin_db - TOLERANCE_DB:
        v.append(("gain_margin", f"gain margin {gm:.3f} dB < {spec.gain_margin_db:g} dB"))
    if spec.phase_margin_deg is not None and abs(pm) < spec.phase_margin_deg - 1e-6:
        v.append(("phase_margin", f"phase margin {pm:.3f} deg < {spec.phase_margin_deg:g} deg"))
    return dataclasses.replace(ev, violated=tuple(v))


def _budget_violations(ev: Evaluation, spec: Spec) -> list[tuple[str, str]]:
    """The encoder-noise budgets: chatter [N m RMS] and jitter [rad RMS] against the spec's (relative slack 1e-9)."""
    v = []
    if spec.chatter_bound is not None and not ev.chatter_nm <= spec.chatter_bound * (1 + 1e-9):
        v.append(("chatter", f"chatter {1e3 * ev.chatter_nm:.4g} mNm > {1e3 * spec.chatter_bound:.4g} mNm RMS"))
    if spec.jitter_bound is not None and not ev.jitter_rad <= spec.jitter_bound * (1 + 1e-9):
        v.append(("jitter", f"jitter {1e6 * ev.jitter_rad:.4g} urad > {1e6 * spec.jitter_bound:.4g} urad RMS"))
    return v
