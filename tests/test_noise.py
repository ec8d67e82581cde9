"""Encoder noise in physical units: exact H2, the model against the simulator, budgets in the search."""

from __future__ import annotations

import dataclasses
import json
import math

import control
import numpy as np
import pytest
from numpy.testing import assert_allclose

from dobopt.certify import evaluate
from dobopt.cli import main
from dobopt.corpus import random_problems
from dobopt.loop import Loop
from dobopt.model import Implementation, Problem
from dobopt.noise import h2_squared, map_h2, predict
from dobopt.observers import get_family
from dobopt.problems import parse_problem
from dobopt.scan import scan_box
from dobopt.scenarios import PositionScenario
from dobopt.simulate import simulate
from dobopt.solve import Search, search_box
from dobopt.spec import Spec, spec_from_settings
from dobopt.tradeoff import tradeoff

H2_RTOL = 1e-6  # exact H2 against independent computations
PAPER_RTOL = 0.10  # chatter prediction against the simulator, the paper's problem
CORPUS_RTOL = 0.15  # ... on random axes
OFFSET_RTOL = 0.10  # the mean angle offset q/2*T(1)
# predicted/simulated jitter fluctuation, as measured (benchmarks/noise_model.py): the loop's own jitter shifts the
# sawtooth's phase, which no open-loop model of the error sees (dobopt.noise docstring)
JITTER_RANGE_PAPER = (0.9, 1.3)  # measured 0.975-1.19 at 2000 counts/rev, 0.92-1.25 up to 2^17
JITTER_RANGE = (0.8, 1.45)  # random axes: measured 0.82-1.41
SCAN_RTOL = 1e-5  # the closed form loses digits as poles approach z = 1: 1.9e-6 at |z| = 0.99975 (Lyapunov exact)

# The paper's designs: the first-order optimum at -20 dB and the fixed baselines.
PAPER_DESIGNS = [
    ("first-order", {"g_v": 767.2, "g_dis": 1034.0}),
    ("conventional", {"g_v": 1000.0, "g_dis": 600.0}),
    ("first-order", {"g_v": 500.0, "g_dis": 1200.0}),
    ("second-order", {"g_v": 500.0, "k1": 1e6, "k2": 1414.0}),
]


def _brute_h2(loop: Loop, name: str, points: int = 2**18) -> float:
    """sqrt((1/pi) * integral_0^pi |G(e^jw)|^2 dw) by the trapezoid rule (spectrally accurate: periodic, smooth)."""
    ts = loop.problem.implementation.ts
    w = np.linspace(0.0, math.pi / ts, points + 1)
    g2 = np.abs(getattr(loop.response(w[1:]), name)) ** 2
    g2 = np.concatenate([g2[:1], g2])  # at z = 1 the plant's polynomials are 0/0; the maps are continuous there
    return math.sqrt(np.trapezoid(g2, w) / (math.pi / ts))


def _loops():
    corpus = [c.problem for c in random_problems(8, seed=0) if "two-inertia" in c.label][:1]
    out = [Loop(Problem(), f, p) for f, p in PAPER_DESIGNS[:2]]
    for prob in corpus:
        wc = math.sqrt(prob.controller.kp)
        out.append(Loop(prob, "first-order", {"g_v": 8 * wc, "g_dis": 12 * wc}))
    return out


@pytest.mark.parametrize("loop", _loops(), ids=lambda lp: f"{lp.family.name}-{lp.problem.plant.describe()[:12]}")
def test_h2_exact_against_frequency_integral_and_python_control(loop):
    assert loop.is_stable()
    cl = loop.closed_loop()  # python-control's interconnection: inputs [tau_l, eps], outputs [theta, u]
    for name, row in (("torque_noise", 1), ("noise", 0)):
        num, den = loop.map_polys(name)
        closed_form = math.sqrt(h2_squared(list(num), list(den)))
        assert_allclose(closed_form, _brute_h2(loop, name), rtol=H2_RTOL)
        sub = control.ss(cl.A, cl.B[:, 1:2], cl.C[row : row + 1], cl.D[row : row + 1, 1:2], cl.dt)
        assert_allclose(closed_form, control.norm(sub, 2, method="scipy"), rtol=H2_RTOL)
        assert_allclose(closed_form, map_h2(loop, name), rtol=H2_RTOL)


