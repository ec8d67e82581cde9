"""Optimiser and certification: every optimum is checked independently.

Independent checks: python-control's own closed loop (poles, frequency
response) built from the controller the design hands back, dense-grid
re-evaluation, perturbation of the optimum, and the paper's claims.
"""

import dataclasses
import itertools
import json
import math

import control
import numpy as np
import pytest

from dobopt import Loop, Problem, Spec, evaluate, get_family, optimise
from dobopt.optimize import Nlp, default_grid
from dobopt.solve import Search, SolverSettings, Status

TOL_DB = 1e-6  # float slack on a certified dB bound
AGREE_DB = 0.01  # optima from different starts agree to this
PARAM_RTOL = 1e-3


def _pc_closed_loop_db(design, omega):
    """|theta/tau_l|, |theta/eps| and |S| in dB from python-control's own systems.

    The factors are evaluated one by one: python-control evaluates a product
    of high-order transfer functions with poles near z = 1 to only ~1e-4.
    """
    ts = design.problem.implementation.ts
    k = design.controller()
    plant, ktn = design.problem.plant, design.problem.nominal.ktn
    den = [plant.j, plant.b, 0.0]  # J s^2 + B s, written here, not taken from dobopt
    pu, pd = (control.c2d(control.tf([g], den), ts, "zoh") for g in (plant.kt / ktn, 1.0))
    z = np.exp(1j * omega * ts)
    ell = pu(z) * k(z)
    s = 1.0 / (1.0 + ell)
    db = (20 * np.log10(np.abs(x)) for x in (pd(z) * s, ell * s, s))
    return db, control.feedback(pu * k, 1).poles()


def test_every_optimum_is_certified_by_python_control(default_report):
    spec = default_report.spec
    rng = np.random.default_rng(0)  # an independent grid: random points, not the certifier's
    w_dist = np.sort(rng.uniform(*spec.disturbance_band, 3000))
    w_noise = np.sort(rng.uniform(spec.noise_band[0], spec.noise_band[1], 3000))
    w_all = np.sort(np.exp(rng.uniform(np.log(0.1), np.log(spec.noise_band[1]), 6000)))
    optimal = [d for d in default_report.designs if d.status == Status.OPTIMAL]
    assert {d.family for d in optimal} >= {"first-order", "conventional", "second-order"}
    for d in optimal:
        (dist, _, _), poles = _pc_closed_loop_db(d, w_dist)
        (_, noise, _), _ = _pc_closed_loop_db(d, w_noise)
        (_, _, sens), _ = _pc_closed_loop_db(d, w_all)
        assert np.max(np.abs(poles)) < 1.0, d.name
        assert noise.max() <= spec.noise_bound_db + TOL_DB, d.name
        assert sens.max() <= spec.ms_db + TOL_DB, d.name
        # the reported figure is the true worst case (to grid resolution)
        assert dist.max() <= d.evaluation.disturbance_db + TOL_DB, d.name  # the certified peak is the true one
        assert dist.max() >= d.evaluation.disturbance_db - 1e-2, d.name


def test_first_order_optimum_puts_g_dis_above_g_v_and_beats_conventional(default_report):
    fo = default_report.get("first-order")
    conv = default_report.get("conventional")
    assert fo.status == conv.status == Status.OPTIMAL
    assert fo.params["g_dis"] > 1.1 * fo.params["g_v"]
    assert conv.params["g_dis"] <= conv.params["g_v"] * (1 + 1e-9)
    assert default_report.advantage_db() > 0.5
    # the noise bound is active for both: the advantage is at equal noise
    assert fo.evaluation.noise_db == pytest.approx(-20.0, abs=0.01)
    assert conv.evaluation.noise_db == pytest.approx(-20.0, abs=0.01)


@pytest.mark.parametrize("family", ["first-order", "conventional"])
def test_optimum_is_locally_optimal_on_the_dense_grid(default_report, problem, family):
    """No feasible neighbour (+-0.5% in each parameter) is better: a check independent of the NLP."""
    d = default_report.get(family)
    spec = default_report.spec
    for signs in itertools.product((-1, 0, 1), repeat=2):
        if signs == (0, 0):
            continue
        p = {k: v * (1 + 0.005 * s) for (k, v), s in zip(d.params.items(), signs, strict=True)}
        if family == "conventional" and p["g_dis"] > p["g_v"]:
            continue
        ev = evaluate(Loop(problem, family, p), spec)
        if ev.meets_spec:
            assert ev.disturbance_db >= d.evaluation.disturbance_db - 1e-3, (signs, ev.disturbance_db)


