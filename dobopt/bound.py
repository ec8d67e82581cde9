"""Limits of performance: the best any LTI controller can do.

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

Here ``Q`` is an FIR filter ``sum_k q_k x^k`` of length ``n``, so the design
problem of ``dobopt design`` over the coefficients is a second-order cone
program (Boyd & Barratt): minimise the worst low-band ``|theta/tau_l|`` subject
to the noise bound on the noise band and ``|S| <= Ms`` on gridded frequencies,
solved by Clarabel through cvxpy. The recovered controller is certified on the
dense grid (``dobopt.certify.evaluate``); where that grid shows a violation its
frequencies are added and the program re-solved.

FIR and not Laguerre or Kautz functions: every controller here is handed to
``ControllerLoop`` as two polynomials. FIR keeps the closed-loop poles at the
nominal's and at ``z = 0`` and leaves the polynomials well conditioned; a
Laguerre pole ``a`` puts ``(1 - a*x)^n`` into both polynomials, which near
``z = 1`` is far below its coefficients (``a = 0.99``, ``n = 16``: ``1e-32``
at 1 rad/s against coefficients up to ``1e4``), and the response would be
rounding noise.

The taps are nearly collinear on the grid, so the program is posed in
whitened coordinates (an SVD of the stacked cone rows); in the raw taps
Clarabel reports "optimal" 0.7-0.9 dB short of the optimum at ``n = 64``.

What the numbers mean. ``bound_db`` is the certified figure of an actual
controller (of order about ``n``): the limit is no worse than it. The FIR set
grows with ``n``, so it should not get worse as ``n`` grows. ``floor_db`` is
a lower bound over all LTI controllers, from Bode's sensitivity integral
(``bode_floor_db``): the limit lies in ``[floor_db, bound_db]``. On the
paper's problem at -20 dB the bound falls steadily with ``n`` (about -25 dB
at ``n = 8``, -59 dB at 64, -83 dB at 128, against -8.2 dB for the best
observer; floor -255 dB): the spec limits noise only above 3000 rad/s and
``|S|`` only at its peak, so a high-order controller buys low-band
suppression with loop gain between the bands. The gap of a family to the
bound is a gap at a stated controller order, not to a converged limit.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import control
import cvxpy as cp
import numpy as np

from .certify import DENSE_POINTS, TOLERANCE_DB, Evaluation, evaluate
from .designs import INFEASIBLE, OPTIMAL, SOLVER_FAILURE, Design, optimise
from .loop import ControllerLoop, Loop, plant_polys
from .model import Problem
from .optimize import BACKOFF_DB, default_grid
from .poly import padd, pmul, psub
from .spec import Spec

__all__ = [
    "AffineMap",
    "YoulaMaps",
    "Bound",
    "NominalController",
    "bound",
    "bound_sweep",
    "bode_floor_db",
    "gap_to_bound_db",
    "nominal_controller",
    "youla_controller",
    "youla_maps",
    "SOLVER",
    "MAX_ROUNDS",
]

SOLVER = "CLARABEL"
MAX_ROUNDS = 10  # grid refinements after the first solve
AGREE_DB = 5e-3  # the dense-grid objective may exceed the grid's by this (Clarabel's accuracy at -80 dB)
LINEAR_PER_TAP = 1  # linearly spaced grid points per FIR tap in each band (twice that for |S|)
RCOND = 1e-12  # relative singular value below which a direction of the taps is dropped
PAPER_CONVENTIONAL = {"g_v": 1000.0, "g_dis": 600.0}
_INACCURATE = (cp.OPTIMAL_INACCURATE,)
_BACKOFF = 10 ** (-BACKOFF_DB / 20)  # gridded levels are kept this factor inside the spec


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
        status = "" if nominal.status in (OPTIMAL, "fixed") else f" [{nominal.status}]"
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

    conv = optimise(problem, "conventional", spec)
    if conv.params and conv.evaluation is not None and conv.evaluation.stable:
        try:
            return nominal_controller(problem, spec, conv)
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


# -- the result ------------------------------------------------------------------


@dataclass(frozen=True)
class Bound:
    """The limit of performance at one FIR length, certified.

    ``bound_db`` is the dense-grid (certified) worst low-band
    ``|theta/tau_l|`` of the recovered controller: set when a controller was
    recovered, whether or not it met the spec (``meets_spec`` says);
    ``grid_objective_db`` the program's optimum on its grid; ``floor_db``
    the Bode-integral lower bound over all LTI controllers. Status
    ``optimal`` only if the solver reported optimal and certification
    passed; ``infeasible`` if the solver proved the gridded program
    infeasible (for this ``n`` and nominal); ``solver-failure`` otherwise,
    with the reason in ``message``.
    """

    status: str
    n: int
    bound_db: float | None
    grid_objective_db: float | None
    floor_db: float
    order: int | None
    evaluation: Evaluation | None
    solve_time_s: float
    solver: str
    solver_status: str
    solver_time_s: float
    rounds: int
    grid_points: int
    message: str
    q: tuple[float, ...] = field(repr=False)
    num: tuple[float, ...] = field(repr=False)
    den: tuple[float, ...] = field(repr=False)
    nominal: NominalController
    problem: Problem = field(repr=False)
    spec: Spec = field(repr=False)
    basis: str = "fir"

    @property
    def meets_spec(self) -> bool:
        return self.evaluation is not None and self.evaluation.meets_spec

    def loop(self) -> ControllerLoop:
        """The recovered controller's closed loop."""
        if not self.num:
            raise ValueError(f"bound n={self.n} has no controller ({self.status}: {self.message})")
        return ControllerLoop(self.problem, self.num, self.den)

    def controller(self) -> control.TransferFunction:
        """The recovered K(z) as a python-control system (``u = -K*theta_m``), of order ``order``."""
        return self.loop().controller()

    def closed_loop(self) -> control.StateSpace:
        """Closed loop ``[tau_l, eps] -> [theta, u]`` as a python-control system."""
        return self.loop().closed_loop()

    def gap_db(self, design: Design) -> float | None:
        """``design``'s certified figure minus ``bound_db`` [dB]; see ``gap_to_bound_db``."""
        return gap_to_bound_db(design, self)

    def to_dict(self) -> dict:
        ev = self.evaluation
        return {
            "status": self.status,
            "basis": self.basis,
            "n": self.n,
            "bound_db": self.bound_db,
            "grid_objective_db": self.grid_objective_db,
            "floor_db": self.floor_db,
            "meets_spec": self.meets_spec,
            "order": self.order,
            "noise_db": ev.noise_db if ev else None,
            "ms_db": ev.ms_db if ev else None,
            "gain_margin_db": ev.gain_margin_db if ev else None,
            "phase_margin_deg": ev.phase_margin_deg if ev else None,
            "pole_radius": ev.pole_radius if ev else None,
            "stable": ev.stable if ev else None,
            "violations": list(ev.violations) if ev else [],
            "solve_time_s": self.solve_time_s,
            "solver": {
                "name": self.solver,
                "status": self.solver_status,
                "time_s": self.solver_time_s,
                "rounds": self.rounds,
                "grid_points": self.grid_points,
            },
            "message": self.message,
            "nominal": self.nominal.to_dict(),
            "q": list(self.q),
            "controller": {"variable": "z^-1", "num": list(self.num), "den": list(self.den)},
        }


