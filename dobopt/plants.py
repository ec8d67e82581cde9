"""Actual plants: from torque reference u and load torque tau_l to the measured angle.

Every plant gives one realisation, ``realisation(ktn)`` (plain arrays;
``state_space(ktn)`` is the same as a python-control system), with inputs
``[u, tau_l]`` and output theta (the encoder's angle); the frequency analysis,
the optimiser and the simulators all derive from it, without python-control. The observer's nominal
model stays ``jn*s^2`` whatever the plant is.

- ``Plant``: an inertia with viscous friction and an optional current-loop lag.
- ``TwoInertiaPlant``: motor and load coupled by a compliant shaft (a resonance);
  the encoder on the motor, the load torque on the load.
- ``LtiPlant``: any python-control system, continuous or discrete; with one
  input the load torque enters at the plant's input, ``theta = P*(u - tau_l)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .checks import check_physical

if TYPE_CHECKING:
    import control

__all__ = [
    "Plant",
    "TwoInertiaPlant",
    "LtiPlant",
    "PLANT_MODELS",
    "Realisation",
    "plant_from_table",
    "as_plant",
    "to_state_space",
]

_IO = {"inputs": ["u", "tau_l"], "outputs": ["theta"]}


class Realisation(NamedTuple):
    """A plant's state-space realisation as arrays: inputs ``[u, tau_l]``, output theta.

    ``x' = A x + B [u, tau_l]`` (or ``x[k+1] = ...`` in discrete time),
    ``theta = C x + D [u, tau_l]``; the names are python-control's.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float  #: sampling period [s]; 0 in continuous time


def to_state_space(r: Realisation) -> control.StateSpace:
    """``r`` as a python-control system with the inputs ``[u, tau_l]`` and the output theta named."""
    import control  # scipy.signal and matplotlib come with it: only where a system object is asked for

    return control.ss(r.A, r.B, r.C, r.D, r.dt, **_IO)


def _positive(obj, *names: str, prefix: str = "plant") -> None:
    for n in names:
        object.__setattr__(obj, n, check_physical(f"{prefix}.{n}", getattr(obj, n)))


def _nonnegative(obj, *names: str, prefix: str = "plant") -> None:
    for n in names:
        object.__setattr__(obj, n, check_physical(f"{prefix}.{n}", getattr(obj, n), zero=True))


def _with_lag(a: np.ndarray, b_torque: np.ndarray, b_load: np.ndarray, c: np.ndarray, gain: float, lag: float):
    """Realisation with the motor torque ``gain*u`` through ``1/(lag*s + 1)`` (lag = 0: none)."""
    n = a.shape[0]
    if lag == 0.0:
        return a, np.column_stack([gain * b_torque, b_load]), c
    a2 = np.zeros((n + 1, n + 1))
    a2[:n, :n] = a
    a2[:n, n] = b_torque
    a2[n, n] = -1.0 / lag
    b2 = np.zeros((n + 1, 2))
    b2[n, 0] = gain / lag
    b2[:n, 1] = b_load
    return a2, b2, np.concatenate([c, [0.0]])


@dataclass(frozen=True)
class Plant:
    """Inertia: ``J*theta'' = Kt/Ktn*u - tau_l - B*theta'``, torque through an optional lag.

    Parameters
    ----------
    j : float
        Inertia J [kg m^2], > 0.
    kt : float
        Torque constant Kt [Nm/A], > 0.
    b : float
        Viscous friction B [Nm s/rad], >= 0.
    current_lag : float
        Time constant of the current loop [s], >= 0 (0: ideal).
    """

    j: float = 2.72e-5
    kt: float = 1.0
    b: float = 0.0
    current_lag: float = 0.0

    model = "inertia"

    def __post_init__(self):
        _positive(self, "j", "kt")
        _nonnegative(self, "b", "current_lag")

    def realisation(self, ktn: float) -> Realisation:
        """Continuous realisation, state ``[theta, omega(, torque)]``, inputs ``[u, tau_l]``."""
        a = np.array([[0.0, 1.0], [0.0, -self.b / self.j]])
        a, b, c = _with_lag(
            a,
            np.array([0.0, 1.0 / self.j]),
            np.array([0.0, -1.0 / self.j]),
            np.array([1.0, 0.0]),
            self.kt / ktn,
            self.current_lag,
        )
        return Realisation(a, b, c[None, :], np.zeros((1, 2)), 0.0)

    def state_space(self, ktn: float) -> control.StateSpace:
        """``realisation(ktn)`` as a python-control system."""
        return to_state_space(self.realisation(ktn))

    def describe(self) -> str:
        lag = f", current lag {self.current_lag * 1e3:g} ms" if self.current_lag else ""
        return f"inertia J={self.j:g} kg m^2, Kt={self.kt:g}, B={self.b:g}{lag}"

    def to_dict(self) -> dict:
        return {"model": self.model, "j": self.j, "kt": self.kt, "b": self.b, "current_lag": self.current_lag}


