"""Firmware export: a design's discrete filters as difference equations at Ts.

The export is read off ``Loop.blocks`` (the blocks the frequency analysis and
the simulator run), one block at a time as firmware implements it: the
velocity pseudo-derivative ``V`` and the observer's low-pass over ``q_den``
with its three inputs ``u``, ``theta_m`` and ``w_hat``. Every filter is
normalised so that its denominator's ``z^0`` coefficient is 1 and runs in
transposed direct form II. Per sample:

1. read the encoder: ``theta_m = counts*2*pi/N``;
2. ``w_hat = b_v[0]*theta_m + s_v[0]``;
3. ``tau_hat_partial = b_theta[0]*theta_m + b_w[0]*w_hat + s_q[0]``
   (the observer's output without its ``u`` feed-through ``a0 = b_u[0]``);
4. ``u = (jn*(acc_ref + kp*(pos_ref - theta_m) + kv*(vel_ref - w_hat))
   + tau_hat_partial)/(1 - a0)``: the algebraic loop solved exactly
   (``a0 = 0`` when the observer sees the previous u);
5. saturate ``u`` at the torque limit;
6. ``tau_hat = tau_hat_partial + a0*u`` and update the states with the
   saturated ``u``: ``s[i] = s[i+1] + sum_j b_j[i+1]*x_j - a[i+1]*y``;
7. output ``u``; it takes effect ``delay`` samples later (the hardware's
   computation delay, or a software buffer).

This is the order of ``dobopt.simulate``'s kernel, whose controller is the
same linear map realised over ``v_den*q_den``. ``Export.to_dict()`` is the JSON
content; ``Export.c_header()`` a C99 header (``static inline`` step, no dynamic
memory) in double or float.
"""

from __future__ import annotations

import math
import re
import textwrap
from dataclasses import dataclass

from ._verbs import callable_module
from .loop import Loop

__all__ = ["Filter", "Export", "export_design", "FORMAT", "VERSION", "PRECISIONS"]

FORMAT = "dobopt-firmware-export"
VERSION = 1
PRECISIONS = ("double", "float")

_UNITS = {
    "theta_m": "rad",
    "pos_ref": "rad",
    "vel_ref": "rad/s",
    "acc_ref": "rad/s^2",
    "w_hat": "rad/s",
    "tau_hat": "Nm",
    "u": "Nm",
    "ts": "s",
    "delay": "samples",
    "counts_per_rev": "counts/rev",
    "rad_per_count": "rad",
    "torque_limit": "Nm",
    "jn": "kg m^2",
    "kp": "1/s^2",
    "kv": "1/s",
    "feedforward.pos_ref": "Nm/rad",
    "feedforward.vel_ref": "Nm s/rad",
    "feedforward.acc_ref": "Nm s^2/rad",
    "filters": "coefficients ascending in z^-1; output units per input unit",
}

_STEPS = (
    "read the encoder: theta_m = counts * rad_per_count  (rad_per_count = 2*pi/counts_per_rev)",
    "velocity filter: w_hat = velocity.b[0]*theta_m + s_v[0]",
    "observer output without the u feed-through: "
    "tau_hat_partial = dob.b.theta_m[0]*theta_m + dob.b.w_hat[0]*w_hat + s_q[0]",
    "control law, algebraic loop solved exactly: "
    "u = (jn*(acc_ref + kp*(pos_ref - theta_m) + kv*(vel_ref - w_hat)) + tau_hat_partial) / (1 - a0)",
    "saturate: u = min(max(u, -torque_limit), torque_limit)  (skipped when torque_limit is null)",
    "update the states with the saturated u (direct form II transposed, s[n] = 0): "
    "s_v[i] = s_v[i+1] + velocity.b[i+1]*theta_m - velocity.a[i+1]*w_hat; "
    "tau_hat = tau_hat_partial + a0*u; "
    "s_q[i] = s_q[i+1] + dob.b.u[i+1]*u + dob.b.theta_m[i+1]*theta_m + dob.b.w_hat[i+1]*w_hat - dob.a[i+1]*tau_hat",
    "output u: it takes effect delay samples later (computation delay of the hardware, or a buffer)",
)


