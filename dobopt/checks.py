"""Validation of user values: one message format for every field.

``check_range`` for numbers, ``check_physical`` for physical values (one
range, ``PHYSICAL``), ``check_int`` for counts, ``check_pair`` for ``[lo, hi]``
pairs, ``check_fields`` for the numbers of a settings dataclass and
``check_type`` for the arguments of library calls. Each names the field (or
argument) and what it takes; ``MAX_FIR`` is the one work limit shared by modules.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = [
    "check_range",
    "check_physical",
    "check_int",
    "check_pair",
    "check_type",
    "check_fields",
    "PHYSICAL",
    "MAX_FIR",
]

# Positive physical values (SI: kg m^2, Nm/A, 1/s^2, s, ...): wider than any motion
# system, narrow enough that their products and ratios stay finite in double arithmetic.
PHYSICAL = (1e-12, 1e12)
# FIR length of the Youla parameter (dobopt.bound): the SOCP grows with its square.
MAX_FIR = 256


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
    x = _number(name, value)
    below = x <= lo if lo_open else x < lo
    above = x >= hi if hi_open else x > hi
    if math.isnan(x) or below or above:
        left, right = "(" if lo_open else "[", ")" if hi_open else "]"
        raise ValueError(f"{name} = {_short(value)} is out of range: allowed {left}{lo:g}, {hi:g}{right}")
    return x


def check_physical(name: str, value, zero: bool = False) -> float:
    """A physical value in ``PHYSICAL`` (or exactly 0 if ``zero``), as float; ValueError naming the range otherwise."""
    x, (lo, hi) = _number(name, value), PHYSICAL
    if lo <= x <= hi or (zero and x == 0):
        return x
    raise ValueError(f"{name} = {_short(value)} is out of range: allowed [{lo:g}, {hi:g}]" + (" or 0" if zero else ""))


def check_int(name: str, value, lo: int, hi: int) -> int:
    """Return ``value`` as int if it is an integer in ``[lo, hi]``, else raise ValueError naming the range."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):  # 2000.0, "1", true: a type slip
        raise ValueError(f"{name} = {_short(value)} is not an integer: allowed integers in [{lo}, {hi}]")
    if not lo <= value <= hi:
        raise ValueError(f"{name} = {_short(value)} is out of range: allowed integers in [{lo}, {hi}]")
    return int(value)


def check_pair(name: str, value) -> tuple:
    """``value`` as a 2-tuple if it is a list or tuple of two items, else raise ValueError."""
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"{name} = {_short(value)} must be a pair [lower, upper]")
    return tuple(value)


def check_type(name: str, value, types: type | tuple[type, ...], what: str):
    """Return ``value`` if it is an instance of ``types``, else raise TypeError saying what ``name`` takes."""
    if not isinstance(value, types) or (isinstance(value, bool) and bool not in _as_tuple(types)):
        raise TypeError(f"{name} must be {what}, got {type(value).__name__} {_short(value)}")
    return value


def check_fields(obj, prefix: str) -> None:
    """Type-check a frozen settings dataclass by its defaults, before any relation between fields.

    A field whose default is a float must be a finite number, one whose
    default is a tuple a list or tuple of finite numbers, a bool a bool; the
    values are stored as floats and tuples. Bools and strings are refused
    where numbers are expected, so ``true`` is never taken as 1.0.
    """
    for f in dataclasses.fields(obj):
        name, value = f"{prefix}.{f.name}", getattr(obj, f.name)
        if isinstance(f.default, bool):
            if not isinstance(value, bool):
                raise ValueError(f"{name} = {_short(value)} must be true or false")
        elif isinstance(f.default, float):
            object.__setattr__(obj, f.name, check_range(name, value, -math.inf, math.inf, lo_open=True, hi_open=True))
        elif isinstance(f.default, tuple):
            if not isinstance(value, (list, tuple)):
                raise ValueError(f"{name} = {_short(value)} must be a list of numbers")
            finite = (check_range(name, v, -math.inf, math.inf, lo_open=True, hi_open=True) for v in value)
            object.__setattr__(obj, f.name, tuple(finite))


def _number(name: str, value) -> float:
    """``value`` as float; ValueError if it is not a number (bools and strings are not)."""
    try:
        if isinstance(value, (bool, str)):
            raise TypeError
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {_short(value)} is not a number") from None


def _as_tuple(types) -> tuple:
    return types if isinstance(types, tuple) else (types,)


def _short(value, limit: int = 60) -> str:
    """``repr`` of a value, cut to one short line."""
    text = repr(value).replace("\n", " ")
    return text if len(text) <= limit else text[: limit - 3] + "..."
