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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .loop import ControllerLoop, Loop, plant_polys
from .model import Problem
from .poly import padd, pmul, psub
from .result import Design
from .solve import Status, certified_solve
from .spec import Spec

__all__ = [
    "AffineMap",
    "YoulaMaps",
    "NominalController",
    "bode_floor_db",
    "nominal_controller",
    "youla_controller",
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
    level = 10 ** (spec.noise_bound_db / 20)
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