@dataclass(frozen=True)
class Filter:
    """A discrete filter ``y = sum_j b_j(z^-1)/a(z^-1) * x_j``, ``a[0] = 1``.

    Parameters
    ----------
    output : str
        Name of y.
    inputs : tuple of str
        Names of the inputs x_j.
    a : tuple of float
        Denominator, ascending in z^-1, ``a[0] = 1``.
    b : tuple of tuple of float
        One numerator per input, each as long as ``a``.
    """

    output: str
    inputs: tuple[str, ...]
    a: tuple[float, ...]
    b: tuple[tuple[float, ...], ...]

    @property
    def order(self) -> int:
        """Number of states (``len(a) - 1``)."""
        return len(self.a) - 1

    def to_dict(self) -> dict:
        return {
            "output": self.output,
            "inputs": list(self.inputs),
            "order": self.order,
            "a": list(self.a),
            "b": {name: list(c) for name, c in zip(self.inputs, self.b, strict=True)},
        }


def _filter(output: str, den, nums: dict) -> Filter:
    """Normalise ``den[0]`` to 1, pad to one length, drop trailing all-zero terms."""
    d0 = float(den[0])
    n = max(len(den), *(len(p) for p in nums.values()))
    rows = [list(den), *nums.values()]
    rows = [[float(c) / d0 for c in r] + [0.0] * (n - len(r)) for r in rows]
    while n > 1 and all(r[n - 1] == 0.0 for r in rows):
        n -= 1
    rows = [tuple(r[:n]) for r in rows]
    for r in rows:
        if not all(math.isfinite(c) for c in r):
            raise ValueError(f"filter {output}: coefficients must be finite")
    return Filter(output, tuple(nums), rows[0], tuple(rows[1:]))


@dataclass(frozen=True)
class Export:
    """A design's controller as difference equations at ``ts``.

    Parameters
    ----------
    family : str
        Observer family.
    params : dict
        The family's parameters [rad/s, rad^2/s^2, Nm s/rad].
    param_units : dict
        Unit of each parameter.
    ts : float
        Sampling period [s].
    method : str
        Discretisation the coefficients come from (``tustin``, ``backward``).
    delay : int
        Samples between computing u and its taking effect.
    counts_per_rev : int
        Encoder resolution [counts/rev].
    torque_limit : float
        Saturation of u [Nm] (``inf``: none).
    dob_input : str
        ``current`` or ``previous``: which u the observer sees.
    jn, kp, kv : float
        Nominal inertia [kg m^2] and PD gains [1/s^2, 1/s].
    velocity : Filter
        ``w_hat = V*theta_m``.
    dob : Filter
        ``tau_hat`` from ``u``, ``theta_m``, ``w_hat``.
    closed_loop_stable : bool
        The design's discrete closed loop with the problem's plant is stable.
    """

    family: str
    params: dict
    param_units: dict
    ts: float
    method: str
    delay: int
    counts_per_rev: int
    torque_limit: float
    dob_input: str
    jn: float
    kp: float
    kv: float
    velocity: Filter
    dob: Filter
    closed_loop_stable: bool

    @property
    def rad_per_count(self) -> float:
        """Encoder step 2*pi/counts_per_rev [rad] (the simulator's quantum)."""
        return 2 * math.pi / self.counts_per_rev

    @property
    def a0(self) -> float:
        """Direct feed-through of the observer's u path (0 if it sees the previous u)."""
        return self.dob.b[self.dob.inputs.index("u")][0]

    @property
    def loop_denominator(self) -> float:
        """``1 - a0``: the algebraic loop's exact solution divides by it."""
        return 1.0 - self.a0

    def to_dict(self) -> dict:
        """The JSON content (``torque_limit`` null when there is none)."""
        return {
            "format": FORMAT,
            "version": VERSION,
            "generator": f"dobopt {_version()}",
            "units": dict(_UNITS),
            "design": {
                "family": self.family,
                "params": dict(self.params),
                "param_units": dict(self.param_units),
                "closed_loop_stable": self.closed_loop_stable,
            },
            "implementation": {
                "ts": self.ts,
                "method": self.method,
                "delay": self.delay,
                "counts_per_rev": self.counts_per_rev,
                "rad_per_count": self.rad_per_count,
                "torque_limit": self.torque_limit if math.isfinite(self.torque_limit) else None,
                "dob_input": self.dob_input,
            },
            "outer": {"jn": self.jn, "kp": self.kp, "kv": self.kv},
            "feedforward": {
                "equation": "u_ff = jn*acc_ref + jn*kp*pos_ref + jn*kv*vel_ref (inside step 4)",
                "pos_ref": self.jn * self.kp,
                "vel_ref": self.jn * self.kv,
                "acc_ref": self.jn,
            },
            "filters": {
                "form": "direct form II transposed",
                "variable": "z^-1",
                "velocity": self.velocity.to_dict(),
                "dob": self.dob.to_dict(),
            },
            "algebraic_loop": {
                "a0": self.a0,
                "denominator": self.loop_denominator,
                "solution": "u = (u_pd + tau_hat_partial) / denominator,  denominator = 1 - a0",
            },
            "steps": [f"{i}. {s}" for i, s in enumerate(_STEPS, start=1)],
        }

    def c_header(self, precision: str = "double", name: str = "dobopt") -> str:
        """The controller as a C99 header.

        Parameters
        ----------
        precision : str
            ``"double"`` or ``"float"``: the type of every number.
        name : str
            Prefix of every identifier (``NAME_step``, ``NAME_state``, ...);
            a C identifier.

        Returns
        -------
        str
            Header text: ``static const`` coefficient arrays, a state struct,
            ``static inline`` ``NAME_init`` and ``NAME_step``; no dynamic
            memory.

        Notes
        -----
        ``float`` holds theta_m ~ 1 rad to ~6e-8 rad. That suits the
        first-order and velocity-based observers (within ~1e-4 of max|u| of
        double over a 10 s open-loop replay), but the second-order one's
        ``jn*s^2`` path amplifies it ~30 Nm/rad into an integrator (~1e-3 of
        max|u|): use double there.
        """
        if precision not in PRECISIONS:
            raise ValueError(f"precision = {precision!r} is not allowed: one of {', '.join(PRECISIONS)}")
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name):
            raise ValueError(f"name = {name!r} must be a C identifier (a letter, then letters, digits, _)")
        return _CHeader(self, precision, name).text()


