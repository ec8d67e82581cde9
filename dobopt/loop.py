"""Closed-loop maps of a design, continuous and discrete time.

The observer's blocks are continuous prototypes; the implementation discretises
each by substitution (Tustin or backward Euler), which maps a composition of
blocks to the composition of their images, so the controller is exactly the
discrete image of ``K(s)``. Eliminating ``tau_hat`` from
``u = jn*a_ref + tau_hat`` gives the feedback law ``u = -K*theta_m`` with

    K = [jn*(kp + kv*V)*q_den + B_theta*v_den + B_w*v_num] / [v_den*(q_den - A_num)]

(over the common denominators, see ``dobopt.observers``). If the observer sees
the previous u, ``A`` is multiplied by ``z^-1``.

Polynomials are in ``x = z^-1`` for discrete time, ``x = s`` for continuous.
With ``P = theta/u`` (ZOH, delay ``z^-d``) and ``Pd = theta/(-tau_l)``:

    L = z^-d*P*K,  S = 1/(1+L),  T = L/(1+L),
    theta/tau_l = -Pd*S,  theta/eps = -T,  u/eps = -K*S.

The continuous loop is the paper's ideal one: no hold and no delay.

Each map is also available as one ratio of polynomials in x
(``map_polys``). On the unit circle ``x = e^{-jwT}`` a product ``P(x)*Q(1/x)``
of real polynomials is a trigonometric polynomial, so its real part, its
imaginary part divided by ``sin(wT)`` and ``|P|^2`` are polynomials in
``c = cos(wT)`` (Chebyshev series); on the imaginary axis they are
polynomials in ``w``. ``margins`` finds the gain and phase crossings as real
roots of such polynomials (``Im(N*conj(D)) = 0``, ``|N|^2 - |D|^2 = 0`` for
``L = N/D``) and adds them to the grid that brackets them, so a crossing
pair between two grid points is not missed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from .checks import check_range, check_type
from .model import Problem
from .observers import FAMILIES, Family, get_family
from .poly import mobius, padd, pmul, pscale, psub

if TYPE_CHECKING:
    import control

__all__ = [
    "controller_polys",
    "feedback_numerator",
    "discrete_blocks",
    "DiscreteBlocks",
    "plant_polys",
    "char_poly",
    "bilinear_char_poly",
    "Loop",
    "ControllerLoop",
    "Maps",
    "Margins",
    "MAP_NAMES",
    "AxisPolynomials",
    "horner",
]

MAP_NAMES = ("disturbance", "noise", "torque_noise", "sensitivity", "complementary", "loop", "controller")


def _substitution(problem: Problem, discrete: bool) -> tuple[float, float, float, float]:
    """Moebius map ``s = (a*x + b)/(c*x + d)`` of the implementation's method."""
    if not discrete:
        return 1.0, 0.0, 0.0, 1.0
    ts = problem.implementation.ts
    if problem.implementation.method == "tustin":
        return -2.0 / ts, 2.0 / ts, 1.0, 1.0
    return -1.0 / ts, 1.0 / ts, 0.0, 1.0


@dataclass(frozen=True)
class DiscreteBlocks:
    """The observer's blocks after discretisation, polynomials in x (z^-1 or s).

    ``w_hat = v_num/v_den * theta_m`` and
    ``tau_hat = (a_num*u - bt_num*theta_m - bw_num*w_hat)/q_den``; with
    ``dob_input="previous"`` ``a_num`` already carries the ``z^-1``.
    """

    v_num: list
    v_den: list
    q_den: list
    a_num: list
    bt_num: list
    bw_num: list


def discrete_blocks(problem: Problem, family: Family, params: Mapping, discrete: bool = True) -> DiscreteBlocks:
    """Discretise the family's blocks by the implementation's method (floats or casadi)."""
    b = family.build(params, problem.nominal.jn)
    m = _substitution(problem, discrete)
    nv, nq = len(b.v_den) - 1, len(b.q_den) - 1
    v_num, v_den = (mobius(p, *m, n=nv) for p in (b.v_num, b.v_den))
    q_den, a_num, bt_num, bw_num = (mobius(p, *m, n=nq) for p in (b.q_den, b.a_num, b.btheta_num, b.bw_num))
    if discrete and problem.implementation.dob_input == "previous":
        a_num = pmul(a_num, [0.0, 1.0])
    return DiscreteBlocks(v_num, v_den, q_den, a_num, bt_num, bw_num)


def feedback_numerator(problem: Problem, b: DiscreteBlocks) -> list:
    """Numerator of the theta_m path: ``jn*(kp*v_den + kv*v_num)*q_den + bt*v_den + bw*v_num``.

    Over ``v_den*q_den`` it is the map from theta_m to ``-u`` with the
    observer's u input left open.
    """
    outer, jn = problem.controller, problem.nominal.jn
    pd_part = pmul(pscale(padd(pscale(b.v_den, outer.kp), pscale(b.v_num, outer.kv)), jn), b.q_den)
    return padd(padd(pd_part, pmul(b.bt_num, b.v_den)), pmul(b.bw_num, b.v_num))


