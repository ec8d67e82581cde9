"""Independent check of a design against a specification.

Every reported figure comes from here, not from the optimiser: the maps on a
dense grid (at least 4000 points up to Nyquist, band edges included), the
closed-loop poles from python-control's state-space interconnection of the
blocks, and the margins from the exact frequency response with crossings
refined by root finding.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, fields

import numpy as np
from scipy.optimize import minimize_scalar

from .loop import ControllerLoop, Loop
from .spec import Spec

__all__ = ["Evaluation", "evaluate", "judge", "evaluation_dict", "dense_grid", "DENSE_POINTS", "TOLERANCE_DB", "KINDS"]

KINDS = ("stability", "pole_radius", "noise", "ms", "gain_margin", "phase_margin")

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
    the disturbance band's lower edge to Nyquist (100x Nyquist in continuous
    time) and contains the other two. ``spec`` must be resolved.
    """
    top = nyquist if discrete else 100 * nyquist
    d_lo, d_hi = spec.disturbance_band
    n_lo, n_hi = spec.noise_band
    w_dist = np.geomspace(d_lo, d_hi, points // 2)
    w_noise = np.geomspace(n_lo, n_hi if discrete else top, points // 2)
    w_all = np.unique(np.concatenate([np.geomspace(d_lo / 100, top, points), w_dist, w_noise]))
    return w_dist, w_noise, w_all


def _peak(loop, name: str, omega: np.ndarray) -> tuple[float, float]:
    """``(frequency, dB)`` of the largest value of a map over ``omega``'s range.

    The grid's largest point is refined by a bounded scalar search on the
    exact response between its neighbours (in log frequency), so a sharp peak
    between grid points is not underestimated.
    """
    values = loop.response(omega).db(name)
    i = int(np.argmax(values))
    lo, hi = omega[max(i - 1, 0)], omega[min(i + 1, len(omega) - 1)]
    best_w, best = float(omega[i]), float(values[i])
    if hi > lo:
        res = minimize_scalar(
            lambda lw: -float(loop.response(np.array([math.exp(lw)])).db(name)[0]),
            bounds=(math.log(lo), math.log(hi)),
            method="bounded",
            options={"xatol": 1e-10},
        )
        if -res.fun > best:
            best_w, best = math.exp(res.x), -float(res.fun)
    return best_w, best


def evaluate(loop: Loop | ControllerLoop, spec: Spec, points: int = DENSE_POINTS) -> Evaluation:
    """Certify ``loop`` against ``spec`` (bands resolved against Nyquist)."""
    impl = loop.problem.implementation
    spec = spec.resolve(impl)
    w_dist, w_noise, w_all = dense_grid(spec, impl.nyquist, loop.discrete, points)

    noise_map = "noise" if spec.noise_channel == "position" else "torque_noise"
    dist_at, dist_db = _peak(loop, "disturbance", w_dist)
    noise_at, noise_db = _peak(loop, noise_map, w_noise)
    ms_at, ms_db = _peak(loop, "sensitivity", w_all)

    # Poles of the minimal state-space interconnection: the product P*K as one
    # transfer function has high-order factors near z = 1 whose roots are
    # ill-conditioned.
    poles = np.asarray(loop.closed_loop().poles())
    radius = float(np.max(np.abs(poles))) if loop.discrete else float(np.max(poles.real))
    stable = radius < 1.0 if loop.discrete else radius < 0.0
    m = loop.margins(w_all)
    gm, gm_low, pm = m.gain_margin_db, m.gain_margin_low_db, m.phase_margin_deg

    ev = Evaluation(dist_db, dist_at, noise_db, noise_at, ms_db, ms_at, gm, gm_low, pm, stable, radius, ())
    return judge(ev, spec, loop.discrete)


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
    if ev.noise_db > spec.noise_bound_db + TOLERANCE_DB:
        v.append(("noise", f"noise {ev.noise_db:.3f} dB > {spec.noise_bound_db:g} dB at {ev.noise_at:.4g} rad/s"))
    if ev.ms_db > spec.ms_db + TOLERANCE_DB:
        v.append(("ms", f"Ms {ev.ms_db:.3f} dB > {spec.ms_db:.3f} dB at {ev.ms_at:.4g} rad/s"))
    gm, pm = ev.gain_margin_db, ev.phase_margin_deg
    if spec.gain_margin_db is not None and gm < spec.gain_margin_db - TOLERANCE_DB:
        v.append(("gain_margin", f"gain margin {gm:.3f} dB < {spec.gain_margin_db:g} dB"))
    if spec.phase_margin_deg is not None and abs(pm) < spec.phase_margin_deg - 1e-6:
        v.append(("phase_margin", f"phase margin {pm:.3f} deg < {spec.phase_margin_deg:g} deg"))
    return dataclasses.replace(ev, violated=tuple(v))
