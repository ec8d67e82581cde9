"""The design specification, and values as users write them.

``parse_db("-20dB")``, ``parse_frequency("50Hz")`` (rad/s returned),
``parse_ms("2.0")`` or ``parse_ms("6dB")``, ``parse_torque("5mNm")`` or
``parse_torque("0.2A", ktn=0.5)`` (N m returned), ``parse_angle("20urad")`` or
``parse_angle("0.5count", counts_per_rev=2**17)`` (rad returned): one parser
per unit, shared by ``Spec``, the problem file and the command line. Defaults
follow the paper's position-control problem
(``docs/conventions.md``, Defaults).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

from .checks import check_pair, check_range, check_type
from .model import LOWEST_WTS, Implementation, lowest_frequency
from .observers import FAMILIES

__all__ = [
    "Spec",
    "spec_from_settings",
    "parse_db",
    "parse_frequency",
    "parse_band",
    "parse_ms",
    "parse_torque",
    "parse_angle",
    "CHANNELS",
    "SPEC_KEYS",
]

CHANNELS = ("position", "torque")
DEFAULT_NOISE_BOUNDS = "-40dB:0dB:2dB"  # the trade-off sweep's bounds unless given (tradeoff, report)
DB_RANGE = (-400.0, 400.0)  # any level or margin in dB: finite, and 10**(dB/20) too
POLE_RADIUS_RANGE = (1e-3, 1.0)  # [lo, hi): radius**-order stays finite in the stability constraint

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_FREQ_UNITS = {"rad/s": 1.0, "krad/s": 1e3, "hz": 2 * math.pi, "khz": 2e3 * math.pi}


def _split(text: str, name: str, example: str) -> tuple[float, str]:
    m = re.fullmatch(rf"\s*({_NUMBER})\s*([A-Za-z/]*)\s*", str(text))
    if not m:
        raise ValueError(f"{name} = {text!r} is not a value: write e.g. {example}")
    return float(m.group(1)), m.group(2)


def parse_db(text: str | float, name: str = "noise_bound") -> float:
    """Decibels from ``"-20dB"`` (a bare number is taken as dB), in ``DB_RANGE``."""
    if isinstance(text, (int, float)):
        return check_range(name, text, *DB_RANGE)
    value, unit = _split(text, name, f"-20dB (a level in dB, {DB_RANGE[0]:g} to {DB_RANGE[1]:g})")
    if unit.lower() not in ("db", ""):
        raise ValueError(f"{name} = {text!r}: unit must be dB")
    return check_range(name, value, *DB_RANGE)


def parse_frequency(text: str | float, name: str = "frequency") -> float:
    """Angular frequency [rad/s] from ``"3000rad/s"``, ``"50Hz"``, ``"2kHz"`` or a number (rad/s)."""
    if isinstance(text, (int, float)):
        return check_range(name, text, 0, math.inf, lo_open=True, hi_open=True)
    value, unit = _split(text, name, "3000rad/s or 50Hz (a frequency > 0)")
    scale = _FREQ_UNITS.get(unit.lower() if unit else "rad/s")
    if scale is None:
        raise ValueError(f"{name} = {text!r}: unit must be one of rad/s, krad/s, Hz, kHz")
    return check_range(name, value * scale, 0, math.inf, lo_open=True, hi_open=True)


def parse_band(text, name: str) -> tuple[float, float | None]:
    """A band ``"LO:HI"`` [rad/s]; ``HI`` may be ``nyquist`` (returned as None)."""
    parts = list(text) if isinstance(text, (list, tuple)) else str(text).split(":")
    if len(parts) != 2:
        raise ValueError(f"{name} = {text!r}: write LO:HI, e.g. 1rad/s:100rad/s or 3000rad/s:nyquist")
    lo = parse_frequency(parts[0], f"{name} lower edge")
    hi_text = parts[1]
    hi = None if str(hi_text).strip().lower() == "nyquist" else parse_frequency(hi_text, f"{name} upper edge")
    return lo, hi


_STRICT = re.compile(rf"({_NUMBER})([A-Za-z]+)")  # physical values: number and unit, nothing between
_TORQUE_UNITS = {"Nm": 1.0, "mNm": 1e-3, "uNm": 1e-6}
_CURRENT_UNITS = {"A": 1.0, "mA": 1e-3}
_ANGLE_UNITS = {"rad": 1.0, "mrad": 1e-3, "urad": 1e-6}


def _parse_physical(text, name: str, units: dict, example: str, why: str) -> float:
    """A positive value from a number (the first unit's) or a strict ``"5mNm"``: ``units`` maps unit to factor.

    A factor of None is a unit that needs the problem (``why`` says so).
    """
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        return check_range(name, text, 0, math.inf, lo_open=True, hi_open=True)
    allowed = ", ".join(units)
    m = _STRICT.fullmatch(str(text).strip())
    if not m:
        raise ValueError(f"{name} = {text!r} is not a value: write a number and its unit with no space, e.g. {example}")
    value, unit = float(m.group(1)), m.group(2)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {text!r} is out of range: allowed (0, inf) in {allowed}")
    if unit not in units:
        raise ValueError(f"{name} = {text!r}: unit must be one of {allowed}")
    if units[unit] is None:
        raise ValueError(f"{name} = {text!r}: {why}")
    return check_range(name, value * units[unit], 0, math.inf, lo_open=True, hi_open=True)


def parse_torque(text: str | float, name: str = "chatter_bound", ktn: float | None = None) -> float:
    """An RMS torque [N m] from ``"5mNm"``, ``"0.2A"`` (times ``ktn`` [N m/A]) or a number (N m).

    Units: Nm, mNm, uNm, and A, mA through the nominal torque constant
    ``ktn``; the value must be positive and finite.
    """
    current = {u: None if ktn is None else f * ktn for u, f in _CURRENT_UNITS.items()}
    why = "a current needs the problem's Ktn (give it in Nm, or a problem)"
    return _parse_physical(text, name, {**_TORQUE_UNITS, **current}, "5mNm or 0.2A", why)


def parse_angle(text: str | float, name: str = "jitter_bound", counts_per_rev: int | None = None) -> float:
    """An RMS angle [rad] from ``"20urad"``, ``"0.5count"`` (of an encoder of ``counts_per_rev``) or a number (rad).

    Units: rad, mrad, urad, and count(s), one encoder step ``2*pi/counts_per_rev``.
    """
    step = None if counts_per_rev is None else 2 * math.pi / counts_per_rev
    why = "counts need the problem's encoder (give it in rad, or a problem)"
    return _parse_physical(text, name, {**_ANGLE_UNITS, "count": step, "counts": step}, "20urad or 0.5count", why)


def parse_ms(text: str | float, name: str = "ms") -> float:
    """Sensitivity peak limit as an absolute value > 1, from ``2.0`` or ``"6dB"``."""
    if isinstance(text, (int, float)):
        value = float(text)
    else:
        value, unit = _split(text, name, "2.0 or 6dB (a peak > 1)")
        if unit.lower() == "db":
            value = 10 ** (check_range(f"{name} [dB]", value, *DB_RANGE) / 20)
        elif unit:
            raise ValueError(f"{name} = {text!r}: write an absolute value (2.0) or dB (6dB)")
    return check_range(name, value, 1.0, math.inf, lo_open=True, hi_open=True)


@dataclass(frozen=True)
class Spec:
    """What a design must achieve.

    minimise   max |theta/tau_l| over the disturbance band
    subject to max |theta/eps| (or |u/eps|) <= noise bound over the noise band,
               max |S| <= ms over (0, Nyquist], closed loop stable,
               optional margins and pole radius, parameter bounds,
               optional encoder-noise budgets in physical units
               (``dobopt.noise``): the RMS torque-reference noise (chatter)
               and the RMS position fluctuation (jitter) that the encoder's
               quantisation causes, each from an exact discrete-time H2 norm.

    Every field takes the command line's strings as well as numbers:
    ``Spec(noise_bound_db="-20dB", chatter_bound="5mNm", ms="6dB")``.

    Parameters
    ----------
    noise_bound_db : float, str or None
        Bound on the noise map over the noise band [dB]; None: no dB bound.
    disturbance_band : (float, float)
        [rad/s]; default (1, 100).
    noise_band : (float, float or None)
        [rad/s]; None for the upper edge means the Nyquist frequency.
    noise_channel : str
        ``"position"`` (theta/eps, dB) or ``"torque"`` (u/eps, dB re 1 Nm/rad).
    ms : float
        Limit on the sensitivity peak, absolute (> 1); default 2.0.
    gain_margin_db, phase_margin_deg : float, optional
        Lower limits on the classical margins.
    pole_radius : float, optional
        Every closed-loop pole |z| <= pole_radius, in [1e-3, 1).
    bounds : mapping
        Per-parameter search boxes ``{name: (lo, hi)}`` overriding the defaults.
    chatter_bound : float or str, optional
        RMS torque-reference noise caused by the encoder [N m RMS]
        (``"5mNm"``; a current such as ``"0.2A"`` only through
        ``spec_from_settings`` with the problem's Ktn).
    jitter_bound : float or str, optional
        RMS fluctuation of the angle caused by the encoder [rad RMS]
        (``"20urad"``; counts only through ``spec_from_settings`` with the
        problem's encoder). The mean offset ``q/2*T(1)`` is design
        independent and reported apart, not bounded.
    """

    noise_bound_db: float = -20.0
    disturbance_band: tuple[float, float] = (1.0, 100.0)
    noise_band: tuple[float, float | None] = (3000.0, None)
    noise_channel: str = "position"
    ms: float = 2.0
    gain_margin_db: float | None = None
    phase_margin_deg: float | None = None
    pole_radius: float | None = None
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    chatter_bound: float | None = None
    jitter_bound: float | None = None

    def __post_init__(self):
        if self.noise_bound_db is not None:
            object.__setattr__(self, "noise_bound_db", parse_db(self.noise_bound_db, "noise_bound"))
        for name, parse in (("chatter_bound", parse_torque), ("jitter_bound", parse_angle)):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, parse(getattr(self, name), name))
        for name in ("disturbance_band", "noise_band"):
            if isinstance(getattr(self, name), str):
                object.__setattr__(self, name, parse_band(getattr(self, name), name))
        if self.gain_margin_db is not None:
            object.__setattr__(self, "gain_margin_db", parse_db(self.gain_margin_db, "gain_margin"))
        lo, hi = (
            check_range(f"disturbance_band {e}", v, 0, math.inf, lo_open=True, hi_open=True)
            for e, v in zip(
                ("lower edge", "upper edge"), check_pair("disturbance_band", self.disturbance_band), strict=True
            )
        )
        if hi <= lo:
            raise ValueError(f"disturbance_band = {lo:g}:{hi:g} rad/s: the upper edge must exceed the lower")
        object.__setattr__(self, "disturbance_band", (lo, hi))
        nlo, nhi = check_pair("noise_band", self.noise_band)
        nlo = check_range("noise_band lower edge", nlo, 0, math.inf, lo_open=True, hi_open=True)
        if nhi is not None:
            nhi = check_range("noise_band upper edge", nhi, nlo, math.inf, lo_open=True, hi_open=True)
        object.__setattr__(self, "noise_band", (nlo, nhi))
        if not isinstance(self.noise_channel, str) or self.noise_channel not in CHANNELS:
            raise ValueError(f"noise_channel = {self.noise_channel!r} is not allowed: one of {', '.join(CHANNELS)}")
        object.__setattr__(self, "ms", parse_ms(self.ms))
        if self.gain_margin_db is not None:
            object.__setattr__(
                self, "gain_margin_db", check_range("gain_margin", self.gain_margin_db, 0, 100, lo_open=True)
            )
        if self.phase_margin_deg is not None:
            object.__setattr__(
                self,
                "phase_margin_deg",
                check_range("phase_margin", self.phase_margin_deg, 0, 90, lo_open=True, hi_open=True),
            )
        if self.pole_radius is not None:
            object.__setattr__(self, "pole_radius", _pole_radius(self.pole_radius))
        check_type("bounds", self.bounds, Mapping, "a mapping {name: (lo, hi)}")
        object.__setattr__(self, "bounds", _parse_bounds(self.bounds))

    @property
    def ms_db(self) -> float:
        """The sensitivity limit in dB."""
        return 20 * math.log10(self.ms)

    def resolve(self, impl: Implementation) -> Spec:
        """Check the bands against the Nyquist frequency and fill in its value."""
        nyq = impl.nyquist
        lo, hi = self.disturbance_band
        floor = lowest_frequency(nyq)
        for name, edge in (("disturbance_band", lo), ("noise_band", self.noise_band[0])):
            if edge < floor:
                raise ValueError(
                    f"{name} lower edge {edge:g} rad/s must be >= {floor:.3g} rad/s (w*ts >= {LOWEST_WTS:g} at ts ="
                    f" {impl.ts:g} s: lower, the sampled loop's response is lost to rounding)"
                )
        if hi >= nyq:
            raise ValueError(
                f"disturbance_band upper edge {hi:g} rad/s must lie below the Nyquist frequency {nyq:g} rad/s"
            )
        nlo, nhi = self.noise_band
        nhi = nyq if nhi is None else nhi
        if nlo >= nyq or nhi > nyq * (1 + 1e-12):
            raise ValueError(f"noise_band = {nlo:g}:{nhi:g} rad/s must lie in (0, Nyquist = {nyq:g} rad/s]")
        return Spec(**{**asdict(self), "noise_band": (nlo, min(nhi, nyq)), "bounds": dict(self.bounds)})

    def effective_ms(self) -> float:
        """The |S| limit of the sensitivity circle that implies the margin limits.

        ``|1+L| >= r`` guarantees a gain margin of ``1/(1-r)`` and a phase
        margin of ``2*asin(r/2)``, so a margin limit tightens the Ms limit to
        ``1/r``. Sufficient, not necessary: the search's starts use it, the
        polish imposes the margins exactly (``dobopt.optimize.Nlp``).
        """
        r = 1.0 / self.ms
        if self.gain_margin_db is not None:
            r = max(r, 1.0 - 10 ** (-self.gain_margin_db / 20))
        if self.phase_margin_deg is not None:
            r = max(r, 2 * math.sin(math.radians(self.phase_margin_deg) / 2))
        return 1.0 / r

    def to_dict(self) -> dict:
        """Every value, in rad/s and dB."""
        return {
            "noise_bound_db": self.noise_bound_db,
            "noise_channel": self.noise_channel,
            "disturbance_band_rad_s": list(self.disturbance_band),
            "noise_band_rad_s": list(self.noise_band),
            "ms": self.ms,
            "ms_db": self.ms_db,
            "gain_margin_db": self.gain_margin_db,
            "phase_margin_deg": self.phase_margin_deg,
            "pole_radius": self.pole_radius,
            "bounds": {k: list(v) for k, v in self.bounds.items()},
            "chatter_bound_nm": self.chatter_bound,
            "jitter_bound_rad": self.jitter_bound,
        }


def _pole_radius(value) -> float:
    return check_range("pole_radius", value, *POLE_RADIUS_RANGE, hi_open=True)


SPEC_KEYS = (
    "noise_bound",
    "disturbance_band",
    "noise_band",
    "noise_channel",
    "ms",
    "gain_margin",
    "phase_margin",
    "pole_radius",
    "bounds",
    "chatter_bound",
    "jitter_bound",
)
_RATE_PARAMS = ("g_v", "g_dis", "g_disv", "k2")  # in rad/s: units accepted


def _parse_bounds(bounds: Mapping) -> dict[str, tuple[float, float]]:
    if not isinstance(bounds, Mapping):
        raise ValueError(f"bounds = {bounds!r}: write a table of name = [lower, upper]")
    known = list(dict.fromkeys(p for f in FAMILIES.values() for p in f.params))
    out = {}
    for name, pair in dict(bounds).items():
        if name not in known:
            raise ValueError(f"bounds.{name}: no family has a parameter {name!r}: one of {', '.join(known)}")
        if not isinstance(pair, (list, tuple)) or len(pair) != 2:
            raise ValueError(f"bounds.{name} = {pair!r}: write [lower, upper]")
        if name in _RATE_PARAMS:
            out[name] = tuple(parse_frequency(v, f"bounds.{name}") for v in pair)
        else:
            out[name] = tuple(check_range(f"bounds.{name}", v, 0, math.inf, lo_open=True, hi_open=True) for v in pair)
    return out


def spec_from_settings(settings: Mapping, problem=None) -> Spec:
    """A Spec from values as users write them (problem file ``[spec]``, CLI).

    Keys: ``noise_bound`` ("-20dB", or "none": no dB bound),
    ``disturbance_band`` / ``noise_band`` ("LO:HI", HI may be "nyquist"),
    ``noise_channel``, ``ms`` (2.0 or "6dB"), ``gain_margin`` ("6dB"),
    ``phase_margin`` (degrees), ``pole_radius``, ``bounds`` ({name: [lo,
    hi]}), ``chatter_bound`` ("5mNm", or "0.2A" through the problem's Ktn),
    ``jitter_bound`` ("20urad", or "0.5count" of the problem's encoder).
    Missing keys take the defaults.

    Parameters
    ----------
    settings : mapping
        The keys above.
    problem : Problem, optional
        Gives Ktn [N m/A] for currents and the encoder for counts.
    """
    check_type("settings", settings, Mapping, "a mapping of spec keys to values")
    unknown = sorted(set(settings) - set(SPEC_KEYS))
    if unknown:
        raise ValueError(f"spec: unknown key {', '.join(unknown)}; allowed: {', '.join(SPEC_KEYS)}")
    kw: dict = {}
    if settings.get("noise_bound") is not None:
        none = isinstance(settings["noise_bound"], str) and settings["noise_bound"].strip().lower() == "none"
        kw["noise_bound_db"] = None if none else parse_db(settings["noise_bound"], "noise_bound")
    ktn = problem.nominal.ktn if problem is not None else None
    counts = problem.implementation.counts_per_rev if problem is not None else None
    if settings.get("chatter_bound") is not None:
        kw["chatter_bound"] = parse_torque(settings["chatter_bound"], "chatter_bound", ktn)
    if settings.get("jitter_bound") is not None:
        kw["jitter_bound"] = parse_angle(settings["jitter_bound"], "jitter_bound", counts)
    for key in ("disturbance_band", "noise_band"):
        if settings.get(key) is not None:
            kw[key] = parse_band(settings[key], key)
    if settings.get("noise_channel") is not None:
        kw["noise_channel"] = settings["noise_channel"]
    if settings.get("ms") is not None:
        kw["ms"] = parse_ms(settings["ms"])
    if settings.get("gain_margin") is not None:
        kw["gain_margin_db"] = parse_db(settings["gain_margin"], "gain_margin")
    if settings.get("phase_margin") is not None:
        kw["phase_margin_deg"] = check_range(
            "phase_margin", settings["phase_margin"], 0, 90, lo_open=True, hi_open=True
        )
    if settings.get("pole_radius") is not None:
        kw["pole_radius"] = _pole_radius(settings["pole_radius"])
    if settings.get("bounds") is not None:
        kw["bounds"] = _parse_bounds(settings["bounds"])
    if kw.get("disturbance_band") and kw["disturbance_band"][1] is None:
        raise ValueError("disturbance_band upper edge must be a frequency, not nyquist")
    return Spec(**kw)