def controller_polys(problem: Problem, family: Family, params: Mapping, discrete: bool = True) -> tuple[list, list]:
    """Numerator and denominator of K (``u = -K*theta_m``) in ``x``.

    Works on floats and on casadi expressions in ``params``. In discrete time
    the denominator is normalised to ``d[0] = 1``.

    Parameters
    ----------
    problem : Problem
    family : Family
    params : mapping
        The family's parameters (floats or casadi scalars).
    discrete : bool
        Discrete (``x = z^-1``) or continuous (``x = s``).
    """
    b = discrete_blocks(problem, family, params, discrete)
    num = feedback_numerator(problem, b)
    den = pmul(b.v_den, psub(b.q_den, b.a_num))
    n = max(len(num), len(den))
    num, den = num + [0.0] * (n - len(num)), den + [0.0] * (n - len(den))
    if discrete:
        d0 = den[0]
        num, den = [c / d0 for c in num], [c / d0 for c in den]
    return num, den


def _tf_polys(tf: tuple[np.ndarray, np.ndarray], discrete: bool) -> tuple[list, list]:
    """(num, den) of a SISO transfer function (descending powers), ascending in x (z^-1 or s)."""
    num, den = (np.asarray(p, float) for p in tf)
    if not discrete:
        return list(num[::-1]), list(den[::-1])
    n = len(den) - 1
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    return list(num / den[0]), list(den / den[0])


def plant_polys(problem: Problem, discrete: bool = True) -> tuple[tuple[list, list], tuple[list, list]]:
    """Plant ``theta/u`` and ``theta/(-tau_l)`` as (num, den) in x."""
    pu, pd = problem.plant_polys(discrete)
    return _tf_polys(pu, discrete), _tf_polys(pd, discrete)


def char_poly(problem: Problem, k_polys: tuple[list, list], discrete: bool = True) -> list:
    """Closed-loop characteristic polynomial ``dP*dK + x^d*nP*nK`` in x.

    In discrete time it is monic in z: ``c[0] = 1``, roots ``z`` of
    ``sum(c[k]*z^(n-k))``.
    """
    (n_p, d_p), _ = plant_polys(problem, discrete)
    n_k, d_k = k_polys
    delay = [0.0] * problem.implementation.delay + [1.0] if discrete else [1.0]
    return padd(pmul(d_p, d_k), pmul(delay, pmul(n_p, n_k)))


def bilinear_char_poly(c: list) -> list:
    """Map a z^-1 characteristic polynomial to the bilinear plane.

    With ``z = (1 + a)/(1 - a)`` (``a = w*ts/2``, Tustin's pseudo-frequency),
    roots inside the unit circle map to ``Re(a) < 0``, so a Hurwitz test on
    the result is an exact Schur test on ``c``. For monic ``c`` the result is
    ``(1-a)^n * p_z(z)``: positive at ``a = 0`` and leading when stable.
    """
    # x = z^-1 = (1 - a)/(1 + a)
    return mobius(c, -1.0, 1.0, 1.0, 1.0)


@dataclass(frozen=True)
class Maps:
    """Closed-loop frequency responses (complex) at ``omega`` [rad/s]."""

    omega: np.ndarray
    disturbance: np.ndarray  # theta/tau_l  [rad/Nm]
    noise: np.ndarray  # theta/eps = -T
    torque_noise: np.ndarray  # u/eps = -K*S  [Nm/rad]
    sensitivity: np.ndarray  # S
    complementary: np.ndarray  # T
    loop: np.ndarray  # L
    controller: np.ndarray  # K

    def db(self, name: str) -> np.ndarray:
        """Magnitude of one map in dB (-inf where it vanishes, without a warning)."""
        with np.errstate(divide="ignore"):
            return 20 * np.log10(np.abs(getattr(self, name)))


@dataclass(frozen=True)
class Margins:
    """Classical margins of the loop gain.

    ``gain_margin_db`` is the upper gain margin (how much the loop gain may
    grow), ``gain_margin_low_db`` the lower one (how much it may shrink, <= 0;
    the observer's integral action makes the loop conditionally stable).
    """

    gain_margin_db: float
    gain_margin_low_db: float
    phase_margin_deg: float
    crossover_rad_s: float
    phase_crossovers_rad_s: tuple = ()  # where L crosses (-1, 0): the upper gain margin is read there
    gain_crossovers_rad_s: tuple = ()  # where |L| = 1: the phase margin is read there