def _version() -> str:
    from . import __version__

    return __version__


class _CHeader:
    """Text of the C header of one export."""

    def __init__(self, ex: Export, precision: str, name: str):
        self.ex, self.p, self.m, self.ctype = ex, name, name.upper(), precision
        self.suffix = "f" if precision == "float" else ""

    def lit(self, x: float) -> str:
        return repr(float(x)) + self.suffix

    def array(self, ident: str, values, comment: str) -> str:
        body = ", ".join(self.lit(v) for v in values)
        return f"/* {comment} */\nstatic const {self.p}_real {self.p}_{ident}[{len(values)}] = {{{body}}};"

    def scalar(self, ident: str, value: float, comment: str) -> str:
        return f"static const {self.p}_real {self.p}_{ident} = {self.lit(value)}; /* {comment} */"

    def updates(self, state: str, flt: Filter, arrays: dict, output: str) -> list[str]:
        """Transposed direct form II state update, unrolled."""
        lines = []
        for i in range(flt.order):
            terms = [f"s->{state}[{i + 1}]"] if i + 1 < flt.order else []
            terms += [f"{self.p}_{arrays[x]}[{i + 1}] * {x}" for x in flt.inputs]
            expr = " + ".join(terms) + f" - {self.p}_{arrays['a']}[{i + 1}] * {output}"
            lines.append(f"    s->{state}[{i}] = {expr};")
        return lines

    def text(self) -> str:
        ex, p, m = self.ex, self.p, self.m
        v, q = ex.velocity, ex.dob
        limited = math.isfinite(ex.torque_limit)
        params = ", ".join(f"{k}={val:.10g} {ex.param_units[k]}" for k, val in ex.params.items())
        vb, qb = dict(zip(v.inputs, v.b, strict=True)), dict(zip(q.inputs, q.b, strict=True))
        v_arrays = {"theta_m": "v_b", "a": "v_a"}
        q_arrays = {"u": "dob_b_u", "theta_m": "dob_b_theta", "w_hat": "dob_b_w", "a": "dob_a"}
        step_doc = "\n".join(
            textwrap.fill(f"{i}. {s}", 100, initial_indent=" *   ", subsequent_indent=" *        ")
            for i, s in enumerate(_STEPS, start=1)
        )
        out = [
            f"/* {p}.h: disturbance-observer controller exported by dobopt {_version()}",
            f" * ({FORMAT} version {VERSION}); generated, do not edit.",
            " *",
            f" * Design: {ex.family} DOB, {params}.",
            f" * Ts = {ex.ts:g} s ({ex.method}), computation delay {ex.delay} samples, encoder"
            f" {ex.counts_per_rev} counts/rev,",
            f" * DOB sees the {ex.dob_input} u, torque limit " + (f"{ex.torque_limit:g} Nm." if limited else "none."),
            f" * Closed loop with the problem's plant stable: {'yes' if ex.closed_loop_stable else 'NO'}.",
            " *",
            " * Units: theta_m, pos_ref [rad]; vel_ref [rad/s]; acc_ref [rad/s^2]; u [Nm].",
            " * Filters: coefficients ascending in z^-1, a[0] = 1, direct form II transposed.",
            f" * Call {p}_step once per sample, after reading the encoder:",
            step_doc,
            " * C99, no dynamic memory; every number is of type " + f"{p}_real ({self.ctype}).",
            " */",
            f"#ifndef {m}_H",
            f"#define {m}_H",
            "",
            f"typedef {self.ctype} {p}_real;",
            "",
            f"#define {m}_COUNTS_PER_REV {ex.counts_per_rev}L",
            f"#define {m}_DELAY_SAMPLES {ex.delay}",
            f"#define {m}_V_ORDER {v.order}",
            f"#define {m}_DOB_ORDER {q.order}",
            "",
            self.scalar("ts", ex.ts, "sampling period [s]"),
            self.scalar("rad_per_count", ex.rad_per_count, "2*pi/counts_per_rev [rad]"),
            self.scalar("jn", ex.jn, "nominal inertia [kg m^2]"),
            self.scalar("kp", ex.kp, "position gain [1/s^2]"),
            self.scalar("kv", ex.kv, "velocity gain [1/s]"),
            self.scalar("a0", ex.a0, "direct feed-through of u in the DOB"),
            self.scalar("loop_den", ex.loop_denominator, "1 - a0: exact algebraic-loop solution"),
        ]
        if limited:
            out.append(self.scalar("torque_limit", ex.torque_limit, "saturation of u [Nm]"))
        out += [
            "",
            self.array("v_a", v.a, "velocity filter w_hat = V*theta_m: denominator"),
            self.array("v_b", vb["theta_m"], "velocity filter: numerator [1/s]"),
            self.array("dob_a", q.a, "DOB low-pass: denominator"),
            self.array("dob_b_u", qb["u"], "DOB: numerator of u [Nm/Nm]"),
            self.array("dob_b_theta", qb["theta_m"], "DOB: numerator of theta_m [Nm/rad]"),
            self.array("dob_b_w", qb["w_hat"], "DOB: numerator of w_hat [Nm s/rad]"),
            "",
            "/* Controller state: filter states, and the last w_hat and tau_hat (for logging). */",
            "typedef struct {",
            f"    {p}_real v[{m}_V_ORDER];",
            f"    {p}_real dob[{m}_DOB_ORDER];",
        ]
        if ex.delay:
            out.append(f"    {p}_real delay_line[{m}_DELAY_SAMPLES];")
        out += [
            f"    {p}_real w_hat;",
            f"    {p}_real tau_hat;",
            f"}} {p}_state;",
            "",
            "/* Zero every state (the plant at rest, as in dobopt's simulator). */",
            f"static inline void {p}_init({p}_state *s)",
            "{",
            "    int i;",
            f"    for (i = 0; i < {m}_V_ORDER; ++i) {{",
            "        s->v[i] = 0;",
            "    }",
            f"    for (i = 0; i < {m}_DOB_ORDER; ++i) {{",
            "        s->dob[i] = 0;",
            "    }",
        ]
        if ex.delay:
            out += [
                f"    for (i = 0; i < {m}_DELAY_SAMPLES; ++i) {{",
                "        s->delay_line[i] = 0;",
                "    }",
            ]
        out += [
            "    s->w_hat = 0;",
            "    s->tau_hat = 0;",
            "}",
            "",
            "/* 1. Encoder counts to angle [rad]. */",
            f"static inline {p}_real {p}_theta_from_counts(long counts)",
            "{",
            f"    return ({p}_real)counts * {p}_rad_per_count;",
            "}",
            "",
            "/* One sample: steps 2-6; returns the torque reference u [Nm] (step 7). */",
            f"static inline {p}_real {p}_step({p}_state *s, {p}_real theta_m, {p}_real pos_ref,",
            " " * len(f"static inline {p}_real {p}_step(") + f"{p}_real vel_ref, {p}_real acc_ref)",
            "{",
            f"    {p}_real w_hat, tau_hat_partial, tau_hat, u;",
            "    /* 2. velocity pseudo-derivative */",
            f"    w_hat = {p}_v_b[0] * theta_m + s->v[0];",
            "    /* 3. observer output without the u feed-through */",
            f"    tau_hat_partial = {p}_dob_b_theta[0] * theta_m + {p}_dob_b_w[0] * w_hat + s->dob[0];",
            "    /* 4. PD in acceleration units plus the observer; the algebraic loop solved exactly */",
            f"    u = ({p}_jn * (acc_ref + {p}_kp * (pos_ref - theta_m) + {p}_kv * (vel_ref - w_hat))",
            f"         + tau_hat_partial) / {p}_loop_den;",
        ]
        if limited:
            out += [
                "    /* 5. saturation */",
                f"    if (u > {p}_torque_limit) {{",
                f"        u = {p}_torque_limit;",
                f"    }} else if (u < -{p}_torque_limit) {{",
                f"        u = -{p}_torque_limit;",
                "    }",
            ]
        else:
            out.append("    /* 5. saturation: the problem has no torque limit */")
        out += [
            "    /* 6. state update with the saturated u (direct form II transposed) */",
            f"    tau_hat = tau_hat_partial + {p}_a0 * u;",
            *self.updates("v", v, v_arrays, "w_hat"),
            *self.updates("dob", q, q_arrays, "tau_hat"),
            "    s->w_hat = w_hat;",
            "    s->tau_hat = tau_hat;",
            "    /* 7. output u: "
            + (f"it must take effect {ex.delay} samples later */" if ex.delay else "apply it now */"),
            "    return u;",
            "}",
        ]
        if ex.delay:
            shifts = [f"    s->delay_line[{i}] = s->delay_line[{i - 1}];" for i in range(ex.delay - 1, 0, -1)]
            out += [
                "",
                f"/* 7. Software delay line, if the hardware does not delay u by {m}_DELAY_SAMPLES itself:",
                " * push this sample's u, return the u to apply now (the one computed DELAY samples ago). */",
                f"static inline {p}_real {p}_delay_output({p}_state *s, {p}_real u)",
                "{",
                f"    {p}_real applied = s->delay_line[{ex.delay - 1}];",
                *shifts,
                "    s->delay_line[0] = u;",
                "    return applied;",
                "}",
            ]
        out += ["", f"#endif /* {m}_H */", ""]
        return "\n".join(out)