def gap_to_bound_db(design: Design, bound: Bound) -> float | None:
    """How far a design lies above the bound [dB].

    ``design.evaluation.disturbance_db - bound.bound_db``: positive when the
    design is worse. None unless the design meets the spec and the bound is
    ``optimal``.
    """
    if not design.meets_spec or bound.status != OPTIMAL or bound.bound_db is None:
        return None
    return design.evaluation.disturbance_db - bound.bound_db


# -- the cone program ------------------------------------------------------------


@dataclass(frozen=True)
class _Grid:
    disturbance: np.ndarray
    noise: np.ndarray
    sensitivity: np.ndarray

    def refined(self, extra: dict[str, np.ndarray]) -> _Grid:
        return _Grid(*(np.unique(np.r_[getattr(self, b), extra.get(b, [])]) for b in _BANDS))

    @property
    def size(self) -> int:
        return sum(len(getattr(self, b)) for b in _BANDS)


_BANDS = ("disturbance", "noise", "sensitivity")


def _initial_grid(spec: Spec, nyquist: float, n: int) -> _Grid:
    """``default_grid`` (denser) plus ``LINEAR_PER_TAP*n`` linear points per band.

    An FIR filter of length ``n`` has features about ``2*pi/(n*ts)`` rad/s
    wide; the linear points put a few on each where the log grid thins out,
    and refinement adds the peaks between them.
    """
    g = default_grid(spec, nyquist, 32, 64, 160)
    lo, hi = spec.disturbance_band
    nlo, nhi = spec.noise_band
    m = LINEAR_PER_TAP * n
    return _Grid(
        np.unique(np.r_[g.disturbance, np.linspace(lo, hi, m)]),
        np.unique(np.r_[g.noise, np.linspace(nlo, nhi, m)]),
        np.unique(np.r_[g.sensitivity, np.geomspace(lo / 100, lo / 10, 8), np.linspace(lo, nyquist, 2 * m)]),
    )


