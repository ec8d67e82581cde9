"""Firmware export: the exported equations, run from the JSON alone and as C, against the simulator."""

import dataclasses
import itertools
import json
import math
import shutil
import subprocess

import numpy as np
import pytest
from numpy.testing import assert_allclose

from dobopt import Implementation, Loop, Problem
from dobopt.export import FORMAT, VERSION, export_design
from dobopt.scenarios import PositionScenario
from dobopt.simulate import simulate

SIM_RTOL = 1e-9  # exported equations vs the simulator (different realisation, same map)
C_DOUBLE_RTOL = 1e-12
C_FLOAT_RTOL = 1e-4
METRIC_RTOL = 1e-2  # peak and RMS error of the full run, once the trajectories have separated
CHATTER_RTOL = 5e-2
K_RTOL = 1e-9  # exported filters composed vs Loop's K(z)
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror")

DESIGNS = {
    "first-order": {"g_v": 767.2, "g_dis": 1034.0},
    "conventional": {"g_v": 1000.0, "g_dis": 600.0},
    "second-order": {"g_v": 500.0, "k1": 1e6, "k2": 1414.2},
    "velocity-based": {"g_v": 7854.0, "g_disv": 30.0, "d": 0.049},
}
IMPLEMENTATIONS = {
    f"{m}-d{d}-{i}": Implementation(method=m, delay=d, dob_input=i)
    for m, d, i in itertools.product(("tustin", "backward"), (0, 1), ("current", "previous"))
}
# The position scenario, shortened to 0.5 s (load pulse included): step by step the two realisations
# part by ~1e-10 of max|u| at 2500 steps and ~1e-9 at 5000 (see test_full_position_scenario).
SHORT = PositionScenario(
    load_start=0.25, load_end=0.4, error_window=(0.25, 0.5), chatter_window=(0.05, 0.25), duration=0.5
)
STEP_BY_STEP_S = 0.5  # of the full run


def _loop(family="first-order", **impl) -> Loop:
    problem = dataclasses.replace(Problem(), implementation=Implementation(**impl))
    return Loop(problem, family, DESIGNS[family])


def _json(loop: Loop) -> dict:
    return json.loads(json.dumps(export_design(loop).to_dict(), allow_nan=False))


class Controller:
    """The exported equations, from the JSON document alone (steps 1-6 of ``doc["steps"]``)."""

    def __init__(self, doc: dict):
        f = doc["filters"]
        v, q = f["velocity"], f["dob"]
        assert doc["format"] == FORMAT and doc["version"] == VERSION
        assert f["form"] == "direct form II transposed" and v["a"][0] == 1.0 and q["a"][0] == 1.0
        self.va, self.vb = v["a"], v["b"]["theta_m"]
        self.qa, self.qu, self.qt, self.qw = q["a"], q["b"]["u"], q["b"]["theta_m"], q["b"]["w_hat"]
        self.sv, self.sq = [0.0] * v["order"], [0.0] * q["order"]
        o, im = doc["outer"], doc["implementation"]
        self.jn, self.kp, self.kv = o["jn"], o["kp"], o["kv"]
        self.a0, self.den = doc["algebraic_loop"]["a0"], doc["algebraic_loop"]["denominator"]
        self.rad_per_count, self.limit = im["rad_per_count"], im["torque_limit"]

    def step(self, counts: int, pos_ref: float, vel_ref: float, acc_ref: float) -> float:
        theta_m = counts * self.rad_per_count  # 1
        w_hat = self.vb[0] * theta_m + self.sv[0]  # 2
        part = self.qt[0] * theta_m + self.qw[0] * w_hat + self.sq[0]  # 3
        u = (self.jn * (acc_ref + self.kp * (pos_ref - theta_m) + self.kv * (vel_ref - w_hat)) + part) / self.den
        if self.limit is not None:  # 5
            u = min(max(u, -self.limit), self.limit)
        tau_hat = part + self.a0 * u  # 6
        sv, sq, n, m = self.sv, self.sq, len(self.sv), len(self.sq)
        for i in range(n):
            sv[i] = (sv[i + 1] if i + 1 < n else 0.0) + self.vb[i + 1] * theta_m - self.va[i + 1] * w_hat
        for i in range(m):
            sq[i] = (
                (sq[i + 1] if i + 1 < m else 0.0)
                + self.qu[i + 1] * u
                + self.qt[i + 1] * theta_m
                + self.qw[i + 1] * w_hat
                - self.qa[i + 1] * tau_hat
            )
        return u


