"""The Youla-Kucera parameterisation around a stabilising nominal controller.

Around a stabilising nominal controller ``K0 = nK0/dK0`` of the discrete loop
(polynomials in ``x = z^-1``; plant ``P = Np/dP`` with the delay in
``Np = x^d*nP``), every controller

    K(Q) = (nK0 + dP*Q) / (dK0 - Np*Q)

has the nominal's characteristic polynomial ``c0 = dP*dK0 + Np*nK0``, so it
stabilises the loop for every stable ``Q``; with ``Q`` ranging over all stable
rational functions these are all stabilising controllers (Youla-Kucera: the
coprime factors ``dP/c0``, ``Np/c0``, ``nK0``, ``dK0`` satisfy the Bezout
identity). The closed-loop maps are affine in ``Q``:

    S = dP*(dK0 - Np*Q)/c0,   T = Np*(nK0 + dP*Q)/c0,
    theta/tau_l = -Pd*S,      u/eps = -dP*(nK0 + dP*Q)/c0.


Here ``Q`` is an FIR filter ``sum_k q_k x^k`` of length ``n``: ``youla_maps``
gives each map as an ``AffineMap`` (the nominal's response plus one column per
tap) and ``youla_controller`` the controller of given taps. ``dobopt.bound``
optimises over them.

FIR and not Laguerre or Kautz functions: every controller here is handed to
``ControllerLoop`` as two polynomials. FIR keeps the closed-loop poles at the
nominal's and at ``z = 0`` and leaves the polynomials well conditioned; a
Laguerre pole ``a`` puts ``(1 - a*x)^n`` into both polynomials, which near
``z = 1`` is far below its coefficients (``a = 0.99``, ``n = 16``: ``1e-32``
at 1 rad/s against coefficients up to ``1e4``), and the response would be
rounding noise.

``bode_floor_db`` is a lower bound over all LTI controllers, from Bode's
sensitivity integral on the same discrete plant.

The H2 norms. ``h2_norm(num, den)`` is the exact discrete-time H2 norm of a
stable SISO map (the controllability Gramian of a realisation, a discrete
Lyapunov equation; no frequency grid). ``youla_h2`` writes the H2 norm of a
closed-loop map as a Euclidean norm affine in the FIR coefficients: with
``u/eps = h0 + sum_k q_k x^k g`` (``h0 = -dP*nK0/c0``, ``g = -dP^2/c0``, fixed
IIR parts),

    ||u/eps||_2^2 = [1; q]' M [1; q],  M = [[r_hh(0), r_hg(k)], [r_hg(j), r_gg(|j-k|)]],

with the auto- and cross-correlations ``r`` of the impulse responses, exact
from the same Gramian; ``M = F'F`` gives ``||u/eps||_2 = ||F[:, 0] + F[:, 1:] @ q||``,
a second-order cone in ``q``. Encoder quantisation as white noise of variance
``q_enc^2/12`` (``q_enc = 2*pi/counts_per_rev``) makes ``sqrt(q_enc^2/12)*||u/eps||_2``
the RMS torque-reference noise it causes (the chatter, N*m RMS).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .loop import ControllerLoop, Loop, plant_polys
from .model import Problem
from .noise import map_h2, noise_rms
from .poly import padd, pmul, psub
from .result import Design
from .solve import Status, certified_solve
from .spec import Spec

__all__ = [
    "AffineMap",
    "YoulaMaps",
    "NormMap",
    "NominalController",
    "bode_floor_db",
    "chatter_rms",
    "h2_norm",
    "noise_rms",
    "nominal_controller",
    "youla_controller",
    "youla_h2",
    "youla_maps",
]

PAPER_CONVENTIONAL = {"g_v": 1000.0, "g_dis": 600.0}


# -- the nominal controller ----------------------------------------------------


@dataclass(frozen=True)
class NominalController:
    """The stabilising controller the Youla parameter is taken around.

    ``num``, ``den`` ascend in ``x = z^-1`` with ``den[0] = 1``.
    """

    num: tuple[float, ...]
    den: tuple[float, ...]
    label: str
    problem: Problem = field(repr=False)
    plant: tuple = field(repr=False, compare=False, default=())  # see _plant

    def __post_init__(self):
        if not self.plant:
            object.__setattr__(self, "plant", _plant(self.problem))

    def to_dict(self) -> dict:
        return {"label": self.label, "num": list(self.num), "den": list(self.den)}


def _stable_polys(
    problem: Problem, num: Sequence[float], den: Sequence[float], label: str, spec: Spec
) -> NominalController:
    loop = ControllerLoop(problem, tuple(num), tuple(den))
    if loop.den[0] == 0.0:
        raise ValueError(f"nominal: {label} has den[0] = 0 (not proper in z)")
    num, den = (tuple(c / loop.den[0] for c in p) for p in _trim(list(loop.num), list(loop.den)))
    radius = float(np.max(np.abs(ControllerLoop(problem, num, den).poles())))
    if radius >= 1.0:
        raise ValueError(f"nominal: {label} does not stabilise the loop (pole radius {radius:.6g} >= 1)")
    if spec.pole_radius is not None and radius > spec.pole_radius:
        raise ValueError(
            f"nominal: {label} has pole radius {radius:.6g} > pole_radius {spec.pole_radius:g}; "
            "every FIR Youla parameter keeps the nominal's poles, so give a nominal within the limit"
        )
    return NominalController(num, den, label, problem)


def nominal_controller(problem: Problem, spec: Spec, nominal: Any = None) -> NominalController:
    """The stabilising nominal controller of the parameterisation.

    Parameters
    ----------
    problem : Problem
    spec : Spec
        Only its pole-radius limit is used (the nominal must meet it).
    nominal : Design, Loop, ControllerLoop, NominalController or (num, den), optional
        A discrete controller ``u = -K*theta_m``; polynomials ascend in z^-1.
        Default: the certified conventional optimum under ``spec``; if that
        is not available or not stable, the paper's conventional setting
        ``g_v = 1000, g_dis = 600`` rad/s.

    Raises
    ------
    ValueError
        If the controller does not stabilise the loop, is continuous, or
        (default) neither candidate stabilises it.
    """
    spec = spec.resolve(problem.implementation)
    if isinstance(nominal, NominalController):
        if nominal.problem != problem:
            raise ValueError("nominal: the controller belongs to another problem")
        return _stable_polys(problem, nominal.num, nominal.den, nominal.label, spec)
    if isinstance(nominal, Design):
        if not nominal.params:
            raise ValueError(f"nominal: design {nominal.name!r} has no parameters ({nominal.status})")
        if nominal.problem != problem:
            raise ValueError(f"nominal: design {nominal.name!r} belongs to another problem")
        params = ", ".join(f"{k}={v:.6g}" for k, v in nominal.params.items())
        status = "" if nominal.status in (Status.OPTIMAL, Status.FIXED) else f" [{nominal.status}]"
        return _stable_polys(problem, *nominal.loop().k_polys, f"{nominal.name}{status} ({params})", spec)
    if isinstance(nominal, (Loop, ControllerLoop)):
        if not nominal.discrete:
            raise ValueError("nominal: the loop must be discrete (discrete=True)")
        if nominal.problem != problem:
            raise ValueError("nominal: the loop belongs to another problem")
        label = f"{nominal.family.name} {dict(nominal.params)}" if isinstance(nominal, Loop) else "given controller"
        return _stable_polys(problem, *nominal.k_polys, label, spec)
    if nominal is not None:
        try:
            num, den = nominal
        except (TypeError, ValueError):
            raise ValueError("nominal: give a Design, a Loop, a ControllerLoop or (num, den)") from None
        return _stable_polys(problem, num, den, "given controller", spec)

    conv = certified_solve(problem, "conventional", spec)
    if conv.params and conv.evaluation is not None and conv.evaluation.stable:
        try:
            k = Loop(problem, "conventional", conv.params).k_polys
            params = ", ".join(f"{p}={v:.6g}" for p, v in conv.params.items())
            status = "" if conv.status == Status.OPTIMAL else f" [{conv.status}]"
            return _stable_polys(problem, *k, f"conventional{status} ({params})", spec)
        except ValueError:
            pass
    try:
        k = Loop(problem, "conventional", PAPER_CONVENTIONAL).k_polys
        return _stable_polys(problem, *k, "paper-conventional (g_v=1000, g_dis=600)", spec)
    except ValueError as err:
        raise ValueError(
            f"nominal: no default stabilising controller (conventional optimum: {conv.status}; "
            f"paper-conventional: {err}); pass a stabilising controller as nominal=(num, den)"
        ) from None


# -- the affine maps -----------------------------------------------------------


def _plant(problem: Problem) -> tuple[list, list, list, list]:
    """``(Np = x^d*nP, dP, nPd, dPd)`` of the discrete plant."""
    (n_p, d_p), (n_d, d_d) = plant_polys(problem, True)
    n_p = [0.0] * problem.implementation.delay + [float(c) for c in n_p]
    if abs(n_p[0]) > 1e-12 * max(abs(c) for c in n_p):
        raise ValueError("plant: the discrete plant must be strictly proper (the ZOH image of a proper plant is)")
    n_p[0] = 0.0  # K(Q) = (nK0 + dP*Q)/(dK0 - Np*Q) keeps den[0] = dK0[0]: no algebraic loop
    return n_p, [float(c) for c in d_p], [float(c) for c in n_d], [float(c) for c in d_d]


def _plant_of(problem: Problem, nominal: NominalController) -> tuple[list, list, list, list]:
    if nominal.problem != problem:
        raise ValueError("nominal: the controller belongs to another problem")
    return nominal.plant


def youla_controller(problem: Problem, nominal: NominalController, q: Sequence[float]) -> tuple[list, list]:
    """The controller ``K(Q)`` of FIR coefficients ``q``.

    ``K(Q) = (nK0 + dP*Q)/(dK0 - x^d*nP*Q)``; ``den[0] = dK0[0]``: the plant
    is strictly proper, so ``K`` stays proper and adds no algebraic loop.

    Parameters
    ----------
    problem : Problem
    nominal : NominalController
        From ``nominal_controller``.
    q : sequence of float
        ``Q(x) = sum_k q[k]*x^k``, ``x = z^-1`` [Nm/rad, the units of K].

    Returns
    -------
    (num, den) : lists of float
        Ascending in ``x = z^-1``, for ``ControllerLoop(problem, num, den)``.
    """
    n_p, d_p, _, _ = _plant_of(problem, nominal)
    q = [float(c) for c in q]
    num = padd(list(nominal.num), pmul(d_p, q)) if q else list(nominal.num)
    den = psub(list(nominal.den), pmul(n_p, q)) if q else list(nominal.den)
    return _trim([float(c) for c in num], [float(c) for c in den])


def _trim(num: list, den: list) -> tuple[list, list]:
    """Drop trailing coefficients that are zero in both (keeps the order honest)."""
    n = max(len(num), len(den))
    num, den = num + [0.0] * (n - len(num)), den + [0.0] * (n - len(den))
    while n > 1 and num[n - 1] == 0.0 and den[n - 1] == 0.0:
        n -= 1
    return num[:n], den[:n]


@dataclass(frozen=True)
class AffineMap:
    """A frequency response affine in the Youla coefficients: ``offset + gain @ q``."""

    offset: np.ndarray  # (m,) complex: the nominal's response
    gain: np.ndarray  # (m, n) complex: response of each FIR tap

    def __call__(self, q: Sequence[float]) -> np.ndarray:
        """The response at coefficients ``q`` (complex, one per frequency)."""
        return self.offset + self.gain @ np.asarray(q, float)


@dataclass(frozen=True)
class YoulaMaps:
    """The closed-loop maps as affine functions of the FIR coefficients.

    Same conventions as ``dobopt.loop.Maps``: ``disturbance`` = theta/tau_l
    [rad/Nm], ``noise`` = theta/eps = -T, ``torque_noise`` = u/eps [Nm/rad],
    ``sensitivity`` = S, at ``omega`` [rad/s].
    """

    omega: np.ndarray
    disturbance: AffineMap
    noise: AffineMap
    torque_noise: AffineMap
    sensitivity: AffineMap


def youla_maps(problem: Problem, nominal: NominalController, omega, n: int) -> YoulaMaps:
    """The closed-loop maps, affine in the FIR coefficients.

    Parameters
    ----------
    problem : Problem
    nominal : NominalController
        From ``nominal_controller``; ``q = 0`` gives its maps.
    omega : array_like
        Frequencies [rad/s], below Nyquist.
    n : int
        FIR length (columns of each ``AffineMap.gain``).
    """
    n_p, d_p, n_d, d_d = _plant_of(problem, nominal)
    omega = np.asarray(omega, float)
    x = np.exp(-1j * omega * problem.implementation.ts)
    pv = np.polynomial.polynomial.polyval
    np_x, dp_x = pv(x, n_p), pv(x, d_p)
    nk, dk = pv(x, list(nominal.num)), pv(x, list(nominal.den))
    c0 = dp_x * dk + np_x * nk
    pd = pv(x, n_d) / pv(x, d_d)
    taps = x[:, None] ** np.arange(n)[None, :]
    s_gain = (-dp_x * np_x / c0)[:, None] * taps
    t_gain = -s_gain
    s0, t0 = dp_x * dk / c0, np_x * nk / c0
    return YoulaMaps(
        omega,
        AffineMap(-pd * s0, -pd[:, None] * s_gain),
        AffineMap(-t0, -t_gain),
        AffineMap(-nk * dp_x / c0, (-dp_x * dp_x / c0)[:, None] * taps),
        AffineMap(s0, s_gain),
    )


# -- the Bode floor --------------------------------------------------------------


def bode_floor_db(problem: Problem, spec: Spec, points: int = 4001) -> float:
    """Lower bound on the limit over all stabilising LTI controllers [dB].

    The larger of two necessary conditions on any controller meeting the
    spec (``|S| <= Ms``, the noise bound ``b`` on the noise band, worst
    low-band ``|theta/tau_l| = delta``):

    * Bode's sensitivity integral of a strictly proper discrete loop,
      ``integral_0^pi ln|S(e^{j theta})| d theta = pi*sum ln|p_i| >= 0``
      (``p_i`` the unstable poles of L). With ``|S| <= delta/|Pd|`` on the
      disturbance band and ``|S| <= U`` elsewhere,
      ``ln(delta) >= (integral_band ln|Pd| - integral_rest ln U)/|band|``;
      ``U = Ms``, and on the noise band ``min(Ms, 1 + b)`` (position
      channel, ``|T| <= b``) or ``min(Ms, 1 + b*|P|)`` (torque channel,
      ``|K*S| <= b``).
    * Where the noise band overlaps the disturbance band, ``|S| >= 1 - b``
      (or ``1 - b*|P|``), so ``delta >= |Pd|*(1 - b)`` there.

    No LTI controller meeting the spec does better. Necessary, not
    sufficient: the limit may lie far above it.

    Parameters
    ----------
    problem : Problem
    spec : Spec
    points : int
        Trapezoidal-rule points per segment between band edges.
    """
    spec = spec.resolve(problem.implementation)
    ts, nyq = problem.implementation.ts, problem.implementation.nyquist
    lo, hi = spec.disturbance_band
    nlo, nhi = spec.noise_band
    n_p, d_p, n_d, d_d = _plant(problem)
    pv = np.polynomial.polynomial.polyval
    level = math.inf if spec.noise_bound_db is None else 10 ** (spec.noise_bound_db / 20)
    ln_ms = math.log(spec.ms)

    def gain(w):  # the noise bound on |T| at w
        if spec.noise_channel == "position":
            return np.full_like(w, level)
        x = np.exp(-1j * w * ts)
        return level * np.abs(pv(x, n_p) / pv(x, d_p))

    band, rest, overlap = 0.0, 0.0, -math.inf
    edges = np.unique(np.clip([0.0, lo, hi, nlo, nhi, nyq], 0.0, nyq))
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        w = np.geomspace(a, b, points) if a > 0 else np.linspace(a, b, points)
        mid = 0.5 * (a + b)
        in_noise = nlo <= mid <= nhi
        if lo <= mid <= hi:
            pd = np.abs(pv(np.exp(-1j * w * ts), n_d) / pv(np.exp(-1j * w * ts), d_d))
            band += np.trapezoid(np.log(pd), w) * ts
            if in_noise:
                overlap = max(overlap, float(np.max(pd * np.maximum(0.0, 1.0 - gain(w)))))
        elif in_noise:
            rest += np.trapezoid(np.minimum(ln_ms, np.log1p(gain(w))), w) * ts
        else:
            rest += ln_ms * (b - a) * ts
    bode = 20 / math.log(10) * (band - rest) / ((hi - lo) * ts)
    return float(max(bode, 20 * math.log10(overlap) if overlap > 0 else -math.inf))


# -- exact H2 norms ----------------------------------------------------------------

H2_MAPS = ("torque_noise", "noise")  # maps youla_h2 writes as a cone: u/eps [Nm/rad], theta/eps [rad/rad]


def _realisation(nums: Sequence[Sequence[float]], den: Sequence[float], name: str = "h2_norm"):
    """``(A, B, C, D)`` of ``num_i/den`` (ascending in ``x = z^-1``), one common state.

    Controllable canonical form: ``A`` the companion matrix of ``den``
    (normalised to ``den[0] = 1``), ``B = e_1``, one row of ``C`` per numerator.
    """
    den = np.asarray(den, float)
    nums = [np.asarray(n, float) for n in nums]
    if den.ndim != 1 or den.size == 0 or any(n.ndim != 1 or n.size == 0 for n in nums):
        raise ValueError(f"{name}: num and den must be non-empty sequences of coefficients (ascending in z^-1)")
    if not (np.all(np.isfinite(den)) and all(np.all(np.isfinite(n)) for n in nums)):
        raise ValueError(f"{name}: coefficients must be finite")
    if den[0] == 0.0:
        raise ValueError(f"{name}: den[0] must be nonzero (a causal map; den ascends in z^-1)")
    length = max(den.size, *(n.size for n in nums))
    num = np.vstack([np.r_[n, np.zeros(length - n.size)] for n in nums]) / den[0]
    den = np.r_[den, np.zeros(length - den.size)] / den[0]
    k = length - 1
    a = np.zeros((k, k))
    if k:
        a[0, :] = -den[1:]
        a[np.arange(1, k), np.arange(k - 1)] = 1.0
    b = np.zeros((k, 1))
    if k:
        b[0, 0] = 1.0
    c = num[:, 1:] - num[:, :1] * den[None, 1:]
    return a, b, c, num[:, 0]


TAIL_RTOL = 1e-13  # the Gramian tail of a correlation sum is kept below this share of the total
_TAIL_DECAY = 1e-9  # the direct sum runs until the slowest mode has decayed by this factor
_MIN_TERMS, _MAX_TERMS = 256, 2**22


def _correlations(nums, den, lags: int, name: str = "h2_norm") -> np.ndarray:
    """``r[i, j, l] = sum_t h_i(t + l)*h_j(t)``, ``l = 0 .. lags-1``, exactly.

    ``h_i`` is the impulse response of ``nums[i]/den``. The first ``T`` terms
    are summed directly (the impulse responses by the difference equation);
    the rest is ``C_i A^l Y C_j'`` with ``Y = A Y A' + s s'`` (a discrete
    Lyapunov equation), ``s = A^(T-1) B`` the state at ``T``. ``T`` is where
    the slowest mode has decayed by ``_TAIL_DECAY``, doubled until the tail is
    below ``TAIL_RTOL`` of the sum: the Lyapunov equation of a companion
    matrix with poles near ``z = 1`` loses digits (1e-4 relative seen), and
    it only carries the negligible tail here.

    Raises
    ------
    ValueError
        If ``den`` has a root with ``|z| >= 1`` (the norm is infinite).
    """
    from scipy.linalg import LinAlgWarning, solve_discrete_lyapunov
    from scipy.signal import lfilter

    a, b, c, d = _realisation(nums, den, name)
    k, m = a.shape[0], len(d)
    den = np.asarray(den, float)
    nums = [np.asarray(v, float) for v in nums]
    radius = float(np.max(np.abs(np.linalg.eigvals(a)))) if k else 0.0
    if not radius < 1.0:
        raise ValueError(
            f"{name}: den has a root at |z| = {radius:.6g} >= 1; the H2 norm of an unstable map is infinite"
        )
    terms = _MIN_TERMS if radius == 0.0 else int(min(max(math.log(_TAIL_DECAY) / math.log(radius), 1), _MAX_TERMS))
    terms = max(terms, _MIN_TERMS, 2 * k)
    while True:
        impulse = np.zeros(terms + lags)
        impulse[0] = 1.0
        h = np.vstack([lfilter(v, den, impulse) for v in nums])
        head = np.empty((m, m, lags))
        for lag in range(lags):
            head[:, :, lag] = h[:, lag : lag + terms] @ h[:, :terms].T
        if k == 0:
            return head
        w = lfilter([1.0], den / den[0], impulse[:terms])  # s = A^(T-1) B = [w(T-1), ..., w(T-k)]
        state = w[terms - 1 :: -1][:k] if terms >= k else np.r_[w[::-1], np.zeros(k - terms)]
        if not np.any(state):
            return head
        with warnings.catch_warnings():  # a companion matrix near z = 1 is ill-conditioned; only the tail uses it
            warnings.simplefilter("ignore", LinAlgWarning)
            y = solve_discrete_lyapunov(a, np.outer(state, state))
        y = 0.5 * (y + y.T)
        tail = np.empty((m, m, lags))
        ay = y
        for lag in range(lags):
            if lag:
                ay = a @ ay
            tail[:, :, lag] = c @ ay @ c.T
        total = np.max(np.abs(np.diagonal(head[:, :, 0])))
        if np.max(np.abs(tail)) <= TAIL_RTOL * total or terms >= _MAX_TERMS:
            return head + tail
        terms = min(2 * terms, _MAX_TERMS)


def h2_norm(num: Sequence[float], den: Sequence[float]) -> float:
    """Exact H2 norm of a stable discrete SISO map.

    ``||H||_2 = sqrt(sum_t h(t)^2) = sqrt((1/2pi) integral_{-pi}^{pi} |H(e^{jw})|^2 dw``,
    from the controllability Gramian of a realisation (a discrete Lyapunov
    equation), not a frequency grid.

    Parameters
    ----------
    num, den : sequence of float
        ``H = num/den``, both ascending in ``x = z^-1`` (as every polynomial
        in dobopt); ``den[0] != 0``. Units: those of the map (e.g. Nm/rad
        for ``u/eps``).

    Returns
    -------
    float
        The H2 norm, in the map's units (per unit RMS white input of unit
        variance per sample).

    Raises
    ------
    ValueError
        If a coefficient is not finite, ``den[0] = 0``, or ``den`` has a root
        with ``|z| >= 1``.
    """
    return math.sqrt(max(float(_correlations([num], den, 1)[0, 0, 0]), 0.0))


def chatter_rms(loop: Loop | ControllerLoop) -> float:
    """RMS torque-reference noise the encoder causes, white-noise model [N*m RMS].

    ``sqrt(q_enc^2/12)*||u/eps||_2``, exact (``h2_norm`` of the loop's
    ``torque_noise`` map, ``dobopt.noise.map_h2``; ``inf`` if the loop is
    unstable). The noise model's own figure (``dobopt.noise.noise_figures``)
    is the same quantity.
    """
    if not loop.discrete:
        raise ValueError("chatter_rms: the loop must be discrete (discrete=True)")
    return noise_rms(loop.problem) * map_h2(loop, "torque_noise")


@dataclass(frozen=True)
class NormMap:
    """An H2 norm affine in the FIR coefficients: ``||H(q)||_2 = ||offset + gain @ q||``.

    ``offset`` (r,) and ``gain`` (r, n) are real: ``[offset, gain]`` is a
    factor ``F`` of the Gram matrix ``M = F'F`` of ``[h0, g, x*g, ...]``.
    """

    offset: np.ndarray
    gain: np.ndarray

    def __call__(self, q: Sequence[float]) -> float:
        """The H2 norm at coefficients ``q``."""
        return float(np.linalg.norm(self.offset + self.gain @ np.asarray(q, float)))


def youla_h2(problem: Problem, nominal: NominalController, n: int, name: str = "torque_noise") -> NormMap:
    """The H2 norm of a closed-loop map as a Euclidean norm affine in the FIR coefficients.

    Parameters
    ----------
    problem : Problem
    nominal : NominalController
    n : int
        FIR length.
    name : str
        ``"torque_noise"`` (``u/eps`` [Nm/rad], the chatter) or ``"noise"``
        (``theta/eps`` [rad/rad], the position jitter).

    Returns
    -------
    NormMap
        ``q -> ||map(q)||_2`` exactly (no frequency grid).
    """
    if name not in H2_MAPS:
        raise ValueError(f"youla_h2: map {name!r} is not allowed: one of {', '.join(H2_MAPS)}")
    n_p, d_p, _, _ = _plant_of(problem, nominal)
    nk, dk = list(nominal.num), list(nominal.den)
    c0 = padd(pmul(d_p, dk), pmul(n_p, nk))
    if name == "torque_noise":  # u/eps = -(dP*nK0 + dP^2*Q)/c0
        h0, g = pmul(d_p, nk), pmul(d_p, d_p)
    else:  # theta/eps = -T = -(Np*nK0 + Np*dP*Q)/c0
        h0, g = pmul(n_p, nk), pmul(n_p, d_p)
    r = _correlations([h0, g], c0, max(n, 1), "youla_h2")
    gram = np.empty((n + 1, n + 1))
    gram[0, 0] = r[0, 0, 0]
    gram[0, 1:] = gram[1:, 0] = r[0, 1, :n]  # sum_t h0(t)*g(t - k)
    lag = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :])
    gram[1:, 1:] = r[1, 1, lag]
    lam, vec = np.linalg.eigh(0.5 * (gram + gram.T))
    factor = np.sqrt(np.clip(lam, 0.0, None))[:, None] * vec.T
    return NormMap(factor[:, 0].copy(), factor[:, 1:].copy())
