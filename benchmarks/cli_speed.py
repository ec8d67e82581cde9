"""Whole-process times of dobopt's commands, beside their targets (issue 13).

Each command runs as a fresh process (``python -c "import dobopt"`` and the
``dobopt`` console script of this interpreter), once as a warm-up (numba's
cache, the OS file cache) and then ``--runs`` times; the figures are medians of
the wall time (``time.perf_counter`` around the process, as ``/usr/bin/time``
reports it) and of the process's user + system CPU time (``getrusage`` of the
children), with the largest resident set. The report is written into a
temporary directory. The machine may be shared: the load average is printed at
the start and the end; targets are on wall time and never asserted.

Where ``PYTHONDONTWRITEBYTECODE`` is set (as on the project's machine) and
dobopt is an editable checkout without ``.pyc`` files, every process compiles
dobopt's modules from source (about 0.08 s before the first fork of
``design``); an installed package has them (``pip install`` compiles them).
The header says which; ``--bytecode`` compiles them first (``compileall``)
and removes the ones it wrote at the end.

Run:  python benchmarks/cli_speed.py [--runs 5] [--only NAME ...] [--quick] [--bytecode]
(--quick: 2 runs and no warm-up, the mode run_all.py's quick mode uses)
"""

from __future__ import annotations

import argparse
import compileall
import importlib.util
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from design_speed import BELT_TOML

import dobopt
from dobopt.output import align

# name, arguments after the command (after python for the first two), target wall time [s] (issue 13's table)
COMMANDS = (
    ("python -c pass (interpreter start, for reference)", ["-c", "pass"], None),
    ("import dobopt", ["-c", "import dobopt"], 0.3),
    ("design --noise-bound -20dB", ["design", "--noise-bound", "-20dB"], 1.0),
    ("tradeoff --noise-bounds -40dB:0dB:2dB", ["tradeoff", "--noise-bounds", "-40dB:0dB:2dB"], 3.0),
    ("report --noise-bound -20dB", ["report", "--noise-bound", "-20dB", "--out", "{tmp}/report"], 4.0),
    # the belt axis of issue "global search" (design_speed.py's BELT_TOML, written to {tmp}/belt.toml)
    (
        "report belt.toml --noise-bound -20dB",
        ["report", "{tmp}/belt.toml", "--noise-bound", "-20dB", "--out", "{tmp}/report"],
        15.0,
    ),
    ("bound --noise-bound -20dB", ["bound", "--noise-bound", "-20dB"], None),  # issue 13 gives 5 s now and no target
)


def dobopt_command() -> list[str]:
    """The ``dobopt`` console script beside this interpreter, else ``python -m dobopt.cli``."""
    script = Path(sys.executable).with_name("dobopt")
    return [str(script)] if script.exists() else [sys.executable, "-m", "dobopt.cli"]


def run_once(cmd: list[str]) -> tuple[float, float, float]:
    """One process: wall [s], its user + system CPU [s] and its max RSS [MiB]; raises if it fails."""
    with tempfile.TemporaryFile() as err:
        clock = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own resource usage
        wall = time.perf_counter() - clock
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode:
            err.seek(0)
            text = err.read().decode(errors="replace").strip()[-500:]
            raise RuntimeError(f"{shlex.join(cmd)} exited {proc.returncode}: {text}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024  # ru_maxrss: KiB on Linux


def _current(module: Path, pyc: Path) -> bool:
    """``pyc`` is what the import system would load for ``module`` (its header's source time and size)."""
    try:
        head, st = pyc.read_bytes()[:16], module.stat()
    except OSError:
        return False
    return (
        int.from_bytes(head[4:8], "little") == 0  # timestamp-based, as compileall and the import system write
        and int.from_bytes(head[8:12], "little") == int(st.st_mtime) & 0xFFFFFFFF
        and int.from_bytes(head[12:16], "little") == st.st_size & 0xFFFFFFFF
    )


def bytecode_state(package: Path) -> tuple[str, list[Path]]:
    """How dobopt's modules load in a fresh process, and the ``.pyc`` files they would use."""
    modules = sorted(package.glob("*.py"))
    pycs = [Path(importlib.util.cache_from_source(str(m))) for m in modules]
    if all(_current(m, p) for m, p in zip(modules, pycs, strict=True)):
        return "from .pyc files", pycs
    if os.environ.get("PYTHONDONTWRITEBYTECODE"):
        return "compiled from source in every process (PYTHONDONTWRITEBYTECODE is set, no current .pyc)", pycs
    return "compiled once, then from .pyc files (the warm-up writes them)", pycs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="timed runs per command after the warm-up (default 5)")
    parser.add_argument("--only", action="append", help="only commands whose name starts with this (repeatable)")
    parser.add_argument("--quick", action="store_true", help="2 runs, no warm-up")
    parser.add_argument(
        "--bytecode", action="store_true", help="compile dobopt's modules first, as an install does (removed after)"
    )
    args = parser.parse_args()
    if args.runs < 1:
        parser.error("--runs must be >= 1")
    runs, warm = (2, 0) if args.quick else (args.runs, 1)
    base = dobopt_command()
    package = Path(dobopt.__file__).parent
    written: list[Path] = []
    if args.bytecode:
        before = {p for p in bytecode_state(package)[1] if p.exists()}
        compileall.compile_dir(package, maxlevels=0, quiet=1)
        written = [p for p in bytecode_state(package)[1] if p.exists() and p not in before]
    print(f"command: {shlex.join([sys.executable, *sys.argv])}")
    print(f"dobopt's modules: {bytecode_state(package)[0]}")
    print(
        f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f} at the start;"
        f" {warm} warm-up + {runs} runs each; dobopt as {shlex.join(base)}"
    )
    rows = [("command", "wall s (median)", "min..max", "CPU s", "max RSS MiB", "target s", "")]
    tmp = tempfile.mkdtemp(prefix="dobopt-cli-speed-")
    Path(tmp, "belt.toml").write_text(BELT_TOML)
    try:
        for name, argv, target in COMMANDS:
            if args.only and not any(name.startswith(o) for o in args.only):
                continue
            if argv[0] == "-c":
                cmd = [sys.executable, *argv]
            else:
                cmd = base + [a.format(tmp=tmp) for a in argv]
            samples = []
            for i in range(warm + runs):
                shutil.rmtree(Path(tmp) / "report", ignore_errors=True)
                wall, cpu, rss = run_once(cmd)
                if i >= warm:
                    samples.append((wall, cpu, rss))
            walls = [s[0] for s in samples]
            med = statistics.median(walls)
            verdict = "" if target is None else "met" if med <= target else "missed"
            rows.append(
                (
                    name,
                    f"{med:.3f}",
                    f"{min(walls):.2f}..{max(walls):.2f}",
                    f"{statistics.median(s[1] for s in samples):.3f}",
                    f"{max(s[2] for s in samples):.0f}",
                    "-" if target is None else f"<= {target:g}",
                    verdict,
                )
            )
            print(f"{name}: {med:.3f} s", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        for p in written:  # only what --bytecode wrote
            p.unlink(missing_ok=True)
    print()
    print(align(rows))
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
