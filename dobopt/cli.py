"""The ``dobopt`` command.

Errors in what the user gave (values, files, options) print one line naming
the field and exit with status 2; output files are written atomically, so a
failed run leaves none behind.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from pathlib import Path

__all__ = ["main"]


class UsageError(Exception):
    """A command-line mistake: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(message)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="dobopt", description="Design disturbance-observer cut-offs under a noise bound.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    d = sub.add_parser("design", help="optimise every observer family and compare with the baselines")
    d.add_argument("problem", nargs="?", help="problem file (TOML); default: the paper's position control")
    d.add_argument("--noise-bound", help="bound on the noise map over the noise band, e.g. -20dB")
    d.add_argument("--noise-band", help="LO:HI, e.g. 3000rad/s:nyquist (default)")
    d.add_argument("--disturbance-band", help="LO:HI, e.g. 1rad/s:100rad/s (default)")
    d.add_argument("--noise-channel", choices=("position", "torque"), help="theta/eps (default) or u/eps")
    d.add_argument("--ms", help="sensitivity peak limit: 2.0 (default) or 6dB")
    d.add_argument("--gain-margin", help="lower limit on the gain margin, e.g. 6dB")
    d.add_argument("--phase-margin", type=float, help="lower limit on the phase margin [deg]")
    d.add_argument("--pole-radius", type=float, help="every closed-loop pole |z| <= this (< 1)")
    d.add_argument("--family", action="append", help="optimise only this family (repeatable)")
    d.add_argument("--no-baselines", action="store_true", help="skip the paper's fixed settings")
    d.add_argument("--json", help="also write the full result to this file")
    return parser


def _fmt(x, digits=2) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return f"{x:.{digits}f}"


def _params(params: dict) -> str:
    return " ".join(f"{k}={v:.4g}" for k, v in params.items()) or "-"


def _table(report) -> str:
    rows = [
        (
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
            "meets",
            "time s",
        )
    ]
    best = report.best
    for d in report.designs:
        ev = d.evaluation
        rows.append(
            (
                d.name + (" *" if best is not None and d.name == best.name else ""),
                d.family,
                d.kind,
                d.status,
                _params(d.params),
                _fmt(ev and ev.disturbance_db),
                _fmt(ev and ev.noise_db),
                _fmt(ev and ev.ms_db),
                _fmt(ev and ev.gain_margin_db, 1),
                _fmt(ev and ev.phase_margin_deg, 1),
                _fmt(ev.stable) if ev else "-",
                _fmt(d.meets_spec),
                f"{d.solve_time_s:.3f}",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _header(pf, spec) -> str:
    p = pf.problem
    im = p.implementation
    chan = "|theta/eps|" if spec.noise_channel == "position" else "|u/eps| (dB re 1 Nm/rad)"
    lines = [
        f"problem: {pf.source}",
        f"  plant J={p.plant.j:g} kg m^2, Kt={p.plant.kt:g}, B={p.plant.b:g}; nominal Jn={p.nominal.jn:g}, "
        f"Ktn={p.nominal.ktn:g}; PD Kp={p.controller.kp:g} 1/s^2, Kv={p.controller.kv:g} 1/s",
        f"  Ts={im.ts * 1e3:g} ms ({im.method}), delay {im.delay} samples, DOB sees {im.dob_input} u, "
        f"encoder {im.counts_per_rev} counts/rev; Nyquist {im.nyquist:.1f} rad/s",
        "spec:",
        f"  minimise max |theta/tau_l| over {spec.disturbance_band[0]:g}..{spec.disturbance_band[1]:g} rad/s",
        f"  subject to max {chan} <= {spec.noise_bound_db:g} dB over "
        f"{spec.noise_band[0]:g}..{spec.noise_band[1]:.1f} rad/s",
        f"             max |S| <= {spec.ms:g} ({spec.ms_db:.2f} dB), closed loop stable"
        + (f", gain margin >= {spec.gain_margin_db:g} dB" if spec.gain_margin_db is not None else "")
        + (f", phase margin >= {spec.phase_margin_deg:g} deg" if spec.phase_margin_deg is not None else "")
        + (f", pole radius <= {spec.pole_radius:g}" if spec.pole_radius is not None else ""),
    ]
    if spec.effective_ms() < spec.ms * (1 - 1e-12):
        lines.append(f"  (margin limits enforced through |S| <= {spec.effective_ms():.4g}, then checked)")
    return "\n".join(lines)


def _summary(report) -> str:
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
    fo = report.get("first-order")
    adv = report.advantage_db()
    if fo is not None and fo.meets_spec:
        ratio = fo.params["g_dis"] / fo.params["g_v"]
        relation = "g_dis > g_v" if ratio > 1 else "g_dis <= g_v"
        conv = report.best_conventional()
        text = f"first-order optimum: g_dis/g_v = {ratio:.2f} ({relation})"
        if adv is not None:
            verdict = "better" if adv >= 0 else "worse"
            text += f"; {abs(adv):.2f} dB {verdict} than the best conventional design ({conv.name})"
        lines.append(text)
    lines.append(
        "figures: certified on a dense grid; dist = max |theta/tau_l| [dB re rad/Nm], noise = max noise map [dB]"
    )
    return "\n".join(lines)


def _clean(obj):
    """JSON-safe: non-finite floats become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def write_atomic(path: str, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    target = Path(path)
    if target.is_dir():
        raise ValueError(f"--json {path!r} is a directory")
    if not target.resolve().parent.is_dir():
        raise ValueError(f"--json {path!r}: directory {str(target.parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(dir=target.resolve().parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _design(args) -> int:
    from .designs import design
    from .problems import load_problem

    pf = load_problem(args.problem)
    spec = pf.spec(
        noise_bound=args.noise_bound,
        noise_band=args.noise_band,
        disturbance_band=args.disturbance_band,
        noise_channel=args.noise_channel,
        ms=args.ms,
        gain_margin=args.gain_margin,
        phase_margin=args.phase_margin,
        pole_radius=args.pole_radius,
    )
    if args.noise_bound is None and "noise_bound" not in pf.settings:
        raise ValueError("noise_bound: give --noise-bound (e.g. -20dB) or spec.noise_bound in the problem file")
    spec = spec.resolve(pf.problem.implementation)
    if args.json:  # check the destination before the work, not after
        write_target = Path(args.json)
        if write_target.is_dir() or not write_target.resolve().parent.is_dir():
            write_atomic(args.json, "")
    report = design(pf.problem, spec, families=args.family, include_baselines=not args.no_baselines)
    print(_header(pf, report.spec))
    print()
    print(_table(report))
    print()
    print(_summary(report))
    if args.json:
        data = report.to_dict()
        data["problem_source"] = pf.source
        write_atomic(args.json, json.dumps(_clean(data), indent=2) + "\n")
    return 0


# Options whose values may start with "-" ("-20dB"): argparse would take
# those values for options, so they are joined to their option first.
_SIGNED = ("--noise-bound", "--gain-margin", "--ms", "--noise-band", "--disturbance-band")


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


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``dobopt`` console script."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = _parser().parse_args(_join_signed(argv))
        return {"design": _design}[args.command](args)
    except (UsageError, ValueError) as exc:
        print(f"dobopt: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dobopt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
