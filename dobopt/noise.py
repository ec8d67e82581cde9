"""Encoder quantisation noise in physical units: chatter and jitter.

The encoder is a floor quantiser of step ``q = 2*pi/counts_per_rev`` [rad]:
``theta_m = floor(theta/q)*q``, so its error ``eps = theta_m - theta`` lies in
``(-q, 0]``. The loop is linear (without torque saturation), so the
difference between a quantised run and the same run with ideal sensing is
exactly the closed-loop maps applied to ``eps``:

    u(quantised) - u(ideal)         = (u/eps) * eps = -K*S * eps
    theta(quantised) - theta(ideal) = (theta/eps) * eps = -T * eps.

**The white model.** Taken as white noise of mean ``-q/2`` and variance
``q^2/12``, ``eps`` gives

    chatter = q/sqrt(12) * ||K*S||_2              [N m RMS]
    jitter  = q/sqrt(12) * ||T||_2                [rad RMS, the fluctuation]
    offset  = (-q/2) * (-T(1)) = q/2 * T(1)      [rad, the mean]

with the discrete-time H2 norms computed exactly: ``h2_squared`` is the
closed form of Astrom and Jury (the integral of ``|B/A|^2`` around the unit
circle by the Schur-Cohn recursion on the polynomials' coefficients, rational
in them, so it runs on floats, on arrays of scan points and on casadi
expressions of the NLP alike); ``map_h2`` is ``dobopt.youla.h2_norm`` (the
Gramian of a realisation), the second algorithm certification takes the
larger of. These are the project's two H2 computations, on purpose: one
symbolic, one numeric. ``dobopt.youla.youla_h2`` is not a third: it writes
the Gram matrix of the Youla parameter's FIR taps from the same Gramian
(auto- and cross-correlations of the fixed impulse responses), because
there the norm is a cone in the taps, not a figure of one map. The
mean ``-q/2`` passes through ``T(1) = 1`` (the observer's integral action):
the offset is the same for every design and is reported, not bounded. The
chatter sees no mean (``K*S`` vanishes at ``z = 1``).

**When it holds.** ``eps`` is a sawtooth of the true angle: over a motion of
velocity ``v`` it is periodic at the count rate ``2*pi*|v|/q`` [rad/s], its
power ``q^2/12`` spread over the harmonics ``m`` as ``q^2/(2*pi^2*m^2)``.
``predict`` computes, besides the white model, this **count-rate model**: the
harmonics of the reference's count rate over the measurement window, each
through the exact map (aliased on the unit circle), those beyond
``HARMONICS`` taken as white. Then

- ``white``: the two agree within ``AGREE`` (the harmonics cover the maps'
  pass band as white noise does): the white model is the prediction;
- ``count-rate``: the count-rate model exceeds the white one (harmonics
  where the map is large): it is the prediction;
- ``hunting``: the count-rate model falls below ``HUNTING`` of the white one
  (slow motion or a coarse encoder: the harmonics sit below the noise band).
  The motion no longer drives the error: the loop hunts between counts (a
  limit cycle) and the error follows its own dynamics; measured, the
  chatter is then well above the count-rate model and above the white one
  too. Not predicted;
- ``standstill`` and ``too few counts`` (fewer than ``MIN_COUNTS`` in the
  window): the same, without motion at all. Not predicted.

The jitter prediction is the count-rate model's wherever something is
predicted: ``T`` passes the low harmonics the white model spreads thin.
Accuracy against the simulator (``tests/test_noise.py``,
``benchmarks/noise_model.py``): chatter within 8 % on the paper's problem
(its optimum and baselines, 2000 to 2^17 counts) and 6 % on 23 random axes;
the offset within 5 %; the jitter fluctuation is coarser, -18 % to +41 %.

**Why the jitter is coarser, and stays so.** Not the measurement: shifting
the motion by fractions of a count moves the simulated jitter by 2-4 %, and
a window six times longer (36 s) moves predicted/simulated by under 1 %.
Not the model's spectrum either: the sawtooth of the *ideal* run's angle,
filtered by the exact ``T``, gives what the count-rate model gives (within
3 %). The loop does it: the error is a
sawtooth of the *true* angle, which carries the jitter ``-T*eps`` itself,
and that jitter is 0.1-0.25 of a count at every resolution (both scale with
q), so it shifts the sawtooth's phase by 0.6-1.6 rad: power leaves the band
where ``|T| > 1`` (the count rate crossing ``T``'s peak) and goes below 30
rad/s and to the fast segments. On the paper's four designs (2000 to 2^20
counts) predicted/simulated is 0.92-1.25, highest for the first-order
designs, whose ``T`` peaks most (``|T|^2`` up to 3.4 at 300-1000 rad/s).
Where, measured (``benchmarks/noise_model.py --diagnose``: the simulated
jitter power split by the count rate of the moment, over ``w_T``, the
frequency of ``|T|``'s peak): the open-loop sawtooth overstates it, up to
4.6 times, while the count rate is below ``w_T`` (it drives ``T``'s
resonance, whose response detunes it) and understates it, up to 7 times, at
2-4 ``w_T``. At 0.5-2 ``w_T`` the quantiser's error has a mean that follows
the direction of motion, +-0.08 to 0.3 count (the ideal angle's sawtooth has
none): a slow square wave that ``T`` passes with gain 1. The two errors
partly cancel, by an amount that depends on the design. And at 1.5-3.5
``w_T`` (the first-order optimum, 2000 counts) 89 % of the jitter power lies
at 0.5-1.5 ``w_T``, where the error has 18 % of its power and the ideal
angle's sawtooth 0.5 %: the error feeds ``T``'s resonance at a count rate
well above it. At constant speed the cause shows (``benchmarks/noise_model.py
--diagnose``, the paper's first-order 500/1200 design, 3 s at each count rate
``w_c = m*w_T``): at ``m = 2`` the loop **oscillates at half the count rate**,
87 % of the jitter power at ``w_c/2``, 7 times the white model and 12 times
the count-rate model. This is period doubling: a jitter ``a*cos`` at
``w_c/2`` shifts the sawtooth's phase, and the error's component at
``w_c/2`` it makes, through ``theta/eps``, can sustain it only where
``|T(w_c/2)| > 1`` (a balance over two count periods, ``a = T(w_c/2)*N(a,
phase)``, gives 0.130 q^2 against 0.112 simulated); where ``|T(w_c/2)| < 1``
(``m >= 3``) there is none. That is necessary, not sufficient: at ``m`` =
0.5-1.5, where ``|T(w_c/2)| > 1`` and the balance exists too, the loop does not
settle on it (under 3 % of the power at ``w_c/2``), and elsewhere the jitter is
locked to neither the count rate nor half of it (at ``m`` = 6-12 a broad band
under ``T``'s peak, 0.5-4 times the count-rate model). So the error near and below ``2*w_T``
is a nonlinear oscillation of the loop, not a filtered sawtooth: no linear map
of a given error predicts it. A describing
function of the quantiser at the count rate (per instant of the window, the
loop's fundamental ``a = 2*T(w_c)*E_1(a)`` solved by Newton on the
sawtooth of ``phi + Re(a*exp(2j*pi*phi))``, its harmonics and its mean,
the bias, from the same) narrows predicted/simulated to 0.91-1.13 on the
paper's designs and 0.81-1.27 and 0.83-1.22 on the random axes of seeds 3
and 5 (the count-rate model: 0.92-1.25, 0.82-1.41, 0.90-1.31), but not by
being right: it has no balance near ``w_T`` (up to 21 % of the window, where
it falls back on the open-loop lines) and per band it is as far off as the
open-loop model (at 1-4 ``w_T`` the first-order optimum at 2000 counts has
0.032 q^2 of jitter power, the lines and the bias carry 0.010): not the
10 %/15 %, at 2-4 s of CPU per design, so it is not the prediction. Two
self-consistent models were tried before and fail: the periodic error at
constant speed by harmonic balance (``eps = saw(theta_ideal - T*eps)``,
1024 points per count period) does not converge at any speed of the paper's
scenario (a damped fixed-point iteration stalls at residuals of 0.1-0.7
count after 2000 steps: no stable periodic error, the error is not locked
to the count rate), and the jitter taken as Gaussian phase
noise on each harmonic, independent of it and iterated to a fixed point,
moves the prediction by under 3 %: what matters is the jitter's
correlation with the error it comes from. No indicator tried (peak of
``|T|``, share of the power where ``|T| > 1``, jitter in counts) separates
the cases off by more than 15 %. The last model tried is quasi-static
(``benchmarks/noise_model.py --diagnose``): where the count rate is below
``4*w_T`` the exact error loop at that constant speed (``d = -T*eps``, ``eps
= floor(theta_i + d) - theta_i - d``, its mean following the direction of
motion), interpolated over 24 speeds, above it the count-rate lines. It
fixes the slow passages: the paper's four designs at 2000 counts come within
7 % (0.935-1.005; the count-rate model 0.975-1.19), but not the fast motion,
where the lines sweep the circle and every model above is the white one:
there the error loop itself makes the jitter 0.80-0.84 of the white model
even at constant speed (0.5-4.2 counts per sample, 2^17 counts), while over
the paper's scenario at 2^17 counts (its sweep and reversals) the simulated
jitter is 0.87-1.14 of the white model by design. Over all resolutions it
gives 0.92-1.16 on the paper's designs and 0.85-1.32 on the random axes (the
count-rate model: 0.92-1.25 and 0.82-1.41), at 3-15 s of CPU per design in
numpy. The jitter prediction is therefore stated with its measured band
(``dobopt simulate`` prints it), and a jitter *budget* bounds the white model (exact H2, like the chatter's).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "h2_squared",
    "noise_rms",
    "map_h2",
    "noise_polys",
    "budget_ratios",
    "NoiseFigures",
    "noise_figures",
    "budget_h2",
    "NoisePrediction",
    "predict",
    "window_velocity",
    "noise_columns",
    "budget_overruns",
    "HARMONICS",
    "AGREE",
    "MIN_COUNTS",
    "OVERRUN",
    "VALIDITY",
]

HARMONICS = 64  # harmonics of the count rate evaluated exactly; beyond, white
AGREE = 0.05  # white and count-rate models within this (relative): the white model holds
HUNTING = 0.8  # count-rate chatter below this fraction of the white: the loop hunts, nothing predicted
MIN_COUNTS = 20.0  # counts crossed in the window below which nothing is predicted
OVERRUN = 0.10  # a validation run this far above a budget is said (budget_overruns): beyond the chatter model's 8 %
_TIME_POINTS = 512  # velocity samples over the window in the count-rate model
VALIDITY = ("white", "count-rate", "hunting", "standstill", "too few counts")


def h2_squared(num, den):
    """``(1/2pi) * integral |N/D|^2`` over the unit circle, exactly (Astrom-Jury recursion).

    ``num`` and ``den`` are ascending in ``x = z^-1`` (so descending in z
    after multiplying by ``z^n``); ``den[0]`` must be positive for a stable
    ``den`` normalised as the loop's characteristic polynomials are
    (``c[0] = 1``). Only ``+ - * /`` are used, so the coefficients may be
    floats, numpy arrays (one entry per point: vectorised) or casadi
    expressions (a smooth NLP constraint). For a stable ``den`` the result is
    the squared H2 norm, the sum of the squared impulse response; for an
    unstable one it is meaningless (a pivot ``a_0^k`` turns non-positive:
    Jury's test), so callers check stability apart.

    The recursion (K. J. Astrom, Introduction to Stochastic Control Theory,
    1970, ch. 5): with ``a^n = den``, ``b^n = num`` padded to one length
    ``n+1``, for ``k = n..1``: ``alpha = a_k/a_0``, ``beta = b_k/a_0``,
    ``a_i <- a_i - alpha*a_(k-i)``, ``b_i <- b_i - beta*a_(k-i)``; then
    ``I = sum_k (b_k^k)^2 / a_0^k / a_0^n``.
    """
    num, den = list(num), list(den)
    n = max(len(num), len(den)) - 1
    a = den + [0.0] * (n + 1 - len(den))
    b = num + [0.0] * (n + 1 - len(num))
    a_top = a[0]
    total = 0.0
    for k in range(n, 0, -1):
        alpha, beta = a[k] / a[0], b[k] / a[0]
        total = total + b[k] * b[k] / a[0]
        a, b = (
            [a[i] - alpha * a[k - i] for i in range(k)],
            [b[i] - beta * a[k - i] for i in range(k)],
        )
    total = total + b[0] * b[0] / a[0]
    return total / a_top


def noise_rms(problem) -> float:
    """RMS of the encoder's quantisation error as white noise, ``q/sqrt(12)`` [rad]."""
    return problem.implementation.quantum / math.sqrt(12.0)


def map_h2(loop, name: str) -> float:
    """Exact H2 norm of u/eps (``torque_noise``) or theta/eps (``noise``) of a discrete loop, a second way.

    ``dobopt.youla.h2_norm`` (the Gramian of a realisation of the map's
    polynomials, with the tail of poles near ``z = 1`` summed exactly):
    another algorithm than ``h2_squared``'s recursion, accurate where that
    loses digits. ``inf`` if the loop is unstable.
    """
    from .youla import h2_norm

    if name not in ("noise", "torque_noise"):
        raise ValueError(f"map {name!r}: one of torque_noise, noise")
    if not loop.is_stable():
        return math.inf
    return h2_norm(*loop.map_polys(name))


def _h2_polys(loop, name: str) -> float:
    """Exact H2 norm of a map of a stable discrete loop from its polynomials (``h2_squared``)."""
    num, den = loop.map_polys(name)
    return math.sqrt(max(float(h2_squared(list(num), list(den))), 0.0))


def noise_polys(problem, k_polys) -> dict[str, tuple[list, list]]:
    """``{"torque_noise": (num, den), "noise": (num, den)}`` of u/eps and theta/eps for a controller, in x.

    ``u/eps = -nK*dP/c`` and ``theta/eps = -x^d*nP*nK/c`` over the
    characteristic polynomial ``c = dP*dK + x^d*nP*nK`` (signs do not matter
    for a norm); built with ``dobopt.poly`` so the controller's coefficients
    may be floats, arrays of scan points or casadi expressions.
    """
    from .loop import char_poly, plant_polys
    from .poly import pmul

    (n_p, d_p), _ = plant_polys(problem, True)
    n_k, _ = k_polys
    char = char_poly(problem, k_polys, True)
    delay = [0.0] * problem.implementation.delay + [1.0]
    return {"torque_noise": (pmul(n_k, d_p), char), "noise": (pmul(delay, pmul(n_p, n_k)), char)}


def budget_ratios(spec, problem, k_polys) -> dict[str, object]:
    """Each budget's figure over its limit, squared: ``chatter^2/chatter_bound^2`` and the same for the jitter.

    ``{"chatter": ..., "jitter": ...}`` (only the budgets ``spec`` sets), the
    white model from the exact H2 recursion (``h2_squared``): <= 1 within
    the budget where the loop is stable. Floats, arrays or casadi
    expressions, as the controller's coefficients.
    """
    limits = budget_h2(spec, problem.implementation.quantum)
    if not limits:
        return {}
    polys = noise_polys(problem, k_polys)
    names = {"torque_noise": "chatter", "noise": "jitter"}
    return {names[m]: h2_squared(*polys[m]) / limit for m, limit in limits.items()}


@dataclass(frozen=True)
class NoiseFigures:
    """The white model of one design: encoder noise in physical units.

    Attributes
    ----------
    chatter_nm : float
        RMS torque-reference noise ``q/sqrt(12)*||u/eps||_2`` [N m].
    jitter_rad : float
        RMS angle fluctuation ``q/sqrt(12)*||theta/eps||_2`` [rad].
    jitter_offset_rad : float
        Mean angle offset ``q/2*T(1)`` [rad] (design independent where ``T(1) = 1``).
    quantum_rad : float
        The encoder step q [rad].
    """

    chatter_nm: float
    jitter_rad: float
    jitter_offset_rad: float
    quantum_rad: float

    def to_dict(self) -> dict:
        return asdict(self)


def noise_figures(loop, check: bool = False) -> NoiseFigures:
    """White-model chatter, jitter and offset of a discrete loop (``inf`` figures when unstable).

    The H2 norms from the closed form (``h2_squared``); with ``check`` also
    from the Gramian of a realisation (``map_h2``), and the larger of the two
    is kept (certification does so where a budget is set).
    """
    q = loop.problem.implementation.quantum
    sigma = noise_rms(loop.problem)
    if not loop.is_stable():
        return NoiseFigures(math.inf, math.inf, math.nan, q)
    norms = []
    with np.errstate(divide="ignore", invalid="ignore"):  # a degenerate loop (a pole at z = 0 only...): inf, said
        for name in ("torque_noise", "noise"):
            norms.append(max(_h2_polys(loop, name), map_h2(loop, name)) if check else _h2_polys(loop, name))
        num, den = loop.map_polys("complementary")
        t_dc = float(np.sum(num) / np.sum(den))  # T at z = 1 (x = 1)
    return NoiseFigures(sigma * norms[0], sigma * norms[1], q / 2 * t_dc, q)


def budget_h2(spec, quantum: float) -> dict[str, float]:
    """The squared-H2 limits a spec's budgets set: ``{"torque_noise": ..., "noise": ...}`` (only those given).

    ``chatter <= c`` is ``||u/eps||_2^2 <= 12*c^2/q^2``; likewise the jitter on ``||T||_2``.
    """
    out = {}
    if spec.chatter_bound is not None:
        out["torque_noise"] = 12.0 * spec.chatter_bound**2 / quantum**2
    if spec.jitter_bound is not None:
        out["noise"] = 12.0 * spec.jitter_bound**2 / quantum**2
    return out


@dataclass(frozen=True)
class NoisePrediction:
    """What the encoder does to one simulated scenario, predicted.

    ``white`` is the white model; ``count_rate_chatter_nm`` and
    ``count_rate_jitter_rad`` the count-rate model (None where nothing is
    predicted); ``validity`` one of ``VALIDITY``; ``chatter_nm`` and
    ``jitter_rad`` the prediction of the model that holds (None when
    refused); ``counts`` the counts crossed in the window, ``count_rate_hz``
    its largest count rate; ``note`` says why.
    """

    white: NoiseFigures
    count_rate_chatter_nm: float | None
    count_rate_jitter_rad: float | None
    validity: str
    chatter_nm: float | None
    jitter_rad: float | None
    counts: float
    count_rate_hz: float
    note: str

    @property
    def jitter_offset_rad(self) -> float | None:
        """The mean offset q/2*T(1) [rad] where a model holds; None where it is refused (at standstill the error
        is one fixed value in (-q, 0], not its mean -q/2)."""
        return self.white.jitter_offset_rad if self.chatter_nm is not None else None

    def to_dict(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if k != "white"}
        return {**{f"white_{k}": v for k, v in self.white.to_dict().items()}, **out}


def _count_rate_power(loop, name: str, rate: np.ndarray, q: float, h2: float) -> float:
    """Mean square of ``map * sawtooth`` with the count rates ``rate`` [rad/s] over the window."""
    ts = loop.problem.implementation.ts
    m = np.arange(1, HARMONICS + 1)
    w = (rate[:, None] * m[None, :]).ravel()
    angle = np.mod(w * ts, 2 * math.pi)  # aliasing: the map is periodic on the unit circle
    omega = np.where(angle > math.pi, 2 * math.pi - angle, angle) / ts
    (values,) = loop.map_values(np.maximum(omega, 1e-12), [name])  # the one map (response computes all seven)
    g2 = np.abs(values) ** 2
    weights = q**2 / (2 * math.pi**2 * m.astype(float) ** 2)
    exact = float(np.mean(g2.reshape(rate.size, HARMONICS) @ weights))
    tail = q**2 / 12.0 - float(weights.sum())  # the harmonics beyond: white
    return exact + tail * h2**2


def window_velocity(scenario) -> np.ndarray:
    """The reference's velocity [rad/s] at ``_TIME_POINTS`` times evenly spread over the chatter window."""
    c0, c1 = scenario.windows.chatter
    ref = scenario.reference
    t = (c0 + (c1 - c0) * (np.arange(_TIME_POINTS) + 0.5) / _TIME_POINTS) * scenario.loop.problem.implementation.ts
    return -ref.amplitude * ref.omega * np.sin(ref.omega * t)


def predict(scenario) -> NoisePrediction:
    """Predicted chatter and jitter of a quantised ``dobopt.simulate.Scenario``, with when each model holds.

    The window is the scenario's chatter window; the count rate comes from
    the reference's velocity (the axis follows it). See the module docstring.
    """
    loop = scenario.loop
    impl = loop.problem.implementation
    q, ts = impl.quantum, impl.ts
    white = noise_figures(loop)
    c0, c1 = scenario.windows.chatter
    speed = np.abs(window_velocity(scenario))  # |theta_cmd'| [rad/s]
    counts = float(np.mean(speed) * (c1 - c0) * ts / q)
    rate_hz = float(np.max(speed) / q) if speed.size else 0.0
    if not math.isfinite(white.chatter_nm):
        note = "the noise maps' H2 norms are not finite (an unstable or degenerate loop); not predicted"
        return NoisePrediction(white, None, None, "standstill", None, None, counts, rate_hz, note)
    if not np.any(speed > 0):
        note = "standstill: the loop hunts between counts (the error follows the loop, not a motion); not predicted"
        return NoisePrediction(white, None, None, "standstill", None, None, counts, rate_hz, note)
    if counts < MIN_COUNTS:
        note = f"{counts:.3g} counts crossed in the window (< {MIN_COUNTS:g}): the loop hunts; not predicted"
        return NoisePrediction(white, None, None, "too few counts", None, None, counts, rate_hz, note)
    sigma = noise_rms(loop.problem)
    rate = 2 * math.pi * speed / q
    figures = []
    for name, h2 in (("torque_noise", white.chatter_nm / sigma), ("noise", white.jitter_rad / sigma)):
        figures.append(math.sqrt(max(_count_rate_power(loop, name, rate, q, h2), 0.0)))
    chatter, jitter = figures
    ratio = chatter / white.chatter_nm
    models = (white, chatter, jitter)
    if ratio < HUNTING:
        note = (
            f"count rate up to {rate_hz:.4g} counts/s: its harmonics lie below the noise band (count-rate model"
            f" {100 * (ratio - 1):+.0f} % of the white one); the loop hunts between counts; not predicted"
        )
        return NoisePrediction(*models, "hunting", None, None, counts, rate_hz, note)
    if abs(ratio - 1) <= AGREE:
        note = f"white model holds: the count rate (up to {rate_hz:.4g} counts/s) spreads the error like white noise"
        return NoisePrediction(*models, "white", white.chatter_nm, jitter, counts, rate_hz, note)
    note = (
        f"white model off by {100 * (1 / ratio - 1):+.0f} % (chatter): harmonics of the count rate"
        f" (up to {rate_hz:.4g} counts/s) where |u/eps| is large; count-rate model used"
    )
    return NoisePrediction(*models, "count-rate", chatter, jitter, counts, rate_hz, note)


def noise_columns(prediction: NoisePrediction | None, sim) -> dict[str, float | str | None]:
    """The predicted-and-simulated noise figures of one design, for the JSON and the wide table.

    ``sim`` is a ``SimResult`` (its ``encoder_*`` figures measured against a
    run with ideal sensing) or None. Values in N m and rad.
    """
    out: dict[str, float | str | None] = dict.fromkeys(
        (
            "chatter_pred_nm",
            "chatter_sim_nm",
            "jitter_pred_rad",
            "jitter_sim_rad",
            "offset_pred_rad",
            "offset_sim_rad",
            "noise_model",
        )
    )
    if prediction is not None:
        out.update(
            chatter_pred_nm=prediction.chatter_nm,
            jitter_pred_rad=prediction.jitter_rad,
            offset_pred_rad=prediction.jitter_offset_rad,
            noise_model=prediction.validity,
        )
    if sim is not None and getattr(sim, "encoder_chatter_nm", None) is not None:
        out.update(
            chatter_sim_nm=sim.encoder_chatter_nm,
            jitter_sim_rad=sim.encoder_jitter_rad,
            offset_sim_rad=sim.encoder_offset_rad,
        )
    return out


def budget_overruns(spec, sim, quantum: float) -> list[str]:
    """What a validation run measured above the spec's budgets: one phrase per budget exceeded by over ``OVERRUN``.

    The budgets bound the white model (exact H2), so a design on its budget
    measures within the model's accuracy of it, either side (chatter within
    8 % where a model holds): only more than ``OVERRUN`` above is said.
    ``sim`` is a ``SimResult`` with its ``encoder_*`` figures (or None:
    nothing to say). ``"jitter 659.5 urad = 0.21 counts RMS, 2.62x the budget
    251.3 urad"`` and the like.
    """
    out = []
    for name, bound, measured in (
        ("chatter", spec.chatter_bound, getattr(sim, "encoder_chatter_nm", None)),
        ("jitter", spec.jitter_bound, getattr(sim, "encoder_jitter_rad", None)),
    ):
        if bound is None or measured is None or not measured > bound * (1 + OVERRUN):
            continue
        if name == "chatter":
            figure, limit = f"{1e3 * measured:.4g} mNm RMS", f"{1e3 * bound:.4g} mNm"
        else:
            figure = f"{1e6 * measured:.4g} urad = {measured / quantum:.3g} counts RMS"
            limit = f"{1e6 * bound:.4g} urad"
        out.append(f"{name} {figure}, {measured / bound:.3g}x the budget {limit}")
    return out
