"""Validation of user values: one message format for every field."""

from __future__ import annotations

import math

__all__ = ["check_range"]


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
