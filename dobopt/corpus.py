"""Seeded random design problems that are not the paper's, for testing a search.

``random_problems(count, seed)`` draws rigid and two-inertia axes with
computation delay, current lag, an inertia mismatch, both discretisation
methods and sampling periods from 50 us to 1 ms, each with a noise bound.
The outer PD loop is placed relative to the Nyquist frequency (a bandwidth
of 0.2-3 % of it, damping 0.7-1.2), resonances anywhere from 5 % to 80 % of
Nyquist, so every problem is a plausible axis. The same seed gives the same
problems.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .model import Implementation, Nominal, Outer, Problem
from .plants import Plant, TwoInertiaPlant
from .spec import Spec

__all__ = ["CorpusProblem", "random_problems", "resonant_problems"]


@dataclass(frozen=True)
class CorpusProblem:
    """One problem of a corpus: ``label`` says what it is."""

    label: str
    problem: Problem
    spec: Spec


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _two_inertia(j: float, load_share: float, w_r: float, damping_ratio: float, lag: float) -> TwoInertiaPlant:
    """A two-inertia plant of total inertia ``j`` whose theta_m/u resonance is ``w_r`` [rad/s]."""
    j_motor, j_load = j * (1 - load_share), j * load_share
    w_ar = w_r / math.sqrt(1 + j_load / j_motor)
    stiffness = w_ar**2 * j_load
    damping = 2 * damping_ratio * math.sqrt(stiffness * j_load)
    return TwoInertiaPlant(j_motor, j_load, stiffness, damping, 0.0, 0.0, 1.0, lag)


def _problem(plant: Plant, jn: float, wc: float, zeta: float, ts: float, method: str, delay: int) -> Problem:
    """The axis with a PD loop of bandwidth ``wc`` [rad/s] and damping ``zeta``."""
    implementation = Implementation(ts=ts, method=method, delay=delay)
    return Problem(plant, Nominal(jn, 1.0), Outer(wc**2, 2 * zeta * wc), implementation)


def _axis(rng: np.random.Generator, ts: tuple, delays: tuple, ratio: tuple) -> tuple[float, str, int, float, float]:
    """Sampling period [s] (log-uniform in ``ts``), method, delay [samples] in ``delays``, Jn, J/Jn in ``ratio``."""
    period = _log_uniform(rng, *ts)
    method = str(rng.choice(["tustin", "backward"]))
    delay = int(rng.integers(delays[0], delays[1] + 1))
    return period, method, delay, _log_uniform(rng, 1e-5, 1e-3), _log_uniform(rng, *ratio)


def _draw(rng: np.random.Generator, index: int) -> CorpusProblem:
    ts, method, delay, jn, ratio = _axis(rng, (50e-6, 1e-3), (0, 2), (0.5, 2.0))
    nyquist = math.pi / ts
    lag = float(rng.choice([0.0, _log_uniform(rng, 0.2, 2.0) * ts]))
    wc = _log_uniform(rng, 0.002, 0.03) * nyquist
    zeta = float(rng.uniform(0.7, 1.2))
    resonant = bool(rng.random() < 0.5)
    if resonant:
        load_share = float(rng.uniform(0.2, 0.7))
        w_r = _log_uniform(rng, 0.05, 0.8) * nyquist  # resonance of theta_m/u
        plant = _two_inertia(jn * ratio, load_share, w_r, _log_uniform(rng, 1e-3, 0.1), lag)
        kind = f"two-inertia w_r={w_r:.0f} rad/s"
    else:
        plant = Plant(jn * ratio, 1.0, 0.0, lag)
        kind = "inertia"
    problem = _problem(plant, jn, wc, zeta, ts, method, delay)
    bound = float(rng.uniform(-30.0, -5.0))
    spec = Spec(noise_bound_db=round(bound, 2), disturbance_band=(1.0, 100.0), noise_band=(0.2 * nyquist, None))
    label = (
        f"#{index} {kind}, Ts={ts * 1e6:.0f} us {method}, delay {delay}, lag {lag * 1e6:.0f} us, "
        f"J/Jn={ratio:.2f}, PD {wc:.0f} rad/s, bound {spec.noise_bound_db:g} dB"
    )
    return CorpusProblem(label, problem, spec)


def _draw_resonant(rng: np.random.Generator, index: int) -> CorpusProblem:
    ts, method, delay, jn, ratio = _axis(rng, (62.5e-6, 250e-6), (1, 2), (0.7, 1.4))
    nyquist = math.pi / ts
    lag = _log_uniform(rng, 0.5, 2.0) * ts
    wc = _log_uniform(rng, 0.0008, 0.01) * nyquist
    zeta = float(rng.uniform(0.7, 1.2))
    noise_from = _log_uniform(rng, 0.08, 0.3) * nyquist
    w_r = _log_uniform(rng, 0.1, 1.0) * noise_from  # within a decade below the noise band
    load_share = float(rng.uniform(0.4, 0.8))
    plant = _two_inertia(jn * ratio, load_share, w_r, _log_uniform(rng, 2e-3, 0.03), lag)
    problem = _problem(plant, jn, wc, zeta, ts, method, delay)
    bound = float(rng.uniform(-25.0, -10.0))
    spec = Spec(
        noise_bound_db=round(bound, 2), disturbance_band=(1.0, 50.0), noise_band=(round(noise_from), None), ms=2.0
    )
    label = (
        f"R{index} two-inertia w_r={w_r:.0f} rad/s, Ts={ts * 1e6:.0f} us {method}, delay {delay}, "
        f"lag {lag * 1e6:.0f} us, J/Jn={ratio:.2f}, PD {wc:.0f} rad/s, noise from {spec.noise_band[0]:g} rad/s, "
        f"bound {spec.noise_bound_db:g} dB"
    )
    return CorpusProblem(label, problem, spec)


def _problems(draw, count: int, seed: int) -> list[CorpusProblem]:
    if isinstance(count, bool) or not isinstance(count, int) or count < 0:
        raise ValueError(f"count = {count!r} is out of range: allowed integers >= 0")
    seeds = np.random.SeedSequence(seed).spawn(count)
    return [draw(np.random.default_rng(s), i) for i, s in enumerate(seeds)]


def resonant_problems(count: int, seed: int = 0) -> list[CorpusProblem]:
    """``count`` random resonant, delayed axes from ``seed`` (labels ``R0``, ``R1``, ...)."""
    return _problems(_draw_resonant, count, seed)


def random_problems(count: int, seed: int = 0) -> list[CorpusProblem]:
    """``count`` random problems from ``seed`` (each drawn from its own child seed)."""
    return _problems(_draw, count, seed)