def run_exported(doc: dict, scenario) -> dict:
    """Close the exported controller around the simulator's plant, encoder and delay.

    The controller reads only ``doc``; the plant side (ZOH plant, floor
    quantiser, load, the d-sample delay of step 7) is ``dobopt.simulate``'s.
    Returns the recorded controller inputs and its output u.
    """
    impl = scenario.loop.problem.implementation
    plant = scenario.loop.problem.plant_state_space(True)
    ap, bp, cp = (np.asarray(x, float).tolist() for x in (plant.A, plant.B, plant.C))
    npl = len(ap)
    xp = [0.0] * npl
    xp[0] = scenario.theta0
    r0, r1, wr = scenario.reference.offset, scenario.reference.amplitude, scenario.reference.omega
    (p_amp, p_k0, p_k1), (s_amp, s_k0), (n_amp, n_w, n_ph) = (
        scenario.disturbance.pulse,
        scenario.disturbance.step,
        scenario.disturbance.sine,
    )
    d, q, ts = doc["implementation"]["delay"], impl.quantum, impl.ts
    buf = [0.0] * (d + 1)
    ctrl = Controller(doc)
    rec = {k: [] for k in ("counts", "pos_ref", "vel_ref", "acc_ref", "u", "theta")}
    for k in range(scenario.steps):
        t = k * ts
        theta = sum(cp[0][i] * xp[i] for i in range(npl))
        counts = math.floor(theta / q)  # the encoder
        cmd = r0 + r1 * math.cos(wr * t)
        vel = -r1 * wr * math.sin(wr * t)
        acc = -r1 * wr * wr * math.cos(wr * t)
        u = ctrl.step(counts, cmd, vel, acc)
        buf = [u, *buf[:-1]]
        tau = (p_amp if p_k0 <= k < p_k1 else 0.0) + (s_amp if k >= s_k0 else 0.0)
        if n_amp != 0.0:
            tau += n_amp * math.sin(n_w * t + n_ph)
        new = []
        for i in range(npl):
            acc_i = bp[i][0] * buf[d] + bp[i][1] * tau
            for j in range(npl):
                acc_i += ap[i][j] * xp[j]
            new.append(acc_i)
        xp = new
        for key, value in zip(rec, (counts, cmd, vel, acc, u, theta), strict=True):
            rec[key].append(value)
    return {k: np.array(v) for k, v in rec.items()}


def _match_simulator(loop: Loop, kind: PositionScenario) -> dict:
    (_, scenario), *_ = kind.scenarios(loop)
    run = run_exported(_json(loop), scenario)
    _, series = simulate([scenario], series=[0])
    expected = series[0].u
    assert np.all(np.isfinite(expected))
    assert_allclose(run["u"], expected, rtol=SIM_RTOL, atol=SIM_RTOL * np.max(np.abs(expected)))
    assert_allclose(run["counts"] * loop.problem.implementation.quantum, series[0].theta_m, rtol=0, atol=0)
    return run


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
@pytest.mark.parametrize("family", DESIGNS)
def test_exported_equations_match_the_simulator(family, impl):
    problem = dataclasses.replace(Problem(), implementation=IMPLEMENTATIONS[impl])
    _match_simulator(Loop(problem, family, DESIGNS[family]), SHORT)


@pytest.mark.parametrize("family", DESIGNS)
def test_full_position_scenario(family):
    """The paper's 10 s run: step by step for the first 0.5 s, then the same metrics.

    The two realisations of one K(z) round differently: the simulator's, over
    ``v_den*q_den``, puts the observer's integrator pole ~1e-15 off z = 1, the
    per-block one within 3e-17. Between encoder counts the quantised loop is
    open and that integrator accumulates the difference (1e-10 Nm, 1e-9 of
    max|u|, after ~5500 steps; the exported equations stay within 1e-13 of a
    long-double run of themselves); after 7000-17000 steps one count flips and
    the two runs separate as any two floating-point runs of a quantised loop
    do. The metrics agree.
    """
    loop = _loop(family)
    (_, scenario), *_ = PositionScenario().scenarios(loop)
    run = run_exported(_json(loop), scenario)
    (result,), series = simulate([scenario], series=[0])
    n = int(round(STEP_BY_STEP_S / loop.problem.implementation.ts))
    expected = series[0].u
    assert_allclose(run["u"][:n], expected[:n], rtol=SIM_RTOL, atol=SIM_RTOL * np.max(np.abs(expected)))
    e0, e1 = scenario.windows.error
    c0, c1 = scenario.windows.chatter
    err = np.abs(run["theta"] - series[0].theta_cmd)[e0:e1]
    chatter = np.sqrt(np.sum(np.diff(run["u"][c0:c1]) ** 2) / (c1 - c0 - 1) / 2)
    assert_allclose(err.max(), result.peak_error_rad, rtol=METRIC_RTOL)
    assert_allclose(np.sqrt(np.mean(err**2)), result.rms_error_rad, rtol=METRIC_RTOL)
    assert_allclose(chatter, result.chatter_nm, rtol=CHATTER_RTOL)


