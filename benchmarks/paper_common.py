"""Shared pieces of the paper benchmarks: claims and verdicts, tables, figures, the command line.

Every ``benchmarks/paper_*.py`` defines ``run(out_dir, quick) -> Result``: it
measures, writes its figure(s) into ``out_dir`` and returns the table it prints
and one ``Claim`` per statement of the paper, each with the measured figure, the
criterion used to judge it and the verdict. Run alone, a script prints its result
and writes its figures (default ``benchmarks/report/``); ``run_all.py`` runs them
all into one report.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dobopt.output import align

SUPPORTED = "supported"
NOT_SUPPORTED = "NOT supported"
NOT_REPRODUCIBLE = "not reproducible"
DEFAULT_OUT = Path(__file__).resolve().parent / "report"


@dataclass(frozen=True)
class Claim:
    """One statement of the paper, the measurement and whether it supports it."""

    claim: str
    measured: str
    criterion: str
    verdict: str


def median_time(fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """Median wall time [s] of ``repeats`` calls, and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), out


def claim(text: str, measured: str, ok: bool | None, criterion: str) -> Claim:
    """A claim judged by ``ok`` (None: the measurement cannot be made)."""
    verdict = NOT_REPRODUCIBLE if ok is None else SUPPORTED if ok else NOT_SUPPORTED
    return Claim(text, measured, criterion, verdict)


@dataclass(frozen=True)
class Result:
    """What a paper benchmark found."""

    figure: str  # "Fig. 8"
    title: str
    table: str
    claims: tuple[Claim, ...]
    figures: tuple[str, ...]
    notes: tuple[str, ...] = ()
    seconds: float = field(default=0.0, compare=False)


def claims_rows(result: Result) -> list[tuple[str, ...]]:
    return [("claim (paper)", "measured", "criterion", "verdict")] + [
        (c.claim, c.measured, c.criterion, c.verdict) for c in result.claims
    ]


def text(result: Result) -> str:
    """A result as printed: heading, notes, the measurement table, the claims."""
    head = f"== {result.figure}: {result.title} ({result.seconds:.1f} s) =="
    parts = [head, *result.notes, "", result.table, "", align(claims_rows(result))]
    if result.figures:
        parts += ["", "figure: " + ", ".join(result.figures)]
    return "\n".join(parts)


def db(x) -> np.ndarray:
    return 20 * np.log10(np.abs(np.asarray(x)))


def fmt_db(x: float) -> str:
    return f"{x:+.2f} dB"


@contextlib.contextmanager
def style():
    """matplotlib's default style, whatever the user's matplotlibrc says."""
    import matplotlib
    import matplotlib.style  # a submodule: ``import matplotlib`` alone does not load it

    with matplotlib.style.context("default"):
        yield


def figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=100, layout="constrained")


def save(fig, out_dir: Path, name: str) -> str:
    """Write a figure as PNG (reproducibly, as dobopt's reports do); returns its file name."""
    from dobopt.report import save_png

    save_png(fig, Path(out_dir) / name)
    return name


def timed(run: Callable[[Path, bool], Result], out_dir: Path, quick: bool) -> Result:
    clock = time.perf_counter()
    with style():
        result = run(Path(out_dir), quick)
    return Result(**{**result.__dict__, "seconds": time.perf_counter() - clock})


def main(run: Callable[[Path, bool], Result], doc: str | None) -> int:
    """Command line of one paper benchmark: ``[--quick] [--out DIR]``."""
    parser = argparse.ArgumentParser(description=(doc or "").splitlines()[0] if doc else None)
    parser.add_argument("--quick", action="store_true", help="coarser grids, fewer runs (for the test suite)")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="directory for the figures (default: %(default)s)")
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result = timed(run, out, args.quick)
    print(text(result))
    return 0  # a claim the measurement does not support is a finding, not a failure


if __name__ == "__main__":
    sys.exit("paper_common.py is a helper of the paper benchmarks; run one of them or run_all.py")