def test_h2_closed_form_small_cases_and_vectorised():
    # (b0 + b1 x)/(a0 + a1 x): sum of the squared impulse response, by hand
    a0, a1, b0, b1 = 1.0, -0.6, 2.0, 0.5
    h = [b0 / a0] + [(b1 - b0 * a1 / a0) / a0 * (-a1 / a0) ** (k - 1) for k in range(1, 400)]
    assert_allclose(h2_squared([b0, b1], [a0, a1]), np.sum(np.square(h)), rtol=1e-12)
    # arrays of coefficients give the same as one call per point
    a1s = np.array([-0.9, -0.3, 0.5])
    assert_allclose(h2_squared([b0, b1], [a0, a1s]), [h2_squared([b0, b1], [a0, v]) for v in a1s], rtol=1e-14)


def test_scan_figures_match_the_certified_ones():
    problem = Problem()
    family = get_family("first-order")
    spec = Spec(chatter_bound="20mNm").resolve(problem.implementation)
    scan = scan_box(problem, family, spec, search_box(family, problem, spec), 5)
    stable = np.flatnonzero(scan.pole_radius < 1)
    assert stable.size >= 5 and np.all(np.isinf(scan.chatter_nm[scan.pole_radius > 1]))
    for i in stable:
        ev = evaluate(Loop(problem, family, scan.params(i)), spec)
        assert_allclose([scan.chatter_nm[i], scan.jitter_rad[i]], [ev.chatter_nm, ev.jitter_rad], rtol=SCAN_RTOL)
        assert (ev.chatter_nm > spec.chatter_bound) == any(kind == "chatter" for kind, _ in ev.violated)


def _run(loop, kind=None):
    sc = (kind or PositionScenario()).scenarios(loop)[0][1]
    result, _ = simulate([sc], twins=True)
    return predict(sc), result[0]


def test_prediction_against_the_simulator_paper_problem():
    for family, params in PAPER_DESIGNS:
        pred, sim = _run(Loop(Problem(), family, params))
        assert pred.validity in ("white", "count-rate"), pred.note
        assert_allclose(pred.chatter_nm, sim.encoder_chatter_nm, rtol=PAPER_RTOL)
        assert_allclose(pred.jitter_offset_rad, sim.encoder_offset_rad, rtol=OFFSET_RTOL)
        # the jitter fluctuation is coarser (the loop's feedback of T*eps into the quantiser is not modelled)
        assert JITTER_RANGE_PAPER[0] <= pred.jitter_rad / sim.encoder_jitter_rad <= JITTER_RANGE_PAPER[1]
        # the old estimate (sample-to-sample change) is not the RMS the spec bounds
        assert sim.chatter_nm < 0.8 * sim.encoder_chatter_nm


def _random_cases(count: int = 40, seed: int = 3):
    """Random axes (the corpus) with encoders of 2000 to 2^20 counts and stable first-order designs, moving."""
    rng = np.random.default_rng(seed)
    kind = PositionScenario(
        load=0.0, load_start=0.0, load_end=0.0, error_window=(0.5, 2.0), chatter_window=(0.5, 2.0), duration=2.0
    )
    for cp in random_problems(count, seed=seed):
        counts = int(round(math.exp(rng.uniform(math.log(2000), math.log(2**20)))))
        impl = dataclasses.replace(cp.problem.implementation, counts_per_rev=counts)
        problem = dataclasses.replace(cp.problem, implementation=impl)
        wc = math.sqrt(problem.controller.kp)
        for _ in range(20):
            g_v, g_dis = (wc * math.exp(rng.uniform(math.log(3), math.log(30))) for _ in range(2))
            loop = Loop(problem, "first-order", {"g_v": g_v, "g_dis": g_dis})
            w = np.geomspace(1.0, impl.nyquist, 2000)
            if loop.is_stable() and np.max(np.abs(loop.response(w).sensitivity)) <= 3.0:
                yield cp.label, loop, kind
                break


def test_prediction_against_the_simulator_random_axes():
    predicted, refused, jitter = 0, [], []
    for label, loop, kind in _random_cases():
        pred, sim = _run(loop, kind)
        if pred.chatter_nm is None:
            refused.append((label, pred.validity))
            continue
        predicted += 1
        assert_allclose(pred.chatter_nm, sim.encoder_chatter_nm, rtol=CORPUS_RTOL, err_msg=label)
        assert_allclose(pred.jitter_offset_rad, sim.encoder_offset_rad, rtol=OFFSET_RTOL, err_msg=label)
        jitter.append(pred.jitter_rad / sim.encoder_jitter_rad)
    assert predicted >= 20, refused
    assert all(v == "hunting" for _, v in refused), refused
    assert JITTER_RANGE[0] <= min(jitter) and max(jitter) <= JITTER_RANGE[1], jitter