class AxisPolynomials:
    """Real polynomials in a frequency variable on the unit circle or the imaginary axis.

    Discrete time (``x = e^{-jwT}``): the variable is ``c = cos(wT)`` and the
    polynomials are Chebyshev series; continuous time (``x = jw``): the
    variable is ``w/scale`` and they are power series. For real polynomials
    ``P``, ``Q`` in x, ``Re(P*conj(Q))`` and ``|P|^2`` are polynomials in the
    variable, and so is ``Im(P*conj(Q))`` divided by ``sin(wT)`` (by nothing
    in continuous time); their real roots are frequencies.

    Parameters
    ----------
    discrete : bool
    ts : float
        Sampling period [s] (discrete time).
    scale : float
        Frequency scale [rad/s] of the continuous variable (conditioning only).
    """

    def __init__(self, discrete: bool, ts: float, scale: float = 1.0):
        self.discrete, self.ts, self.scale = bool(discrete), float(ts), float(scale)
        self.kind = np.polynomial.Chebyshev if self.discrete else np.polynomial.Polynomial

    def product(self, p, q, imaginary: bool = True):
        """``(Re, Im)`` of ``P*conj(Q)`` on the axis (Im divided by ``sin(wT)`` in discrete time).

        Without ``imaginary``, ``(Re, None)``.
        """
        p, q = np.asarray(p, float), np.asarray(q, float)
        if not self.discrete:
            k = np.arange(max(len(p), len(q)))
            jk = (1j**k) * self.scale**k
            pc = np.concatenate([p, np.zeros(len(k) - len(p))]) * jk
            qc = np.concatenate([q, np.zeros(len(k) - len(q))]) * jk
            pr, pi, qr, qi = (self.kind(v) for v in (pc.real, pc.imag, qc.real, qc.imag))
            return pr * qr + pi * qi, (pi * qr - pr * qi if imaginary else None)
        # P(x)*Q(1/x) = sum h_k x^k, k = -(len(q)-1) .. len(p)-1; x^k = cos(k wT) - j sin(k wT)
        h, m = np.convolve(p, q[::-1]), len(q) - 1
        n = max(len(p), len(q))
        hk = np.zeros(2 * n + 1)  # hk[n + k] = h_k
        hk[n - m : n - m + len(h)] = h
        pos, neg = hk[n:], hk[n::-1]
        re = np.concatenate([[pos[0]], pos[1:] + neg[1:]])
        if not imaginary:
            return self.kind(re), None
        # -Im/sin(wT) = sum_{k>=1} (h_k - h_-k) U_{k-1}(c); U_j = 2*(T_j + T_{j-2} + ...), T_0 once
        u = pos[1:] - neg[1:]
        im = np.zeros(n)
        for j, uj in enumerate(u):
            im[j % 2 : j + 1 : 2] += 2.0 * uj
            if j % 2 == 0:
                im[0] -= uj
        return self.kind(re), self.kind(-im)

    def square(self, p):
        """``|P|^2`` on the axis."""
        return self.product(p, p, imaginary=False)[0]

    def stationary(self, a, b):
        """``A'*B - A*B'``: its real roots are the stationary points of ``A/B`` on the axis."""
        m = np.polynomial.chebyshev if self.discrete else np.polynomial.polynomial
        der, mul, sub = (m.chebder, m.chebmul, m.chebsub) if self.discrete else (m.polyder, m.polymul, m.polysub)
        return self.kind(sub(mul(der(a.coef), b.coef), mul(a.coef, der(b.coef))))

    def omega(self, v: np.ndarray) -> np.ndarray:
        """Frequencies [rad/s] of real values of the variable."""
        v = np.asarray(v, float)
        return np.arccos(np.clip(v, -1.0, 1.0)) / self.ts if self.discrete else v * self.scale

    def roots(self, poly, lo: float, hi: float, slack: float = 0.05) -> np.ndarray:
        """Frequencies in ``[lo, hi]`` of the (near-)real roots of ``poly``.

        Roots within ``slack`` of the real axis count (a real double root may
        come out as a complex pair); they are candidates to be checked on the
        exact response, not results.
        """
        c = np.asarray(poly.coef, float)
        scale = np.max(np.abs(c)) if c.size else 0.0
        if not np.isfinite(scale) or scale == 0.0:
            return np.zeros(0)
        c = np.trim_zeros(c / scale, "b")
        if c.size < 2:
            return np.zeros(0)
        r = np.polynomial.chebyshev.chebroots(c) if self.discrete else np.polynomial.polynomial.polyroots(c)
        if self.discrete:
            r = r[(np.abs(r.imag) <= slack) & (np.abs(r.real) <= 1.0 + slack)]
        else:
            r = r[(np.abs(r.imag) <= slack * np.abs(r)) & (r.real > 0)]
        w = self.omega(r.real)
        return np.sort(w[(w >= lo) & (w <= hi) & (w > 0)])

    def poles(self, den) -> tuple[np.ndarray, np.ndarray]:
        """``place`` of the roots of ``den`` (ascending in x)."""
        den = np.trim_zeros(np.asarray(den, float), "b")
        if den.size < 2:
            return np.zeros(0), np.zeros(0)
        r = np.polynomial.polynomial.polyroots(den)
        return self.place(1.0 / r[np.abs(r) > 0] if self.discrete else r)

    def place(self, poles) -> tuple[np.ndarray, np.ndarray]:
        """``(frequency, distance to the axis)`` [rad/s] of poles (z in discrete time, s in continuous).

        A pole ``z`` gives ``|angle(z)|/T`` and ``|ln|z||/T``; a pole ``s``
        gives ``|Im s|`` and ``|Re s|``.
        """
        p = np.asarray(poles, complex).ravel()
        if not self.discrete:
            return np.abs(p.imag), np.abs(p.real)
        p = p[np.abs(p) > 0]
        return np.abs(np.angle(p)) / self.ts, np.abs(np.log(np.abs(p))) / self.ts


