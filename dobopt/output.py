"""Writing results: JSON-safe values and atomic files.

Numerical code returns values; the CLI and the report write them, through
these, so a failed run leaves no half-written file and JSON stays strict.
"""

from __future__ import annotations

import math
import os
import shutil
import stat
import sys
import tempfile
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "json_safe",
    "output_path",
    "check_writable",
    "check_target",
    "write_atomic",
    "fmt",
    "params_text",
    "number_text",
    "design_text",
    "align",
    "prose",
    "TABLE_WIDTH",
    "Column",
    "COLUMNS",
    "comparison_rows",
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


def number_text(x: float) -> str:
    """The shortest text that reads back as the same float (``767.31``, ``824800``, ``1e-05``)."""
    text = repr(float(x))
    return text[:-2] if text.endswith(".0") else text


def design_text(family: str, params: dict) -> str:
    """A design in the ``--design`` syntax, every value exact: ``first-order:g_v=767.31,g_dis=1034.2``."""
    return f"{family}:" + ",".join(f"{k}={number_text(v)}" for k, v in params.items())


TABLE_WIDTH = 100  # the default tables fit this many characters; prose is wrapped to it or a narrower terminal


def prose(*lines: str) -> str:
    """Lines of prose for the terminal, wrapped at word boundaries to ``TABLE_WIDTH`` or a narrower terminal.

    Continuation lines are indented by two spaces, so a wrapped note still
    reads as one; words are never broken (a long design name stays whole).
    Output that is not a terminal (a pipe, a file, a test) keeps one line per
    note, for grep and scripts.
    """
    if not sys.stdout.isatty():
        return "\n".join(lines)
    width = max(40, min(TABLE_WIDTH, shutil.get_terminal_size((TABLE_WIDTH, 24)).columns))
    wrap = textwrap.TextWrapper(width, subsequent_indent="  ", break_long_words=False, break_on_hyphens=False)
    return "\n".join(wrap.fill(line) or line for line in "\n".join(lines).split("\n"))