def test_cases_where_the_model_does_not_hold_are_detected():
    loop = Loop(Problem(), *PAPER_DESIGNS[0])
    pred, sim = _run(loop, PositionScenario(amplitude=0.0))
    assert pred.validity == "standstill" and pred.chatter_nm is None and sim.encoder_chatter_nm > 0
    assert pred.jitter_offset_rad is None  # nor the offset: at standstill the error is not its mean -q/2
    pred, _ = _run(loop, PositionScenario(omega=0.05))  # 9 counts in 6 s
    assert pred.validity == "too few counts" and pred.chatter_nm is None
    coarse = Loop(Problem(implementation=Implementation(counts_per_rev=500)), *PAPER_DESIGNS[0])
    pred, sim = _run(coarse)
    assert pred.validity == "hunting" and pred.chatter_nm is None
    # refused for a reason: the count-rate model misses the hunting loop by far
    assert pred.count_rate_chatter_nm < 0.7 * sim.encoder_chatter_nm


def _solve(counts: int, chatter: str):
    problem = Problem(implementation=Implementation(counts_per_rev=counts))
    return Search(problem, "first-order", Spec(noise_bound_db=None, chatter_bound=chatter)).solve(), problem


def test_budgets_change_the_design_monotone():
    coarse, problem = _solve(2**14, "1mNm")
    fine, _ = _solve(2**20, "1mNm")
    looser, _ = _solve(2**14, "2mNm")
    for sol, bound in ((coarse, 1e-3), (fine, 1e-3), (looser, 2e-3)):
        assert sol.status == "optimal", sol.message
        assert sol.evaluation.chatter_nm <= bound * (1 + 1e-9)
    assert coarse.evaluation.chatter_nm >= 0.99e-3  # the budget is active: it is what shapes the design
    assert abs(math.log(fine.params["g_v"] / coarse.params["g_v"])) > 0.5  # a different optimum
    assert fine.evaluation.disturbance_db <= coarse.evaluation.disturbance_db
    assert looser.evaluation.disturbance_db <= coarse.evaluation.disturbance_db
    # what the budget bounds is what the simulator measures
    pred, sim = _run(Loop(problem, "first-order", coarse.params))
    assert_allclose(sim.encoder_chatter_nm, 1e-3, rtol=PAPER_RTOL)


def test_jitter_budget_is_active_and_met():
    problem = Problem()
    spec = spec_from_settings({"noise_bound": "none", "jitter_bound": "0.08count"}, problem)
    sol = Search(problem, "first-order", spec).solve()
    assert sol.status == "optimal", sol.message
    assert 0.99 * spec.jitter_bound <= sol.evaluation.jitter_rad <= spec.jitter_bound * (1 + 1e-9)


def test_chatter_sweep():
    t = tradeoff(Problem(), Spec(noise_bound_db=None), families=["first-order"], chatter_bounds="2mNm:8mNm:2")
    curve = t.curve("first-order")
    assert_allclose(curve.bounds_db, [2e-3, 8e-3])
    assert all(s in ("optimal", "feasible") for s in curve.status)
    assert curve.disturbance_db[1] < curve.disturbance_db[0]
    d = t.to_dict(timing=False)
    assert d["chatter_bounds_nm"] == [2e-3, 8e-3] and d["families"]["first-order"]["chatter_bounds_nm"]


def test_spec_takes_strings_and_physical_units():
    assert Spec(noise_bound_db="-20dB") == Spec(noise_bound_db=-20.0)
    assert Spec(ms="6dB").ms == pytest.approx(10 ** (6 / 20))
    s = Spec(chatter_bound="5mNm", jitter_bound="20urad", disturbance_band="1rad/s:100rad/s")
    assert (s.chatter_bound, s.jitter_bound, s.disturbance_band) == (pytest.approx(5e-3), pytest.approx(2e-5), (1, 100))
    table = {"chatter_bound": "0.2A", "jitter_bound": "0.5count"}
    pf = parse_problem({"nominal": {"ktn": 0.5}, "implementation": {"counts_per_rev": 4096}, "spec": table})
    s = pf.spec()
    assert s.chatter_bound == pytest.approx(0.1) and s.jitter_bound == pytest.approx(math.pi / 4096)
    assert pf.spec(chatter_bound="3mNm").chatter_bound == pytest.approx(3e-3)  # the command line overrides
    assert Spec(noise_bound_db=None).noise_bound_db is None
    for bad in ("-5mNm", "5 mNm", "5mN", "0", "0mNm", "0.2A"):  # amperes need a problem's Ktn
        with pytest.raises(ValueError, match="chatter_bound"):
            Spec(chatter_bound=bad)