def _dense_grid(spec: Spec, nyquist: float) -> _Grid:
    """The frequencies ``dobopt.certify.evaluate`` checks (same construction)."""
    lo, hi = spec.disturbance_band
    nlo, nhi = spec.noise_band
    w_dist = np.geomspace(lo, hi, DENSE_POINTS // 2)
    w_noise = np.geomspace(nlo, nhi, DENSE_POINTS // 2)
    w_all = np.unique(np.r_[np.geomspace(lo / 100, nyquist, DENSE_POINTS), w_dist, w_noise])
    return _Grid(w_dist, w_noise, w_all)


@dataclass(frozen=True)
class _Solution:
    status: str
    solver: str
    solve_time_s: float
    q: np.ndarray | None
    objective: float | None  # |theta/tau_l| on the grid, absolute [rad/Nm]


def _rows(m: AffineMap, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Real rows ``[re; im]`` of offset and gain, divided by ``scale``."""
    off = np.concatenate([m.offset.real, m.offset.imag]) / scale
    gain = np.vstack([m.gain.real, m.gain.imag]) / scale
    return off, gain


def _whitening(gain: np.ndarray) -> np.ndarray:
    """``W`` with orthonormal columns of ``gain @ W``: the program's variables are ``z``, ``q = W @ z``.

    The FIR taps ``x^k`` are nearly collinear on the grid (a Vandermonde
    matrix); in those coordinates Clarabel stops "optimal" well short of the
    optimum. Directions the grid does not see (singular values below
    ``RCOND`` of the largest) are dropped.
    """
    _, sv, vt = np.linalg.svd(gain, full_matrices=False)
    keep = sv > RCOND * sv[0] if sv.size and sv[0] > 0 else np.zeros(sv.shape, bool)
    return vt[keep].T / sv[keep]


def _blocks(problem: Problem, spec: Spec, nominal: NominalController, grid: _Grid, n: int, scale: float) -> list:
    """Real cone rows ``(offset, gain)`` per band, each divided by its level (O(1) data)."""
    noise_map = "noise" if spec.noise_channel == "position" else "torque_noise"
    dist = youla_maps(problem, nominal, grid.disturbance, n).disturbance
    noise = getattr(youla_maps(problem, nominal, grid.noise, n), noise_map)
    sens = youla_maps(problem, nominal, grid.sensitivity, n).sensitivity
    levels = ((dist, scale), (noise, 10 ** (spec.noise_bound_db / 20)), (sens, spec.effective_ms()))
    return [_rows(m, level) for m, level in levels]


def _solve(blocks: list, white: np.ndarray, options: dict) -> _Solution:
    """The SOCP in whitened taps ``q = white @ z``; objective level relative to the rows' scale."""
    z, t = cp.Variable(white.shape[1]), cp.Variable()
    cons = []
    for (off, gain), level in zip(blocks, (t, _BACKOFF, _BACKOFF), strict=True):
        m = len(off) // 2
        expr = (gain @ white) @ z + off
        cons.append(cp.norm(cp.vstack([expr[:m], expr[m:]]), 2, axis=0) <= level)
    prob = cp.Problem(cp.Minimize(t), cons)
    try:
        with warnings.catch_warnings():  # the status says it: no "may be inaccurate" warning
            warnings.simplefilter("ignore", UserWarning)
            prob.solve(solver=SOLVER, **options)
    except cp.error.SolverError as err:
        return _Solution(f"error: {err}", SOLVER, 0.0, None, None)
    stats = prob.solver_stats
    solve_time = float(stats.solve_time) if stats is not None and stats.solve_time is not None else 0.0
    name = stats.solver_name if stats is not None else SOLVER
    if prob.status not in (cp.OPTIMAL, *_INACCURATE) or z.value is None or t.value is None:
        return _Solution(prob.status, name, solve_time, None, None)
    return _Solution(prob.status, name, solve_time, white @ z.value, float(t.value))


def _local_peaks(values: np.ndarray, level: float) -> np.ndarray:
    """Indices of local maxima of ``values`` above ``level``."""
    v = np.r_[-np.inf, values, -np.inf]
    peak = (v[1:-1] >= v[:-2]) & (v[1:-1] >= v[2:]) & (values > level)
    return np.nonzero(peak)[0]


def _refinement(loop: ControllerLoop, spec: Spec, dense: _Grid, objective_db: float) -> dict[str, np.ndarray]:
    """Dense-grid frequencies where the controller exceeds its gridded levels."""
    noise_map = "noise" if spec.noise_channel == "position" else "torque_noise"
    ms_db = 20 * math.log10(spec.effective_ms())
    checks = (
        ("disturbance", "disturbance", objective_db + AGREE_DB / 2),
        ("noise", noise_map, spec.noise_bound_db - BACKOFF_DB / 2),
        ("sensitivity", "sensitivity", ms_db - BACKOFF_DB / 2),
    )
    out = {}
    for band, name, level in checks:
        w = getattr(dense, band)
        idx = _local_peaks(loop.response(w).db(name), level)
        if idx.size:
            out[band] = w[idx]
    return out


def bound(
    problem: Problem,
    spec: Spec,
    n: int = 32,
    nominal: Any = None,
    solver_options: Mapping[str, Any] | None = None,
) -> Bound:
    """Limit of performance with an FIR Youla parameter of length n.

    Minimises the worst ``|theta/tau_l|`` over the disturbance band subject
    to the noise bound over the noise band and ``|S| <= Ms`` (tightened for
    margin limits as in ``dobopt design``) over every controller
    ``K(Q)``, ``Q`` FIR of length ``n`` in z^-1; certifies the optimum on the
    dense grid, refining the constraint grid up to ``MAX_ROUNDS`` times.

    Parameters
    ----------
    problem : Problem
    spec : Spec
    n : int
        FIR length (number of Youla coefficients), >= 1. The controller has
        order about ``n + `` the nominal's order.
    nominal : optional
        See ``nominal_controller``; default the conventional optimum.
    solver_options : mapping, optional
        Passed to Clarabel through ``cvxpy.Problem.solve`` (e.g.
        ``tol_gap_rel``, ``max_iter``).

    Returns
    -------
    Bound
        Never raises for an infeasible spec or a solver failure: see
        ``Bound.status``.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n = {n!r} is out of range: allowed integers >= 1")
    n = int(n)
    spec = spec.resolve(problem.implementation)
    clock = time.perf_counter()
    nom = nominal_controller(problem, spec, nominal)
    return _bound(problem, spec, n, nom, clock, dict(solver_options or {}))


def _bound(problem: Problem, spec: Spec, n: int, nom: NominalController, clock: float, options: dict) -> Bound:
    nyq = problem.implementation.nyquist
    floor = bode_floor_db(problem, spec)
    grid, dense = _initial_grid(spec, nyq, n), _dense_grid(spec, nyq)
    # The objective rows keep the nominal's scale in every round: rescaling
    # them to the current optimum triples Clarabel's iterations on re-solves.
    scale = float(np.max(np.abs(youla_maps(problem, nom, grid.disturbance, 0).disturbance.offset)))
    blocks = _blocks(problem, spec, nom, grid, n, scale)
    white = _whitening(np.vstack([g for _, g in blocks]))  # from the first grid; refinement adds few rows
    solver_time, rounds, loop, q, objective = 0.0, 0, None, None, None
    while True:
        sol = _solve(blocks, white, options)
        solver_time += sol.solve_time_s
        if sol.q is None:
            break
        q, objective = sol.q, sol.objective * scale
        loop = ControllerLoop(problem, *youla_controller(problem, nom, q))
        if sol.status != cp.OPTIMAL:
            break
        extra = _refinement(loop, spec, dense, 20 * math.log10(objective))
        if not extra or rounds == MAX_ROUNDS:
            break
        rounds += 1
        grid = grid.refined(extra)
        blocks = _blocks(problem, spec, nom, grid, n, scale)

    def result(status, message, evaluation=None, grid_db=None):
        num, den = (loop.num, loop.den) if loop is not None and evaluation is not None else ((), ())
        order = len(num) - 1 if num else None
        return Bound(
            status,
            n,
            evaluation.disturbance_db if evaluation is not None else None,
            grid_db,
            floor,
            order,
            evaluation,
            time.perf_counter() - clock,
            sol.solver,
            sol.status,
            solver_time,
            rounds,
            grid.size,
            message,
            tuple(float(c) for c in q) if q is not None and evaluation is not None else (),
            tuple(num),
            tuple(den),
            nom,
            problem,
            spec,
        )

    if sol.q is None:
        if sol.status == cp.INFEASIBLE:
            where = f" after {rounds} grid refinements" if rounds else ""
            return result(
                INFEASIBLE,
                f"no controller K(Q) with Q FIR of length {n} around {nom.label} meets the spec on the grid{where} "
                "(a longer Q or another nominal may; the limit over all LTI controllers is not decided)",
            )
        return result(SOLVER_FAILURE, f"{sol.solver} ended with status {sol.status!r}")
    objective_db = 20 * math.log10(objective)
    ev = evaluate(loop, spec)
    if sol.status != cp.OPTIMAL:
        msg = (
            f"{sol.solver} ended with status {sol.status!r}: the recovered controller certifies at "
            f"{ev.disturbance_db:.4f} dB ({'meets' if ev.meets_spec else 'fails'} the spec), not a verified optimum"
        )
        return result(SOLVER_FAILURE, msg, ev, objective_db)
    if not ev.meets_spec:
        msg = f"certification rejected the optimum after {rounds} refinements ({'; '.join(ev.violations)})"
        return result(SOLVER_FAILURE, msg, ev, objective_db)
    if ev.disturbance_db > objective_db + AGREE_DB + TOLERANCE_DB:
        msg = f"certified {ev.disturbance_db:.4f} dB, grid optimum {objective_db:.4f} dB (grid refinement capped)"
        return result(OPTIMAL, msg, ev, objective_db)
    return result(OPTIMAL, "", ev, objective_db)


def bound_sweep(
    problem: Problem,
    spec: Spec,
    ns: Iterable[int] = (8, 16, 32, 64),
    nominal: Any = None,
    solver_options: Mapping[str, Any] | None = None,
) -> tuple[Bound, ...]:
    """``bound`` for each FIR length in ``ns``, around one nominal.

    Parameters as for ``bound``. ``solve_time_s`` of each Bound excludes
    resolving the nominal.
    """
    ns = list(ns)
    for n in ns:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"ns: n = {n!r} is out of range: allowed integers >= 1")
    spec = spec.resolve(problem.implementation)
    nom = nominal_controller(problem, spec, nominal)
    options = dict(solver_options or {})
    return tuple(_bound(problem, spec, int(n), nom, time.perf_counter(), options) for n in ns)
