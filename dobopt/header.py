"""What a run used: every value of the problem and spec, and warnings on implausible ones.

``header(pf, spec, families)`` is the text the designing commands print first:
the plant, nominal model, PD and implementation field by field with units, the
spec, and the search box of every parameter searched. ``implausible(problem,
spec, load)`` lists the values that are valid but implausible for their
neighbours (a current lag of 1000 sampling periods, a torque limit below the
load, a PD bandwidth above Nyquist, ...), each naming its field; the header
prints them as ``warning:`` lines.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

import numpy as np

from .model import Problem
from .observers import get_family
from .spec import Spec

__all__ = ["header", "implausible", "pd_bandwidth", "FIELD_UNITS"]

FIELD_UNITS = {
    "j": "kg m^2",
    "j_motor": "kg m^2",
    "j_load": "kg m^2",
    "kt": "Nm/A",
    "b": "Nm s/rad",
    "b_motor": "Nm s/rad",
    "b_load": "Nm s/rad",
    "stiffness": "Nm/rad",
    "damping": "Nm s/rad",
    "current_lag": "s",
    "jn": "kg m^2",
    "ktn": "Nm/A",
    "kp": "1/s^2",
    "kv": "1/s",
    "ts": "s",
    "delay": "samples",
    "counts_per_rev": "counts/rev",
    "torque_limit": "Nm",
}

LAG_PERIODS = 10.0  # a current lag above this many sampling periods is suspect
MODEL_RATIO = 10.0  # nominal/actual inertia or torque constant beyond this factor is suspect


def _values(obj) -> str:
    return ", ".join(_items(obj))


def _items(obj) -> list[str]:
    """``name = value unit`` of every field of a settings dataclass."""
    parts = []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        unit = FIELD_UNITS.get(f.name, "")
        parts.append(f"{f.name} = {v:g}{' ' + unit if unit else ''}" if isinstance(v, float) else f"{f.name} = {v}")
    return parts


def _wrap(first: str, items: list[str], width: int = 100) -> list[str]:
    """``items`` joined by commas after ``first``, broken between items to lines of ``width``."""
    lines, line = [], first
    for i, item in enumerate(items):
        piece = item + ("," if i < len(items) - 1 else "")
        if len(line) + len(piece) > width and line.strip():
            lines.append(line.rstrip())
            line = "    "
        line += piece + " "
    return [*lines, line.rstrip()]


def pd_bandwidth(problem: Problem) -> float:
    """The PD loop's bandwidth [rad/s]: the largest |root| of ``s^2 + kv*s + kp``."""
    c = problem.controller
    return float(np.max(np.abs(np.roots([1.0, c.kv, c.kp]))))


def _box(problem: Problem, spec: Spec, families: Iterable[str]) -> list[str]:
    from .solve import search_box

    box: dict[str, tuple[float, float]] = {}
    for name in families:
        fam = get_family(name)
        for p, (lo, hi) in search_box(fam, problem, spec).items():
            box.setdefault(p, (lo, hi))
    units = {p: get_family(n).units(p) for n in families for p in get_family(n).params}
    return [f"{p} {lo:.4g}..{hi:.4g} {units[p]}" for p, (lo, hi) in box.items()]


def implausible(problem: Problem, spec: Spec, load: float | None = None) -> list[str]:
    """One-line warnings on values implausible for their neighbours, each naming its field.

    Parameters
    ----------
    problem : Problem
    spec : Spec
        Resolved (``Spec.resolve``): its noise band's upper edge is a number.
    load : float, optional
        The validation scenario's load torque [Nm], compared with the torque limit.
    """
    out = []
    im, plant, nom = problem.implementation, problem.plant, problem.nominal
    lag = getattr(plant, "current_lag", 0.0)
    if lag > LAG_PERIODS * im.ts:
        out.append(
            f"plant.current_lag = {lag:g} s is {lag / im.ts:.0f} sampling periods (ts = {im.ts * 1e3:g} ms) and "
            f"slows the current loop to {1 / lag:.3g} rad/s: the unit is s (0.2 ms is 2e-4)"
        )
    if load is not None and im.torque_limit < abs(load):
        out.append(
            f"implementation.torque_limit = {im.torque_limit:g} Nm is below the scenario's load of {abs(load):g} Nm:"
            " the simulated axis cannot hold it"
        )
    bw, nyq = pd_bandwidth(problem), im.nyquist
    if bw >= nyq:
        out.append(f"controller: the PD bandwidth {bw:.4g} rad/s (kp, kv) is above Nyquist, {nyq:.4g} rad/s")
    elif bw >= spec.noise_band[0]:
        out.append(
            f"controller: the PD bandwidth {bw:.4g} rad/s (kp, kv) lies in the noise band (from "
            f"{spec.noise_band[0]:g} rad/s): the noise bound then limits the PD itself"
        )
    if spec.disturbance_band[1] >= spec.noise_band[0]:
        out.append(
            f"spec.disturbance_band (to {spec.disturbance_band[1]:g} rad/s) overlaps spec.noise_band (from "
            f"{spec.noise_band[0]:g} rad/s)"
        )
    j = getattr(plant, "j", None)
    pairs = (("jn", nom.jn, j, "inertia j"), ("ktn", nom.ktn, getattr(plant, "kt", None), "kt"))
    for name, nominal, actual, what in pairs:
        if actual is not None and not 1 / MODEL_RATIO <= nominal / actual <= MODEL_RATIO:
            out.append(
                f"nominal.{name} = {nominal:g} is {nominal / actual:.3g} times the plant's {what} = {actual:g}: "
                "a unit slip?"
            )
    b = getattr(plant, "b", 0.0)
    if j is not None and b > 0 and j / b < im.ts:
        out.append(
            f"plant.b = {b:g} Nm s/rad: the mechanical time constant j/b = {j / b:.3g} s is shorter than a sampling"
            f" period (ts = {im.ts:g} s): damping, not inertia, sets the motion (a unit slip?)"
        )
    if hasattr(plant, "resonance"):
        w_ar, w_r = plant.resonance()
        if w_r >= nyq:
            out.append(f"plant: the resonance {w_r:.4g} rad/s is above Nyquist, {nyq:.4g} rad/s (aliased)")
    return out