@pytest.mark.parametrize(
    "option, value",
    [("--chatter-bound", v) for v in ("-5mNm", "5 mNm", "5mN", "0")] + [("--jitter-bound", "0.5cnt")],
)
def test_bad_budget_is_a_one_line_error(option, value, capsys):
    assert main(["design", option, value, "--family", "first-order", "--no-simulation"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option.strip("-").replace("-", "_") in err[0], err


def test_simulate_prints_the_encoder_figures_beside_the_prediction(capsys):
    family, params = PAPER_DESIGNS[1]
    design = f"{family}:" + ",".join(f"{k}={v:g}" for k, v in params.items())
    assert main(["simulate", "--design", design, "-q"]) == 0
    out = capsys.readouterr().out
    pred, sim = _run(Loop(Problem(), family, params))  # the twin runs' difference and the model, from the library
    row = next(line for line in out.splitlines() if line.startswith(design) and line.rstrip().endswith(pred.validity))
    cells = row.split()
    expected = [1e3 * sim.encoder_chatter_nm, 1e3 * pred.chatter_nm, 1e6 * sim.encoder_jitter_rad]
    assert_allclose([float(c) for c in (cells[1], cells[2], cells[4])], expected, rtol=1e-3)
    assert "ideal sensing" in out


@pytest.mark.filterwarnings("ignore::scipy.linalg.LinAlgWarning")  # python-control's Lyapunov solve of an order-9 loop
def test_bound_with_a_jitter_budget_and_no_db_bound():
    from dobopt.bound import bound

    problem = Problem()
    spec = spec_from_settings({"noise_bound": "none", "jitter_bound": "0.1count"}, problem)
    b = bound(problem, spec, n=4, nominal=Loop(problem, *PAPER_DESIGNS[1]))  # the paper's conventional setting
    assert b.status == "optimal" and b.meets_spec, b.message
    cl = b.closed_loop()  # python-control's interconnection: inputs [tau_l, eps], outputs [theta, u]
    theta_eps = control.ss(cl.A, cl.B[:, 1:2], cl.C[0:1], cl.D[0:1, 1:2], cl.dt)
    jitter = problem.implementation.quantum / math.sqrt(12) * control.norm(theta_eps, 2, method="scipy")
    assert jitter <= spec.jitter_bound * (1 + 1e-6)
    assert jitter >= 0.99 * spec.jitter_bound  # the budget is what limits the bound


def test_bound_command_with_a_chatter_budget_alone(capsys):
    assert main(["bound", "--noise-bound", "none", "--chatter-bound", "20mNm", "--n", "4", "-q"]) == 0
    out = capsys.readouterr().out
    row = next(line.split() for line in out.splitlines() if line.startswith("4 "))
    assert row[1] == "optimal" and float(row[6]) == pytest.approx(20.0, abs=0.01)  # the chatter column: at the budget


def test_design_prints_what_the_db_bound_means_in_mnm_and_counts(capsys):
    args = ["design", "--noise-bound", "-20dB", "--family", "first-order", "--no-simulation", "--no-baselines", "-q"]
    assert main(args) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "at the noise bound -20 dB causes chatter" in x)
    import re

    found = re.search(r"chatter (\S+) mNm RMS and jitter (\S+) urad = (\S+) counts", line)
    chatter, jitter, counts = (float(v) for v in found.groups())
    sol = Search(Problem(), "first-order", Spec(noise_bound_db=-20.0)).solve()
    cl = Loop(Problem(), "first-order", sol.params).closed_loop()  # inputs [tau_l, eps], outputs [theta, u]
    sigma = Problem().implementation.quantum / math.sqrt(12)
    for value, row, scale in ((chatter, 1, 1e3), (jitter, 0, 1e6)):
        sub = control.ss(cl.A, cl.B[:, 1:2], cl.C[row : row + 1], cl.D[row : row + 1, 1:2], cl.dt)
        assert_allclose(value, scale * sigma * control.norm(sub, 2, method="scipy"), rtol=1e-3)
    assert_allclose(counts, jitter * 1e-6 / Problem().implementation.quantum, rtol=1e-2)


def test_report_with_a_chatter_budget_and_no_db_bound():
    from dobopt.report import build_report, render_markdown

    spec = Spec(noise_bound_db=None, chatter_bound="20mNm")
    data = build_report(None, spec, bounds_db="-20dB", families=["conventional"], include_baselines=False)
    (conv,) = [d for d in data.designs.designs if d.name == "conventional"]
    assert conv.meets_spec
    cl = conv.loop().closed_loop()  # python-control: inputs [tau_l, eps], outputs [theta, u]
    torque = control.ss(cl.A, cl.B[:, 1:2], cl.C[1:2], cl.D[1:2, 1:2], cl.dt)
    chatter = Problem().implementation.quantum / math.sqrt(12) * control.norm(torque, 2, method="scipy")
    assert 0.999 * 20e-3 <= chatter <= 20e-3 * (1 + 1e-9)  # within the budget, and the budget is what limits it
    md = render_markdown(data)
    assert "| noise bound | none (encoder budgets only) |" in md and "black: the noise bound" not in md


def test_an_unreachable_budget_says_what_is_reachable():
    """A chatter budget no design meets: the message names the least chatter the scan's designs reach under
    the other limits, certified, and that figure (1 % over) is a budget the search then meets."""
    import re

    problem = Problem()
    low = Search(problem, "first-order", Spec(noise_bound_db=None, chatter_bound="5uNm")).solve()
    assert low.status == "infeasible" and "even without the noise bound" not in low.message
    reached = float(re.search(r"reachable .*: chatter ([0-9.e+-]+) mNm RMS", low.message).group(1)) * 1e-3
    assert reached > 5e-6
    met = Search(problem, "first-order", Spec(noise_bound_db=None, chatter_bound=1.01 * reached)).solve()
    assert met.status in ("optimal", "feasible") and met.evaluation.chatter_nm <= 1.01 * reached


def test_design_says_where_the_validation_run_exceeds_a_budget_and_where_an_optimum_is_the_box(tmp_path, capsys):
    """A jitter budget bounds the white model; on the paper's slow motion the loop hunts and the simulated jitter is
    2.6x it: the design says so, with the measured ratio. An optimum on the search box's edge is said too."""
    path = tmp_path / "d.json"
    argv = ["design", "--noise-bound", "none", "--family", "first-order", "--no-baselines", "--json", str(path)]
    assert main([*argv, "--jitter-bound", "0.08count"]) == 0
    out = capsys.readouterr().out
    (d,) = [x for x in json.loads(path.read_text())["designs"] if x["name"] == "first-order"]
    budget = 0.08 * Problem().implementation.quantum
    assert d["jitter_rad"] <= budget * (1 + 1e-9) < d["jitter_sim_rad"]  # certified, yet exceeded in simulation
    (line,) = [x for x in out.splitlines() if x.startswith("first-order: the validation run measures jitter")]
    assert f"{d['jitter_sim_rad'] / budget:.2f}x the budget {1e6 * budget:.4g} urad" in line
    box = search_box(get_family("first-order"), Problem(), Spec(noise_bound_db=None, jitter_bound=budget))
    (edge,) = [p for p, (lo, hi) in box.items() if math.isclose(d["params"][p], hi, rel_tol=1e-3)]
    assert f"first-order: on the search box's edge, at {edge} = " in out
    assert main([*argv, "--jitter-bound", "10count"]) == 0  # loose: met in simulation, nothing said
    assert "validation run measures" not in capsys.readouterr().out
    # a binding chatter budget: the run measures within the model's accuracy of it (1.00x), which is no overrun
    assert main([*argv, "--chatter-bound", "5mNm"]) == 0
    out = capsys.readouterr().out
    (d,) = [x for x in json.loads(path.read_text())["designs"] if x["name"] == "first-order"]
    assert d["chatter_nm"] == pytest.approx(5e-3, rel=1e-3) and d["chatter_sim_nm"] > 5e-3  # binding, and above
    assert "validation run measures" not in out


def test_a_parameter_pinned_by_the_box_is_not_an_edge(tmp_path, capsys):
    """[bounds] g_v = [500, 500] pins g_v: the user's choice, not an edge to widen; g_dis free inside the box."""
    path = tmp_path / "pinned.toml"
    path.write_text('[bounds]\ng_v = ["500rad/s", "500rad/s"]\n')
    argv = ["design", str(path), "--noise-bound", "-20dB", "--family", "first-order", "--no-baselines", "--json"]
    assert main([*argv, str(tmp_path / "d.json")]) == 0
    out = capsys.readouterr().out
    (d,) = [x for x in json.loads((tmp_path / "d.json").read_text())["designs"] if x["name"] == "first-order"]
    assert d["params"]["g_v"] == 500.0 and 10.0 * 1.001 < d["params"]["g_dis"] < 7853.0
    assert "search box's edge" not in out
