"""The ``dobopt`` command.

Errors in what the user gave (values, files, options) print one line naming
the field and exit with status 2; output files are written atomically, so a
failed run leaves none behind. The designing commands exit 0 when a design
meets the spec and 1 when none does (``EXIT_STATUS``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
from types import SimpleNamespace

# dobopt's linear algebra is on matrices of a few dozen rows: BLAS threads only contend for the cores (on a loaded
# 2-core machine `dobopt design` took twice as long with OpenBLAS's default threads). Set before numpy loads its
# BLAS (`.checks` imports numpy); a value the user set wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .checks import MAX_FIR, check_int
from .output import align, check_target, comparison_rows, design_text, fmt, json_safe, prose, write_atomic
from .parallel import WorkerDied
from .progress import Progress
from .spec import DEFAULT_NOISE_BOUNDS

__all__ = ["main", "EXIT_STATUS", "MEETS", "NONE_MEETS", "BAD_INPUT", "INTERNAL_ERROR"]

MEETS, NONE_MEETS, BAD_INPUT, WORKER_DIED, INTERNAL_ERROR = 0, 1, 2, 3, 4
EXIT_STATUS = """exit status:
  0  a design meets the spec (design, report, tradeoff, bound); simulate, export, montecarlo: done
  1  no design meets the spec (design, report, tradeoff, bound); the table and files are still written
  2  bad input: an option, a value, a problem file or a design file (one line on stderr, nothing written)
  3  a worker process died (killed, out of memory?): one line on stderr, nothing written
  4  dobopt itself failed (a bug): the traceback, then one line on stderr; nothing written
  130  interrupted"""


class UsageError(Exception):
    """A command-line mistake: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):  # no prefixes: --noise-bound must not silently mean --noise-bounds
        super().__init__(*args, **{"allow_abbrev": False, **kwargs})

    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


def _add_problem(p) -> None:
    p.add_argument("problem", nargs="?", help="problem file (TOML); default: the paper's position control")


def _add_designs(p, many: bool) -> None:
    """``--design``, ``--from`` and ``--pick``: where the designs a command runs come from (``many``: repeatable)."""
    more = " (repeatable)" if many else ""
    action = "append" if many else None
    p.add_argument("--design", action=action, help=f"FAMILY:NAME=VALUE,... e.g. first-order:g_v=767.3,g_dis=1034{more}")
    p.add_argument("--from", dest="from_json", metavar="JSON", help="a dobopt design --json file (then --pick)")
    p.add_argument("--pick", action=action, help=f"NAME or best (default): the design of --from{more}")


def _add_spec(p, noise_bound: bool = True) -> None:
    """The spec options every designing command takes (dobopt.spec.spec_from_settings)."""
    if noise_bound:
        p.add_argument("--noise-bound", help="bound on the noise map over the noise band, e.g. -20dB (none: no bound)")
        p.add_argument("--chatter-bound", help="RMS torque-reference noise the encoder may cause, e.g. 5mNm or 0.2A")
    p.add_argument("--jitter-bound", help="RMS angle fluctuation the encoder may cause, e.g. 20urad or 0.5count")
    p.add_argument("--noise-band", help="LO:HI, e.g. 3000rad/s:nyquist (default)")
    p.add_argument("--disturbance-band", help="LO:HI, e.g. 1rad/s:100rad/s (default)")
    p.add_argument("--noise-channel", choices=("position", "torque"), help="theta/eps (default) or u/eps")
    p.add_argument("--ms", help="sensitivity peak limit: 2.0 (default) or 6dB")


def _add_baselines(p) -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument("--baselines", action="store_true", help="the paper's fixed settings on any problem")
    group.add_argument("--no-baselines", action="store_true", help="not even on the paper's problems (the default)")


def _add_workers(p) -> None:
    p.add_argument("--workers", type=int, help="processes for the families' searches (default: one per core)")


def _workers(args) -> int:
    """``--workers``, checked; by default one process per core."""
    from .parallel import MAX_WORKERS, cores

    return cores() if args.workers is None else check_int("--workers", args.workers, 1, MAX_WORKERS)


def _add_quiet(p) -> None:
    p.add_argument("--quiet", "-q", action="store_true", help="no progress on stderr (shown only on a terminal)")


