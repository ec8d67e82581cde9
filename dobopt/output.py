"""Writing results: JSON-safe values and atomic files.

Numerical code returns values; the CLI and the report write them, through
these, so a failed run leaves no half-written file and JSON stays strict.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["json_safe", "check_target", "write_atomic", "fmt", "params_text", "comparison_rows"]


def json_safe(obj):
    """Strict-JSON values: non-finite floats become None, tuples lists, numpy scalars floats."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def check_target(path: str | os.PathLike | None, option: str) -> None:
    """Refuse an output path before the work: a directory, or in a missing directory."""
    if path is None:
        return
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"{option} {str(path)!r} is a directory")
    if not target.resolve().parent.is_dir():
        raise ValueError(f"{option} {str(path)!r}: directory {str(target.parent)!r} does not exist")


def write_atomic(path: str | os.PathLike, write, mode: str = "w", option: str = "--json") -> None:
    """Write through a temporary file in the same directory and a rename.

    ``write(fh)`` writes the content; a failure leaves no file behind and an
    existing one untouched.
    """
    check_target(path, option)
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.resolve().parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if "b" not in mode else {})) as fh:
            write(fh)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; a user expects the usual mode
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def fmt(x, digits: int = 2) -> str:
    """A table cell: ``-`` for a missing value, yes/no, inf, or fixed decimals."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float) and math.isnan(x):
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits}f}"


def params_text(params: dict) -> str:
    """``g_v=767.2 g_dis=1034``."""
    return " ".join(f"{k}={v:.4g}" for k, v in params.items()) or "-"


def _sim_cells(sim) -> tuple[str, str, str]:
    if sim is None:
        return "-", "-", "-"
    if sim.diverged:
        return f"diverged at {sim.diverged_at_s:.4f} s", "-", "-"
    return tuple(
        fmt(None if v is None else 1e3 * v, 3) for v in (sim.peak_error_rad, sim.rms_error_rad, sim.chatter_nm)
    )


def comparison_rows(report, timing: bool = True) -> list[tuple[str, ...]]:
    """The comparison table of a DesignReport, header first; the best design marked ``*``.

    ``timing=False`` leaves the solve times out (for reproducible reports).
    """
    bilateral = getattr(report.validation, "name", None) == "bilateral"
    header = (
        "design",
        "family",
        "kind",
        "status",
        "parameters",
        "dist dB",
        "noise dB",
        "Ms dB",
        "GM dB",
        "PM deg",
        "stable",
        "meets spec",
        *(("time s",) if timing else ()),
        "sim peak diff mrad" if bilateral else "sim peak err mrad",
        "sim rms mrad",
        "chatter mNm",
    )
    best = report.best
    rows = [header]
    for d in report.designs:
        ev = d.evaluation
        rows.append(
            (
                d.name + (" *" if best is not None and d.name == best.name else ""),
                d.family,
                d.kind,
                d.status,
                params_text(d.params),
                fmt(ev and ev.disturbance_db),
                fmt(ev and ev.noise_db),
                fmt(ev and ev.ms_db),
                fmt(ev and ev.gain_margin_db, 1),
                fmt(ev and ev.phase_margin_deg, 1),
                fmt(ev.stable) if ev else "-",
                fmt(d.meets_spec),
                *((f"{d.solve_time_s:.3f}",) if timing else ()),
                *_sim_cells(d.simulation),
            )
        )
    return rows