@pytest.mark.parametrize("family", ["first-order", "conventional", "second-order"])
def test_same_optimum_from_every_start(problem, family):
    """IPOPT from feasible scan points all over the box (best, quartiles, worst) reaches the optimum."""
    spec = Spec(noise_bound_db=-20.0).resolve(problem.implementation)
    search = Search(problem, family, spec)
    scan = search.scan
    feasible = np.flatnonzero(scan.violation(spec) <= 0)
    ranked = feasible[np.argsort(scan.disturbance_db[feasible])]
    picks = ranked[np.linspace(0, len(ranked) - 1, 5).round().astype(int)]
    grid = default_grid(spec, problem.implementation.nyquist)
    nlp = Nlp(problem, search.family, spec, grid, search.box)
    runs = [nlp.solve(scan.params(int(i))) for i in picks]
    best = min((r for r in runs if r.success), key=lambda r: r.objective)
    agreeing = [r for r in runs if r.success and abs(r.objective - best.objective) <= AGREE_DB]
    if family == "second-order":
        # Several local optima: no start finds a certified design better than the search's optimum.
        optimum = optimise(problem, family, spec).evaluation.disturbance_db
        for r in runs:
            ev = evaluate(Loop(problem, family, r.params), spec)
            if r.success and ev.meets_spec:
                assert optimum <= ev.disturbance_db + AGREE_DB
        return
    else:
        assert len(agreeing) == len(runs)
    for r in agreeing:
        for k in best.params:
            assert r.params[k] == pytest.approx(best.params[k], rel=PARAM_RTOL)


def test_infeasible_spec_reports_the_achievable_bound(problem):
    d = optimise(problem, "first-order", Spec(noise_bound_db=-60.0))
    assert d.status == Status.INFEASIBLE and not d.meets_spec
    achievable = d.achievable_noise_db
    assert -60.0 < achievable < -50.0
    assert "tightest" in d.message and f"{achievable:.2f}" in d.message
    # the achievable design itself: certified within the margin, at that noise level
    assert d.evaluation.meets_all_but("noise")
    assert d.evaluation.noise_db == pytest.approx(achievable)
    # asking for what is achievable (plus a little) succeeds
    ok = optimise(problem, "first-order", Spec(noise_bound_db=achievable + 0.05))
    assert ok.status == Status.OPTIMAL and ok.meets_spec
    # the achievable design lies on the search box's edge (g_dis at its lower end): the message says the box caps it
    assert d.params["g_dis"] == pytest.approx(10.0, rel=1e-3)
    assert "on the box's edge, g_dis = 10 rad/s (lower edge): a wider [bounds] may reach further" in d.message


def test_infeasible_margin_says_why(problem):
    d = optimise(problem, "first-order", Spec(noise_bound_db=-20.0, pole_radius=0.99))
    assert d.status == Status.INFEASIBLE
    assert "pole radius <= 0.99" in d.message and "even without the noise bound" in d.message
    # independent check: the slow outer-loop poles (~40 rad/s) sit near exp(-40*Ts) > 0.99
    assert Loop(problem, "first-order", {"g_v": 767.0, "g_dis": 1034.0}).poles().__abs__().max() > 0.99


def test_paper_velocity_based_setting_is_unstable_for_every_d(default_report, problem):
    """The paper's velocity-based setting (g_v, g_disv of the 1st-order optimum) admits no stable d."""
    d = default_report.get("paper-velocity-based")
    assert d.status == Status.INFEASIBLE
    fo = default_report.get("first-order").params
    lo, hi = get_family("velocity-based").default_bounds(problem.implementation, problem.nominal.jn)["d"]
    for dv in np.geomspace(lo, hi, 60):
        lp = Loop(problem, "velocity-based", {"g_v": fo["g_v"], "g_disv": fo["g_dis"], "d": dv})
        assert not lp.is_stable()