@pytest.mark.parametrize("family", ["first-order", "second-order"])
def test_saturated_run_matches_the_simulator(family):
    limit = 0.06
    loop = _loop(family, torque_limit=limit, delay=1)
    run = _match_simulator(loop, SHORT)
    assert np.max(np.abs(run["u"])) == limit  # the limit is active, so step 6 sees a clipped u


@pytest.mark.parametrize("impl", IMPLEMENTATIONS)
@pytest.mark.parametrize("family", DESIGNS)
def test_exported_filters_compose_to_k(family, impl):
    """The per-block equations, eliminated by hand, are Loop's K(z): one source of truth."""
    problem = dataclasses.replace(Problem(), implementation=IMPLEMENTATIONS[impl])
    loop = Loop(problem, family, DESIGNS[family])
    doc = _json(loop)
    omega = np.geomspace(1.0, 0.99 * problem.implementation.nyquist, 50)
    x = np.exp(-1j * omega * problem.implementation.ts)

    def pv(c):
        return np.polynomial.polynomial.polyval(x, c)

    f, o = doc["filters"], doc["outer"]
    v = pv(f["velocity"]["b"]["theta_m"]) / pv(f["velocity"]["a"])
    q = f["dob"]
    b_u, b_t, b_w = (pv(q["b"][k]) / pv(q["a"]) for k in ("u", "theta_m", "w_hat"))
    k = (o["jn"] * (o["kp"] + o["kv"] * v) - b_t - b_w * v) / (1 - b_u)
    assert_allclose(k, loop.response(omega).controller, rtol=K_RTOL)
    assert doc["algebraic_loop"]["a0"] == (0.0 if problem.implementation.dob_input == "previous" else q["b"]["u"][0])


def test_json_document():
    doc = _json(_loop())
    assert doc["version"] == VERSION and doc["units"]["u"] == "Nm" and doc["units"]["theta_m"] == "rad"
    assert doc["implementation"]["torque_limit"] is None  # no limit: null, and the JSON is strict
    assert doc["implementation"]["rad_per_count"] == 2 * math.pi / 2000
    assert doc["feedforward"]["acc_ref"] == doc["outer"]["jn"]
    assert [s.split(".")[0] for s in doc["steps"]] == [str(i) for i in range(1, 8)]
    assert doc["design"] == {
        "family": "first-order",
        "params": DESIGNS["first-order"],
        "param_units": {"g_v": "rad/s", "g_dis": "rad/s"},
        "closed_loop_stable": True,
    }
    ex = export_design(_loop("second-order", method="backward", dob_input="previous"))
    assert ex.dob.order == 2 and ex.a0 == 0.0  # the z^-1 of "previous" adds no state: trailing zeros dropped


# --- C ---------------------------------------------------------------------------------------

C_CASES = {
    "default": {},
    "limited": {"method": "backward", "delay": 2, "dob_input": "previous", "torque_limit": 0.06},
    "second-order": {"family": "second-order"},
}
# Float holds theta_m ~ 1 rad to ~6e-8 rad; replayed open loop (no position feedback to hold the observer's
# integrator), the first-order and velocity-based observers stay within 1e-4 of max|u| over SHORT.
# The second-order one's jn*s^2 path (~27 Nm/rad on the second difference of theta_m) loses ~1e-3: it is
# checked in double only.
C_RUNS = [
    ("default", "double", C_DOUBLE_RTOL),
    ("default", "float", C_FLOAT_RTOL),
    ("limited", "double", C_DOUBLE_RTOL),
    ("limited", "float", C_FLOAT_RTOL),
    ("second-order", "double", C_DOUBLE_RTOL),
]

