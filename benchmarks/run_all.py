"""Run every benchmark and write benchmarks/report/: the paper's results, then the performance peers.

For each of the paper's analyses (``paper_*.py``: Figs. 5-6, 7, 8, 9-10, 11,
12-13, 14 and the trade-off curve) this prints the measurement table and, per
claim of the paper, the measured figure, the criterion and whether the
measurement supports it; then it runs the performance benchmarks
(``design_speed.py``, ``sim_speed.py``, ``cli_speed.py``, ... with ``--quick`` in quick mode, if
they accept it) and prints their output. ``--out`` (default
``benchmarks/report/``) receives ``index.html``, ``index.md``, every figure and
each performance benchmark's output, written atomically (a failed run leaves an
earlier report as it was).

Run:  /work/venv/bin/python benchmarks/run_all.py [--quick] [--skip-perf] [--out DIR]
(--quick: coarser grids and fewer runs, the mode the test suite uses; --skip-perf: paper results only)
"""

from __future__ import annotations

import argparse
import html
import importlib
import os
import subprocess
import sys
import time
from pathlib import Path

import paper_common as pc

import dobopt
from dobopt.output import align
from dobopt.report import write_directory_atomic
from dobopt.scenarios import SCENARIOS

HERE = Path(__file__).resolve().parent
PAPER = (
    "paper_fig05_06_decomposed",
    "paper_fig07_cutoffs",
    "paper_fig08_equal_product",
    "paper_fig09_10_observers",
    "paper_fig11_sine",
    "paper_fig12_13_position",
    "paper_fig14_bilateral",
    "paper_tradeoff",
)
PERF = ("design_speed.py", "sim_speed.py", "bound_speed.py", "cli_speed.py")  # those present are run


def _bilateral_available() -> bool:
    return "bilateral" in SCENARIOS


def _perf(script: Path, quick: bool) -> tuple[list[str], str, int, float]:
    """Run one performance benchmark; (command, output, exit code, seconds)."""
    text = script.read_text(encoding="utf-8")
    cmd = [sys.executable, str(script)] + (["--quick"] if quick and '"--quick"' in text else [])
    clock = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True, cwd=HERE.parent)
    out = run.stdout + (f"\n[stderr]\n{run.stderr}" if run.returncode else "")
    return cmd, out, run.returncode, time.perf_counter() - clock


def _claims_html(result: pc.Result) -> str:
    rows = pc.claims_rows(result)
    head = "".join(f"<th>{html.escape(c)}</th>" for c in rows[0])
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows[1:])
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _summary_rows(results: list[pc.Result]) -> list[tuple[str, ...]]:
    rows = [("result", "claim (paper)", "verdict")]
    for r in results:
        rows += [(r.figure, c.claim, c.verdict) for c in r.claims]
    return rows