@pytest.mark.parametrize(
    "spec",
    [
        Spec(noise_bound_db=0.0, noise_channel="torque"),
        Spec(noise_bound_db=-20.0, gain_margin_db=10.0, phase_margin_deg=45.0),
        Spec(noise_bound_db=-20.0, pole_radius=0.995),
        Spec(noise_bound_db=-10.0, ms=1.6, noise_band=(2000.0, 8000.0)),
    ],
)
def test_other_specs_are_met_when_reported_optimal(problem, spec):
    d = optimise(problem, "first-order", spec)
    assert d.status == Status.OPTIMAL
    ev = evaluate(Loop(problem, "first-order", d.params), spec)
    assert ev.meets_spec
    assert d.evaluation == ev  # the reported figures, margins too (computed last where no limit needs them)
    if spec.gain_margin_db is not None:
        assert ev.gain_margin_db >= spec.gain_margin_db and abs(ev.phase_margin_deg) >= spec.phase_margin_deg
    if spec.pole_radius is not None:
        assert ev.pole_radius <= spec.pole_radius


def test_controller_and_closed_loop_are_python_control_systems(default_report):
    d = default_report.get("first-order")
    k = d.controller()
    assert isinstance(k, control.TransferFunction) and k.dt == d.problem.implementation.ts
    cl = d.closed_loop()
    assert (cl.ninputs, cl.noutputs) == (2, 2)
    assert np.max(np.abs(cl.poles())) == pytest.approx(d.evaluation.pole_radius, rel=1e-6)
    # DC: the observer's integral action rejects a constant load completely
    assert abs(cl(1.0 + 0j)[0, 0]) < 1e-9


def test_report_dict_has_the_documented_fields(default_report):
    data = json.loads(json.dumps(default_report.to_dict(), default=str))
    assert data["best"] in {d["name"] for d in data["designs"]}
    assert {"noise_bound_db", "disturbance_band_rad_s", "noise_band_rad_s", "ms", "ms_db"} <= set(data["spec"])
    keys = {
        "name",
        "family",
        "kind",
        "status",
        "params",
        "disturbance_db",
        "noise_db",
        "ms_db",
        "gain_margin_db",
        "phase_margin_deg",
        "stable",
        "meets_spec",
        "solve_time_s",
    }
    for d in data["designs"]:
        assert keys <= set(d)
        assert d["kind"] in {"optimal", "baseline"}
    names = {d["name"] for d in data["designs"]}
    assert {"paper-conventional", "paper-proposed", "paper-butterworth", "paper-velocity-based"} <= names


def test_baselines_are_the_papers_settings(default_report):
    assert default_report.get("paper-conventional").params == {"g_v": 1000.0, "g_dis": 600.0}
    assert default_report.get("paper-proposed").params == {"g_v": 500.0, "g_dis": 1200.0}
    bw = default_report.get("paper-butterworth").params
    assert bw["k1"] == pytest.approx(1e6) and bw["k2"] == pytest.approx(np.sqrt(2) * 1e3)
    # equal product: the two paper settings have (nearly) equal high-frequency noise, the
    # proposed one clearly less low-band disturbance
    conv, prop = default_report.get("paper-conventional").evaluation, default_report.get("paper-proposed").evaluation
    assert prop.noise_db == pytest.approx(conv.noise_db, abs=0.5)
    assert conv.disturbance_db - prop.disturbance_db > 3.0


def test_backward_euler_and_delay_designs_are_certified():
    import dataclasses

    from dobopt import Implementation

    for impl in (Implementation(method="backward"), Implementation(delay=1), Implementation(dob_input="previous")):
        p = dataclasses.replace(Problem(), implementation=impl)
        d = optimise(p, "first-order", Spec(noise_bound_db=-20.0))
        ok = evaluate(Loop(p, "first-order", d.params), Spec(noise_bound_db=-20.0)).meets_spec
        assert d.status == Status.OPTIMAL and ok


def test_a_failing_local_solver_still_returns_the_certified_scan_point(problem):
    """SQP and IPOPT stopped after one iteration: the best certified point of the scan is returned, as feasible."""
    ipopt = {**SolverSettings().ipopt, "ipopt.max_iter": 1}
    sqp = {**SolverSettings().sqp, "max_iter": 1}
    spec = Spec(noise_bound_db=-20.0)
    d = optimise(problem, "first-order", spec, settings=SolverSettings(ipopt=ipopt, sqp=sqp))
    assert d.status == Status.FEASIBLE and d.meets_spec
    assert "Maximum_Iterations_Exceeded" in d.message and d.stats.source == "scan point"
    # it is a certified design, and no better than the real optimum
    ev = evaluate(Loop(problem, "first-order", d.params), spec)
    assert ev.meets_spec and ev.disturbance_db == pytest.approx(d.evaluation.disturbance_db, abs=1e-9)
    assert ev.disturbance_db >= optimise(problem, "first-order", spec).evaluation.disturbance_db - AGREE_DB


