"""The motion-control problem: plant, nominal model, outer loop, implementation.

Settings are frozen dataclasses that validate themselves: a bad value raises
``ValueError`` naming the field and the allowed range. Units are SI: inertia in
kg m^2, torque in Nm, angles in rad, frequencies in rad/s, ``ts`` in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import control
import numpy as np

__all__ = ["Plant", "Nominal", "Outer", "Implementation", "Problem", "check_range"]

METHODS = ("tustin", "backward")
DOB_INPUTS = ("current", "previous")


def check_range(
    name: str,
    value: float,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    """Return ``value`` as float if it lies in the range, else raise ValueError.

    The message names the field and the allowed range, e.g.
    ``plant.j = -1 is out of range: allowed (0, inf)``.
    """
    try:
        if isinstance(value, (bool, str)):
            raise TypeError
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number") from None
    below = x <= lo if lo_open else x < lo
    above = x >= hi if hi_open else x > hi
    if math.isnan(x) or below or above:
        left, right = "(" if lo_open else "[", ")" if hi_open else "]"
        raise ValueError(f"{name} = {value!r} is out of range: allowed {left}{lo:g}, {hi:g}{right}")
    return x


def _positive(obj, *names: str, prefix: str) -> None:
    for n in names:
        object.__setattr__(
            obj, n, check_range(f"{prefix}.{n}", getattr(obj, n), 0, math.inf, lo_open=True, hi_open=True)
        )


@dataclass(frozen=True)
class Plant:
    """Actual plant: ``J*theta'' = (Kt/Ktn)*u - tau_l - B*theta'``.

    Parameters
    ----------
    j : float
        Inertia J [kg m^2], > 0.
    kt : float
        Torque constant Kt [Nm/A], > 0.
    b : float
        Viscous friction B [Nm s/rad], >= 0.
    """

    j: float = 2.72e-5
    kt: float = 1.0
    b: float = 0.0

    def __post_init__(self):
        _positive(self, "j", "kt", prefix="plant")
        object.__setattr__(self, "b", check_range("plant.b", self.b, 0, math.inf, hi_open=True))

    def state_space(self, ktn: float) -> control.StateSpace:
        """Continuous realisation, state ``[theta, omega]``, inputs ``[u, tau_l]``, output theta."""
        a = [[0.0, 1.0], [0.0, -self.b / self.j]]
        b = [[0.0, 0.0], [self.kt / (ktn * self.j), -1.0 / self.j]]
        return control.ss(a, b, [[1.0, 0.0]], [[0.0, 0.0]], inputs=["u", "tau_l"], outputs=["theta"])

    def systems(self, ktn: float) -> tuple[control.TransferFunction, control.TransferFunction]:
        """Continuous plant maps ``(theta/u, theta/(-tau_l))``.

        ``u`` is the torque reference in Nm of the nominal torque constant
        ``ktn``; the second map is the paper's Pd(s).
        """
        den = [self.j, self.b, 0.0]
        return control.tf([self.kt / ktn], den), control.tf([1.0], den)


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
        object.__setattr__(self, "kv", check_range("controller.kv", self.kv, 0, math.inf, hi_open=True))


@dataclass(frozen=True)
class Implementation:
    """How the controller runs.

    Parameters
    ----------
    ts : float
        Sampling period [s], > 0.
    method : str
        Discretisation of every filter: ``"tustin"`` or ``"backward"`` (Euler).
    delay : int
        Computation delay in samples between computing u and applying it, >= 0.
    counts_per_rev : int
        Encoder resolution [counts/rev], >= 1.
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
        _positive(self, "ts", prefix="implementation")
        object.__setattr__(
            self,
            "torque_limit",
            check_range("implementation.torque_limit", self.torque_limit, 0, math.inf, lo_open=True),
        )
        for name, lo in (("delay", 0), ("counts_per_rev", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"implementation.{name} = {v!r} is out of range: allowed integers >= {lo}")
            object.__setattr__(self, name, int(v))
        for name, allowed in (("method", METHODS), ("dob_input", DOB_INPUTS)):
            if getattr(self, name) not in allowed:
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
        for f in fields(self):
            if not isinstance(getattr(self, f.name), f.default_factory):
                raise ValueError(f"problem.{f.name} must be a {f.default_factory.__name__}")

    def plant_systems(self, discrete: bool = True) -> tuple[control.TransferFunction, control.TransferFunction]:
        """Plant maps ``(theta/u, theta/(-tau_l))``, ZOH-discretised at ts if ``discrete``.

        The load torque is taken as held over each sample in discrete time,
        as in the simulator.
        """
        pu, pd = self.plant.systems(self.nominal.ktn)
        if not discrete:
            return pu, pd
        ts = self.implementation.ts
        return control.c2d(pu, ts, "zoh"), control.c2d(pd, ts, "zoh")

    def plant_state_space(self, discrete: bool = True) -> control.StateSpace:
        """Plant realisation (inputs ``[u, tau_l]``), exactly ZOH-discretised if ``discrete``."""
        sys = self.plant.state_space(self.nominal.ktn)
        if not discrete:
            return sys
        return control.c2d(sys, self.implementation.ts, "zoh", inputs=["u", "tau_l"], outputs=["theta"])
