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

__all__ = ["CorpusProblem", "random_problems"]


@dataclass(frozen=True)
class CorpusProblem:
    """One problem of a corpus: ``label`` says what it is."""

    label: str
    problem: Problem
    spec: Spec


def _draw(rng: np.random.Generator, index: int) -> CorpusProblem:
    def log_uniform(lo, hi):
        return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))

    ts = log_uniform(50e-6, 1e-3)
    nyquist = math.pi / ts
    method = str(rng.choice(["tustin", "backward"]))
    delay = int(rng.integers(0, 3))
    jn = log_uniform(1e-5, 1e-3)
    ratio = log_uniform(0.5, 2.0)  # J/Jn
    lag = float(rng.choice([0.0, log_uniform(0.2, 2.0) * ts]))
    wc = log_uniform(0.002, 0.03) * nyquist
    zeta = float(rng.uniform(0.7, 1.2))
    resonant = bool(rng.random() < 0.5)
    if resonant:
        j = jn * ratio
        load_share = float(rng.uniform(0.2, 0.7))
        j_motor, j_load = j * (1 - load_share), j * load_share
        w_r = log_uniform(0.05, 0.8) * nyquist  # resonance of theta_m/u
        w_ar = w_r / math.sqrt(1 + j_load / j_motor)
        stiffness = w_ar**2 * j_load
        damping = 2 * log_uniform(1e-3, 0.1) * math.sqrt(stiffness * j_load)
        plant = TwoInertiaPlant(j_motor, j_load, stiffness, damping, 0.0, 0.0, 1.0, lag)
        kind = f"two-inertia w_r={w_r:.0f} rad/s"
    else:
        plant = Plant(jn * ratio, 1.0, 0.0, lag)
        kind = "inertia"
    problem = Problem(
        plant,
        Nominal(jn, 1.0),
        Outer(wc**2, 2 * zeta * wc),
        Implementation(ts=ts, method=method, delay=delay),
    )
    bound = float(rng.uniform(-30.0, -5.0))
    spec = Spec(noise_bound_db=round(bound, 2), disturbance_band=(1.0, 100.0), noise_band=(0.2 * nyquist, None))
    label = (
        f"#{index} {kind}, Ts={ts * 1e6:.0f} us {method}, delay {delay}, lag {lag * 1e6:.0f} us, "
        f"J/Jn={ratio:.2f}, PD {wc:.0f} rad/s, bound {spec.noise_bound_db:g} dB"
    )
    return CorpusProblem(label, problem, spec)


def random_problems(count: int, seed: int = 0) -> list[CorpusProblem]:
    """``count`` random problems from ``seed`` (each drawn from its own child seed)."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 0:
        raise ValueError(f"count = {count!r} is out of range: allowed integers >= 0")
    seeds = np.random.SeedSequence(seed).spawn(count)
    return [_draw(np.random.default_rng(s), i) for i, s in enumerate(seeds)]
