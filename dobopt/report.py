"""Design reports: figure data, HTML and Markdown, written atomically.

``build_report(problem_file, spec)`` computes everything a report shows and
returns it as plain values (``ReportData``: arrays, the ``DesignReport``, the
``Tradeoff``); ``write_report(out_dir, problem_file, spec)`` also draws the
figures (``dobopt.figures``: matplotlib, Agg canvas, imported only when
drawing) and writes ``report.html``, its Markdown twin ``report.md``, the data
behind every figure and table ``report.json`` and the PNG figures into
``out_dir``:

- ``bode.png``: |theta/tau_l| and the noise map of every design, with the
  disturbance band, the noise band and the noise bound;
- ``sensitivity.png``: |S| with the Ms limit;
- ``tradeoff.png``: each family's best certified low-band figure against the
  noise bound (with ``limit_n``, also the limit over all LTI controllers at
  that FIR length), and the designs of the report as points;
- ``simulation.png``: the validation run, side by side: position error around
  the load pulse (master-slave difference around contact in bilateral
  control) and the torque reference's moving mean; the first row scaled to
  the designs that meet the spec, the others apart
  (``dobopt.figures.simulation_groups``).

Output is reproducible: the same input gives byte-identical files (no times,
no dates, no PNG software tag, matplotlib's default style). Writing is atomic:
the report is built in a temporary directory beside ``out_dir`` and swapped
in only when complete; a failed run leaves an existing report as it was.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import html
import io
import json
import math
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import parallel
from .checks import MAX_FIR, check_int, check_type
from .designs import PARAM_DIGITS, DesignReport, design
from .figures import (
    FIGURE_MODULES,
    OUTLIER_FACTOR,
    draw_bode,
    draw_sensitivity,
    draw_simulation,
    draw_tradeoff,
    figure_style,
    save_png,
)
from .observers import FAMILIES, baselines
from .output import check_writable, comparison_rows, fmt, json_safe, output_path, params_text
from .problems import ProblemFile, load_problem, problem_to_dict
from .solve import SolverSettings
from .spec import DEFAULT_NOISE_BOUNDS, Spec
from .tradeoff import Tradeoff, parse_noise_bounds, tradeoff

__all__ = [
    "BodeData",
    "SimulationData",
    "ReportData",
    "build_report",
    "write_report",
    "render_report",
    "write_directory_atomic",
    "check_out_dir",
    "save_png",  # from dobopt.figures, kept here for existing callers
    "FIGURES",
    "MANIFEST",
]

FIGURES = ("bode.png", "sensitivity.png", "tradeoff.png", "simulation.png")
MANIFEST = ".dobopt-manifest"  # lists what the writer put in a directory it may later replace
BODE_POINTS = 1000
MEAN_WINDOW_S = 1e-2  # moving mean of the plotted torque reference [s]
_DIGITS = 8  # significant digits of figure data in report.json


# -- figure data ------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class BodeData:
    """Closed-loop magnitudes of every design [rad/s, dB]; one row per design.

    ``noise_db`` is the map the spec bounds (|theta/eps|, or |u/eps| for the
    torque channel); ``meets_spec`` and ``stable`` are the certified verdicts.
    """

    omega: np.ndarray
    names: tuple[str, ...]
    kinds: tuple[str, ...]
    meets_spec: tuple[bool, ...]
    stable: tuple[bool, ...]
    disturbance_db: np.ndarray
    noise_db: np.ndarray
    sensitivity_db: np.ndarray
    noise_channel: str
    disturbance_band: tuple[float, float]
    noise_band: tuple[float, float]
    noise_bound_db: float | None
    ms_db: float


@dataclass(frozen=True, eq=False)
class SimulationData:
    """The validation run of every design over the plotted window [s, rad, Nm].

    ``error`` is theta - theta_cmd (position scenario) or theta_master -
    theta_slave (bilateral); ``torque`` the torque reference (the master's in
    bilateral control), ``torque_mean`` its centred moving mean over
    ``mean_window_s`` (quantisation makes the reference chatter). Rows after a
    divergence are NaN; ``diverged_at_s`` says when [s] (None: it did not).
    """

    scenario: str
    description: str
    quantised: bool
    time: np.ndarray
    names: tuple[str, ...]
    kinds: tuple[str, ...]
    meets_spec: tuple[bool, ...]
    diverged_at_s: tuple[float | None, ...]
    error: np.ndarray
    torque: np.ndarray
    torque_mean: np.ndarray
    mean_window_s: float
    events: tuple[tuple[str, float], ...]  # (label, time [s]) drawn as vertical lines


@dataclass(frozen=True, eq=False)
class ReportData:
    """Everything a report shows, as values."""

    source: str
    problem_file: ProblemFile
    designs: DesignReport
    tradeoff: Tradeoff
    bode: BodeData
    simulation: SimulationData

    @property
    def spec(self) -> Spec:
        return self.designs.spec

    def to_dict(self) -> dict:
        """What ``report.json`` holds (no timings: reproducible)."""
        rep = self.designs.to_dict()
        for d in rep["designs"]:
            d.pop("solve_time_s", None)
        return {
            "generator": "dobopt report",
            "problem_source": self.source,
            "spec": rep["spec"],
            "problem": problem_to_dict(self.problem_file.problem),
            "scenarios": self.problem_file.scenarios.to_dict(),
            "designs": rep["designs"],
            "best": rep["best"],
            "first_order_advantage_db": rep["first_order_advantage_db"],
            "tradeoff": _tradeoff_dict(self.tradeoff),
            "figures": {
                "frequency_responses": {"files": ["bode.png", "sensitivity.png"], **_arrays(self.bode)},
                "tradeoff": {
                    "files": ["tradeoff.png"],
                    "curves": "the top-level tradeoff",
                    "points": _design_points(self.designs),
                },
                "simulation": {"files": ["simulation.png"], **_arrays(self.simulation)},
            },
        }


def _tradeoff_dict(t: Tradeoff) -> dict:
    out = t.to_dict(timing=False)
    if out["limit"] is None:  # no limit asked for: report.json as before the limit existed
        del out["limit"]
    return out


def _round(a) -> list:
    return [None if not math.isfinite(x) else float(f"{x:.{_DIGITS}g}") for x in np.asarray(a, float).ravel()]


def _arrays(obj) -> dict:
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray):
            out[f.name] = _round(v) if v.ndim == 1 else [_round(row) for row in v]
        elif isinstance(v, tuple):
            out[f.name] = [list(x) if isinstance(x, tuple) else x for x in v]
        else:
            out[f.name] = v
    return out


def _design_points(report: DesignReport) -> list[dict]:
    """(noise, disturbance) of every certified design: the points on the trade-off figure."""
    return [
        {
            "name": d.name,
            "family": d.family,
            "noise_db": d.evaluation.noise_db,
            "disturbance_db": d.evaluation.disturbance_db,
            "meets_spec": d.meets_spec,
            "stable": d.evaluation.stable,
        }
        for d in report.designs
        if d.evaluation is not None and d.params
    ]


def _bode(report: DesignReport) -> BodeData:
    spec, impl = report.spec, report.problem.implementation
    omega = np.unique(
        np.concatenate(
            [
                np.geomspace(spec.disturbance_band[0] / 10, impl.nyquist, BODE_POINTS),
                spec.disturbance_band,
                spec.noise_band,
            ]
        )
    )
    shown = [d for d in report.designs if d.params]
    noise_map = "noise" if spec.noise_channel == "position" else "torque_noise"
    maps = [d.loop().response(omega) for d in shown]
    return BodeData(
        omega=omega,
        names=tuple(d.name for d in shown),
        kinds=tuple(d.kind for d in shown),
        meets_spec=tuple(d.meets_spec for d in shown),
        stable=tuple(d.evaluation is not None and d.evaluation.stable for d in shown),
        disturbance_db=np.array([m.db("disturbance") for m in maps]).reshape(len(shown), -1),
        noise_db=np.array([m.db(noise_map) for m in maps]).reshape(len(shown), -1),
        sensitivity_db=np.array([m.db("sensitivity") for m in maps]).reshape(len(shown), -1),
        noise_channel=spec.noise_channel,
        disturbance_band=tuple(spec.disturbance_band),
        noise_band=tuple(spec.noise_band),
        noise_bound_db=spec.noise_bound_db,
        ms_db=spec.ms_db,
    )


def _moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving mean over n samples (shorter at the ends)."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    k = np.arange(len(x))
    lo, hi = np.maximum(k - n // 2, 0), np.minimum(k - n // 2 + n, len(x))
    return (c[hi] - c[lo]) / (hi - lo)


def _window(ts: float, start: float, end: float, duration: float) -> slice:
    return slice(max(int(round(start / ts)), 0), min(int(round(end / ts)), int(round(duration / ts))))


def _diverged_at(result) -> float | None:
    """When a run diverged [s], or None if it did not."""
    return (result.diverged_at_s or 0.0) if result.diverged else None


def _simulate(report: DesignReport, kind, quantise: bool) -> tuple[DesignReport, SimulationData]:
    """Run every design with parameters in the validation scenario: figures into the designs, series kept."""
    shown = [d for d in report.designs if d.params]
    if not shown:
        raise ValueError("report: no design has parameters to simulate (every family failed)")
    runs, series = kind.run([d.loop() for d in shown], quantise, series=True)
    if len(runs) != len(shown):
        raise ValueError(f"report: scenario {kind.name!r} gives several runs per design; need one")
    results = {d.name: r for d, (_, _, r) in zip(shown, runs, strict=True)}
    designs = tuple(
        dataclasses.replace(d, simulation=results[d.name]) if d.name in results else d for d in report.designs
    )
    report = dataclasses.replace(report, designs=designs, validation=kind)
    ts = report.problem.implementation.ts
    if kind.name == "bilateral":
        contact = [r.contact_time_s for _, _, r in runs if r.contact_time_s is not None]
        t0 = min(contact) if contact else kind.step_time
        window = _window(ts, t0 - 0.02, t0 + 3 * kind.window, kind.duration)
        error = [series[i].theta_master - series[i].theta_slave for i in range(len(runs))]
        torque = [series[i].u_master for i in range(len(runs))]
        events = (("first contact", t0),) if contact else ()
    elif kind.name == "position":
        window = _window(ts, kind.load_start - 0.05, kind.load_end + 0.2, kind.duration)
        error = [series[i].theta - series[i].theta_cmd for i in range(len(runs))]
        torque = [series[i].u for i in range(len(runs))]
        events = (("load on", kind.load_start), ("load off", kind.load_end))
    else:
        raise ValueError(f"report: cannot show the {kind.name!r} scenario; use position or bilateral")
    n_mean = max(int(round(MEAN_WINDOW_S / ts)), 1)
    data = SimulationData(
        scenario=kind.name,
        description=kind.describe(quantise),
        quantised=quantise,
        time=series[0].time[window],
        names=tuple(d.name for d in shown),
        kinds=tuple(d.kind for d in shown),
        meets_spec=tuple(d.meets_spec for d in shown),
        diverged_at_s=tuple(_diverged_at(r) for _, _, r in runs),
        error=np.array([e[window] for e in error]).reshape(len(runs), -1),
        torque=np.array([u[window] for u in torque]).reshape(len(runs), -1),
        torque_mean=np.array([_moving_mean(u, n_mean)[window] for u in torque]).reshape(len(runs), -1),
        mean_window_s=n_mean * ts,
        events=events,
    )
    return report, data


def build_report(
    problem_file: ProblemFile | str | os.PathLike | None = None,
    spec: Spec | None = None,
    *,
    bounds_db: str | Iterable[float] = DEFAULT_NOISE_BOUNDS,
    families: Iterable[str] | None = None,
    include_baselines: bool | None = None,
    quantise: bool = True,
    progress: Callable[[int, int], None] | None = None,
    limit_n: int | None = None,
    design_progress: Callable[[str, int, int], None] | None = None,
    designs: DesignReport | None = None,
    settings: SolverSettings | None = None,
    workers: int = 1,
    beside: Callable[[DesignReport, BodeData, SimulationData], None] | None = None,
) -> ReportData:
    """Compute everything a report shows (no files).

    Parameters
    ----------
    problem_file : ProblemFile, path or None
        A problem from ``dobopt.load_problem``, a problem file, or None for the
        built-in paper problem.
    spec : Spec, optional
        Default: the problem file's spec.
    bounds_db : str or iterable of float
        Noise bounds of the trade-off curve [dB], e.g. ``"-40dB:0dB:2dB"``.
    families : iterable of str, optional
        Families to optimise and sweep; default all.
    include_baselines : bool, optional
        Also show the paper's fixed settings; default: on the paper's problems only.
    quantise : bool
        Quantise the encoder in the validation run.
    progress : callable, optional
        ``progress(done, total)`` during the trade-off sweep.
    limit_n : int, optional
        Also compute and draw the limit over all LTI controllers at each
        noise bound, with an FIR Youla parameter of this length
        (``dobopt.tradeoff.tradeoff``'s ``limit_n``). Default: none.
    design_progress : callable, optional
        ``progress(what, done, total)`` of the design stage (``dobopt.designs.design``).
    designs : DesignReport, optional
        The designs to report (``dobopt.designs.compare``) instead of each family's optimum.
    settings : SolverSettings, optional
        The search's settings (``dobopt.solve.SolverSettings``) of the designs and the trade-off.
    workers : int
        Processes for their independent searches (``dobopt.parallel``), with
        one more that loads numba meanwhile and runs the simulation
        (``dobopt.parallel.standby``) unless the kernel compiled ahead of
        time runs it here; default 1. ``write_report`` draws the figures in
        as many.
    beside : callable, optional
        ``beside(designs, bode, simulation)``, called once the designs are
        simulated, before the trade-off sweep: work that needs no sweep can
        start there (``write_report`` draws their figures in a process of
        its own while the sweep runs).
    """
    pf = problem_file if isinstance(problem_file, ProblemFile) else load_problem(problem_file)
    spec = check_type("spec", pf.spec() if spec is None else spec, Spec, "a dobopt.Spec or None")
    spec = spec.resolve(pf.problem.implementation)
    bounds_db = parse_noise_bounds(bounds_db)  # every argument checked before the work
    if limit_n is not None:
        check_int("limit_n", limit_n, 1, MAX_FIR)
    kind = pf.scenarios.validation
    if kind.name not in ("position", "bilateral"):
        kind = pf.scenarios.position
    kind.steps(pf.problem.implementation.ts)
    families = list(families) if families is not None else None
    # The simulation after the designs, in a standby child that loads numba meanwhile: a simulation here would start
    # numba's thread pool, after which no worker process may be forked (dobopt.parallel). Unless its kernel is
    # compiled ahead of time (dobopt.ahead): then it runs here, without numba.
    from .simulate import prepare, runs_ahead

    shown = len(designs.designs) if designs is not None else len(families or FAMILIES) + len(baselines()) + 1
    here = runs_ahead(kind, pf.problem, shown)
    ready = functools.partial(prepare, pf.problem) if workers > 1 and not here else None
    with parallel.standby(ready) as later:
        if designs is not None:
            report = check_type("designs", designs, DesignReport, "a dobopt.designs.DesignReport")
        else:
            report = design(
                pf.problem, spec, families=families, include_baselines=include_baselines, reference=True,
                progress=design_progress, digits=PARAM_DIGITS, settings=settings, workers=workers,
            )  # fmt: skip
        report, sim = later(_simulate, report, kind, quantise)
    bode = _bode(report)
    if beside is not None:
        beside(report, bode, sim)
    curve = tradeoff(
        pf.problem, spec, bounds_db, families, progress=progress, limit_n=limit_n, settings=settings, workers=workers
    )
    return ReportData(pf.source, pf, report, curve, bode, sim)


# -- text ---------------------------------------------------------------------------


def _design_rows(data: ReportData) -> list[tuple[str, ...]]:
    return comparison_rows(data.designs, timing=False)


def _tradeoff_rows(t: Tradeoff) -> list[tuple[str, ...]]:
    lim = t.limit
    head = ("noise bound dB", *(f"{c.family} dB" for c in t.curves))
    rows = [head + ((f"limit (FIR N={lim.n}) dB",) if lim is not None else ())]
    for i, b in enumerate(t.bounds_db):
        cells = (
            f"{b:g}",
            *(fmt(c.disturbance_db[i]) + ("" if c.status[i] == "optimal" else f" ({c.status[i]})") for c in t.curves),
        )
        if lim is not None:
            state = "" if lim.status[i] == "optimal" else f" ({lim.status[i]})"
            if lim.converged and lim.converged[i] is False:
                state += " (not converged)"
            cells += (fmt(lim.bound_db[i]) + state,)
        rows.append(cells)
    return rows


def _limit_text(t: Tradeoff) -> str:
    """One sentence on the limit curve, or nothing."""
    if t.limit is None:
        return ""
    n = t.limit.n
    return (
        f" Black dashed: the certified optimum of a controller K(Q) with a Youla parameter Q of FIR length N={n} "
        f"around the conventional optimum at that bound (a controller of order about N+1): the best of that "
        f"order, not a limit over all LTI controllers unless it has converged with N"
        f"{f': each bound is solved at N={n // 2} too' if n >= 2 else ''}: {t.limit.verdict} "
        "(`dobopt bound --n 8,16,32,64` prints the bound against N)."
    )


def _spec_rows(spec: Spec) -> list[tuple[str, str]]:
    rows = [
        (
            "noise bound",
            "none (encoder budgets only)"
            if spec.noise_bound_db is None
            else f"{spec.noise_bound_db:g} dB on " + ("|theta/eps|" if spec.noise_channel == "position" else "|u/eps|"),
        ),
        ("disturbance band", f"{spec.disturbance_band[0]:g} .. {spec.disturbance_band[1]:g} rad/s"),
        ("noise band", f"{spec.noise_band[0]:g} .. {spec.noise_band[1]:.1f} rad/s"),
        ("Ms", f"{spec.ms:g} ({spec.ms_db:.2f} dB)"),
    ]
    for name, v, unit in (
        ("gain margin", spec.gain_margin_db, "dB"),
        ("phase margin", spec.phase_margin_deg, "deg"),
        ("pole radius", spec.pole_radius, ""),
    ):
        if v is not None:
            rows.append((name, f">= {v:g} {unit}".strip() if name != "pole radius" else f"<= {v:g}"))
    for p, (lo, hi) in spec.bounds.items():
        rows.append((f"bounds.{p}", f"{lo:g} .. {hi:g}"))
    return [("setting", "value"), *rows]


def _problem_rows(data: ReportData) -> list[tuple[str, str]]:
    rows = [("problem", data.source)]
    for section, values in problem_to_dict(data.problem_file.problem).items():
        rows.append(
            (section, ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}" for k, v in values.items()))
        )
    return [("section", "values"), *rows]


def _summary(data: ReportData) -> list[str]:
    rep, t = data.designs, data.tradeoff
    lines = []
    best = rep.best
    lines.append(
        f"Best feasible design: {best.name} ({params_text(best.params)}), max |theta/tau_l| = "
        f"{best.evaluation.disturbance_db:.2f} dB over the disturbance band."
        if best
        else "No design meets the spec."
    )
    if verdict := rep.first_order_verdict():
        lines.append(verdict[0].upper() + verdict[1:] + ".")
    names = [c.family for c in t.curves]
    if "first-order" in names and "conventional" in names:
        a = t.advantage_db()
        if np.isfinite(a).any():
            i = int(np.nanargmax(a))
            lines.append(
                f"Trade-off: the first-order (g_dis free) optimum is {np.nanmin(a):.2f} to {np.nanmax(a):.2f} dB "
                f"below the conventional one (g_dis <= g_v) over {t.bounds_db[0]:g}..{t.bounds_db[-1]:g} dB, most at "
                f"{t.bounds_db[i]:g} dB."
            )
    for d in rep.designs:
        if d.message:
            lines.append(f"{d.name}: {d.status}: {d.message}")
    s = data.simulation
    lines.append(f"Simulation: {s.description} ({'quantised encoder' if s.quantised else 'ideal sensing'}).")
    lines.append(
        "Figures are certified (exact worst cases, not grid samples): dist = max |theta/tau_l| over the "
        "disturbance band [dB re rad/Nm], noise = max noise map over the noise band [dB]."
    )
    return lines


def _md_table(rows: Sequence[Sequence[str]]) -> str:
    def esc(c: str) -> str:
        return str(c).replace("|", "\\|")

    head, *body = rows
    lines = ["| " + " | ".join(esc(c) for c in head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    lines += ["| " + " | ".join(esc(c) for c in r) + " |" for r in body]
    return "\n".join(lines)


def _html_table(rows: Sequence[Sequence[str]]) -> str:
    head, *body = rows
    out = [
        "<table>",
        "<thead><tr>" + "".join(f"<th>{html.escape(str(c))}</th>" for c in head) + "</tr></thead>",
        "<tbody>",
    ]
    out += ["<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in body]
    out += ["</tbody>", "</table>"]
    return "\n".join(out)


def _sections(data: ReportData) -> list[tuple[str, str, list, str | None]]:
    """(title, text, table rows, figure) of each section, shared by HTML and Markdown."""
    b, s, t = data.bode, data.simulation, data.tradeoff
    return [
        ("Summary", "", [], None),
        (
            "Comparison",
            "Certified figures of every design on the discrete loop; * marks the best feasible design.",
            _design_rows(data),
            None,
        ),
        (
            "Frequency responses",
            "Bode magnitude of the disturbance sensitivity |theta/tau_l| and of the noise sensitivity for the optima "
            "(solid) and the baselines (dashed); shaded: the disturbance band and the noise band"
            + ("" if b.noise_bound_db is None else f", black: the noise bound {b.noise_bound_db:g} dB")
            + ". A design that misses the spec or is unstable says so in the legend.",
            [],
            "bode.png",
        ),
        ("Sensitivity", f"|S| of every design with the Ms limit {b.ms_db:.2f} dB.", [], "sensitivity.png"),
        (
            "Trade-off",
            "Best certified max |theta/tau_l| of each family against the noise bound (warm-started sweep; a looser "
            "bound never gives a worse optimum, the first-order family never does worse than the conventional one). "
            "Status other than optimal in parentheses." + _limit_text(t),
            _tradeoff_rows(t),
            "tradeoff.png",
        ),
        (
            "Simulation",
            f"{s.description}; {'quantised encoder' if s.quantised else 'ideal sensing'}. Top row: the designs that "
            "meet the spec, to scale; further rows, each on its own scale: the designs that miss it, and those whose "
            f"peak error is over {OUTLIER_FACTOR:g}x the median of the first row's or that diverge (a design that "
            "diverged before the window is named in the title). Torque: the moving mean; the legend gives each "
            "design's RMS chatter about it.",
            [],
            "simulation.png",
        ),
        ("Specification", "", _spec_rows(data.spec), None),
        ("Problem", "", _problem_rows(data), None),
    ]


_CSS = """body{font-family:sans-serif;max-width:1250px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:0.85em}
th,td{border:1px solid #bbb;padding:0.2em 0.5em;text-align:left}
th{background:#eee}img{max-width:100%}"""


def _version() -> str:
    from . import __version__

    return __version__


def render_html(data: ReportData) -> str:
    """The report as one HTML page; it references only the PNG figures, report.md and report.json."""
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        '<head><meta charset="utf-8">',
        f"<title>dobopt report: {html.escape(data.source)}</title>",
        f"<style>{_CSS}</style>",
        "</head>",
        "<body>",
        "<h1>Disturbance-observer design report</h1>",
        f"<p>Problem: {html.escape(data.source)}. dobopt {html.escape(_version())}. "
        'Also as <a href="report.md">Markdown</a>; every number behind the figures and tables in '
        '<a href="report.json">report.json</a>.</p>',
    ]
    for title, text, rows, figure in _sections(data):
        out.append(f"<h2>{html.escape(title)}</h2>")
        if title == "Summary":
            out.append("<ul>" + "".join(f"<li>{html.escape(x)}</li>" for x in _summary(data)) + "</ul>")
        if text:
            out.append(f"<p>{html.escape(text)}</p>")
        if figure:
            out.append(f'<p><img src="{figure}" alt="{html.escape(title)}"></p>')
        if rows:
            out.append(_html_table(rows))
    out += ["</body>", "</html>", ""]
    return "\n".join(out)


def render_markdown(data: ReportData) -> str:
    """The report's Markdown twin (same sections, same figures)."""
    out = [
        "# Disturbance-observer design report",
        "",
        f"Problem: {data.source}. dobopt {_version()}. Every number behind the figures and tables: `report.json`.",
    ]
    for title, text, rows, figure in _sections(data):
        out += ["", f"## {title}", ""]
        block = []
        if title == "Summary":
            block.append("\n".join(f"- {x}" for x in _summary(data)))
        if text:
            block.append(text)
        if figure:
            block.append(f"![{title}]({figure})")
        if rows:
            block.append(_md_table(rows))
        out.append("\n\n".join(block))
    return "\n".join(out) + "\n"


def render_report(
    data: ReportData,
    directory: str | os.PathLike,
    workers: int = 1,
    drawn: Mapping[str, bytes] | Callable[[], Mapping[str, bytes]] | None = None,
) -> list[str]:
    """Write every file of the report into an existing directory (not atomic); returns their names.

    The figures and the JSON file are written side by side in up to
    ``workers`` processes (``dobopt.parallel``; the same bytes as one after
    another). ``drawn``: the figures drawn elsewhere, ``{file name: PNG
    bytes}`` for every one of ``FIGURES``, or a callable that returns them,
    called once the JSON file is written (``write_report`` has them drawn
    beside the sweep and the JSON file).
    """
    d = Path(directory)
    if drawn is not None:
        _write_json(data, d / "report.json")
        figures = drawn() if callable(drawn) else drawn
        if sorted(figures) != sorted(FIGURES):
            raise ValueError(f"render_report: drawn must hold {', '.join(FIGURES)}; got {', '.join(figures)}")
        for name in FIGURES:
            (d / name).write_bytes(figures[name])
    else:
        parts = [  # the longest first; the JSON file (0.5 s: a 2 MB indented dump) as long as a small figure
            functools.partial(draw_simulation, data.simulation, d / "simulation.png"),
            functools.partial(draw_bode, data.bode, d / "bode.png"),
            functools.partial(_write_json, data, d / "report.json"),
            functools.partial(draw_tradeoff, data.tradeoff, _design_points(data.designs), data.spec.noise_bound_db,
                              d / "tradeoff.png"),
            functools.partial(draw_sensitivity, data.bode, d / "sensitivity.png"),
        ]  # fmt: skip
        with figure_style():
            parallel.run([lambda tick, write=write: write() for write in parts], workers, preload=FIGURE_MODULES)
    (d / "report.md").write_text(render_markdown(data), encoding="utf-8")
    (d / "report.html").write_text(render_html(data), encoding="utf-8")
    return ["report.html", "report.md", "report.json", *FIGURES]


def _write_json(data: ReportData, path: Path) -> None:
    path.write_text(json.dumps(json_safe(data.to_dict()), indent=1) + "\n", encoding="utf-8")


def _replaceable(target: Path) -> bool:
    """An empty directory, or one this writer made and nobody added to."""
    entries = set(os.listdir(target))
    if not entries:
        return True
    manifest = target / MANIFEST
    if not manifest.is_file():
        return False
    listed = set(manifest.read_text(encoding="utf-8").split("\n")) - {""}
    return entries <= listed | {MANIFEST}


def check_out_dir(out_dir: str | os.PathLike, option: str) -> Path:
    """The absolute target (symlinks followed) if a report may go there; ValueError naming the option otherwise.

    The current directory and its ancestors are refused: replacing one would
    pull the directory out from under the shell that runs dobopt.
    """
    target = output_path(out_dir, option)
    cwd = Path.cwd().resolve()
    if target == cwd or target in cwd.parents:
        raise ValueError(
            f"{option} {str(out_dir)!r} is the current directory or holds it; give a new directory, e.g. --out report"
        )
    if target.exists() and not target.is_dir():
        raise ValueError(f"{option} {str(out_dir)!r} exists and is not a directory")
    check_writable(target.parent, option, out_dir)
    try:
        replaceable = not target.is_dir() or _replaceable(target)
    except OSError as exc:
        raise ValueError(f"{option} {str(out_dir)!r}: cannot read it ({exc.strerror})") from None
    if not replaceable:
        raise ValueError(
            f"{option} {str(out_dir)!r} holds files dobopt did not write; refusing to replace it "
            "(give a new or empty directory)"
        )
    return target


def write_directory_atomic(out_dir: str | os.PathLike, build: Callable[[Path], object], option: str = "--out") -> None:
    """Fill a directory through a temporary one beside it and a rename.

    ``build(path)`` writes the content into an empty directory. Only when it
    returns is the new directory swapped in; an existing ``out_dir`` is kept
    until then and restored if the swap fails, and a failed ``build`` leaves
    nothing behind. An existing ``out_dir`` is replaced only if it is empty
    or holds exactly what an earlier run of this writer put there (listed in
    its ``.dobopt-manifest``), so a mistyped ``--out`` never deletes other files.
    """
    target = check_out_dir(out_dir, option)
    parent = target.parent
    tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{target.name}.", suffix=".tmp"))
    try:
        build(tmp)
        names = sorted(p.name for p in tmp.iterdir())
        (tmp / MANIFEST).write_text("\n".join(names) + "\n", encoding="utf-8")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes 0700; a user expects the usual mode
        if target.is_dir():
            old = Path(tempfile.mkdtemp(dir=parent, prefix=f".{target.name}.", suffix=".old"))
            try:
                os.rename(target, old / target.name)
            except BaseException:
                shutil.rmtree(old, ignore_errors=True)
                raise
            try:
                os.rename(tmp, target)
            except BaseException:
                os.rename(old / target.name, target)
                shutil.rmtree(old, ignore_errors=True)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_report(
    out_dir: str | os.PathLike,
    problem_file: ProblemFile | str | os.PathLike | None = None,
    spec: Spec | None = None,
    **options,
) -> ReportData:
    """Compute a report and write it to ``out_dir`` atomically.

    ``out_dir`` gets ``report.html``, ``report.md``, ``report.json`` and the
    PNG figures (``FIGURES``). Options are those of ``build_report``
    (``bounds_db``, ``families``, ``include_baselines``, ``quantise``,
    ``progress``, ``limit_n``, ``settings``, ``workers``). Returns the report's data.
    With ``workers`` > 1 the designs' figures are drawn in a process of their
    own once a worker of the trade-off sweep is idle
    (``dobopt.parallel.when_idle``), and the trade-off figure there while
    this process writes ``report.json``: the same bytes as one after another.

    Examples
    --------
    Not run by the doctests (10-30 s of CPU, most of it the trade-off sweep;
    ``tests/test_report.py`` writes reports):

    >>> from pathlib import Path  # doctest: +SKIP
    >>> import dobopt  # doctest: +SKIP
    >>> data = dobopt.write_report("report/", spec=dobopt.Spec(noise_bound_db=-20.0),
    ...                            bounds_db="-30dB:-10dB:5dB")  # doctest: +SKIP
    >>> sorted(p.name for p in Path("report").iterdir() if not p.name.startswith("."))  # doctest: +SKIP
    ['bode.png', 'report.html', 'report.json', 'report.md', 'sensitivity.png', 'simulation.png', 'tradeoff.png']
    """
    check_out_dir(out_dir, "--out")  # refuse before the work, not after
    workers = options.get("workers", 1)
    with contextlib.ExitStack() as stack:
        drawing = []

        def beside(report: DesignReport, bode: BodeData, sim: SimulationData) -> None:
            draw = functools.partial(_draw_designs, report, bode, sim)
            drawing.append((stack.enter_context(parallel.when_idle(_drawing(draw) if workers > 1 else None)), draw))

        data = build_report(problem_file, spec, **options, beside=beside)
        drawn = None  # a build that did not call beside: render_report draws every figure
        for later, draw in drawing:
            # A child that drew them needs not the designs' data (1 MB: more than a pipe holds, the send would wait)
            draw_here = draw if later.here else None
            points = _design_points(data.designs)
            drawn = later.start(_drawn, draw_here, data.tradeoff, points, data.spec.noise_bound_db)
        write_directory_atomic(out_dir, lambda d: render_report(data, d, workers, drawn))
    return data


# The figures of the designs (all but the trade-off's) are drawn while the sweep runs, in a standby child forked
# when a worker of the sweep has no family left to start (dobopt.parallel.when_idle: on 2 cores the last family
# leaves one core idle for a second or two). The child keeps them here until the call (``_drawn``) asks for them
# and the trade-off figure, which it draws while this process writes the JSON file.
_KEPT: dict[str, Any] = {}  # in the standby child only: its figures, or the error drawing them raised


def _png(draw: Callable[[io.BytesIO], None]) -> bytes:
    buffer = io.BytesIO()
    draw(buffer)
    return buffer.getvalue()


def _draw_designs(report: DesignReport, bode: BodeData, sim: SimulationData) -> dict[str, bytes]:
    """The PNG bytes of the figures that need no trade-off sweep."""
    with figure_style():
        return {
            "simulation.png": _png(functools.partial(draw_simulation, sim)),
            "bode.png": _png(functools.partial(draw_bode, bode)),
            "sensitivity.png": _png(functools.partial(draw_sensitivity, bode)),
        }


def _drawing(draw: Callable[[], dict[str, bytes]]) -> Callable[[], None]:
    """The standby's preparation: ``draw()``, its figures (or its error) kept."""

    def prepare() -> None:
        try:
            _KEPT["figures"] = draw()
        except Exception as exc:  # noqa: BLE001  (raised again by the call, in the parent)
            _KEPT["error"] = exc

    return prepare


def _drawn(draw: Callable[[], dict[str, bytes]] | None, curve: Tradeoff, points: list, bound_db) -> dict[str, bytes]:
    """Every figure's PNG bytes: ``draw()``'s (None: the kept ones) and the trade-off figure's."""
    if draw is None and "error" in _KEPT:
        raise _KEPT["error"]
    if draw is None and "figures" not in _KEPT:  # run here: the standby ended before the call (killed)
        raise parallel.WorkerDied("the process drawing the figures ended before they were drawn: killed?")
    figures = _KEPT["figures"] if draw is None else draw()
    with figure_style():
        return {**figures, "tradeoff.png": _png(functools.partial(draw_tradeoff, curve, points, bound_db))}