@dataclass(frozen=True)
class TwoInertiaPlant:
    """Motor and load on a compliant shaft; encoder on the motor, load torque on the load.

    ``j_motor*th_m'' = Kt/Ktn*u - k*(th_m - th_l) - c*(w_m - w_l) - b_motor*w_m``,
    ``j_load*th_l''  = k*(th_m - th_l) + c*(w_m - w_l) - b_load*w_l - tau_l``.

    Parameters
    ----------
    j_motor, j_load : float
        Inertias [kg m^2], > 0.
    stiffness : float
        Shaft stiffness k [Nm/rad], > 0.
    damping : float
        Shaft damping c [Nm s/rad], >= 0.
    b_motor, b_load : float
        Viscous friction [Nm s/rad], >= 0.
    kt : float
        Torque constant [Nm/A], > 0.
    current_lag : float
        Current-loop time constant [s], >= 0.
    """

    j_motor: float = 2.72e-5
    j_load: float = 2.72e-5
    stiffness: float = 10.0
    damping: float = 1e-4
    b_motor: float = 0.0
    b_load: float = 0.0
    kt: float = 1.0
    current_lag: float = 0.0

    model = "two-inertia"

    def __post_init__(self):
        _positive(self, "j_motor", "j_load", "stiffness", "kt")
        _nonnegative(self, "damping", "b_motor", "b_load", "current_lag")

    @property
    def j(self) -> float:
        """Total inertia [kg m^2] (the rigid-body model's J)."""
        return self.j_motor + self.j_load

    def resonance(self) -> tuple[float, float]:
        """Anti-resonance and resonance frequencies [rad/s] of theta_m/u (undamped)."""
        w_ar = math.sqrt(self.stiffness / self.j_load)
        return w_ar, w_ar * math.sqrt(1.0 + self.j_load / self.j_motor)

    def realisation(self, ktn: float) -> Realisation:
        """Continuous realisation, state ``[th_m, w_m, th_l, w_l(, torque)]``, inputs ``[u, tau_l]``."""
        jm, jl, k, c = self.j_motor, self.j_load, self.stiffness, self.damping
        a = np.array(
            [
                [0.0, 1.0, 0.0, 0.0],
                [-k / jm, -(c + self.b_motor) / jm, k / jm, c / jm],
                [0.0, 0.0, 0.0, 1.0],
                [k / jl, c / jl, -k / jl, -(c + self.b_load) / jl],
            ]
        )
        a, b, cc = _with_lag(
            a,
            np.array([0.0, 1.0 / jm, 0.0, 0.0]),
            np.array([0.0, 0.0, 0.0, -1.0 / jl]),
            np.array([1.0, 0.0, 0.0, 0.0]),
            self.kt / ktn,
            self.current_lag,
        )
        return Realisation(a, b, cc[None, :], np.zeros((1, 2)), 0.0)

    def state_space(self, ktn: float) -> control.StateSpace:
        """``realisation(ktn)`` as a python-control system."""
        return to_state_space(self.realisation(ktn))

    def describe(self) -> str:
        w_ar, w_r = self.resonance()
        return (
            f"two-inertia J_motor={self.j_motor:g}, J_load={self.j_load:g} kg m^2, k={self.stiffness:g} Nm/rad, "
            f"c={self.damping:g}; resonance {w_r:.0f} rad/s, anti-resonance {w_ar:.0f} rad/s"
        )

    def to_dict(self) -> dict:
        return {
            "model": self.model,
            **{
                f: getattr(self, f)
                for f in ("j_motor", "j_load", "stiffness", "damping", "b_motor", "b_load", "kt", "current_lag")
            },
        }