@pytest.mark.parametrize("family", ["first-order", "second-order", "velocity-based"])
def test_an_sqp_optimum_is_one_for_ipopt_too(problem, family):
    """The SQP step (``SolverSettings.sqp``) is tried before IPOPT: where it succeeds, IPOPT agrees.

    From the scan's basins, every solution the SQP method accepts is a
    local optimum of the same NLP for IPOPT (started there, it stays), and
    from the best basin both solvers reach the same optimum.
    """
    spec = Spec(noise_bound_db=-20.0).resolve(problem.implementation)
    search = Search(problem, family, spec)
    grid = default_grid(spec, problem.implementation.nyquist)
    both = Nlp(problem, search.family, spec, grid, search.box)
    ipopt = Nlp(problem, search.family, spec, grid, search.box, settings=SolverSettings(sqp={}))
    starts = search.scan.basins(spec, "disturbance", 6)
    accepted = 0
    for i in starts:
        sqp = both.solve(search.scan.params(i))
        assert sqp.success
        again = ipopt.solve(sqp.params)
        assert again.success and again.objective == pytest.approx(sqp.objective, abs=1e-5), (i, sqp, again)
        for p in both.free:
            assert again.params[p] == pytest.approx(sqp.params[p], rel=1e-4)
        accepted += sqp.iterations < ipopt.settings.sqp.get("max_iter", 50)
    assert accepted  # not every start fell through to IPOPT
    first, alone = both.solve(search.scan.params(starts[0])), ipopt.solve(search.scan.params(starts[0]))
    assert first.objective == pytest.approx(alone.objective, abs=1e-5)


def test_a_failing_sqp_step_leaves_ipopt_s_result(problem):
    """SQP stopped after one iteration: IPOPT takes over, and the search's result is IPOPT's alone."""
    from dobopt.solve import SQP_OPTIONS

    spec = Spec(noise_bound_db=-20.0)
    cut = optimise(problem, "second-order", spec, settings=SolverSettings(sqp={**SQP_OPTIONS, "max_iter": 1}))
    alone = optimise(problem, "second-order", spec, settings=SolverSettings(sqp={}))
    assert cut.status == alone.status == Status.OPTIMAL
    assert cut.evaluation.disturbance_db == pytest.approx(alone.evaluation.disturbance_db, abs=1e-6)


def test_the_limited_memory_sqp_finishes_stalled_starts_where_ipopt_does(problem, capfd):
    """Where the exact-Hessian SQP method stalls (its line search cut to 0.5^10 at every step), the SQP method
    with a limited-memory Hessian (``SolverSettings.sqp_fallback``) is tried before IPOPT: from the velocity-based
    scan's slices at -30 dB some starts stall, and where the second SQP run succeeds it ends where IPOPT alone
    ends from that start. What qpOASES prints where it cannot initialise a QP stays off standard output."""
    spec = Spec(noise_bound_db=-30.0).resolve(problem.implementation)
    search = Search(problem, "velocity-based", spec)
    grid = default_grid(spec, problem.implementation.nyquist)
    no_ipopt = {"ipopt": {**SolverSettings().ipopt, "ipopt.max_iter": 0}, "ipopt_fallback": {}}
    exact = Nlp(problem, search.family, spec, grid, search.box, settings=SolverSettings(sqp_fallback={}, **no_ipopt))
    both = Nlp(problem, search.family, spec, grid, search.box, settings=SolverSettings(**no_ipopt))
    ipopt = Nlp(problem, search.family, spec, grid, search.box, settings=SolverSettings(sqp={}))
    starts = [search.scan.params(i) for i in search.scan.slices(spec, "disturbance", 8)]
    capfd.readouterr()
    stalled = [s for s in starts if not exact.solve(s).success]
    finished = [(s, r) for s in stalled if (r := both.solve(s)).success]
    assert capfd.readouterr().out == ""
    assert len(finished) >= 2 and len(finished) < len(stalled) < len(starts), (starts, stalled, finished)
    for start, r in finished:
        alone = ipopt.solve(start)
        assert alone.success and r.objective == pytest.approx(alone.objective, abs=1e-5), (start, r, alone)
        for p in both.free:
            assert r.params[p] == pytest.approx(alone.params[p], rel=1e-4)


