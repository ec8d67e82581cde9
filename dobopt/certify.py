"""Independent check of a design against a specification.

Every reported figure comes from here, not from the optimiser: the maps on a
dense grid (at least 4000 points up to Nyquist, band edges included), the
closed-loop poles from python-control's state-space interconnection of the
blocks, and the margins from the exact frequency response with crossings
refined by root finding.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .loop import ControllerLoop, Loop
from .spec import Spec

__all__ = ["Evaluation", "evaluate", "DENSE_POINTS", "TOLERANCE_DB", "KINDS"]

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


def _dense(lo: float, hi: float, n: int) -> np.ndarray:
    return np.geomspace(lo, hi, n)


def evaluate(loop: Loop | ControllerLoop, spec: Spec, points: int = DENSE_POINTS) -> Evaluation:
    """Certify ``loop`` against ``spec`` (bands resolved against Nyquist)."""
    impl = loop.problem.implementation
    spec = spec.resolve(impl)
    top = impl.nyquist if loop.discrete else 100 * impl.nyquist
    d_lo, d_hi = spec.disturbance_band
    n_lo, n_hi = spec.noise_band
    w_dist = _dense(d_lo, d_hi, points // 2)
    w_noise = _dense(n_lo, n_hi if loop.discrete else top, points // 2)
    w_all = np.unique(np.concatenate([_dense(d_lo / 100, top, points), w_dist, w_noise]))

    dist = loop.response(w_dist).db("disturbance")
    noise_map = "noise" if spec.noise_channel == "position" else "torque_noise"
    noise = loop.response(w_noise).db(noise_map)
    sens = loop.response(w_all).db("sensitivity")
    i_d, i_n, i_s = int(np.argmax(dist)), int(np.argmax(noise)), int(np.argmax(sens))

    # Poles of the minimal state-space interconnection: the product P*K as one
    # transfer function has high-order factors near z = 1 whose roots are
    # ill-conditioned.
    poles = np.asarray(loop.closed_loop().poles())
    radius = float(np.max(np.abs(poles))) if loop.discrete else float(np.max(poles.real))
    stable = radius < 1.0 if loop.discrete else radius < 0.0
    m = loop.margins(w_all)
    gm, gm_low, pm = m.gain_margin_db, m.gain_margin_low_db, m.phase_margin_deg

    v = []
    if not stable:
        v.append(("stability", f"unstable: pole {'radius' if loop.discrete else 'real part'} {radius:.6g}"))
    if spec.pole_radius is not None and loop.discrete and radius > spec.pole_radius:
        v.append(("pole_radius", f"pole radius {radius:.6g} > {spec.pole_radius:g}"))
    if noise[i_n] > spec.noise_bound_db + TOLERANCE_DB:
        v.append(("noise", f"noise {noise[i_n]:.3f} dB > {spec.noise_bound_db:g} dB at {w_noise[i_n]:.4g} rad/s"))
    if sens[i_s] > spec.ms_db + TOLERANCE_DB:
        v.append(("ms", f"Ms {sens[i_s]:.3f} dB > {spec.ms_db:.3f} dB at {w_all[i_s]:.4g} rad/s"))
    if spec.gain_margin_db is not None and gm < spec.gain_margin_db - TOLERANCE_DB:
        v.append(("gain_margin", f"gain margin {gm:.3f} dB < {spec.gain_margin_db:g} dB"))
    if spec.phase_margin_deg is not None and abs(pm) < spec.phase_margin_deg - 1e-6:
        v.append(("phase_margin", f"phase margin {pm:.3f} deg < {spec.phase_margin_deg:g} deg"))
    return Evaluation(
        float(dist[i_d]),
        float(w_dist[i_d]),
        float(noise[i_n]),
        float(w_noise[i_n]),
        float(sens[i_s]),
        float(w_all[i_s]),
        gm,
        gm_low,
        pm,
        stable,
        radius,
        tuple(v),
    )