@dataclass(frozen=True, eq=False)
class LtiPlant:
    """Any LTI plant given as a python-control system (continuous or discrete).

    Parameters
    ----------
    system : control.StateSpace or control.TransferFunction
        One output (the encoder's angle [rad]); inputs ``[u]`` (the load
        enters at the input) or ``[u, tau_l]``. Proper, finite, and with no
        direct feed-through from u (the loop would be algebraic). A discrete
        system must have the problem's sampling period.
    """

    system: control.StateSpace

    model = "lti"

    def __post_init__(self):
        import control  # the system is python-control's: it is loaded already

        sys = self.system
        if not isinstance(sys, (control.StateSpace, control.TransferFunction)):
            raise ValueError(
                f"plant: expected a python-control StateSpace or TransferFunction, got {type(sys).__name__}"
            )
        if sys.noutputs != 1 or sys.ninputs not in (1, 2):
            raise ValueError(
                f"plant: needs 1 output and 1 or 2 inputs ([u] or [u, tau_l]); got "
                f"{sys.ninputs} inputs and {sys.noutputs} outputs"
            )
        if isinstance(sys, control.TransferFunction):
            for row in (*sys.num[0], *sys.den[0]):
                if not np.all(np.isfinite(np.asarray(row, float))):
                    raise ValueError("plant: the transfer function has non-finite coefficients")
            for j in range(sys.ninputs):
                num, den = (
                    np.trim_zeros(np.atleast_1d(sys.num[0][j]), "f"),
                    np.trim_zeros(np.atleast_1d(sys.den[0][j]), "f"),
                )
                if len(num) > len(den):
                    raise ValueError(f"plant: input {j} is improper (numerator degree above the denominator's)")
            sys = control.ss(sys)
        mats = [np.asarray(m, float) for m in (sys.A, sys.B, sys.C, sys.D)]
        if not all(np.all(np.isfinite(m)) for m in mats):
            raise ValueError("plant: the system has non-finite entries")
        if abs(mats[3][0, 0]) > 0:
            raise ValueError("plant: theta must not depend directly on u (strictly proper plant needed)")
        a, b, c, d = mats
        if b.shape[1] == 1:  # theta = P*(u - tau_l)
            b, d = np.column_stack([b, -b]), np.column_stack([d, -d])
        dt = sys.dt if sys.dt not in (None, True) else 0
        if sys.dt is True:
            raise ValueError("plant: a discrete system needs its sampling period (dt=True is not enough)")
        object.__setattr__(self, "system", control.ss(a, b, c, d, dt, **_IO))

    def realisation(self, ktn: float) -> Realisation:
        """The given realisation, inputs ``[u, tau_l]`` (u in the problem's torque units)."""
        s = self.system
        return Realisation(*(np.asarray(m, float) for m in (s.A, s.B, s.C, s.D)), s.dt)

    def state_space(self, ktn: float) -> control.StateSpace:
        """The given realisation as the python-control system."""
        return self.system

    def describe(self) -> str:
        kind = f"discrete, dt={self.system.dt:g} s" if self.system.dt else "continuous"
        return f"LTI plant, {self.system.nstates} states ({kind})"

    def to_dict(self) -> dict:
        s = self.system
        return {"model": self.model, "dt": s.dt or 0.0, **{k: np.asarray(getattr(s, k)).tolist() for k in "ABCD"}}

    def __eq__(self, other):
        if not isinstance(other, LtiPlant):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self):
        return hash(str(self.to_dict()))


PLANT_MODELS = {"inertia": Plant, "two-inertia": TwoInertiaPlant}


def plant_from_table(table: dict, source: str = "<dict>"):
    """A plant from a problem file's ``[plant]`` table (``model = "inertia" | "two-inertia"``)."""
    table = dict(table)
    model = table.pop("model", "inertia")
    cls = PLANT_MODELS.get(model) if isinstance(model, str) else None
    if cls is None:
        raise ValueError(f"{source}: plant.model = {model!r} is unknown: one of {', '.join(PLANT_MODELS)}")
    import dataclasses

    names = {f.name for f in dataclasses.fields(cls)}
    bad = sorted(set(table) - names)
    if bad:
        raise ValueError(
            f"{source}: unknown key plant.{', '.join(bad)} for model {model!r}; allowed: {', '.join(sorted(names))}"
        )
    return cls(**table)


def as_plant(plant):
    """A dobopt plant from a plant object or a python-control system."""
    if isinstance(plant, (Plant, TwoInertiaPlant, LtiPlant)):
        return plant
    import control

    if isinstance(plant, (control.StateSpace, control.TransferFunction)):
        return LtiPlant(plant)
    raise ValueError(f"plant: expected a dobopt plant or a python-control system, got {type(plant).__name__}")
