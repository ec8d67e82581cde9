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
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property

import control
import numpy as np
from scipy.optimize import brentq

from .checks import check_range, check_type
from .model import Problem
from .observers import FAMILIES, Family, get_family
from .poly import mobius, padd, pmul, pscale, psub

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
]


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


def _tf_polys(sys: control.TransferFunction, discrete: bool) -> tuple[list, list]:
    """(num, den) of a SISO transfer function, ascending in x (z^-1 or s)."""
    num = np.atleast_1d(np.squeeze(sys.num[0][0])).astype(float)
    den = np.atleast_1d(np.squeeze(sys.den[0][0])).astype(float)
    if not discrete:
        return list(num[::-1]), list(den[::-1])
    n = len(den) - 1
    num = np.concatenate([np.zeros(n + 1 - len(num)), num])
    return list(num / den[0]), list(den / den[0])


def plant_polys(problem: Problem, discrete: bool = True) -> tuple[tuple[list, list], tuple[list, list]]:
    """Plant ``theta/u`` and ``theta/(-tau_l)`` as (num, den) in x."""
    pu, pd = problem.plant_systems(discrete)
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
        pu, pd = self.problem.plant_systems(self.discrete)
        if self.discrete and self.problem.implementation.delay:
            pu = pu * control.tf([1.0], [1.0] + [0.0] * self.problem.implementation.delay, self.dt)
        return pu, pd

    def loop_gain(self) -> control.TransferFunction:
        """L = z^-d*P*K."""
        return self.plant()[0] * self.controller()

    def closed_loop(self) -> control.StateSpace:
        """Closed loop ``[tau_l, eps] -> [theta, u]``, state space (python-control interconnection)."""
        dt = self.dt
        plant = self.problem.plant_state_space(self.discrete)
        plant = control.ss(
            plant.A, plant.B, plant.C, plant.D, dt, inputs=["u_applied", "tau_l"], outputs=["theta"], name="plant"
        )
        d = self.problem.implementation.delay if self.discrete else 0
        hold = control.tf([1.0], [1.0] + [0.0] * d, dt) if d else control.tf([1.0], [1.0], dt)
        hold = control.ss(hold, inputs=["u"], outputs=["u_applied"], name="delay")
        sensor = control.summing_junction(["theta", "eps"], "theta_m", dt=dt, name="encoder")
        k = control.ss(-self.controller(), inputs=["theta_m"], outputs=["u"], name="controller")
        return control.interconnect(
            [plant, hold, sensor, k],
            inplist=["tau_l", "eps"],
            outlist=["theta", "u"],
            dt=dt,
            inputs=["tau_l", "eps"],
            outputs=["theta", "u"],
            name="closed_loop",
        )

    @cached_property
    def plant_polys(self) -> tuple[tuple[list, list], tuple[list, list]]:
        """Plant ``theta/u`` and ``theta/(-tau_l)`` as (num, den) in x."""
        return plant_polys(self.problem, self.discrete)

    def response(self, omega) -> Maps:
        """All closed-loop maps at ``omega`` [rad/s]."""
        x = self._x(omega)
        pv = np.polynomial.polynomial.polyval
        (n_p, d_p), (n_d, d_d) = self.plant_polys
        delay = x**self.problem.implementation.delay if self.discrete else 1.0
        p = pv(x, n_p) / pv(x, d_p) * delay
        pdist = pv(x, n_d) / pv(x, d_d)
        k = pv(x, self.k_polys[0]) / pv(x, self.k_polys[1])
        ell = p * k
        s = 1.0 / (1.0 + ell)
        return Maps(np.asarray(omega, float), -pdist * s, -ell * s, -k * s, s, ell * s, ell, k)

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

    def margins(self, omega=None) -> Margins:
        """Gain and phase margins of L from its exact frequency response.

        Crossings are bracketed on ``omega`` (default: 4000 log-spaced points
        up to Nyquist) and refined with Brent's method. The upper gain margin
        is the smallest factor > 1 the loop gain may grow by, the lower the
        largest factor < 1 it may shrink by (``-inf`` if none); the phase
        margin is the one of smallest magnitude over the gain crossings.
        """
        top = self.problem.implementation.nyquist * (1.0 if self.discrete else 100.0)
        omega = np.geomspace(1e-2, top, 4000) if omega is None else np.asarray(omega, float)

        def ell(w):
            return self.response(np.atleast_1d(w)).loop[0]

        resp = self.response(omega).loop
        gms, pms, wgs = [], [], []
        im = resp.imag
        for i in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
            w = brentq(lambda v: ell(v).imag, omega[i], omega[i + 1], xtol=1e-12 * omega[i])
            value = ell(w)
            if value.real < 0:
                gms.append(-20 * math.log10(abs(value.real)))
        mag = np.abs(resp) - 1.0
        for i in np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)[0]:
            w = brentq(lambda v: abs(ell(v)) - 1.0, omega[i], omega[i + 1], xtol=1e-12 * omega[i])
            pm = math.degrees(np.angle(ell(w))) + 180.0
            pms.append(pm - 360.0 if pm > 180.0 else pm)
            wgs.append(w)
        gms = np.array(gms)
        upper, lower = gms[gms > 0], gms[gms < 0]
        i = int(np.argmin(np.abs(pms))) if pms else None
        return Margins(
            float(upper.min()) if upper.size else math.inf,
            float(lower.max()) if lower.size else -math.inf,
            float(pms[i]) if i is not None else math.inf,
            float(wgs[i]) if i is not None else math.nan,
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


def _to_tf(num: list, den: list, dt) -> control.TransferFunction:
    """python-control system from ascending polynomials in x (z^-1 or s)."""
    num, den = np.asarray(num, float), np.asarray(den, float)
    if dt:  # ascending in z^-1 is descending in z, same length
        return control.tf(num, den, dt)
    return control.tf(num[::-1], den[::-1])