class _ClosedLoop:
    """Analysis shared by every closed loop: needs ``problem``, ``discrete`` and ``k_polys``."""

    @property
    def dt(self):
        """Sampling period for python-control (``0`` for continuous)."""
        return self.problem.implementation.ts if self.discrete else 0

    def _x(self, omega: np.ndarray) -> np.ndarray:
        omega = np.asarray(omega, dtype=float)
        return np.exp(-1j * omega * self.problem.implementation.ts) if self.discrete else 1j * omega

    def controller(self) -> control.TransferFunction:
        """K as a python-control system: ``u = -K*theta_m`` (plus feedforward)."""
        return _to_tf(*self.k_polys, self.dt)

    def plant(self) -> tuple[control.TransferFunction, control.TransferFunction]:
        """``(theta/u including the delay, theta/(-tau_l))``."""
        import control

        pu, pd = self.problem.plant_systems(self.discrete)
        if self.discrete and self.problem.implementation.delay:
            pu = pu * control.tf([1.0], [1.0] + [0.0] * self.problem.implementation.delay, self.dt)
        return pu, pd

    def loop_gain(self) -> control.TransferFunction:
        """L = z^-d*P*K."""
        return self.plant()[0] * self.controller()

    def closed_loop(self) -> control.StateSpace:
        """Closed loop ``[tau_l, eps] -> [theta, u]``, state space (python-control interconnection)."""
        import control

        k = control.ss(-self.controller(), inputs=["theta_m"], outputs=["u"], name="controller")
        return self._interconnect(k, [])

    def _interconnect(self, k: control.StateSpace, references: list[str]) -> control.StateSpace:
        """Plant, delay and encoder around the controller ``k`` (inputs ``theta_m`` and ``references``)."""
        import control

        dt = self.dt
        plant = self.problem.plant_realisation(self.discrete)
        plant = control.ss(
            plant.A, plant.B, plant.C, plant.D, dt, inputs=["u_applied", "tau_l"], outputs=["theta"], name="plant"
        )
        d = self.problem.implementation.delay if self.discrete else 0
        hold = control.tf([1.0], [1.0] + [0.0] * d, dt) if d else control.tf([1.0], [1.0], dt)
        hold = control.ss(hold, inputs=["u"], outputs=["u_applied"], name="delay")
        sensor = control.summing_junction(["theta", "eps"], "theta_m", dt=dt, name="encoder")
        inputs = [*references, "tau_l", "eps"]
        return control.interconnect(
            [plant, hold, sensor, k],
            inplist=inputs,
            outlist=["theta", "u"],
            dt=dt,
            inputs=inputs,
            outputs=["theta", "u"],
            name="closed_loop",
        )

    def closed_loop_poles(self) -> np.ndarray:
        """Closed-loop poles: eigenvalues of the state-space interconnection (as ``closed_loop().poles()``).

        The plant's realisation (exactly ZOH-discretised), the delay as a
        shift register and K in controllable canonical form, closed in numpy:
        the product P*K as one transfer function has high-order factors near
        z = 1 whose roots are ill-conditioned, the state space does not.
        """
        sys = self.problem.plant_realisation(self.discrete)
        ap, bp, cp, dp = (np.asarray(m, float) for m in (sys.A, sys.B[:, :1], sys.C, sys.D[:, :1]))
        num, den = (np.asarray(p, float) for p in self.k_polys)
        if not self.discrete:  # ascending in s: to descending, monic
            num, den = num[::-1], den[::-1]
        k = len(den) - 1
        num, den = num / den[0], den / den[0]  # descending powers, den[0] = 1
        ak = np.zeros((k, k))
        ak[0, :] = -den[1:]
        ak[np.arange(1, k), np.arange(k - 1)] = 1.0
        bk = np.zeros((k, 1))
        if k:
            bk[0, 0] = 1.0
        ck = (num[1:] - num[0] * den[1:])[None, :]
        dk = num[0]
        d = self.problem.implementation.delay if self.discrete else 0
        # states [plant, delay line, controller]; u = -(ck xk + dk theta), theta = cp xp + dp u_applied
        n_p = ap.shape[0]
        n = n_p + d + k
        a = np.zeros((n, n))
        a[:n_p, :n_p] = ap
        if d:
            a[:n_p, n_p + d - 1 : n_p + d] = bp  # u_applied = last register
            theta_x = cp  # theta = cp xp + dp r_d
            a[n_p + 1 : n_p + d, n_p : n_p + d - 1] = np.eye(d - 1)
            # r_1' = u = -(ck xk + dk (cp xp + dp r_d))
            a[n_p, :n_p] = -dk * theta_x[0]
            a[n_p, n_p + d - 1] += -dk * dp[0, 0]
            a[n_p, n_p + d :] = -ck[0]
            # controller: xk' = ak xk + bk theta
            a[n_p + d :, :n_p] = bk @ cp
            a[n_p + d :, n_p + d - 1 : n_p + d] += bk * dp[0, 0]
            a[n_p + d :, n_p + d :] = ak
        else:
            # u = -(ck xk + dk cp xp)/(1 + dk dp): the algebraic loop through the plant's feed-through
            g = 1.0 / (1.0 + dk * dp[0, 0])
            u_x, u_k = -g * dk * cp, -g * ck  # u as a row over [xp], [xk]
            a[:n_p, :n_p] += bp @ u_x
            a[:n_p, n_p:] = bp @ u_k
            theta_x, theta_k = cp + dp @ u_x, dp @ u_k
            a[n_p:, :n_p] = bk @ theta_x
            a[n_p:, n_p:] = ak + bk @ theta_k
        return np.linalg.eigvals(a) if n else np.zeros(0, complex)

    @cached_property
    def plant_polys(self) -> tuple[tuple[list, list], tuple[list, list]]:
        """Plant ``theta/u`` and ``theta/(-tau_l)`` as (num, den) in x."""
        return plant_polys(self.problem, self.discrete)

    @cached_property
    def _factors(self) -> np.ndarray:
        """Rows ``n_p, d_p, n_d, d_d, n_k, d_k`` (ascending in x, zero-padded): what ``response`` evaluates."""
        (n_p, d_p), (n_d, d_d) = self.plant_polys
        polys = [np.asarray(c, float) for c in (n_p, d_p, n_d, d_d, *self.k_polys)]
        out = np.zeros((len(polys), max(len(c) for c in polys)))
        for row, c in zip(out, polys, strict=True):
            row[: len(c)] = c
        return out

    def response(self, omega) -> Maps:
        """All closed-loop maps at ``omega`` [rad/s], finite and > 0 (ValueError otherwise: at 0 the maps are
        0/0 in their factors; above Nyquist a discrete loop's maps repeat)."""
        try:
            w = np.asarray(omega, float)
        except (TypeError, ValueError):
            raise TypeError(f"omega must be frequencies in rad/s, got {type(omega).__name__} {omega!r}") from None
        if not np.all(np.isfinite(w) & (w > 0)):
            raise ValueError("omega must be finite and > 0 [rad/s]: at 0 the maps are 0/0 (take a small frequency)")
        return Maps(w, *self.map_values(w, MAP_NAMES))  # Maps' fields in this order

    def map_values(self, omega, names: Sequence[str], where: Sequence | None = None) -> tuple[np.ndarray, ...]:
        """Some maps of ``response`` at ``omega`` [rad/s], computing only what they need.

        The same arithmetic as ``response`` (which is built on it), element
        by element, so the same values bit for bit. ``names`` are of
        ``MAP_NAMES``. With ``where`` (one index array into the 1-D
        ``omega`` per name), map ``names[i]`` is returned at
        ``omega[where[i]]`` only: the factors every map shares are evaluated
        once over ``omega``, the disturbance's own factors and each map's
        last steps only where it is asked for (the certification evaluates
        several maps, each at its own frequencies, in one call).
        """
        x = self._x(omega)
        shape = x.shape
        x = x.ravel()
        full = where is None
        if full:
            where = [slice(None)] * len(names)
        rows = horner(self._factors[[0, 1, 4, 5]], x)
        n_p, d_p, n_k, d_k = rows
        delay = x**self.problem.implementation.delay if self.discrete else 1.0
        k = n_k / d_k
        ell = n_p / d_p * delay * k
        s = 1.0 / (1.0 + ell) if set(names) - {"loop", "controller"} else None

        def disturbance(i):
            n_d, d_d = horner(self._factors[2:4], x[i])
            return -(n_d / d_d) * s[i]

        make = {
            "disturbance": disturbance,
            "noise": lambda i: -ell[i] * s[i],
            "torque_noise": lambda i: -k[i] * s[i],
            "sensitivity": lambda i: s[i],
            "complementary": lambda i: ell[i] * s[i],
            "loop": lambda i: ell[i],
            "controller": lambda i: k[i],
        }
        out = tuple(make[n](i) for n, i in zip(names, where, strict=True))
        return tuple(v.reshape(shape) for v in out) if full else out

    @cached_property
    def plant_poles(self) -> np.ndarray:
        """The plant's poles (z, or s in continuous time) from its realisation.

        ``exp(s*T)`` of the continuous eigenvalues (exact under the ZOH);
        accurate near ``z = 1``, where the roots of the plant's polynomials in
        x are not.
        """
        sys = self.problem.plant.realisation(self.problem.nominal.ktn)
        lam = np.linalg.eigvals(sys.A) if sys.A.size else np.zeros(0, complex)
        return np.exp(lam * self.problem.implementation.ts) if self.discrete and not sys.dt else lam

    def map_polys(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """One map of ``response`` (magnitude; ``loop`` exactly) as ``(num, den)`` in x.

        Products of the plant's and the controller's polynomials, not
        cancelled, so their roots include the cancelled pairs; the magnitude
        on the axis is that of the map. ``name`` is one of ``MAP_NAMES``.
        """
        if name not in MAP_NAMES:
            raise ValueError(f"map {name!r}: one of {', '.join(MAP_NAMES)}")
        (n_p, d_p), (n_d, d_d) = self.plant_polys
        n_k, d_k = self.k_polys
        if name == "controller":
            return np.asarray(n_k, float), np.asarray(d_k, float)
        delay = [0.0] * self.problem.implementation.delay + [1.0] if self.discrete else [1.0]
        ell, ell_den = pmul(delay, pmul(n_p, n_k)), pmul(d_p, d_k)
        if name == "loop":
            return np.asarray(ell, float), np.asarray(ell_den, float)
        char = padd(ell_den, ell)
        if name == "disturbance":
            num, den = pmul(n_d, ell_den), pmul(d_d, char)
        elif name == "torque_noise":
            num, den = pmul(n_k, d_p), char
        else:
            num, den = {"noise": ell, "sensitivity": ell_den, "complementary": ell}[name], char
        return np.asarray(num, float), np.asarray(den, float)

    def axis_polynomials(self, scale: float = 1.0) -> AxisPolynomials:
        """Polynomials on this loop's frequency axis (see ``AxisPolynomials``)."""
        return AxisPolynomials(self.discrete, self.problem.implementation.ts, scale)

    def crossing_candidates(self, lo: float, hi: float) -> np.ndarray:
        """Frequencies in ``[lo, hi]`` that separate every crossing of L.

        The near-real roots of ``Im(N*conj(D))`` (phase crossings) and
        ``|N|^2 - |D|^2`` (gain crossings) for ``L = N/D``, each with points at
        relative offsets 1e-12, 1e-9 and 1e-6 on either side, and a fine
        stencil across every lightly damped pole of L (within 1e-2 of the axis,
        relative to its frequency; the roots of D and the plant's poles from
        its realisation). Added to a bracketing grid, consecutive
        points hold at most one crossing unless the roots are off by more than
        these offsets.
        """
        num, den = self.map_polys("loop")
        axis = self.axis_polynomials(math.sqrt(lo * hi) if lo > 0 else hi)
        re_im = axis.product(num, den)[1]
        gain = axis.square(num) - axis.square(den)
        roots = np.concatenate([axis.roots(re_im, lo, hi), axis.roots(gain, lo, hi)])
        offsets = np.array([1e-12, -1e-12, 1e-9, -1e-9, 1e-6, -1e-6])
        points = [(roots[:, None] * (1.0 + offsets)).ravel()]
        plant = axis.place(self.plant_poles)
        w_p, sigma = (np.concatenate(x) for x in zip(axis.poles(den), plant, strict=True))
        keep = (w_p >= lo) & (w_p <= hi) & (sigma <= 1e-2 * w_p)
        if keep.any():
            width = np.maximum(sigma[keep], 1e-12 * w_p[keep])
            points.append((w_p[keep, None] + width[:, None] * np.linspace(-8.0, 8.0, 33)).ravel())
        w = np.concatenate(points)
        return np.unique(w[(w >= lo) & (w <= hi)])

    @cached_property
    def char_poly(self) -> list:
        """Characteristic polynomial in x (see ``char_poly``)."""
        return char_poly(self.problem, self.k_polys, self.discrete)

    def poles(self) -> np.ndarray:
        """Closed-loop poles (z or s), from the characteristic polynomial."""
        c = np.asarray(self.char_poly, dtype=float)
        return np.roots(c) if self.discrete else np.roots(c[::-1])

    def is_stable(self) -> bool:
        """Every pole strictly inside the unit circle (left half-plane)."""
        p = self.poles()
        return bool(np.all(np.abs(p) < 1.0)) if self.discrete else bool(np.all(p.real < 0))

    def margins(self, omega=None, gain=None) -> Margins:
        """Gain and phase margins of L from its exact frequency response.

        Crossings are bracketed on ``omega`` (default: 4000 log-spaced points
        up to Nyquist) joined with ``crossing_candidates`` over its range (the
        crossings as roots of polynomials on the axis, so none is missed
        between grid points) and refined by vectorised bisection to 1e-15
        (relative) on the exact response. The upper gain margin
        is the smallest factor > 1 the loop gain may grow by, the lower the
        largest factor < 1 it may shrink by (``-inf`` if none); the phase
        margin is the one of smallest magnitude over the gain crossings.
        ``gain`` is L at ``omega`` if the caller has it (``map_values``'
        ``"loop"``; the certification does), else it is evaluated here.
        """
        top = self.problem.implementation.nyquist * (1.0 if self.discrete else 100.0)
        omega = np.geomspace(1e-2, top, 4000) if omega is None else np.asarray(omega, float).ravel()

        def loop_gain(w):
            return self.map_values(w, ("loop",))[0]

        extra = self.crossing_candidates(float(omega.min()), float(omega.max()))
        gain = loop_gain(omega) if gain is None else np.asarray(gain).ravel()
        # the sorted union of the grid and the candidates, with L at each point
        w = np.concatenate([omega, extra])
        order = np.argsort(w, kind="stable")
        w, v = w[order], np.concatenate([gain, loop_gain(extra)])[order]
        keep = np.concatenate([[True], w[1:] != w[:-1]])
        omega, resp = w[keep], v[keep]
        # brackets of sign changes: kind 0 phase crossings (Im L), kind 1 gain crossings (|L| - 1)
        lo, hi, kind = [], [], []
        for k, f in enumerate((resp.imag, np.abs(resp) - 1.0)):
            i = np.flatnonzero(np.sign(f[:-1]) * np.sign(f[1:]) < 0)
            lo.append(omega[i])
            hi.append(omega[i + 1])
            kind.append(np.full(i.size, k))
        w = _bisect_crossings(loop_gain, *(np.concatenate(x) for x in (lo, hi, kind)))
        value = loop_gain(w) if w.size else np.zeros(0, complex)
        kind = np.concatenate(kind)
        phase = value[(kind == 0) & (value.real < 0)]
        gms = list(-20 * np.log10(np.abs(phase.real)))
        pm = np.degrees(np.angle(value[kind == 1])) + 180.0
        pms = list(np.where(pm > 180.0, pm - 360.0, pm))
        wgs = list(w[kind == 1])
        gms = np.array(gms)
        upper, lower = gms[gms > 0], gms[gms < 0]
        i = int(np.argmin(np.abs(pms))) if pms else None
        on_axis = (kind == 0) & (value.real < 0) & (value.real > -1)
        return Margins(
            float(upper.min()) if upper.size else math.inf,
            float(lower.max()) if lower.size else -math.inf,
            float(pms[i]) if i is not None else math.inf,
            float(wgs[i]) if i is not None else math.nan,
            tuple(float(x) for x in w[on_axis]),
            tuple(float(x) for x in wgs),
        )


@dataclass(frozen=True)
class Loop(_ClosedLoop):
    """The closed loop of one observer design on one problem.

    Parameters
    ----------
    problem : Problem
    family : str or Family
    params : mapping of str to float
        The family's parameters [rad/s, rad^2/s^2, Nm s/rad].
    discrete : bool
        The discrete loop that runs (default), or the paper's continuous one.

    Examples
    --------
    The paper's proposed setting: at low frequency ``|theta/tau_l|`` tends to
    ``w/(Jn*Kp*g_dis)`` in the continuous loop; the discrete loop's margins:

    >>> import numpy as np
    >>> import dobopt
    >>> params = {"g_v": 500.0, "g_dis": 1200.0}
    >>> ideal = dobopt.Loop(dobopt.Problem(), "first-order", params, discrete=False)
    >>> w = 0.1
    >>> print(f"{abs(ideal.response([w]).disturbance[0]):.5e} vs {w / (2.72e-5 * 1600.0 * 1200.0):.5e} rad/Nm")
    1.91481e-03 vs 1.91483e-03 rad/Nm
    >>> m = dobopt.Loop(dobopt.Problem(), "first-order", params).margins()
    >>> print(f"GM {m.gain_margin_db:.2f} dB, PM {m.phase_margin_deg:.2f} deg")
    GM 16.33 dB, PM 24.05 deg
    """

    problem: Problem
    family: Family | str
    params: Mapping[str, float]
    discrete: bool = True

    def __post_init__(self):
        check_type("problem", self.problem, Problem, "a dobopt.Problem")
        check_type("family", self.family, (str, Family), f"a family name ({', '.join(FAMILIES)}) or a dobopt.Family")
        check_type("params", self.params, Mapping, "a mapping of parameter names to values")
        check_type("discrete", self.discrete, bool, "True or False")
        fam = get_family(self.family) if isinstance(self.family, str) else self.family
        object.__setattr__(self, "family", fam)
        object.__setattr__(self, "params", fam.check_params(self.params, self.problem.implementation))

    @cached_property
    def k_polys(self) -> tuple[list, list]:
        """(num, den) of K in x."""
        return controller_polys(self.problem, self.family, self.params, self.discrete)

    @cached_property
    def blocks(self) -> DiscreteBlocks:
        """The observer's discretised blocks (the simulator runs these)."""
        return discrete_blocks(self.problem, self.family, self.params, self.discrete)

    def controller(self, reference: str | None = None) -> control.TransferFunction | control.StateSpace:
        """K as a python-control system, or the controller with its reference inputs.

        Parameters
        ----------
        reference : str, optional
            None: ``K`` (``u = -K*theta_m``), a transfer function. ``"exact"``,
            ``"backward"`` or ``"position"``: the controller as it runs, a
            state space ``[theta_m, theta_cmd, ...] -> u`` with the reference's
            derivatives given or formed so (``dobopt.tracking``).
        """
        if reference is None:
            return super().controller()
        from .tracking import reference_controller  # it builds on the simulator's realisation

        return reference_controller(self, reference)

    def closed_loop(self, reference: str | None = None) -> control.StateSpace:
        """Closed loop ``[theta_cmd, ..., tau_l, eps] -> [theta, u]``, discrete state space.

        Parameters
        ----------
        reference : str, optional
            None: ``[tau_l, eps] -> [theta, u]`` (no reference). ``"exact"``:
            inputs ``[theta_cmd, theta_cmd_dot, theta_cmd_ddot, tau_l, eps]``
            [rad, rad/s, rad/s^2, Nm, rad], the derivatives given as the
            simulator and the exported step take them; ``"backward"``: inputs
            ``[theta_cmd, tau_l, eps]``, the derivatives by backward
            differences of ``theta_cmd``; ``"position"``: the same inputs, the
            derivatives zero (a set point). See ``dobopt.tracking``.

        Examples
        --------
        >>> import control
        >>> import dobopt
        >>> loop = dobopt.Loop(dobopt.Problem(), "first-order", {"g_v": 500.0, "g_dis": 1200.0})
        >>> cl = loop.closed_loop(reference="position")
        >>> cl.input_labels, cl.output_labels
        (['theta_cmd', 'tau_l', 'eps'], ['theta', 'u'])
        >>> step = control.step_response(cl, loop.dt * 500, input=0, output=0)  # theta_cmd -> theta
        >>> print(f"theta at 100 ms: {step.outputs[-1]:.3f} rad, overshoot: {step.outputs.max() > 1.0}")
        theta at 100 ms: 0.899 rad, overshoot: False
        """
        if reference is None:
            return super().closed_loop()
        from .tracking import reference_inputs

        return self._interconnect(self.controller(reference), reference_inputs(reference))


@dataclass(frozen=True)
class ControllerLoop(_ClosedLoop):
    """The closed loop of any controller ``u = -K*theta_m`` on a problem.

    Parameters
    ----------
    problem : Problem
    num, den : sequence of float
        K's numerator and denominator, ascending in x (z^-1, or s if not
        ``discrete``).
    discrete : bool
    """

    problem: Problem
    num: tuple
    den: tuple
    discrete: bool = True

    def __post_init__(self):
        check_type("problem", self.problem, Problem, "a dobopt.Problem")
        num, den = (
            tuple(
                check_range(f"{name}[{i}]", c)
                for i, c in enumerate(check_type(name, p, (Sequence, np.ndarray), "a sequence of numbers"))
            )
            for name, p in (("num", self.num), ("den", self.den))
        )
        if not all(np.isfinite(num + den)) or not any(den):
            raise ValueError("controller: coefficients must be finite and the denominator nonzero")
        n = max(len(num), len(den))
        object.__setattr__(self, "num", num + (0.0,) * (n - len(num)))
        object.__setattr__(self, "den", den + (0.0,) * (n - len(den)))

    @property
    def k_polys(self) -> tuple[list, list]:
        return list(self.num), list(self.den)


def _bisect_crossings(loop_gain, lo: np.ndarray, hi: np.ndarray, kind: np.ndarray) -> np.ndarray:
    """Zeros of ``Im L`` (``kind`` 0) or ``|L| - 1`` (``kind`` 1) in brackets ``[lo, hi]`` with a sign change.

    Every bracket is cut into 16 per round, all in one response evaluation,
    keeping the first part with a sign change, until its width is 1e-15 of
    its frequency. Returns the midpoints.
    """
    if lo.size == 0:
        return lo
    rows, cuts = np.arange(lo.size), np.linspace(0.0, 1.0, 17)
    phase = (kind == 0)[:, None]
    ratio = float(np.max((hi - lo) / lo))
    for _ in range(max(int(math.ceil(math.log(max(ratio, 1.0) / 1e-15, 16.0))), 0)):
        w = lo[:, None] + (hi - lo)[:, None] * cuts
        ell = loop_gain(w.ravel()).reshape(w.shape)
        sign = np.sign(np.where(phase, ell.imag, np.abs(ell) - 1.0))
        j = np.argmax(sign[:, :-1] * sign[:, 1:] <= 0, axis=1)
        lo, hi = w[rows, j], w[rows, j + 1]
    return 0.5 * (lo + hi)


def horner(coeffs: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``sum_k coeffs[i, k] * x**k`` for every row ``i`` (Horner, in place): shape ``(rows, *x.shape)``.

    ``x`` is one array of points for every row (1-D) or a row of points per
    row (2-D). Bit for bit the value of
    ``numpy.polynomial.polynomial.polyval(x, coeffs[i])``, leading zeros
    included, in one pass over all rows.
    """
    coeffs = np.asarray(coeffs, float)
    x = np.asarray(x)
    out = np.empty(np.broadcast_shapes((coeffs.shape[0], 1), x.shape), complex)
    out[...] = coeffs[:, -1:]
    for k in range(coeffs.shape[1] - 2, -1, -1):
        out *= x
        out += coeffs[:, k : k + 1]
    return out


def _to_tf(num: list, den: list, dt) -> control.TransferFunction:
    """python-control system from ascending polynomials in x (z^-1 or s)."""
    import control

    num, den = np.asarray(num, float), np.asarray(den, float)
    if dt:  # ascending in z^-1 is descending in z, same length
        return control.tf(num, den, dt)
    return control.tf(num[::-1], den[::-1])
