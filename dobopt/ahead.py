"""The simulator's serial kernel compiled ahead of time: loaded without numba.

``dobopt.kernels.kernel`` is numba-compiled and cached on disk, but loading
it costs about a second of CPU in every process that simulates: numba's
import (~0.35 s) and its compiler's set-up (~0.65 s: every typing and
lowering registry), before the cached machine code is read. The same Python
function compiled ahead of time (``numba.pycc``, into a CPython extension
module) loads in half a millisecond and needs no numba at run time; its
results are the numba kernel's bit for bit (``tests/test_simulate.py``).

The module is built on first use (~10 s: numba and a C compiler) into
numba's cache directory (``NUMBA_CACHE_DIR``, else ``dobopt/__pycache__``
beside numba's own caches of the kernels, else ``~/.cache/dobopt``), under a
name that changes with the kernels' source, the argument layout and the
versions of Python, numpy, numba and llvmlite, so a stale module is never
loaded. Where it cannot be built (no compiler, ``numba.pycc`` gone, no
writable directory) the failure is written beside it and the simulator uses
the numba kernel, with the same results. It runs one scenario after another:
``dobopt.simulate`` uses it for the batches too small for numba's threads to
pay for numba's load.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.machinery
import importlib.util
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["KERNEL_ARGS", "compiled", "fits", "kernel"]

# ``dobopt.kernels.kernel``'s argument tuple, entry by entry: (dtype, ndim), ndim 0 a scalar, arrays C-contiguous.
# The ahead-of-time module is compiled for exactly this and reads any other memory layout wrongly: ``fits``.
KERNEL_ARGS = (
    *(("f8", 3), ("f8", 3), ("f8", 2), ("f8", 2)),  # ac, bc, cc, dc: the controllers
    *(("f8", 3), ("f8", 3), ("f8", 2)),  # ap, bp, cp: the plants
    *(("i8", 1), ("f8", 1), ("f8", 1), ("f8", 2), ("f8", 2)),  # delay, quantum, limit, ref, dist
    *(("i8", 0), ("f8", 0), ("i8", 2), ("f8", 1), ("f8", 0)),  # steps, ts, windows, theta0, div_limit
    *(("f8", 2), ("f8", 3), ("i8", 1)),  # metrics, series, series_index: written
)
_DTYPES = {"f8": np.dtype(np.float64), "i8": np.dtype(np.int64)}


def fits(args: tuple) -> bool:
    """``args`` have ``KERNEL_ARGS``' types and layouts (the compiled module does not check them)."""
    if len(args) != len(KERNEL_ARGS):
        return False
    for x, (code, ndim) in zip(args, KERNEL_ARGS, strict=True):
        if ndim == 0:
            ok = type(x) is (int if code == "i8" else float)
        else:
            ok = (
                isinstance(x, np.ndarray)
                and x.dtype == _DTYPES[code]
                and x.ndim == ndim
                and x.flags.c_contiguous
                and x.flags.aligned
            )
        if not ok:
            return False
    return True


def _name() -> str | None:
    """The module's name for this source and these versions (None: numba or llvmlite not found)."""
    import hashlib

    parts = [
        Path(__file__).with_name("kernels.py").read_bytes(),
        repr(KERNEL_ARGS).encode(),
        np.__version__.encode(),
        sys.version.encode(),
        importlib.machinery.EXTENSION_SUFFIXES[0].encode(),  # the interpreter's ABI and platform
    ]
    for package in ("numba", "llvmlite"):  # their version files: importlib.metadata costs 50 ms
        spec = importlib.util.find_spec(package)
        if spec is None or not spec.submodule_search_locations:
            return None
        parts.append((Path(spec.submodule_search_locations[0]) / "_version.py").read_bytes())
    return "kernel_ahead_" + hashlib.sha256(b"\0".join(parts)).hexdigest()[:20]


def _directory() -> Path | None:
    """Where the module lives: numba's cache directory, the package's ``__pycache__`` or the user's cache."""
    given = os.environ.get("NUMBA_CACHE_DIR")
    home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dobopt"
    for where in [Path(given)] if given else [Path(__file__).with_name("__pycache__"), home]:
        with contextlib.suppress(OSError):
            where.mkdir(parents=True, exist_ok=True)
            if os.access(where, os.W_OK | os.X_OK):
                return where
    return None


def _where() -> tuple[str, Path] | None:
    try:
        name, where = _name(), _directory()
    except OSError:
        return None
    if name is None or where is None:
        return None
    return name, where / (name + importlib.machinery.EXTENSION_SUFFIXES[0])


def compiled() -> bool:
    """The module is built (a batch that runs serially then loads no numba); nothing is built here."""
    found = _where()
    return found is not None and found[1].exists()


def _build(name: str, path: Path) -> None:
    """Compile ``dobopt.kernels.kernel`` for ``KERNEL_ARGS`` into ``path`` (written whole, then moved in)."""
    import shutil
    import tempfile
    import warnings

    from numba import types

    from .kernels import kernel as jitted

    with warnings.catch_warnings():  # numba.pycc is "pending deprecation"; where it is gone, the build fails
        warnings.simplefilter("ignore")
        from numba.pycc import CC

    def numba_type(code: str, ndim: int):
        scalar = types.int64 if code == "i8" else types.float64
        return scalar if ndim == 0 else types.Array(scalar, ndim, "C")

    signature = types.void(types.Tuple([numba_type(*a) for a in KERNEL_ARGS]))
    build = tempfile.mkdtemp(prefix=".build-", dir=path.parent)  # concurrent builds each write their own
    try:
        cc = CC(name)
        cc.output_dir = build
        cc.export("kernel", signature)(jitted.py_func)  # the numba kernel's own Python function
        cc.compile()
        os.replace(Path(build) / path.name, path)
    finally:
        shutil.rmtree(build, ignore_errors=True)


@functools.cache
def kernel() -> Callable[[tuple], None] | None:
    """The compiled kernel, ``kernel(args)`` with ``fits(args)``; built on first use; None where it cannot be.

    A failed build is written to ``NAME.failed`` beside the module and not
    tried again for this source and these versions (delete the file to retry).
    """
    found = _where()
    if found is None:
        return None
    name, path = found
    failed = path.with_name(name + ".failed")
    if not path.exists():
        if failed.exists():
            return None
        try:
            _build(name, path)
        except Exception as exc:  # noqa: BLE001  (any failure: the numba kernel serves, with the same results)
            with contextlib.suppress(OSError):
                failed.write_text(f"{type(exc).__name__}: {exc}\n", encoding="utf-8")
            return None
    try:
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except (ImportError, OSError):
        return None
    return module.kernel