def test_the_limited_memory_sqp_from_where_the_exact_run_stalled_ends_where_ipopt_does(problem):
    """Where the limited-memory SQP run cannot start at the start either, it is tried from where the stalled
    exact-Hessian run stopped (``Nlp.solve``): from the velocity-based scan's slices and basins at -20 dB one start
    needs it, and it ends where IPOPT alone ends from that start."""
    spec = Spec(noise_bound_db=-20.0).resolve(problem.implementation)
    search = Search(problem, "velocity-based", spec)
    grid = default_grid(spec, problem.implementation.nyquist)
    no_ipopt = {"ipopt": {**SolverSettings().ipopt, "ipopt.max_iter": 0}, "ipopt_fallback": {}}
    limited = {**SolverSettings().sqp, "hessian_approximation": "limited-memory"}

    def nlp(**settings):
        return Nlp(problem, search.family, spec, grid, search.box, settings=SolverSettings(**settings))

    exact, lbfgs = nlp(sqp_fallback={}, **no_ipopt), nlp(sqp=limited, sqp_fallback={}, **no_ipopt)
    both, ipopt = nlp(**no_ipopt), nlp(sqp={})
    scan = search.scan
    starts = [scan.params(i) for i in dict.fromkeys(scan.slices(spec, "disturbance", 8) + scan.basins(spec))]
    neither = [s for s in starts if not exact.solve(s).success and not lbfgs.solve(s).success]
    restarted = [(s, r) for s in neither if (r := both.solve(s)).success]  # only the restart can have succeeded
    assert restarted, (starts, neither)
    for start, r in restarted:
        alone = ipopt.solve(start)
        assert alone.success and r.objective == pytest.approx(alone.objective, abs=1e-5), (start, r, alone)
        for p in both.free:
            assert r.params[p] == pytest.approx(alone.params[p], rel=1e-4)


def test_a_stalled_sqp_run_stops_where_its_steps_repeat(problem, monkeypatch):
    """An exact-Hessian SQP run whose line search keeps failing takes one step length again and again: it stops
    after three (``SolverSettings.stall_steps``), not at ``max_iter``. The velocity-based design at -20 dB has
    such runs: with the stop it takes fewer iterations and ends at the same certified optimum as without."""
    spec = Spec(noise_bound_db=-20.0)
    stops = []
    original = Nlp._solver

    def solver(self, kind):  # the exact-Hessian runs' statuses
        inner = original(self, kind)
        if kind != "sqp":
            return inner

        def run(**kwargs):
            out = inner(**kwargs)
            stops.append(inner.stats()["return_status"] == "User_Requested_Stop")
            return out

        return type("Run", (), {"__call__": staticmethod(run), "stats": staticmethod(inner.stats)})()

    full = optimise(problem, "velocity-based", spec, settings=SolverSettings(stall_steps=0))
    monkeypatch.setattr(Nlp, "_solver", solver)
    quick = optimise(problem, "velocity-based", spec)
    assert any(stops)
    assert quick.status == full.status == Status.OPTIMAL
    assert quick.evaluation.disturbance_db == pytest.approx(full.evaluation.disturbance_db, abs=1e-6)
    assert quick.stats.iterations < full.stats.iterations
    with pytest.raises(ValueError, match="stall_steps"):
        SolverSettings(stall_steps=1)


def test_building_the_sqp_solver_prints_nothing(problem, capfd):
    """qpOASES prints its licence on file descriptor 1 whenever a solver is made; dobopt's output stays clean."""
    from dobopt.solve import SQP_OPTIONS

    spec = Spec(noise_bound_db=-20.0).resolve(problem.implementation)
    settings = SolverSettings(sqp={**SQP_OPTIONS, "max_iter": 49})  # a structure no other test has built
    search = Search(problem, "first-order", spec, settings=settings)
    nlp = Nlp(
        problem, search.family, spec, default_grid(spec, problem.implementation.nyquist), search.box, settings=settings
    )
    capfd.readouterr()
    assert nlp.solve(search.scan.params(search.scan.basins(spec, "disturbance", 1)[0])).success
    out = capfd.readouterr()
    assert out.out == "" and "qpOASES" not in out.err


