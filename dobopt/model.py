"""The motion-control problem: plant, nominal model, outer loop, implementation.

Settings are frozen dataclasses that validate themselves: a bad value raises
``ValueError`` naming the field and the allowed range. Units are SI: inertia in
kg m^2, torque in Nm, angles in rad, frequencies in rad/s, ``ts`` in s.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from .checks import check_int, check_physical, check_range
from .memo import memoise
from .plants import LtiPlant, Plant, Realisation, TwoInertiaPlant, as_plant, to_state_space

if TYPE_CHECKING:
    import control

__all__ = ["Plant", "TwoInertiaPlant", "LtiPlant", "Nominal", "Outer", "Implementation", "Problem", "check_range"]

METHODS = ("tustin", "backward")
DOB_INPUTS = ("current", "previous")


# Limits on the implementation: a sampling period whose Nyquist frequency and
# search boxes stay finite, and bounded work (the loop's order grows with the delay).
TS_RANGE = (1e-7, 0.1)
MAX_DELAY = 32
MAX_COUNTS = 2**32
# The lowest w*ts at which the discrete loop is evaluated: z^-1 = exp(-j*w*ts) enters through factors
# (1 - z^-1)^k of magnitude (w*ts)^k, which sink below rounding near w*ts ~ 1e-8 (the response is then
# 0/0). ``Loop.response`` keeps its exact low-frequency slope down to 3e-8, but the NLP's polynomial
# forms lose the optimum at 1e-7 (the paper's first-order problem with its band from 1e-7/ts ends
# "feasible", not "optimal"); at 1e-6 both hold.
LOWEST_WTS = 1e-6


def lowest_frequency(nyquist: float) -> float:
    """The lowest frequency [rad/s] the discrete loop is evaluated at: ``LOWEST_WTS / ts``."""
    return LOWEST_WTS * nyquist / math.pi


def below_band(lo: float, nyquist: float, factor: float = 100.0) -> float:
    """Where a grid for |S| and the margins begins: ``lo / factor``, not below ``lowest_frequency``."""
    return max(lo / factor, lowest_frequency(nyquist))


def _positive(obj, *names: str, prefix: str) -> None:
    for n in names:
        object.__setattr__(obj, n, check_physical(f"{prefix}.{n}", getattr(obj, n)))


@dataclass(frozen=True)
class Nominal:
    """Nominal model of the observer: inertia ``jn`` [kg m^2], ``ktn`` [Nm/A]."""

    jn: float = 2.72e-5
    ktn: float = 1.0

    def __post_init__(self):
        _positive(self, "jn", "ktn", prefix="nominal")


@dataclass(frozen=True)
class Outer:
    """Outer PD loop in acceleration units.

    ``a_ref = theta_cmd'' + kp*(theta_cmd - theta_m) + kv*(theta_cmd' - w_hat)``.

    Parameters
    ----------
    kp : float
        Position gain Kp [1/s^2], > 0.
    kv : float
        Velocity gain Kv [1/s], >= 0.
    """

    kp: float = 1600.0
    kv: float = 80.0

    def __post_init__(self):
        _positive(self, "kp", prefix="controller")
        object.__setattr__(self, "kv", check_physical("controller.kv", self.kv, zero=True))


@dataclass(frozen=True)
class Implementation:
    """How the controller runs.

    Parameters
    ----------
    ts : float
        Sampling period [s], in [1e-7, 0.1] (``TS_RANGE``).
    method : str
        Discretisation of every filter: ``"tustin"`` or ``"backward"`` (Euler).
    delay : int
        Computation delay in samples between computing u and applying it, in [0, 32] (``MAX_DELAY``).
    counts_per_rev : int
        Encoder resolution [counts/rev], in [1, 2**32].
    dob_input : str
        ``"current"``: the observer sees this step's u (the algebraic loop is
        solved exactly); ``"previous"``: it sees the previous step's u.
    torque_limit : float
        Saturation of the torque reference [Nm], > 0 (``inf``: none). Used by
        the simulator; the frequency analysis is linear.
    """

    ts: float = 2e-4
    method: str = "tustin"
    delay: int = 0
    counts_per_rev: int = 2000
    dob_input: str = "current"
    torque_limit: float = math.inf

    def __post_init__(self):
        object.__setattr__(self, "ts", check_range("implementation.ts", self.ts, *TS_RANGE))
        object.__setattr__(
            self,
            "torque_limit",
            check_range("implementation.torque_limit", self.torque_limit, 0, math.inf, lo_open=True),
        )
        for name, lo, hi in (("delay", 0, MAX_DELAY), ("counts_per_rev", 1, MAX_COUNTS)):
            object.__setattr__(self, name, check_int(f"implementation.{name}", getattr(self, name), lo, hi))
        for name, allowed in (("method", METHODS), ("dob_input", DOB_INPUTS)):
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in allowed:
                raise ValueError(
                    f"implementation.{name} = {getattr(self, name)!r} is not allowed: one of {', '.join(allowed)}"
                )

    @property
    def nyquist(self) -> float:
        """Nyquist frequency pi/ts [rad/s]."""
        return math.pi / self.ts

    @property
    def quantum(self) -> float:
        """Encoder step 2*pi/counts_per_rev [rad]."""
        return 2 * math.pi / self.counts_per_rev


@dataclass(frozen=True)
class Problem:
    """A position-control problem: everything but the observer."""

    plant: Plant = field(default_factory=Plant)
    nominal: Nominal = field(default_factory=Nominal)
    controller: Outer = field(default_factory=Outer)
    implementation: Implementation = field(default_factory=Implementation)

    def __post_init__(self):
        object.__setattr__(self, "plant", as_plant(self.plant))
        for f in fields(self):
            if f.name != "plant" and not isinstance(getattr(self, f.name), f.default_factory):
                raise ValueError(f"problem.{f.name} must be a {f.default_factory.__name__}")
        dt = self.plant.realisation(self.nominal.ktn).dt
        if dt and abs(dt - self.implementation.ts) > 1e-9 * self.implementation.ts:
            raise ValueError(
                f"plant: a discrete plant needs dt = implementation.ts = {self.implementation.ts:g} s; got {dt:g} s"
            )

    def replace(self, changes: Mapping[str, object] | None = None, /, **values) -> Problem:
        """A copy with some values changed; nested fields are reached by name.

        Parameters
        ----------
        changes : mapping, optional
            The same as ``values``, for names with a dot.
        **values
            New values by name: a part (``plant``, ``nominal``, ``controller``,
            ``implementation``), one of its fields by its own name
            (``counts_per_rev``, ``delay``, ``kp``, ``jn``, ``j``, ...) or as
            ``"part.field"``. Parts are replaced first, then fields; every
            changed part validates itself again. SI units, as the fields.

        Returns
        -------
        Problem

        Raises
        ------
        ValueError
            For a name no part has (naming the allowed ones), or a value out
            of its field's range.

        Examples
        --------
        >>> p = Problem().replace(counts_per_rev=2**20, delay=1)
        >>> p.implementation.counts_per_rev, p.implementation.delay, p.implementation.ts
        (1048576, 1, 0.0002)
        >>> Problem().replace({"plant.j": 3e-5}).plant.j
        3e-05
        >>> Problem().replace(encoder_counts=2**20)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: problem.replace: unknown field 'encoder_counts'; allowed: b, controller, counts_per_rev, ...
        """
        if changes is not None and not isinstance(changes, Mapping):
            raise TypeError(
                f"problem.replace: changes must be a mapping of names to values, not {type(changes).__name__}"
            )
        values = {**(changes or {}), **values}
        parts = [f.name for f in fields(self)]
        owner = {}  # field name -> part, for the parts as they will be
        new = {name: values[name] for name in parts if name in values}
        for part in parts:
            obj = new.get(part, getattr(self, part))
            if is_dataclass(obj):
                for f in fields(obj):
                    owner.setdefault(f.name, []).append(part)
        edits: dict[str, dict] = {}
        for name, value in values.items():
            if name in new:
                continue
            part, dot, field_name = name.partition(".")
            if not dot:
                part, field_name = (owner.get(name) or [None])[0], name
                if part is not None and len(owner[name]) > 1:
                    raise ValueError(
                        f"problem.replace: {name!r} is a field of {' and '.join(owner[name])}: "
                        f"write it as 'part.{name}'"
                    )
            if part not in parts or field_name not in owner or part not in owner[field_name]:
                allowed = sorted({*parts, *owner, *(f"{p}.{f}" for f, ps in owner.items() for p in ps)})
                allowed = [a for a in allowed if "." not in a] + ["or part.field"]
                raise ValueError(f"problem.replace: unknown field {name!r}; allowed: {', '.join(allowed)}")
            edits.setdefault(part, {})[field_name] = value
        for part, kw in edits.items():
            new[part] = dataclasses.replace(new.get(part, getattr(self, part)), **kw)
        return dataclasses.replace(self, **new)

    @property
    def discrete_plant(self) -> bool:
        """The plant was given in discrete time (no continuous analysis then)."""
        return bool(self.plant.realisation(self.nominal.ktn).dt)

    def plant_realisation(self, discrete: bool = True, dt: float | None = None) -> Realisation:
        """Plant realisation (inputs ``[u, tau_l]``, output theta), exactly ZOH-discretised at ``dt`` [s].

        ``dt`` defaults to the sampling period; a discrete plant is returned as
        given (and cannot be resampled). The ZOH is ``scipy.signal.cont2discrete``'s
        (what ``control.c2d`` runs) with the same algorithm for the exponential
        (``expm``) in numpy, without scipy's import: equal to about 1 eps of the
        largest entry.
        """
        sys = self.plant.realisation(self.nominal.ktn)
        if sys.dt:
            if not discrete:
                raise ValueError("plant: a discrete plant has no continuous-time analysis")
            if dt is not None and abs(dt - sys.dt) > 1e-9 * sys.dt:
                raise ValueError("plant: a discrete plant cannot be resampled (use substeps = 1)")
            return sys
        if not discrete:
            return sys
        return _zoh(sys, self.implementation.ts if dt is None else dt)

    def plant_state_space(self, discrete: bool = True, dt: float | None = None) -> control.StateSpace:
        """``plant_realisation(discrete, dt)`` as a python-control system."""
        return to_state_space(self.plant_realisation(discrete, dt))

    def plant_polys(self, discrete: bool = True) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
        """``(num, den)`` of ``theta/u`` and of ``theta/(-tau_l)``, descending powers of z (or s).

        The coefficients of ``plant_systems`` (``control.ss2tf``: ``scipy.signal.ss2tf``
        on each input, leading zeros dropped), computed once per problem without
        python-control.
        """
        return self._systems[bool(discrete)]

    def plant_systems(self, discrete: bool = True) -> tuple[control.TransferFunction, control.TransferFunction]:
        """Plant maps ``(theta/u including Kt/Ktn, theta/(-tau_l))``, ZOH-discretised if ``discrete``.

        The load torque is taken as held over each sample in discrete time,
        as in the simulator. The coefficients are ``plant_polys``'.
        """
        import control

        dt = self.plant_realisation(discrete).dt
        return tuple(control.tf(num, den, dt) for num, den in self.plant_polys(discrete))

    @cached_property
    def _systems(self) -> _LazySystems:
        return _LazySystems(self)

    def _compute_systems(self, discrete: bool):
        sys = self.plant_realisation(discrete)
        return _ss2tf(sys.A, sys.B[:, :1], sys.C, sys.D[:, :1]), _ss2tf(sys.A, -sys.B[:, 1:], sys.C, -sys.D[:, 1:])


@memoise(maxsize=64)
def _zoh(sys: Realisation, dt: float) -> Realisation:
    """Exact zero-order-hold discretisation at ``dt`` [s], as ``scipy.signal.cont2discrete(..., "zoh")``.

    ``expm`` of the augmented matrix ``[[A, B], [0, 0]] dt``, its top rows.
    Computed once per realisation and period (every certification of a design
    needs it); the arrays returned are read-only.
    """
    n, m = sys.B.shape
    em = np.vstack((np.hstack((sys.A, sys.B)), np.zeros((m, n + m))))
    ms = expm(dt * em)[:n, :]
    out = [np.array(x, float) for x in (ms[:, :n], ms[:, n:], sys.C, sys.D)]
    for x in out:
        x.setflags(write=False)
    return Realisation(*out, dt)


# Al-Mohy & Higham (2009), "A new scaling and squaring algorithm for the matrix exponential", SIAM J. Matrix
# Anal. Appl. 31(3): the largest theta_m (Table 3.1) at which the [m/m] Pade approximant of exp, after
# scaling, is exact to the unit roundoff U; its degrees m are 3, 5, 7, 9 and 13.
_PADE_THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1, 9: 2.097847961257068,
               13: 4.25}  # fmt: skip
_U = 2.0**-53


def _norm1(a: np.ndarray) -> float:
    return float(np.abs(a).sum(axis=0).max())


def _pade(m: int) -> list[float]:
    """The coefficients b_0..b_m of the [m/m] Pade approximant of exp (b_j = (2m-j)! m! / ((2m)! j! (m-j)!))."""
    f = math.factorial
    return [f(2 * m - j) * f(m) / (f(2 * m) * f(j) * f(m - j)) for j in range(m + 1)]


def _extra_squarings(abs_a: np.ndarray, norm_a: float, m: int) -> int:
    """Al-Mohy & Higham's ell(A, m): the squarings a nonnormal A needs beyond its norms' for degree m."""
    f = math.factorial
    c = f(m) ** 2 / (f(2 * m) * f(2 * m + 1))  # |c_{2m+1}|, the leading coefficient of the approximant's error
    power = _norm1(np.linalg.matrix_power(abs_a, 2 * m + 1))
    return 0 if power == 0.0 else max(0, math.ceil(math.log2(c * power / (norm_a * _U)) / (2 * m)))


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small square matrix: scaling and squaring with a Pade approximant (numpy only).

    Al-Mohy & Higham's (2009) Algorithm 3.1 with exact 1-norms, the
    algorithm of ``scipy.linalg.expm``, without scipy's import (0.15 s of
    CPU): the degree and the squarings follow ``||A^k||^(1/k)``, not
    ``||A||``, so the ZOH's block-triangular, badly scaled matrices are not
    over-scaled. Over the corpus's plants it is as close to an 80-bit
    reference as scipy's (about 1 eps of the largest entry).
    """
    ident = np.eye(a.shape[0])
    abs_a = np.abs(a)
    norm_a = _norm1(abs_a)
    if norm_a == 0.0:
        return ident
    even = {2: a @ a}
    even[4] = even[2] @ even[2]
    even[6] = even[4] @ even[2]
    d4, d6 = _norm1(even[4]) ** 0.25, _norm1(even[6]) ** (1 / 6)
    degree = next((m for m in (3, 5) if max(d4, d6) <= _PADE_THETA[m] and not _extra_squarings(abs_a, norm_a, m)), 0)
    if not degree:
        even[8] = even[4] @ even[4]
        d8 = _norm1(even[8]) ** 0.125
        eta3 = max(d6, d8)
        degree = next((m for m in (7, 9) if eta3 <= _PADE_THETA[m] and not _extra_squarings(abs_a, norm_a, m)), 0)
    squarings = 0
    if degree:
        b, powers = _pade(degree), [ident, *(even[k] for k in range(2, degree, 2))]
        u = a @ sum(b[2 * k + 1] * p for k, p in enumerate(powers))
        v = sum(b[2 * k] * p for k, p in enumerate(powers))
    else:
        d10 = _norm1(even[4] @ even[6]) ** 0.1
        squarings = max(0, math.ceil(math.log2(min(eta3, max(d8, d10)) / _PADE_THETA[13])))
        squarings += _extra_squarings(abs_a / 2.0**squarings, norm_a / 2.0**squarings, 13)
        a = a / 2.0**squarings
        a2, a4, a6 = (even[k] / 2.0 ** (k * squarings) for k in (2, 4, 6))
        b = _pade(13)
        u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2) + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * ident)
        v = a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2) + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * ident
    out = np.linalg.solve(v - u, v + u)
    for _ in range(squarings):
        out = out @ out
    return out


def _ss2tf(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(num, den)`` of a SISO realisation, descending powers: ``scipy.signal.ss2tf`` then leading zeros dropped."""
    if a.size == 0:
        num, den = d.ravel().astype(float), np.ones(1)
    else:
        den = np.poly(a)
        num = np.poly(a - b @ c) + (d[0, 0] - 1.0) * den
    nz = np.flatnonzero(num)
    return (num[nz[0] :] if nz.size else np.zeros(1)), den


class _LazySystems(dict):
    """``{discrete: plant_polys(discrete)}``, each computed on first use."""

    def __init__(self, problem: Problem):
        super().__init__()
        self._problem = problem

    def __missing__(self, discrete: bool):
        value = self._problem._compute_systems(discrete)
        self[discrete] = value
        return value
