"""dobopt: certified optimal disturbance-observer cut-offs.

Design the cut-offs of a disturbance observer (1st-order, conventional,
2nd-order, velocity-based) for the discrete-time loop that runs, minimising
low-frequency disturbance sensitivity under a high-frequency noise bound and a
stability margin, and compare with the paper's baselines.

The verbs: ``design``, ``simulate``, ``tradeoff``, ``bound``, ``write_report``
and ``export``. ``simulate``, ``tradeoff``, ``bound`` and ``export`` are also
modules, callable as their function (``dobopt._verbs``): ``dobopt.simulate(...)``
is ``dobopt.simulate.simulate(...)`` and ``dobopt.export(...)`` is
``dobopt.export.export_design(...)``.
"""

from __future__ import annotations

import importlib
import sys
import types

TYPE_CHECKING = False  # typing.TYPE_CHECKING without importing typing (17 ms); type checkers read it as True

if TYPE_CHECKING:
    from . import bound as bound
    from . import export as export
    from . import robust as robust
    from . import simulate as simulate
    from . import tracking as tracking
    from . import tradeoff as tradeoff
    from .certify import Evaluation as Evaluation
    from .certify import evaluate as evaluate
    from .designs import DesignReport as DesignReport
    from .designs import design as design
    from .designs import optimise as optimise
    from .loop import Loop as Loop
    from .loop import Maps as Maps
    from .model import Implementation as Implementation
    from .model import Nominal as Nominal
    from .model import Outer as Outer
    from .model import Plant as Plant
    from .model import Problem as Problem
    from .montecarlo import montecarlo as montecarlo
    from .observers import FAMILIES as FAMILIES
    from .observers import Family as Family
    from .observers import baselines as baselines
    from .observers import get_family as get_family
    from .plants import LtiPlant as LtiPlant
    from .plants import TwoInertiaPlant as TwoInertiaPlant
    from .problems import load_problem as load_problem
    from .report import write_report as write_report
    from .result import Design as Design
    from .robust import RobustSet as RobustSet
    from .solve import Search as Search
    from .solve import SolverSettings as SolverSettings
    from .solve import Status as Status
    from .spec import Spec as Spec
    from .spec import spec_from_settings as spec_from_settings

# Public name -> submodule defining it. ``import dobopt`` loads none of them: a
# name's submodule (and what it needs: python-control, casadi, numba, ...) is
# imported on first access (PEP 562), so a command pays only for what it uses.
_LAZY = {
    "Evaluation": ("certify", "Evaluation"),
    "evaluate": ("certify", "evaluate"),
    "DesignReport": ("designs", "DesignReport"),
    "design": ("designs", "design"),
    "optimise": ("designs", "optimise"),
    "Loop": ("loop", "Loop"),
    "Maps": ("loop", "Maps"),
    "Implementation": ("model", "Implementation"),
    "Nominal": ("model", "Nominal"),
    "Outer": ("model", "Outer"),
    "Plant": ("model", "Plant"),
    "Problem": ("model", "Problem"),
    "montecarlo": ("montecarlo", "montecarlo"),
    "FAMILIES": ("observers", "FAMILIES"),
    "Family": ("observers", "Family"),
    "baselines": ("observers", "baselines"),
    "get_family": ("observers", "get_family"),
    "LtiPlant": ("plants", "LtiPlant"),
    "TwoInertiaPlant": ("plants", "TwoInertiaPlant"),
    "load_problem": ("problems", "load_problem"),
    "Design": ("result", "Design"),
    "Search": ("solve", "Search"),
    "SolverSettings": ("solve", "SolverSettings"),
    "Status": ("solve", "Status"),
    "Spec": ("spec", "Spec"),
    "spec_from_settings": ("spec", "spec_from_settings"),
    "write_report": ("report", "write_report"),
    "bound": ("bound", None),
    "export": ("export", None),
    "robust": ("robust", None),
    "RobustSet": ("robust", "RobustSet"),
    "simulate": ("simulate", None),
    "tracking": ("tracking", None),
    "tradeoff": ("tradeoff", None),
}

__all__ = [
    "Design",
    "DesignReport",
    "Evaluation",
    "FAMILIES",
    "Family",
    "Implementation",
    "Loop",
    "LtiPlant",
    "Maps",
    "Nominal",
    "Outer",
    "Plant",
    "Problem",
    "Search",
    "SolverSettings",
    "Spec",
    "Status",
    "TwoInertiaPlant",
    "baselines",
    "design",
    "evaluate",
    "get_family",
    "load_problem",
    "montecarlo",
    "optimise",
    "spec_from_settings",
    "simulate",
    "tradeoff",
    "bound",
    "write_report",
    "export",
    "tracking",
    "robust",
    "RobustSet",
]
__version__ = "0.1.0"


def __getattr__(name: str):
    """The public name ``name``, importing its submodule on first access."""
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module, attr = _LAZY[name]
    value = importlib.import_module(f".{module}", __name__)
    if attr is not None:
        value = getattr(value, attr)
    globals()[name] = value  # later accesses are plain attribute look-ups
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


class _Package(types.ModuleType):
    """This package's module type: a public name keeps its value when a submodule of that name is loaded."""

    def __setattr__(self, name: str, value) -> None:
        # The import system binds a loaded submodule to its name in the package: ``dobopt.montecarlo``
        # names the function, as when it was imported eagerly (``__getattr__`` supplies it).
        if name in _LAZY and _LAZY[name][1] is not None and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