def _write_index(out: Path, results, missing, perf, quick: bool, seconds: float) -> None:
    mode = "quick" if quick else "full"
    counts = {
        v: sum(c.verdict == v for r in results for c in r.claims)
        for v in (pc.SUPPORTED, pc.NOT_SUPPORTED, pc.NOT_REPRODUCIBLE)
    }
    count_text = ", ".join(f"{n} {v}" for v, n in counts.items())
    md = [
        f"# dobopt benchmarks ({mode} mode)",
        "",
        f"dobopt {dobopt.__version__}, python {sys.version.split()[0]}, {os.cpu_count()} CPUs; {seconds:.0f} s.",
        f"Claims: {count_text}.",
        "",
    ]
    page = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8"><title>dobopt benchmarks</title>',
        "<style>body{font-family:sans-serif;max-width:1300px;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;font-size:0.85em}td,th{border:1px solid #bbb;padding:0.2em 0.4em;"
        "text-align:left}pre{font-size:0.75em;overflow-x:auto;background:#f6f6f6;padding:0.5em}"
        "img{max-width:100%}</style></head><body>",
        f"<h1>dobopt benchmarks ({mode} mode)</h1>",
        f"<p>dobopt {html.escape(dobopt.__version__)}, {os.cpu_count()} CPUs; {seconds:.0f} s. "
        f'Claims: {html.escape(count_text)}. Markdown twin: <a href="index.md">index.md</a>.</p>',
    ]
    for r in results:
        md += [
            f"## {r.figure}: {r.title}",
            "",
            *r.notes,
            "",
            "```",
            r.table,
            "```",
            "",
            "```",
            align(pc.claims_rows(r)),
            "```",
            "",
        ]
        md += [f"![{r.figure}]({f})" for f in r.figures] + [""]
        page += [f"<h2>{html.escape(r.figure)}: {html.escape(r.title)}</h2>"]
        page += [f"<p>{html.escape(n)}</p>" for n in r.notes]
        page += [f"<pre>{html.escape(r.table)}</pre>", _claims_html(r)]
        page += [f'<p><img src="{f}" alt="{html.escape(r.figure)}"></p>' for f in r.figures]
    for text in missing:
        md += [f"## {text}", ""]
        page += [f"<h2>{html.escape(text)}</h2>"]
    for name, (cmd, output, code, secs) in perf.items():
        md += [
            f"## {name} ({secs:.0f} s, exit {code})",
            "",
            f"`{' '.join(Path(c).name for c in cmd[1:])}`",
            "",
            "```",
            output.rstrip(),
            "```",
            "",
        ]
        page += [
            f"<h2>{html.escape(name)} ({secs:.0f} s, exit {code})</h2>",
            f'<p>Output also in <a href="{name}.txt">{name}.txt</a>.</p>',
            f"<pre>{html.escape(output)}</pre>",
        ]
    md += ["## All claims", "", align(_summary_rows(results)).replace("\n", "  \n"), ""]
    page += ["<h2>All claims</h2>", f"<pre>{html.escape(align(_summary_rows(results)))}</pre>", "</body></html>", ""]
    (out / "index.md").write_text("\n".join(md), encoding="utf-8")
    (out / "index.html").write_text("\n".join(page), encoding="utf-8")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="coarser grids and fewer runs (the test suite's mode)")
    parser.add_argument("--skip-perf", action="store_true", help="only the paper's results")
    parser.add_argument("--out", default=str(HERE / "report"), help="report directory (default: %(default)s)")
    args = parser.parse_args()
    clock = time.perf_counter()
    print(
        f"dobopt {dobopt.__version__}, python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average "
        f"{os.getloadavg()[0]:.2f}; {'quick' if args.quick else 'full'} mode",
        flush=True,
    )

    def build(tmp: Path) -> None:
        results, missing, perf = [], [], {}
        for name in PAPER:
            if name == "paper_fig14_bilateral" and not _bilateral_available():
                text = "Fig. 14: not reproduced: dobopt has no bilateral scenario (dobopt.scenarios.SCENARIOS)"
                print(f"\n== {text} ==", flush=True)
                missing.append(text)
                continue
            result = pc.timed(importlib.import_module(name).run, tmp, args.quick)
            results.append(result)
            print("\n" + pc.text(result), flush=True)
        if not args.skip_perf:
            for script in PERF:
                path = HERE / script
                if not path.exists():
                    print(f"\n== {script}: not present, skipped ==", flush=True)
                    continue
                perf[path.stem] = cmd, output, code, secs = _perf(path, args.quick)
                (tmp / f"{path.stem}.txt").write_text(output, encoding="utf-8")
                print(
                    f"\n== {path.stem} ({' '.join(Path(c).name for c in cmd[1:])}; {secs:.0f} s, exit {code}) ==\n"
                    + output.rstrip(),
                    flush=True,
                )
        print("\n== All claims ==\n" + align(_summary_rows(results)), flush=True)
        _write_index(tmp, results, missing, perf, args.quick, time.perf_counter() - clock)

    write_directory_atomic(args.out, build)
    print(f"\nreport: {args.out} ({time.perf_counter() - clock:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