def align(rows: Sequence[Sequence[str]], header_lines: int = 1) -> str:
    """Rows as left-aligned columns (cells as ``str``) with a rule under the first ``header_lines`` rows."""
    rows = [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(header_lines, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


@dataclass(frozen=True)
class Column:
    """One column of the comparison table.

    ``title`` and ``unit`` head it (``unit`` on a second header line in the
    default table, after the title in the wide one); ``cell(report, design)`` gives its text. ``default``: in
    the table that fits ``TABLE_WIDTH`` characters; ``wide``: in ``--wide`` (and the
    report's). ``timing`` marks a column left out of reproducible tables;
    ``shown(report)`` says whether the report has the column's figures.
    """

    title: str | Callable[[Any], str]
    unit: str
    cell: Callable[[Any, Any], str]
    default: bool = False
    wide: bool = True
    timing: bool = False
    shown: Callable[[Any], bool] = lambda report: True  # noqa: E731

    def heading(self, report) -> str:
        return self.title(report) if callable(self.title) else self.title


def _figures(d):
    """The certified figures of a design, None when there are none or the loop is unstable."""
    ev = d.evaluation
    return ev if ev is not None and ev.stable else None


def _figure(name: str, digits: int = 2):
    def cell(report, d) -> str:
        ev = d.evaluation
        if name == "disturbance_db" and ev is not None and not ev.stable:
            return "unstable"
        return fmt(getattr(_figures(d), name, None), digits)

    return cell


def _sim_peak(report, d, wide: bool) -> str:
    sim = d.simulation
    if sim is None:
        return "-"
    if sim.diverged:
        return f"diverged at {sim.diverged_at_s:.4f} s" if wide else "diverged"
    return fmt(1e3 * sim.peak_error_rad, 3 if wide else 1)


def _sim(name: str):
    def cell(report, d) -> str:
        sim = d.simulation
        return "-" if sim is None or sim.diverged else fmt(1e3 * getattr(sim, name), 3)

    return cell


def _meets(report, d) -> str:
    """yes / no, ``*`` on the best design, ``!`` on a design no better than the PD loop alone."""
    best, flag = getattr(report, "best", None), getattr(report, "no_better_than_reference", None)
    mark = " *" if best is not None and d.name == best.name else ""
    if flag is not None and d.meets_spec and flag(d):
        mark += " !"
    return fmt(d.meets_spec) + mark


def _noise(pred: str, sim: str, scale: float):
    """``predicted/simulated`` encoder noise of a design (``DesignReport.noise_columns``), scaled to the unit."""

    def cell(report, d) -> str:
        c = report.noise_columns(report.designs.index(d))
        return "/".join(fmt(None if c[k] is None else scale * c[k], 3) for k in (pred, sim))

    return cell


def _has_noise(report) -> bool:
    return bool(getattr(report, "noise", ()))


def _design_cell(report, d) -> str:
    return design_text(d.family, d.params) if d.params else d.name


def _sim_title(report) -> str:
    return "sim peak diff" if getattr(report.validation, "name", None) == "bilateral" else "sim peak err"


COLUMNS: tuple[Column, ...] = (
    Column("design", "(--design)", _design_cell, default=True, wide=False),
    Column("design", "", lambda r, d: d.name),
    Column("family", "", lambda r, d: d.family),
    Column("kind", "", lambda r, d: d.kind),
    Column("status", "", lambda r, d: d.status, default=True),
    Column("parameters", "(--design)", lambda r, d: design_text(d.family, d.params) if d.params else "-"),
    Column("dist", "dB", _figure("disturbance_db"), default=True),
    Column("noise", "dB", _figure("noise_db"), default=True),
    Column("Ms", "dB", _figure("ms_db"), default=True),
    Column("GM", "dB", _figure("gain_margin_db", 1)),
    Column("PM", "deg", _figure("phase_margin_deg", 1), default=True),
    Column("stable", "", lambda r, d: fmt(d.evaluation.stable) if d.evaluation else "-"),
    Column("time", "s", lambda r, d: f"{d.solve_time_s:.3f}", timing=True),
    Column(_sim_title, "mrad", lambda r, d: _sim_peak(r, d, True)),
    Column("sim peak", "mrad", lambda r, d: _sim_peak(r, d, False), default=True, wide=False),
    Column("sim rms", "mrad", _sim("rms_error_rad")),
    Column("chatter", "mNm", _sim("chatter_nm"), shown=lambda r: not _has_noise(r)),  # else "enc chatter" has it
    Column("enc chatter", "mNm pred/sim", _noise("chatter_pred_nm", "chatter_sim_nm", 1e3), shown=_has_noise),
    Column("enc jitter", "urad pred/sim", _noise("jitter_pred_rad", "jitter_sim_rad", 1e6), shown=_has_noise),
    Column("noise model", "", lambda r, d: r.noise_columns(r.designs.index(d))["noise_model"] or "-", shown=_has_noise),
    Column("meets", "spec", _meets, default=True),
)


def comparison_rows(report, timing: bool = True, wide: bool = True) -> list[tuple[str, ...]]:
    """The comparison table of a DesignReport (``COLUMNS``), header first.

    ``wide=True``: every column, one header row ("dist dB"); ``wide=False``:
    the default columns, two header rows (title, unit), so it fits
    ``TABLE_WIDTH`` characters. ``timing=False`` leaves the solve times out (for
    reproducible reports). The best design is marked ``*``, a design no
    better than the PD loop alone ``!``, in the ``meets spec`` column.
    """
    cols = [c for c in COLUMNS if (c.wide if wide else c.default) and (timing or not c.timing) and c.shown(report)]
    heads = [c.heading(report) for c in cols]
    if wide:
        rows = [tuple(f"{h} {c.unit}" if c.unit else h for h, c in zip(heads, cols, strict=True))]
    else:
        rows = [tuple(heads), tuple(c.unit for c in cols)]
    rows += [tuple(c.cell(report, d) for c in cols) for d in report.designs]
    return rows
