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

import importlib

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
from .result import Design as Design
from .solve import Search as Search
from .solve import SolverSettings as SolverSettings
from .solve import Status as Status
from .spec import Spec as Spec
from .spec import spec_from_settings as spec_from_settings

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
]

# Loaded on first use (PEP 562): name -> (module, attribute; None for the module itself).
_LAZY = {
    "simulate": ("simulate", None),
    "tradeoff": ("tradeoff", None),
    "bound": ("bound", None),
    "export": ("export", None),
    "tracking": ("tracking", None),
    "write_report": ("report", "write_report"),
}


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module, attr = _LAZY[name]
    value = importlib.import_module(f".{module}", __name__)
    return value if attr is None else getattr(value, attr)


def __dir__():
    return sorted({*globals(), *_LAZY})


__version__ = "0.1.0"
