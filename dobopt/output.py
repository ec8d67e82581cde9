"""Writing results: JSON-safe values and atomic files.

Numerical code returns values; the CLI and the report write them, through
these, so a failed run leaves no half-written file and JSON stays strict.
"""

from __future__ import annotations

import math
import os
import stat
import tempfile
from pathlib import Path

import numpy as np

__all__ = [
    "json_safe",
    "output_path",
    "check_writable",
    "check_target",
    "write_atomic",
    "fmt",
    "params_text",
    "comparison_rows",
    "noise_cells",
]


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


def output_path(path: str | os.PathLike, option: str) -> Path:
    """The absolute path an output goes to, symlinks followed; ValueError naming the option if it is empty."""
    if not isinstance(path, (str, os.PathLike)) or not os.fspath(path):
        raise ValueError(f"{option} {path!r}: give a file name")
    target = Path(os.path.realpath(path))
    if target.is_symlink():  # realpath stops at a loop
        raise ValueError(f"{option} {str(path)!r} is a symlink loop")
    return target


def check_writable(directory: Path, option: str, path) -> None:
    """Refuse, before the work, a directory a new file cannot be made in (by trying it)."""
    if not directory.is_dir():
        raise ValueError(f"{option} {str(path)!r}: directory {str(directory)!r} does not exist")
    try:
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".dobopt-probe.")
    except OSError as exc:
        raise ValueError(f"{option} {str(path)!r}: cannot write in {str(directory)!r} ({exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)


def check_target(path: str | os.PathLike | None, option: str) -> Path | None:
    """Refuse an output file before the work; returns where it will be written.

    A symlink is followed (the file it names is written); a directory, a
    device, a FIFO or any other non-regular file is refused, as is a
    directory that does not exist or cannot be written in.
    """
    if path is None:
        return None
    target = output_path(path, option)
    if target.is_dir():
        raise ValueError(f"{option} {str(path)!r} is a directory")
    if target.exists() and not target.is_file():
        raise ValueError(
            f"{option} {str(path)!r} is not a regular file (a device, FIFO or socket); refusing to replace it"
        )
    check_writable(target.parent, option, path)
    return target


def write_atomic(path: str | os.PathLike, write, mode: str = "w", option: str = "--json") -> None:
    """Write through a temporary file in the same directory and a rename.

    ``write(fh)`` writes the content; a failure leaves no file behind and an
    existing one untouched. A symlink is written through: the file it names is
    replaced, keeping its permissions. An OSError becomes a ValueError naming
    the option.
    """
    target = check_target(path, option)
    try:
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    except OSError as exc:
        raise ValueError(f"{option} {str(path)!r}: cannot write ({exc.strerror})") from None
    try:
        with os.fdopen(fd, mode, **({"encoding": "utf-8"} if "b" not in mode else {})) as fh:
            write(fh)
        if target.exists():
            perms = stat.S_IMODE(target.stat().st_mode)
        else:
            umask = os.umask(0)
            os.umask(umask)
            perms = 0o666 & ~umask  # mkstemp makes 0600; a user expects the usual mode
        os.chmod(tmp, perms)
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise ValueError(f"{option} {str(path)!r}: cannot write ({exc.strerror})") from None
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


def noise_cells(report, i: int | None) -> tuple[str, ...]:
    """The encoder-noise columns of the comparison table: the header (``i`` None) or design ``i``'s cells.

    Chatter [mNm RMS] and jitter fluctuation [urad RMS], each as
    ``predicted/simulated`` (``dobopt.noise``; the simulation against its
    ideal-sensing twin), and the model that holds. Empty without a validation.
    """
    if not getattr(report, "noise", ()):
        return ()
    if i is None:
        return ("enc chatter mNm pred/sim", "enc jitter urad pred/sim", "noise model")
    c = report.noise_columns(i)

    def pair(pred, sim, scale):
        return f"{fmt(None if pred is None else scale * pred, 3)}/{fmt(None if sim is None else scale * sim, 3)}"

    return (
        pair(c["chatter_pred_nm"], c["chatter_sim_nm"], 1e3),
        pair(c["jitter_pred_rad"], c["jitter_sim_rad"], 1e6),
        c["noise_model"] or "-",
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
        *noise_cells(report, None),
    )
    best = report.best
    rows = [header]
    for i, d in enumerate(report.designs):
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
                *noise_cells(report, i),
            )
        )
    return rows