def _budget_lines(problem: Problem, spec: Spec) -> list[str]:
    """The encoder-noise budgets, in every unit the user may think in."""
    im = problem.implementation
    q, ktn = im.quantum, problem.nominal.ktn
    lines = []
    if spec.chatter_bound is not None:
        lines.append(
            f"             encoder chatter q/sqrt(12)*||u/eps||_2 <= {1e3 * spec.chatter_bound:.4g} mNm RMS"
            f" (= {1e3 * spec.chatter_bound / ktn:.4g} mA through Ktn)"
        )
    if spec.jitter_bound is not None:
        lines.append(
            f"             encoder jitter q/sqrt(12)*||theta/eps||_2 <= {1e6 * spec.jitter_bound:.4g} urad RMS"
            f" (= {spec.jitter_bound / q:.4g} counts; the offset q/2 = {1e6 * q / 2:.4g} urad is apart)"
        )
    return lines


def header(pf, spec: Spec, families: Iterable[str] = (), load: float | None = None) -> str:
    """Every value of the problem and spec a run uses, then the warnings (``implausible``).

    Parameters
    ----------
    pf : ProblemFile
    spec : Spec
        The resolved spec of the run.
    families : iterable of str
        The families searched: their search box is printed.
    load : float, optional
        The validation scenario's load [Nm].
    """
    p = pf.problem
    im = p.implementation
    plant = p.plant
    chan = "|theta/eps|" if spec.noise_channel == "position" else "|u/eps| (dB re 1 Nm/rad)"
    lines = [
        f"problem: {pf.source}",
        *(
            [f"  plant: {plant.describe()}"]
            if plant.model == "lti"
            else _wrap(f"  plant: {plant.model}: ", _items(plant))
        ),
        f"  nominal: {_values(p.nominal)}",
        f"  controller (PD): {_values(p.controller)}; bandwidth {pd_bandwidth(p):.4g} rad/s",
        f"  implementation: ts = {im.ts * 1e3:g} ms (Nyquist {im.nyquist:.1f} rad/s), method = {im.method}, "
        f"delay = {im.delay} samples,",
        f"    dob_input = {im.dob_input}, counts_per_rev = {im.counts_per_rev} (step {im.quantum * 1e3:.4g} mrad), "
        f"torque_limit = {im.torque_limit:g} Nm",
        "spec:",
        f"  minimise max |theta/tau_l| over {spec.disturbance_band[0]:g}..{spec.disturbance_band[1]:g} rad/s",
        (
            f"  subject to max {chan} <= {spec.noise_bound_db:g} dB over "
            f"{spec.noise_band[0]:g}..{spec.noise_band[1]:.1f} rad/s"
            if spec.noise_bound_db is not None
            else "  subject to (no dB noise bound)"
        ),
        f"             max |S| <= {spec.ms:g} ({spec.ms_db:.2f} dB), closed loop stable"
        + (f", gain margin >= {spec.gain_margin_db:g} dB" if spec.gain_margin_db is not None else "")
        + (f", phase margin >= {spec.phase_margin_deg:g} deg" if spec.phase_margin_deg is not None else "")
        + (f", pole radius <= {spec.pole_radius:g}" if spec.pole_radius is not None else ""),
        *_budget_lines(p, spec),
    ]
    if spec.effective_ms() < spec.ms * (1 - 1e-12):
        circle = f"|S| <= {spec.effective_ms():.4g}"
        lines.append(f"  (margin limits: the NLP through {circle}, then polished on the margins themselves)")
    families = list(families)
    if families:
        lines += _wrap("  search box: ", _box(p, spec, families))
    lines += [f"warning: {w}" for w in implausible(p, spec, load)]
    return "\n".join(lines)

