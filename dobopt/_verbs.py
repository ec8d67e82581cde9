"""Modules that are also their verb: ``dobopt.simulate(...)`` calls ``dobopt.simulate.simulate``.

``simulate``, ``tradeoff``, ``bound`` and ``export`` are modules and, at the
top level, verbs. The import system sets ``dobopt.simulate`` to the module
whenever the module is first imported, so a plain function of that name in
``dobopt/__init__.py`` would be replaced depending on import order; instead
each such module makes itself callable (its class becomes a subclass of
``types.ModuleType`` with ``__call__``), and ``dobopt.simulate`` is the same
object however it was reached, with ``dobopt.simulate.Scenario`` still there.
"""

from __future__ import annotations

import sys
import types
from collections.abc import Callable

__all__ = ["callable_module"]


def callable_module(name: str, function: Callable) -> None:
    """Make the module ``name`` (already in ``sys.modules``) callable as ``function``."""

    class VerbModule(types.ModuleType):
        def __call__(self, *args, **kwargs):
            return function(*args, **kwargs)

    VerbModule.__call__.__doc__ = function.__doc__
    VerbModule.__name__ = VerbModule.__qualname__ = f"{function.__name__}_module"
    sys.modules[name].__class__ = VerbModule