MAIN = r"""
#include <stdio.h>
#include "ctrl.h"

int main(int argc, char **argv)
{
    FILE *f;
    long n, k, counts;
    double pos, vel, acc;
    ctrl_real u;
    ctrl_state s;
    if (argc != 2 || (f = fopen(argv[1], "r")) == NULL || fscanf(f, "%ld", &n) != 1) {
        return 2;
    }
    ctrl_init(&s);
    for (k = 0; k < n; ++k) {
        if (fscanf(f, "%ld %lf %lf %lf", &counts, &pos, &vel, &acc) != 4) {
            return 3;
        }
        u = ctrl_step(&s, ctrl_theta_from_counts(counts), (ctrl_real)pos, (ctrl_real)vel, (ctrl_real)acc);
#if CTRL_DELAY_SAMPLES > 0
        printf("%.17g %.17g\n", (double)u, (double)ctrl_delay_output(&s, u));
#else
        printf("%.17g %.17g\n", (double)u, (double)u);
#endif
    }
    fclose(f);
    return 0;
}
"""


def _compiler() -> str:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler: neither gcc nor cc is on PATH, the C header is not checked")
    return cc


def _case(name: str) -> Loop:
    c = dict(C_CASES[name])
    return _loop(c.pop("family", "first-order"), **c)


def _gcc(cc: str, *args, cwd) -> None:
    proc = subprocess.run([cc, *CFLAGS, *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("precision", ["double", "float"])
@pytest.mark.parametrize("case", C_CASES)
def test_c_header_compiles(tmp_path, case, precision):
    cc = _compiler()
    text = export_design(_case(case)).c_header(precision)
    assert f"typedef {precision} dobopt_real;" in text and "malloc" not in text
    if precision == "float":
        assert "= 1.0f;" in text or "{1.0f," in text
    (tmp_path / "dobopt.h").write_text(text)
    (tmp_path / "use.c").write_text('#include "dobopt.h"\n#include "dobopt.h"\n')  # the include guard
    _gcc(cc, "-c", "use.c", "-o", "use.o", cwd=tmp_path)


@pytest.mark.parametrize(("case", "precision", "rtol"), C_RUNS)
def test_c_step_matches_the_python_run(tmp_path, case, precision, rtol):
    cc = _compiler()
    loop = _case(case)
    (_, scenario), *_ = SHORT.scenarios(loop)
    run = run_exported(_json(loop), scenario)
    (tmp_path / "ctrl.h").write_text(export_design(loop).c_header(precision, name="ctrl"))
    (tmp_path / "main.c").write_text(MAIN)
    refs = np.column_stack([run["pos_ref"], run["vel_ref"], run["acc_ref"]]).tolist()  # floats: repr is exact
    counts = run["counts"].tolist()
    lines = [str(len(refs))] + [f"{c} {p!r} {v!r} {a!r}" for c, (p, v, a) in zip(counts, refs, strict=True)]
    (tmp_path / "inputs.txt").write_text("\n".join(lines) + "\n")
    _gcc(cc, "main.c", "-o", "ctrl", cwd=tmp_path)
    proc = subprocess.run(
        [str(tmp_path / "ctrl"), "inputs.txt"], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr
    out = np.loadtxt(proc.stdout.splitlines())
    u, applied = out[:, 0], out[:, 1]
    scale = np.max(np.abs(run["u"]))
    assert_allclose(u, run["u"], rtol=rtol, atol=rtol * scale)
    if case == "limited":
        assert np.max(np.abs(u)) == pytest.approx(0.06, rel=1e-7)  # saturation in C is exercised
    d = loop.problem.implementation.delay
    assert_allclose(applied, np.concatenate([np.zeros(d), u[: len(u) - d]]), rtol=0, atol=0)


# --- bad input -------------------------------------------------------------------------------


def test_continuous_loop_is_refused():
    loop = Loop(Problem(), "first-order", DESIGNS["first-order"], discrete=False)
    with pytest.raises(ValueError, match="loop.discrete"):
        export_design(loop)


def test_not_a_loop_is_refused():
    with pytest.raises(ValueError, match="loop must be a dobopt.Loop"):
        export_design(Problem())


def test_unknown_precision_is_refused():
    ex = export_design(_loop())
    with pytest.raises(ValueError, match="precision = 'half'"):
        ex.c_header("half")
    with pytest.raises(ValueError, match="name = '1x'"):
        ex.c_header(name="1x")
