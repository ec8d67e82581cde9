"""Bounded caches of the search's pure, expensive steps (the scan, the NLP's construction).

``memoise(maxsize)`` wraps a function whose result depends only on the
values of its arguments. The arguments are turned into a key by ``freeze``:
numbers, strings, enums, tuples, lists, mappings, numpy arrays (by value),
functions (by identity) and frozen dataclasses of these (field by field).
Anything else (a python-control system, a mutable object) raises
``TypeError`` in ``freeze``, and the wrapped function is then simply called:
an input that could change behind the cache's back is never cached. Each
wrapped function has its own ``functools.lru_cache`` of at most ``maxsize``
entries (``cache_info``/``cache_clear`` as usual); nothing else is kept.

A cached result is shared by every caller with equal inputs, so it must be
treated as immutable (arrays are returned read-only where they are results).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import types
from collections.abc import Callable, Mapping

import numpy as np

__all__ = ["freeze", "memoise"]

_ATOMS = (type(None), bool, int, float, complex, str, bytes, enum.Enum)


def freeze(value) -> object:
    """A hashable key equal for equal values; ``TypeError`` for what cannot be keyed safely."""
    if isinstance(value, _ATOMS):
        return value
    if isinstance(value, (tuple, list)):
        return (type(value).__name__, *(freeze(v) for v in value))
    if isinstance(value, Mapping):
        return ("mapping", *sorted((freeze(k), freeze(v)) for k, v in value.items()))
    if isinstance(value, np.ndarray):
        return ("ndarray", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (types.FunctionType, types.BuiltinFunctionType, type)):
        return value  # by identity: a function's behaviour does not change under a caller
    if dataclasses.is_dataclass(value) and not isinstance(value, type) and value.__dataclass_params__.frozen:
        return (type(value), *(freeze(getattr(value, f.name)) for f in dataclasses.fields(value)))
    raise TypeError(f"cannot key a {type(value).__name__}")


class _Keyed:
    """Arguments with their frozen key: hashed and compared by the key alone."""

    __slots__ = ("key", "args")

    def __init__(self, key, args):
        self.key, self.args = key, args

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _Keyed) and self.key == other.key


def memoise(maxsize: int) -> Callable[[Callable], Callable]:
    """Cache a pure function of positional arguments on their values (at most ``maxsize`` results)."""

    def wrap(function: Callable) -> Callable:
        @functools.lru_cache(maxsize=maxsize)
        def cached(keyed: _Keyed):
            return function(*keyed.args)

        @functools.wraps(function)
        def call(*args):
            try:
                keyed = _Keyed(freeze(args), args)
                hash(keyed)
            except TypeError:
                return function(*args)
            return cached(keyed)

        call.cache_info, call.cache_clear = cached.cache_info, cached.cache_clear
        return call

    return wrap