def test_a_failed_sqp_start_leaves_the_next_starts_to_sqp(problem):
    """Each start gets a new SQP solver: qpOASES hot-starts from its solver's last QP, and after a failed one
    every later hot start failed, so a kept solver failed every start after the first failure at its first step.

    IPOPT is cut to no iterations, so a success is the SQP method's, and the line search is casadi's
    default, under which a failing start diverges into infeasible QPs. The slices of the velocity-based
    scan include starts where it fails followed by one where it succeeds, solved in order by one NLP and
    each by an NLP of its own: the same bits.
    """
    from dobopt.solve import SQP_OPTIONS

    spec = Spec(noise_bound_db=-20.0).resolve(problem.implementation)
    search = Search(problem, "velocity-based", spec)
    grid = default_grid(spec, problem.implementation.nyquist)
    sqp = {**SQP_OPTIONS, "max_iter_ls": 3, "beta": 0.8, "max_iter": 50}  # casadi's line search
    settings = SolverSettings(
        ipopt={**SolverSettings().ipopt, "ipopt.max_iter": 0}, ipopt_fallback={}, sqp=sqp, sqp_fallback={}
    )
    starts = [search.scan.params(i) for i in search.scan.slices(spec, "disturbance", 8)]
    shared = Nlp(problem, search.family, spec, grid, search.box, settings=settings)
    runs = [shared.solve(start) for start in starts]
    alone = [Nlp(problem, search.family, spec, grid, search.box, settings=settings).solve(s) for s in starts]
    assert runs == alone
    ok = [r.success for r in runs]
    assert False in ok and True in ok[ok.index(False) :], ok  # a success after a failure


def test_a_local_solve_does_not_depend_on_other_searches_in_the_process(problem):
    """Two NLPs of one structure share IPOPT's solvers (which keep no state between calls) and each start gets
    a new SQP solver: a start gives the same bits whatever another NLP of the structure solved before."""
    spec = Spec(noise_bound_db=-20.0).resolve(problem.implementation)
    search = Search(problem, "second-order", spec)
    grid = default_grid(spec, problem.implementation.nyquist)
    starts = [search.scan.params(i) for i in search.scan.basins(spec, "disturbance", 6)]
    first = Nlp(problem, search.family, spec, grid, search.box).solve(starts[0])
    other = Nlp(problem, search.family, spec, grid, search.box)
    for start in starts[1:]:
        other.solve(start)
    again = Nlp(problem, search.family, spec, grid, search.box).solve(starts[0])
    assert (again.params, again.objective, again.iterations) == (first.params, first.objective, first.iterations)


@pytest.mark.parametrize("solver", ["ipopt", "sqp"])
def test_ctrl_c_inside_a_local_solve_is_a_keyboard_interrupt(problem, solver):
    """casadi catches SIGINT inside its loops: IPOPT then ends with NonIpopt_Exception_Thrown (a search took
    it for a failed start and went on: Ctrl-C was lost), sqpmethod raises a RuntimeError. Both are a
    KeyboardInterrupt here, wherever the signal lands in a stream of solves."""
    import os
    import signal
    import threading

    spec = Spec(noise_bound_db=-20.0).resolve(problem.implementation)
    search = Search(problem, "second-order", spec)
    settings = SolverSettings(sqp={}) if solver == "ipopt" else SolverSettings(ipopt_fallback={})
    nlp = Nlp(problem, search.family, spec, default_grid(spec, problem.implementation.nyquist), search.box,
              settings=settings)  # fmt: skip
    starts = [search.scan.params(i) for i in search.scan.basins(spec, "disturbance", 4)]
    nlp.solve(starts[0])  # built: the signal lands in the solves
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            for _ in range(300):  # a few seconds of solves: the signal lands in one of them
                for s in starts:
                    nlp.solve(s)
    finally:
        timer.cancel()