def _baselines(args) -> bool | None:
    """True, False, or None: the default, on the paper's problems only."""
    return True if args.baselines else False if args.no_baselines else None


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _Parser(
        prog="dobopt",
        description="Design disturbance-observer cut-offs under a noise bound.",
        epilog=EXIT_STATUS,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"dobopt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    families = {"action": "append", "help": "only this family (repeatable)"}
    limit = {"type": int, "help": "also the limit over all LTI controllers, FIR Youla length N (e.g. 8)"}

    d = sub.add_parser("design", help="optimise every observer family and compare with the baselines")
    _add_problem(d)
    _add_spec(d)
    d.add_argument("--gain-margin", help="lower limit on the gain margin, e.g. 6dB")
    d.add_argument("--phase-margin", type=float, help="lower limit on the phase margin [deg]")
    d.add_argument("--pole-radius", type=float, help="every closed-loop pole |z| <= this (< 1)")
    d.add_argument("--family", **families)
    _add_baselines(d)
    d.add_argument("--no-simulation", action="store_true", help="skip the validation in the problem's scenario")
    d.add_argument("--wide", action="store_true", help="every column (default: a table that fits 100 characters)")
    d.add_argument("--robustness", action="store_true", help="the best design's J/Jn interval (always with [robust])")
    d.add_argument("--bound", metavar="N", **limit)
    d.add_argument("--json", help="also write the full result to this file")
    _add_workers(d)
    _add_quiet(d)

    r = sub.add_parser("report", help="write an HTML and Markdown report with figures")
    _add_problem(r)
    _add_spec(r)
    sweep = f"trade-off sweep LO:HI:STEP (default {DEFAULT_NOISE_BOUNDS})"
    r.add_argument("--noise-bounds", default=DEFAULT_NOISE_BOUNDS, help=sweep)
    r.add_argument("--family", **families)
    _add_baselines(r)
    r.add_argument("--wide", action="store_true", help="every column in the printed table")
    _add_designs(r, many=True)
    r.add_argument("--no-quantise", action="store_true", help="ideal sensing in the simulated responses")
    r.add_argument("--limit-n", **limit)
    r.add_argument("--out", required=True, help="directory to write the report into (replaced atomically)")
    _add_workers(r)
    _add_quiet(r)

    t = sub.add_parser("tradeoff", help="best low-band suppression against the noise bound, per family")
    _add_problem(t)
    t.add_argument("--noise-bounds", help=f"LO:HI:STEP or a list (default {DEFAULT_NOISE_BOUNDS})")
    t.add_argument("--chatter-bounds", help="sweep the encoder chatter budget instead, log-spaced: 1mNm:50mNm:8")
    _add_spec(t, noise_bound=False)
    t.add_argument("--family", **families)
    t.add_argument("--limit-n", **limit)
    t.add_argument("--json", help="also write the curves to this file")
    t.add_argument("--png", help="also draw the curves (and the limit curve) into this PNG file")
    _add_workers(t)
    _add_quiet(t)

    bo = sub.add_parser("bound", help="the limit of performance over all LTI controllers (Youla, cvxpy)")
    _add_problem(bo)
    _add_spec(bo)
    bo.add_argument("--n", default="8,16,32,64", help="FIR lengths of the Youla parameter, e.g. 8,16,32,64")
    bo.add_argument("--json", help="also write the result to this file")
    _add_workers(bo)
    _add_quiet(bo)

    m = sub.add_parser("simulate", help="simulate given designs in a scenario (quantised, discrete time)")
    _add_problem(m)
    _add_designs(m, many=True)
    m.add_argument("--replay", metavar="DIR:INDEX", help="re-run sample INDEX of the montecarlo store DIR")
    m.add_argument("--scenario", help="position (default), sine, step or bilateral")
    m.add_argument("--no-quantise", action="store_true", help="ideal sensing instead of the encoder")
    m.add_argument("--json", help="write the runs to this file")
    m.add_argument("--save-series", help="write the time series to this .npz file")
    _add_quiet(m)

    mc = sub.add_parser("montecarlo", help="simulate a design over the spread of machines of [montecarlo] (dask)")
    _add_problem(mc)
    _add_designs(mc, many=False)
    mc.add_argument("--samples", type=int, required=True, help="number of machines")
    mc.add_argument("--seed", type=int, default=0, help="the run's seed (default 0)")
    mc.add_argument("--scheduler", help="address of a running dask scheduler, e.g. tcp://HOST:8786")
    mc.add_argument("--workers", type=int, help="processes of the local cluster (default: one per core)")
    mc.add_argument("--out", help="store directory: a Parquet file per chunk, summary.json, distributions.png")
    mc.add_argument("--resume", action="store_true", help="continue the run stored in --out")
    mc.add_argument("--limit", action="append", default=[], help="METRIC=VALUE, e.g. peak_error=20mrad")
    mc.add_argument("--scenario", help="instead of [montecarlo] scenario: position, sine, step or bilateral")
    mc.add_argument("--json", help="also write the summary to this file")
    _add_quiet(mc)

    x = sub.add_parser("export", help="write a design's discrete filters for firmware (JSON or a C header)")
    _add_problem(x)
    _add_designs(x, many=False)
    x.add_argument("--format", choices=("json", "c"), default="json")
    x.add_argument("--precision", choices=("double", "float"), default="double")
    x.add_argument("--name", default="dobopt", help="prefix of the C identifiers")
    x.add_argument("--output", "-o", help="file to write (default: stdout)")
    return parser


def _bound_line(b) -> str:
    if b.status != "optimal":
        return f"bound (all LTI controllers, FIR Youla N={b.n}): {b.status}: {b.message}"
    chatter = f", chatter {b.chatter_rms * 1e3:.2f} mNm" if b.chatter_rms is not None else ""
    if b.evaluation is not None and 0 <= b.evaluation.jitter_rad < float("inf"):
        chatter += f", jitter {b.evaluation.jitter_rad * 1e6:.4g} urad"
    return (
        f"bound (FIR Youla N={b.n}, controller order {b.order}): {b.bound_db:.2f} dB certified{chatter}; "
        f"no LTI controller beats {b.floor_db:.1f} dB (Bode integral). One N does not show convergence: gaps are "
        "to a controller of that order (`dobopt bound --n 8,16,32,64` prints the bound against N)"
    )


def _table(report, limit=None, wide: bool = False) -> str:
    """The comparison table (``dobopt.output.COLUMNS``), with the gap to and the row of a bound if given."""
    rows = comparison_rows(report, wide=wide)
    head = 1 if wide else 2
    if limit is not None:
        from .bound import gap_to_bound_db

        gaps = [fmt(gap_to_bound_db(d, limit)) for d in report.designs]
        extra = [("gap dB",)] if wide else [("gap",), ("dB",)]
        rows = [
            *(r + e for r, e in zip(rows[:head], extra, strict=True)),
            *(r + (g,) for r, g in zip(rows[head:], gaps, strict=True)),
        ]
    if limit is not None and limit.status == "optimal":
        cells = ["-"] * len(rows[0])
        cells[0] = f"bound (N={limit.n}, all LTI, order {limit.order})"
        ev = limit.evaluation
        for title, value in (("dist", limit.bound_db), ("noise", ev.noise_db), ("Ms", ev.ms_db), ("gap", 0.0)):
            i = next(i for i, h in enumerate(rows[0]) if h == title or h.startswith(title + " "))
            cells[i] = fmt(value)
        rows.append(tuple(cells))
    return align(rows, head)


def _implied(report) -> str | None:
    """What the dB bound means with this encoder, for the best design (white model, exact H2)."""
    best, spec = report.best, report.spec
    if best is None or spec.noise_bound_db is None or best.evaluation is None:
        return None
    ev, im = best.evaluation, report.problem.implementation
    return (
        f"with the encoder ({im.counts_per_rev} counts/rev), {best.name} at the noise bound"
        f" {spec.noise_bound_db:g} dB causes chatter {1e3 * ev.chatter_nm:.4g} mNm RMS and jitter"
        f" {1e6 * ev.jitter_rad:.4g} urad = {ev.jitter_rad / im.quantum:.3g} counts RMS"
        f" (offset {1e6 * ev.jitter_offset_rad:.4g} urad; white model, exact H2)"
    )


def _searched_notes(report) -> list[str]:
    """What the certificate does not say of the searched designs: an optimum on the search box's edge (the box's,
    not the family's), and a validation run above a chatter or jitter budget (the budgets bound the white model)."""
    from .noise import budget_overruns
    from .observers import FAMILIES
    from .solve import search_box

    lines, impl = [], report.problem.implementation
    for d in report.designs:
        family = FAMILIES.get(d.family)
        if d.kind != "optimal" or not d.meets_spec or family is None:
            continue
        if edges := family.at_edges(d.params, search_box(family, report.problem, report.spec), impl):
            widen = "; widen [bounds] to look beyond" if any(w for _, w in edges) else ""
            lines.append(f"{d.name}: on the search box's edge, at {', '.join(e for e, _ in edges)}{widen}")
        if over := budget_overruns(report.spec, d.simulation, impl.quantum):
            lines.append(
                f"{d.name}: the validation run measures {'; '.join(over)} (!): the budgets bound the white model"
                " (exact H2), which this motion's encoder error does not follow"
            )
    return lines


def _summary(report, baselines_asked: bool | None = None, sim_note: str | None = None) -> str:
    """The notes under the design table; ``sim_note`` says what the simulation's figures are where the caller
    ran it (the report), else the validation scenario's description."""
    from .designs import is_paper_problem

    lines = []
    for d in report.designs:
        if d.message:
            lines.append(f"{d.name}: {d.status}: {d.message}")
    best = report.best
    lines.append(
        f"best feasible design (*): {best.name}, {best.evaluation.disturbance_db:.2f} dB"
        if best
        else "no design meets the spec"
    )
    if verdict := report.first_order_verdict():
        lines.append(verdict)
    if implied := _implied(report):
        lines.append(implied)
    for d, pred in zip(report.designs, report.noise, strict=False):
        if pred is not None and pred.validity != "white":
            lines.append(f"noise model for {d.name}: {pred.note}")
            break
    lines += _searched_notes(report)
    ref = report.reference
    if ref is not None and ref.evaluation is not None:
        sim = ref.simulation
        peak = "" if sim is None or sim.diverged else f", simulated peak error {1e3 * sim.peak_error_rad:.1f} mrad"
        lines.append(
            f"reference: {ref.name}, the PD loop alone (no observer; its g_v optimised under the same spec): "
            f"{ref.evaluation.disturbance_db:.2f} dB{peak}"
        )
        useless = [d.name for d in report.designs if d.meets_spec and report.no_better_than_reference(d)]
        if useless:
            lines.append(f"no better than the PD loop alone (!): {', '.join(useless)}")
        elif any(d.meets_spec and d.kind != "reference" for d in report.designs):
            lines.append("every design that meets the spec rejects the load better than the PD loop alone")
    fixed = [d.name for d in report.designs if d.kind == "baseline" and d.params]
    if fixed:
        lines.append(f"fixed: the paper's settings, in order {', '.join(fixed)} (--wide names every row)")
    if not any(d.kind == "baseline" for d in report.designs) and baselines_asked is None:
        if not is_paper_problem(report.problem):
            lines.append("the paper's fixed baselines are settings of the paper's arm: not shown here (--baselines)")
    lines.append(
        "figures: certified (exact worst cases); dist = max |theta/tau_l| [dB re rad/Nm], noise = max noise map [dB]"
        "; unstable: no figures"
    )
    lines.append("the design column pastes into --design of simulate and export; or --json FILE, then --from FILE")
    if report.validation is not None:
        twins = any(getattr(d.simulation, "encoder_chatter_nm", None) is not None for d in report.designs)
        lines.append(f"sim: {sim_note or report.validation.describe(True, twins)}")
    if report.robust is not None:
        r = report.robust
        lines.append(
            f"robust: every figure is the worst over the nominal plant and {len(r.members(report.problem))}"
            f" more ({r.describe(report.problem)})"
        )
    if report.robust_j_ratio_interval is not None and best is not None:
        lo, hi = report.robust_j_ratio_interval
        lines.append(
            f"robustness of {best.name}: stable with |S| <= {report.spec.ms:g} for J/Jn in [{lo:.4g}, {hi:.4g}]"
            + (" (J = j_motor + j_load, j_load varied)" if report.problem.plant.model == "two-inertia" else "")
        )
    return prose(*lines)


def _write_json(path: str, data: dict) -> None:
    text = json.dumps(json_safe(data), indent=2) + "\n"
    write_atomic(path, lambda fh: fh.write(text))


def _load(pf):
    """The validation scenario's load [Nm] for the header's warnings (None: no load)."""
    return getattr(pf.scenarios.validation, "load", None)


def _design(args) -> int:
    from .designs import PARAM_DIGITS, design
    from .header import header
    from .observers import FAMILIES, PD_ONLY
    from .problems import load_problem

    pf = load_problem(args.problem)
    spec = _spec(pf, args)
    check_target(args.json, "--json")
    validation = None if args.no_simulation else pf.scenarios.validation
    if validation is not None:
        validation.steps(pf.problem.implementation.ts)  # a simulation too long for the limit fails now, not after
    if args.bound is not None:
        check_int("--bound", args.bound, 1, MAX_FIR)
    workers = _workers(args)
    families = list(args.family or FAMILIES)
    print(header(pf, spec, [*families, PD_ONLY.name], _load(pf)))
    print(flush=True)
    with Progress("design", args.quiet) as bar:
        report = design(
            pf.problem,
            spec,
            families=args.family,
            include_baselines=_baselines(args),
            validation=validation,
            robust=pf.robust,
            robustness=True if args.robustness else None,
            reference=True,
            progress=bar.stage,
            digits=PARAM_DIGITS,
            workers=workers,
        )
        limit = None
        if args.bound is not None:
            from .bound import bound

            bar.show(f"bound over all LTI controllers, FIR N={args.bound}")
            conv = report.get("conventional")
            limit = bound(pf.problem, report.spec, n=args.bound, nominal=conv if conv and conv.meets_spec else None)
    print(_table(report, limit, args.wide))
    print()
    print(_summary(report, _baselines(args)))
    if limit is not None:
        print(prose(_bound_line(limit)))
    if args.json:
        data = report.to_dict()
        data["problem_source"] = pf.source
        if limit is not None:
            from .bound import gap_to_bound_db

            data["bound"] = limit.to_dict()
            data["bound_db"] = limit.bound_db
            for d, out in zip(report.designs, data["designs"], strict=True):
                out["gap_to_bound_db"] = gap_to_bound_db(d, limit)
        _write_json(args.json, data)
    return MEETS if report.best is not None else NONE_MEETS


def _spec(pf, args, need_bound: bool = True):
    """The spec of a problem file with the command line's values; ``need_bound``: a noise bound is required.

    With a chatter or jitter budget and no dB bound anywhere, there is no dB bound.
    """
    budgets = ("noise_bound", "chatter_bound", "jitter_bound")
    given = {b: getattr(args, b, None) if getattr(args, b, None) is not None else pf.settings.get(b) for b in budgets}
    noise_bound = args.noise_bound
    if given["noise_bound"] is None and (given["chatter_bound"] is not None or given["jitter_bound"] is not None):
        noise_bound = "none"
    spec = pf.spec(
        noise_bound=noise_bound,
        noise_band=args.noise_band,
        disturbance_band=args.disturbance_band,
        noise_channel=args.noise_channel,
        ms=args.ms,
        gain_margin=getattr(args, "gain_margin", None),
        phase_margin=getattr(args, "phase_margin", None),
        pole_radius=getattr(args, "pole_radius", None),
        chatter_bound=getattr(args, "chatter_bound", None),
        jitter_bound=getattr(args, "jitter_bound", None),
    )
    if need_bound and all(v is None for v in given.values()):
        raise ValueError(
            "noise_bound: give --noise-bound (e.g. -20dB), --chatter-bound (5mNm) or --jitter-bound (20urad),"
            " or spec.noise_bound in the problem file"
        )
    spec = spec.resolve(pf.problem.implementation)
    if need_bound and spec.noise_bound_db is None and spec.chatter_bound is None and spec.jitter_bound is None:
        raise ValueError(
            "noise_bound: none leaves no noise limit at all; give --chatter-bound or --jitter-bound with it,"
            " or a dB bound (e.g. -20dB)"
        )
    return spec


def _parse_design(text: str, problem):
    """A Loop from ``family:g_v=500,g_dis=80Hz`` (rates accept units)."""
    from .loop import Loop
    from .observers import get_family
    from .spec import parse_frequency

    family, _, rest = text.partition(":")
    fam = get_family(family.strip())
    params = {}
    for item in filter(None, (p.strip() for p in rest.split(","))):
        name, eq, value = (x.strip() for x in item.partition("="))
        if not eq:
            raise ValueError(f"--design {text!r}: write NAME=VALUE, e.g. g_v=500")
        if name in params:
            raise ValueError(f"--design {text!r}: {name} is given twice")
        if name in ("g_v", "g_dis", "g_disv", "k2"):
            params[name] = parse_frequency(value, f"--design {name}")
        else:
            try:
                params[name] = float(value)
            except ValueError:
                raise ValueError(f"--design {name} = {value!r} is not a number") from None
    loop = Loop(problem, fam, params)  # names and ranges first
    fam.check_ordering(params, f"--design {text!r}")
    return loop


def _loops(args, pf) -> list:
    """The loops of ``--design`` and ``--from`` (``_given``)."""
    return [loop for _, loop in _given(args, pf)]


def _given(args, pf) -> list:
    """``(name, Loop)`` of ``--design`` (repeatable) and ``--from FILE [--pick NAME]`` (one pick or a list)."""
    from .designs import design_from_file
    from .loop import Loop
    from .problems import problem_to_dict

    designs = args.design if isinstance(args.design, list) else [args.design] if args.design else []
    picks = args.pick if isinstance(args.pick, list) else [args.pick]
    if args.pick and not args.from_json:
        raise ValueError("--pick: give --from FILE, the design file to pick from")
    if not designs and not args.from_json:
        raise ValueError(f"{args.command}: give --design FAMILY:NAME=VALUE,... or --from design.json [--pick NAME]")
    loops = [(d.strip(), _parse_design(d, pf.problem)) for d in designs]
    if args.from_json:
        for pick in picks:
            d = design_from_file(args.from_json, pick)
            if d.problem is not None and d.problem != json_safe(problem_to_dict(pf.problem)):
                origin = d.problem_source or "another problem"
                print(f"dobopt: warning: --from {args.from_json}: {d.name} was designed for {origin}, not {pf.source}",
                      file=sys.stderr)  # fmt: skip
            loops.append((d.name, Loop(pf.problem, d.family, d.params)))
    return loops


def _column(key: str, value) -> tuple[str, str, str]:
    """Title, unit and cell of one metric, in mrad / mNm for readability."""
    for suffix, unit, scale in (("_rad", "mrad", 1e3), ("_nm", "mNm", 1e3), ("_s", "s", 1.0)):
        if key.endswith(suffix):
            name = key[: -len(suffix)].replace("_", " ")
            return name, unit, "-" if value is None else f"{scale * value:.4g}"
    return key.replace("_", " "), "", fmt(value) if isinstance(value, bool) or value is None else f"{value:g}"


def _with_encoder(kind, loops, quantise: bool, series: bool):
    """``kind.run`` with an ideal-sensing twin of every quantised run, and each run's predicted encoder noise."""
    from .noise import predict
    from .scenarios import scenario_batch
    from .simulate import simulate

    keys, batch = scenario_batch(kind, loops, quantise)
    results, ser = simulate(batch, range(len(batch)) if series else (), twins=quantise)
    runs = [(i, labels, r) for (i, labels), r in zip(keys, results, strict=True)]
    return runs, ser, [predict(sc) if quantise else None for sc in batch]


def _encoder_table(encoder) -> str:
    """What the encoder caused (measured against the twin run with ideal sensing) beside the prediction."""

    def pair(pred, sim, scale):
        if sim is None:
            return "-", "-", "-"
        ratio = "-" if pred is None or not sim else f"{pred / sim:.2f}"
        return f"{scale * sim:.4g}", "-" if pred is None else f"{scale * pred:.4g}", ratio

    rows = [
        ("design", "chatter", "pred", "ratio", "jitter", "pred", "ratio", "offset", "pred", "model"),
        ("", "mNm", "mNm", "", "urad", "urad", "", "urad", "urad", ""),
    ]
    notes = []
    for name, pred, r in encoder:
        rows.append(
            (
                name,
                *pair(pred.chatter_nm, r.encoder_chatter_nm, 1e3),
                *pair(pred.jitter_rad, r.encoder_jitter_rad, 1e6),
                *pair(pred.jitter_offset_rad, r.encoder_offset_rad, 1e6)[:2],
                pred.validity,
            )
        )
        if pred.validity != "white" and pred.note not in notes:
            notes.append(pred.note)
    return "\n".join(
        [
            prose(
                "encoder: measured = quantised run minus the same run with ideal sensing (chatter RMS of u; jitter"
                " the RMS fluctuation of theta about its mean, the offset); pred = dobopt.noise.predict (model: where"
                " it holds; the jitter's is coarser, 0.82-1.41 x the measured on random axes: the loop's own jitter"
                " moves the error)"
            ),
            align(rows, 2),
            *([prose(*(f"model: {n}" for n in notes))] if notes else []),
        ]
    )


def _simulate(args) -> int:
    import dataclasses

    import numpy as np

    from .problems import load_problem

    if args.replay:
        given = [o for o, v in (("--design", args.design), ("--from", args.from_json), ("--pick", args.pick),
                                ("PROBLEM", args.problem), ("--scenario", args.scenario),
                                ("--no-quantise", args.no_quantise)) if v]  # fmt: skip
        if given:
            raise UsageError(
                f"simulate: --replay re-runs the stored sample (its problem, scenario and sensing): not with {given[0]}"
            )
    elif not (args.design or args.from_json):
        raise UsageError("simulate: give --design (repeatable) or --from FILE, or --replay DIR:INDEX")
    check_target(args.json, "--json")
    check_target(args.save_series, "--save-series")
    if args.replay:
        from .montecarlo import replay

        plan, row, runs, series = replay(args.replay, series=bool(args.save_series))
        loop, kind = plan.case(row)
        varied = ", ".join(f"{k}={row[k]:.6g}" for k in plan.names)
        pf = SimpleNamespace(source=f"sample {args.replay} ({varied or 'nominal'})", problem=loop.problem)
        loops, args.no_quantise = [loop], not plan.settings.quantise
    else:
        pf = load_problem(args.problem)
        kind = pf.scenarios.get(args.scenario or "position")
        loops = _loops(args, pf)
        with Progress("simulate", args.quiet) as bar:
            bar.show(f"{len(loops)} design(s) in the {kind.name} scenario")
            if hasattr(kind, "scenarios"):  # one-axis scenarios: with ideal-sensing twins, the encoder's figures
                runs, series, predictions = _with_encoder(kind, loops, not args.no_quantise, bool(args.save_series))
            else:
                runs, series = kind.run(loops, quantise=not args.no_quantise, series=bool(args.save_series))
    predictions = locals().get("predictions") or [None] * len(runs)

    rows, out, encoder = [], [], []
    for (i, labels, r), pred in zip(runs, predictions, strict=True):
        loop = loops[i]
        name = design_text(loop.family.name, loop.params)
        # with a twin run the encoder's table measures the chatter the spec bounds: no second figure of that name
        figures = {k: v for k, v in r.to_dict().items() if not k.startswith("encoder_")}
        if pred is not None:
            figures.pop("chatter_nm", None)
        cells = [_column(k, v) for k, v in {**labels, **figures}.items()]
        if not rows:  # two header rows (title, unit), as in the design table
            rows += [("design", *(t for t, _, _ in cells)), ("", *(u for _, u, _ in cells))]
        rows.append((name, *(c for _, _, c in cells)))
        record = {"design": {"family": loop.family.name, "params": dict(loop.params)}, **labels, **r.to_dict()}
        if pred is not None:
            from .noise import noise_columns

            record["encoder"] = {**noise_columns(pred, r), "note": pred.note, **pred.to_dict()}
            encoder.append((" ".join([name, *(f"{k}={v:g}" for k, v in labels.items())]), pred, r))
        out.append(record)
    impl = pf.problem.implementation
    sensing = "ideal sensing" if args.no_quantise else f"quantised, {impl.counts_per_rev} counts/rev"
    print(f"problem: {pf.source}; scenario: {kind.name} ({sensing}, Ts = {impl.ts * 1e3:g} ms)")
    print(align(rows, 2))
    print(prose(f"sim: {kind.describe(not args.no_quantise, bool(encoder))}"))
    if encoder:
        print()
        print(_encoder_table(encoder))
    if args.save_series:
        first = series[0]
        arrays = {"time": first.time, "family": np.array([r["design"]["family"] for r in out])}
        for f in (f.name for f in dataclasses.fields(first) if f.name != "time"):
            arrays[f] = np.stack([getattr(series[j], f) for j in range(len(runs))])
        write_atomic(args.save_series, lambda fh: np.savez(fh, **arrays), mode="wb", option="--save-series")
    if args.json:
        scenario = {"name": kind.name, **dataclasses.asdict(kind), "quantise": not args.no_quantise}
        _write_json(args.json, {"scenario": scenario, "runs": out})
    return 0


def _montecarlo(args) -> int:
    from .montecarlo import montecarlo
    from .montecarlo_settings import parse_limit
    from .montecarlo_store import draw_distributions, summary_text
    from .problems import load_problem

    pf = load_problem(args.problem)
    if bool(args.design) == bool(args.from_json):
        raise ValueError("montecarlo: give --design FAMILY:NAME=VALUE,... or --from design.json")
    (loop,) = _loops(args, pf)
    if pf.montecarlo is None:
        raise ValueError(f"{pf.source}: no [montecarlo] table to draw the machines from (README: dobopt montecarlo)")
    settings = dataclasses.replace(pf.montecarlo, scenario=args.scenario or pf.montecarlo.scenario)
    limits = dict(parse_limit(t) for t in args.limit)
    check_target(args.json, "--json")
    if args.resume and not args.out:
        raise ValueError("--resume needs --out DIR (the store to continue)")
    bar = Progress("montecarlo", args.quiet)
    tick = bar.counter("samples")
    try:
        with bar:
            result = montecarlo(
                loop, settings, args.samples, seed=args.seed, kind=pf.scenarios.get(settings.scenario), out=args.out,
                resume=args.resume, scheduler=args.scheduler, workers=args.workers, limits=limits,
                progress=(lambda done, total, elapsed: tick(done, total)) if bar.enabled else None,
            )  # fmt: skip
    except KeyboardInterrupt:
        if args.out:
            print(f"dobopt: the finished chunks are in {args.out}: add --resume to continue", file=sys.stderr)
        raise
    print(summary_text(result))
    if args.out:
        _write_json(os.path.join(args.out, "summary.json"), result.to_dict())
        draw_distributions(result, os.path.join(args.out, "distributions.png"))
        print(f"store: {args.out} (chunks/, manifest.json, summary.json, distributions.png)")
    if args.json:
        _write_json(args.json, result.to_dict())
    return 0


def _export(args) -> int:
    from .export import export_design
    from .problems import load_problem

    pf = load_problem(args.problem)
    if args.design and args.from_json:
        raise ValueError("export: give --design or --from, not both (one design per file)")
    check_target(args.output, "--output")
    (loop,) = _loops(args, pf)
    ex = export_design(loop)
    if args.format == "json":
        text = json.dumps(ex.to_dict(), indent=2, allow_nan=False) + "\n"
    else:
        text = ex.c_header(args.precision, args.name)
    if args.output is not None:
        write_atomic(args.output, lambda fh: fh.write(text), option="--output")
    else:
        sys.stdout.write(text)
    return 0


def _bound_cmd(args) -> int:
    from .bound import bound_sweep, convergence, gap_to_bound_db
    from .designs import design
    from .header import header
    from .problems import load_problem

    pf = load_problem(args.problem)
    spec = _spec(pf, args)
    check_target(args.json, "--json")
    try:
        ns = tuple(dict.fromkeys(int(v) for v in str(args.n).split(",")))  # each length once, in order
    except ValueError:
        raise ValueError(f"--n {args.n!r}: write FIR lengths like 8,16,32") from None
    for n in ns:
        check_int("--n", n, 1, MAX_FIR)
    workers = _workers(args)
    names = ("first-order", "conventional", "second-order")
    print(header(pf, spec, names, _load(pf)))
    print(flush=True)
    with Progress("bound", args.quiet) as bar:
        found = design(pf.problem, spec, names, include_baselines=False, progress=bar.stage, workers=workers)
        families = list(found.designs)
        conv = families[1] if families[1].meets_spec else None
        bar.show(f"bound over all LTI controllers, FIR N in {','.join(map(str, ns))}")
        bounds = bound_sweep(pf.problem, spec, ns, nominal=conv)
    rows = [("N", "status", "bound dB", "order", "noise dB", "Ms dB", "chatter mNm", "jitter urad", "time s")]
    for b in bounds:
        rows.append(
            (
                str(b.n),
                b.status,
                fmt(b.bound_db),
                str(b.order),
                fmt(b.evaluation and b.evaluation.noise_db),
                fmt(b.evaluation and b.evaluation.ms_db),
                fmt(b.chatter_rms and b.chatter_rms * 1e3),
                fmt(b.evaluation and b.evaluation.jitter_rad * 1e6),
                f"{b.solve_time_s:.3f}",
            )
        )
    print(align(rows))
    print()
    ns_text = " / ".join(str(b.n) for b in bounds)
    for d in families:
        gaps = " / ".join(fmt(gap_to_bound_db(d, b)) for b in bounds)
        line = f"{d.name}: {d.status}, {fmt(d.evaluation and d.evaluation.disturbance_db)} dB certified"
        print(prose(f"{line}; gap to the bound {gaps} dB at N = {ns_text}"))
    conv_n = convergence(bounds)
    print(prose(conv_n.text))
    if args.json:
        _write_json(
            args.json,
            {
                "spec": spec.to_dict(),
                "bounds": [b.to_dict() for b in bounds],
                "convergence": conv_n.to_dict(),
                "designs": [
                    {
                        "name": d.name,
                        "disturbance_db": d.evaluation and d.evaluation.disturbance_db,
                        "gap_to_bound_db": {str(b.n): gap_to_bound_db(d, b) for b in bounds},
                    }
                    for d in families
                ],
            },
        )
    return MEETS if any(d.meets_spec for d in families) else NONE_MEETS


def _report(args) -> int:
    from .header import header
    from .observers import FAMILIES, PD_ONLY
    from .problems import load_problem
    from .report import check_out_dir, write_report

    pf = load_problem(args.problem)
    spec = _spec(pf, args)
    check_out_dir(args.out, "--out")  # before the header: a refused run prints one line
    if args.limit_n is not None:
        check_int("--limit-n", args.limit_n, 1, MAX_FIR)
    workers = _workers(args)
    given = None
    if args.design or args.from_json or args.pick:
        given = [(name, loop.family.name, dict(loop.params)) for name, loop in _given(args, pf)]
    print(header(pf, spec, [*(args.family or FAMILIES), PD_ONLY.name], _load(pf)))
    print(flush=True)
    with Progress("report", args.quiet) as bar:
        designs = None
        if given is not None:
            from .designs import compare

            designs = compare(pf.problem, spec, given, pf.robust, progress=bar.stage)
        tick = bar.counter("trade-off: noise bound (then the figures)")
        data = write_report(
            args.out,
            pf,
            spec,
            bounds_db=args.noise_bounds,
            families=args.family,
            include_baselines=_baselines(args),
            quantise=not args.no_quantise,
            progress=tick,
            limit_n=args.limit_n,
            design_progress=lambda what, done, total: bar.stage(f"design: {what}", done, total),
            designs=designs,
            workers=workers,
        )
    print(_table(data.designs, wide=args.wide))
    print()
    print(_summary(data.designs, _baselines(args), data.simulation.description if data.simulation else None))
    print(f"report: {os.path.join(args.out, 'report.html')} (and report.md, report.json, figures)")
    return MEETS if data.designs.best is not None else NONE_MEETS


def _tradeoff_cmd(args) -> int:
    import numpy as np

    from .problems import load_problem
    from .tradeoff import parse_noise_bounds, tradeoff

    chatter = args.chatter_bounds is not None
    if chatter and args.noise_bounds is not None:
        raise UsageError("tradeoff: give --noise-bounds (a dB sweep) or --chatter-bounds (a budget sweep), not both")
    pf = load_problem(args.problem)
    if chatter:
        from .tradeoff import parse_chatter_bounds

        bounds = parse_chatter_bounds(args.chatter_bounds, "--chatter-bounds")
        args.noise_bound = None if "noise_bound" in pf.settings else "none"  # a file's dB bound is held
    else:
        bounds = parse_noise_bounds(args.noise_bounds or DEFAULT_NOISE_BOUNDS)
        args.noise_bound = None  # the sweep sets it
    spec = _spec(pf, args, need_bound=False)
    check_target(args.json, "--json")
    check_target(args.png, "--png")
    if args.png is not None and not str(args.png).lower().endswith(".png"):  # PNG bytes under another name mislead
        raise ValueError(f"--png {args.png!r}: the figure is PNG; name the file *.png")
    if args.limit_n is not None:
        check_int("--limit-n", args.limit_n, 1, MAX_FIR)
    sweep = {"chatter_bounds": bounds} if chatter else {"bounds_db": bounds}
    workers = _workers(args)
    with Progress("tradeoff", args.quiet) as bar:
        tick = bar.counter("chatter budget (per family)" if chatter else "noise bound (per family)")
        t = tradeoff(
            pf.problem, spec, families=args.family, progress=tick, limit_n=args.limit_n, workers=workers, **sweep
        )
    rows = [("chatter bound mNm" if chatter else "noise bound dB", *(f"{c.family} dB" for c in t.curves))]
    for i, b in enumerate(t.curves[0].bounds_db):
        rows.append(
            (
                f"{1e3 * b:.4g}" if chatter else f"{b:g}",
                *(fmt(c.disturbance_db[i]) if c.status[i] != "infeasible" else "infeasible" for c in t.curves),
            )
        )
    lim = t.limit
    if lim is not None:
        rows[0] = (*rows[0], f"limit N={lim.n} dB", "order", "converged")
        for i, v in enumerate(lim.bound_db):
            ok = {True: "yes", False: "not converged", None: "-"}[lim.converged[i]]
            cell = fmt(v) if lim.status[i] == "optimal" else lim.status[i]
            rows[i + 1] = (*rows[i + 1], cell, "-" if lim.order[i] is None else str(lim.order[i]), ok)
    per = "noise bound"
    if chatter:
        held = "no dB bound" if spec.noise_bound_db is None else f"noise bound {spec.noise_bound_db:g} dB held"
        im = pf.problem.implementation
        per = f"encoder chatter budget (white model, exact H2; {im.counts_per_rev} counts/rev; {held})"
    print(prose(f"problem: {pf.source}; best max |theta/tau_l| over the disturbance band [dB] per {per}"))
    print(align(rows))
    if lim is not None:
        print(prose(f"limit: {lim.verdict} (`dobopt bound --n 8,16,32,64` prints the bound against N)"))
    if any(c.family == "first-order" for c in t.curves) and any(c.family == "conventional" for c in t.curves):
        adv = t.advantage_db()
        ok = adv[np.isfinite(adv)]
        if ok.size:
            print(f"first-order beats conventional by {ok.min():.2f} to {ok.max():.2f} dB where both are feasible")
    if args.json:
        _write_json(args.json, {"problem_source": pf.source, **t.to_dict()})
    if args.png:
        from .figures import draw_tradeoff

        given = chatter or pf.settings.get("noise_bound") is not None  # else spec's -20 dB is a default, not a spec
        draw_tradeoff(t, [], spec.noise_bound_db if given else None, args.png)
        print(f"figure: {args.png}")
    return MEETS if any(np.isfinite(c.disturbance_db).any() for c in t.curves) else NONE_MEETS


# Options whose values may start with "-" ("-20dB"): argparse would take
# those values for options, so they are joined to their option first.
_SIGNED = (
    "--noise-bound",
    "--noise-bounds",
    "--gain-margin",
    "--ms",
    "--noise-band",
    "--disturbance-band",
    "--chatter-bound",
    "--chatter-bounds",
    "--jitter-bound",
)


def _join_signed(argv: list[str]) -> list[str]:
    out, i = [], 0
    while i < len(argv):
        if argv[i] in _SIGNED and i + 1 < len(argv):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


class _Stdout:
    """``sys.stdout`` for one command: once the reader is gone (``| head``), the device is full or stdout is
    closed (``>&-``), the rest of the output is dropped and the command goes on to write its files; ``error``
    says what happened."""

    def __init__(self, stream):
        self.stream = stream
        self.error = None if stream is not None else OSError("stdout is closed")

    def write(self, text: str) -> int:
        if self.error is None:
            try:
                return self.stream.write(text)
            except OSError as exc:
                self.error = exc
        return len(text)

    def flush(self) -> None:
        if self.error is None:
            try:
                self.stream.flush()
            except OSError as exc:
                self.error = exc

    def isatty(self) -> bool:
        return self.error is None and self.stream.isatty()

    def __getattr__(self, name: str):
        return getattr(self.stream, name)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dobopt`` console script."""
    out = _Stdout(sys.stdout)
    sys.stdout = out
    try:
        try:
            status = _main(argv)
        except SystemExit as exc:  # --help, --version: their text is output too
            status = exc.code if isinstance(exc.code, int) else 0
        out.flush()
    finally:
        sys.stdout = out.stream
    if out.error is not None:
        if out.stream is not None:
            with contextlib.suppress(OSError, ValueError, AttributeError):  # not a real file: a test's capture
                null = os.open(os.devnull, os.O_WRONLY)  # the interpreter's last flush must not fail again
                os.dup2(null, out.stream.fileno())
                os.close(null)
        if not isinstance(out.error, BrokenPipeError):  # a closed pipe is the reader's choice; a full disk is not
            print(f"dobopt: warning: the printed output was lost ({out.error})", file=sys.stderr)
    return status


def _main(argv: list[str] | None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = _parser().parse_args(_join_signed(argv))
        if getattr(args, "family", None):
            args.family = list(dict.fromkeys(args.family))  # a family given twice is searched and printed once
        commands = {
            "design": _design,
            "simulate": _simulate,
            "export": _export,
            "bound": _bound_cmd,
            "report": _report,
            "tradeoff": _tradeoff_cmd,
            "montecarlo": _montecarlo,
        }
        return commands[args.command](args)
    except UsageError as exc:
        print(f"dobopt: error: {exc}", file=sys.stderr)
        return BAD_INPUT
    except ValueError as exc:
        if not _raised_in_dobopt(exc):  # numpy's, scipy's, casadi's: not a value the user gave, a bug
            return _internal_error(exc)
        print(f"dobopt: error: {exc}", file=sys.stderr)
        return BAD_INPUT
    except KeyboardInterrupt:
        print("dobopt: interrupted", file=sys.stderr)
        return 130
    except WorkerDied as exc:
        print(f"dobopt: error: {exc}", file=sys.stderr)
        return WORKER_DIED
    except Exception as exc:  # a bug, not the user's input: not exit 1, which a flow reads as "no design meets"
        if "casadi" in sys.modules:
            from .optimize import is_interrupt

            if is_interrupt(exc):  # Ctrl-C inside a casadi call outside a local solve
                print("dobopt: interrupted", file=sys.stderr)
                return 130
        return _internal_error(exc)


def _raised_in_dobopt(exc: BaseException) -> bool:
    """Whether the innermost frame of ``exc`` is dobopt's own (where every check of the user's values raises)."""
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    return tb is None or tb.tb_frame.f_globals.get("__name__", "").split(".")[0] == "dobopt"


def _internal_error(exc: BaseException) -> int:
    """A bug: its traceback (a worker's too, as a note), then one line; exit status 4."""
    import traceback

    traceback.print_exception(exc)
    why = f"internal error ({type(exc).__name__}): a bug in dobopt; please report it with the traceback above"
    print(f"dobopt: {why}", file=sys.stderr)
    return INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