def export_design(loop: Loop) -> Export:
    """Difference equations of a discrete design, from ``loop.blocks``.

    Parameters
    ----------
    loop : Loop or Design
        A discrete design (``Loop(problem, family, params)``, or a
        ``dobopt.Design``); its problem's implementation gives Ts, method,
        delay, encoder, torque limit and the observer's u input.

    Returns
    -------
    Export

    Examples
    --------
    >>> import dobopt
    >>> ex = dobopt.export(dobopt.Loop(dobopt.Problem(), "first-order", {"g_v": 767.2, "g_dis": 1034.0}))
    >>> ex.velocity.inputs, ex.dob.inputs, ex.dob.order
    (('theta_m',), ('u', 'theta_m', 'w_hat'), 1)
    >>> "dobopt_step" in ex.c_header("float")
    True
    """
    if not isinstance(loop, Loop) and hasattr(loop, "loop"):  # a Design (a Bound's loop is refused below)
        loop = loop.loop()
    if not isinstance(loop, Loop):
        raise ValueError(f"loop must be a dobopt.Loop (an observer design), not {type(loop).__name__}")
    if not loop.discrete:
        raise ValueError("loop.discrete = False: export needs the discrete loop (Loop(..., discrete=True))")
    b = loop.blocks
    prob = loop.problem
    impl = prob.implementation
    velocity = _filter("w_hat", b.v_den, {"theta_m": b.v_num})
    neg = [[0.0 - c for c in p] for p in (b.bt_num, b.bw_num)]  # 0.0 - 0.0 is +0.0
    dob = _filter("tau_hat", b.q_den, {"u": b.a_num, "theta_m": neg[0], "w_hat": neg[1]})
    return Export(
        family=loop.family.name,
        params={k: float(v) for k, v in loop.params.items()},
        param_units={k: loop.family.units(k) for k in loop.params},
        ts=impl.ts,
        method=impl.method,
        delay=impl.delay,
        counts_per_rev=impl.counts_per_rev,
        torque_limit=impl.torque_limit,
        dob_input=impl.dob_input,
        jn=prob.nominal.jn,
        kp=prob.controller.kp,
        kv=prob.controller.kv,
        velocity=velocity,
        dob=dob,
        closed_loop_stable=loop.is_stable(),
    )


callable_module(__name__, export_design)  # dobopt.export(...) is export_design(...)