@pytest.mark.filterwarnings("ignore:stability_margins. Falling back to 'frd'")  # python-control's own choice
@pytest.mark.parametrize(
    "limits, name",
    [
        ({"ms": 1.0001}, "|S|"),
        ({"gain_margin_db": 100.0}, "gain margin"),
        ({"pole_radius": 0.1}, "pole radius"),
        ({"chatter_bound": 5e-6}, "chatter"),
    ],
)
def test_an_unreachable_limit_says_what_it_reaches(problem, limits, name):
    """No design meets |S| <= 1.0001 (or a 100 dB gain margin, or poles within 0.1): the verdict names what that
    limit reaches with the others, at a design whose figure a dense frequency grid confirms."""
    import re

    d = optimise(problem, "first-order", Spec(noise_bound_db=-20.0, **limits))
    assert d.status == Status.INFEASIBLE
    found = re.search(rf"reachable with the other limits \(the scan's best, certified\): {re.escape(name)} (\S+)"
                      r".* at g_v=(\S+), g_dis=(\S+?)(?:,|$)", d.message)  # fmt: skip
    assert found, d.message
    figure, g_v, g_dis = (float(x) for x in found.groups())
    loop = Loop(problem, "first-order", {"g_v": g_v, "g_dis": g_dis})
    w = np.geomspace(1e-2, loop.problem.implementation.nyquist, 200_000)
    peak = float(np.max(np.abs(loop.response(w).sensitivity)))
    assert loop.is_stable() and peak <= 2.0  # meets the spec's other limits (the default |S| <= 2)
    if name == "|S|":
        assert peak == pytest.approx(figure, rel=2e-3) and 1.0001 < figure
    elif name == "pole radius":
        assert max(abs(loop.closed_loop_poles())) == pytest.approx(figure, rel=1e-3) and figure > 0.1
    elif name == "chatter":  # [mNm]: q/sqrt(12) times the H2 norm of u/eps, from python-control's impulse response
        cl = loop.closed_loop()  # inputs [tau_l, eps], outputs [theta, u]
        pulse = np.zeros(200_000)
        pulse[0] = 1.0  # a unit sample, spelt out (python-control's discrete impulse is scaled by 1/dt)
        _, y = control.forced_response(cl[1, 1], T=np.arange(pulse.size) * cl.dt, U=pulse)
        q = problem.implementation.quantum
        assert 1e3 * q / np.sqrt(12) * np.sqrt(np.sum(np.square(y))) == pytest.approx(figure, rel=1e-3)
        assert figure > 5e-3
    else:  # python-control's margins at every phase crossover: the upper one (gain may rise that much)
        gms = control.stability_margins(loop.loop_gain(), returnall=True)[0]
        upper = 20 * np.log10(max(g for g in np.atleast_1d(gms) if g > 1))
        assert upper == pytest.approx(figure, abs=0.02) and figure < 100.0


@pytest.mark.parametrize("robust", [False, True])
def test_a_design_met_again_under_another_bound_is_judged_not_evaluated_again(problem, robust, monkeypatch):
    """``Search.evaluate`` keeps a design's complete evaluations: under another noise bound (a trade-off sweep
    meets one design at several) the result equals a fresh evaluation at that bound (each plant's, the worst
    over a robust set) with no evaluation run; a screened evaluation that stopped early is not kept."""
    import dobopt.solve as solve_module
    from dobopt.robust import RobustSet

    plants = RobustSet(samples=2).members(problem) if robust else ()
    search = Search(problem, "first-order", Spec(noise_bound_db=-20.0), plants=plants)
    params = {"g_v": 1000.0, "g_dis": 600.0}  # the paper's conventional setting
    loose, tight = (dataclasses.replace(search.spec, noise_bound_db=b) for b in (0.0, -40.0))
    calls = []
    monkeypatch.setattr(solve_module, "evaluate", lambda *a, **k: calls.append(k) or evaluate(*a, **k))
    fresh = [evaluate(Loop(p, search.family, params), tight) for p in search.problems]
    first = search.evaluate(params, loose)
    assert first.meets_all_but("ms") and len(calls) == len(search.problems)
    again = search.evaluate(params, tight, ("stability", "noise"))
    assert len(calls) == len(search.problems)  # judged again, not evaluated
    assert again == solve_module.worst_case(fresh) and "noise" in {k for k, _ in again.violated}
    other = {"g_v": 700.0, "g_dis": 900.0}
    assert math.isnan(search.evaluate(other, tight, ("noise",)).gain_margin_db)  # stopped at its noise peak: not kept
    search.evaluate(other, loose)
    assert len(calls) == 3 * len(search.problems)
