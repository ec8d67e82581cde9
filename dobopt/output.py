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

__all__ = ["json_safe", "check_target", "write_atomic"]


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
