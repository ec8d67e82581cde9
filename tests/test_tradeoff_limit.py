"""The limit over all LTI controllers beside the trade-off curves (``tradeoff(..., limit_n=...)``)."""

import dataclasses
import json
import math
import types

import numpy as np
import pytest

import dobopt.bound as bound_module
from dobopt import Problem, Spec
from dobopt.report import build_report, render_markdown
from dobopt.solve import Status
from dobopt.tradeoff import _limit, tradeoff

BOUNDS = "-30dB:-10dB:10dB"
FAMILIES = ("first-order", "conventional")
N = 8
TOL_DB = 1e-3


@pytest.fixture(scope="module")
def sweep():
    return tradeoff(Problem(), Spec(), BOUNDS, FAMILIES, limit_n=N)


def test_the_limit_is_no_worse_than_any_family(sweep):
    lim = sweep.limit
    assert lim.n == N and list(lim.bounds_db) == [-30.0, -20.0, -10.0]
    assert lim.status == (Status.OPTIMAL,) * 3, lim.messages
    assert np.all(np.isfinite(lim.bound_db))
    best = np.nanmin([c.disturbance_db for c in sweep.curves], axis=0)
    assert np.all(lim.bound_db <= best + TOL_DB), (lim.bound_db, best)
    # around each bound's conventional optimum
    conv = sweep.curve("conventional")
    for label, params in zip(lim.nominal, conv.params, strict=True):
        assert label.startswith("conventional") and f"{params['g_v']!r}" in label


def test_a_looser_bound_never_gives_a_worse_limit(sweep):
    assert np.all(np.diff(sweep.limit.bound_db) <= TOL_DB), sweep.limit.bound_db


def test_the_limit_is_in_the_json(sweep):
    d = sweep.to_dict()
    text = json.dumps(d, allow_nan=False)
    assert json.loads(text)["limit"]["bound_db"] == [float(x) for x in sweep.limit.bound_db]
    assert d["limit"]["n"] == N and d["limit"]["status"] == ["optimal"] * 3
    assert dataclasses.replace(sweep, limit=None).to_dict()["limit"] is None


def test_not_optimal_is_nan_and_null_and_a_worse_point_is_solved_again(monkeypatch):
    """Up the bounds, a point worse than the tighter one (or not optimal) is re-solved around its nominal."""
    calls = []

    def fake(problem, spec, n, nominal):
        b = spec.noise_bound_db
        if n == 8:  # the half-length solve of the convergence check: 1 dB above -30 dB's, the same elsewhere
            return types.SimpleNamespace(status=Status.OPTIMAL, bound_db=-9.0 if b == -30.0 else -12.0, n=8,
                                         order=3, floor_db=-99.0)  # fmt: skip
        calls.append((b, nominal))

        def res(status, db, label, message=""):
            return types.SimpleNamespace(status=status, bound_db=db, nominal=types.SimpleNamespace(label=label),
                                         message=message, order=5, n=16, floor_db=-99.0)  # fmt: skip

        if b == -20.0:
            return res(Status.OPTIMAL, -9.0 if nominal is None else -12.0, f"n{-9.0 if nominal is None else -12.0}")
        if b == -10.0:
            return res("infeasible", None, "x", "no")
        return res(Status.OPTIMAL, -10.0, "n30")

    monkeypatch.setattr(bound_module, "bound", fake)
    lim = _limit(Problem(), Spec().resolve(Problem().implementation), np.array([-30.0, -20.0, -10.0]), None, 16)
    # -20 dB again around -30 dB's nominal; -10 dB (not optimal) again around -20 dB's kept one
    assert [c[0] for c in calls] == [-30.0, -20.0, -20.0, -10.0, -10.0]
    assert calls[2][1].label == "n30" and calls[4][1].label == "n-12.0"
    assert list(lim.bound_db[:2]) == [-10.0, -12.0] and math.isnan(lim.bound_db[2])
    assert lim.status == (Status.OPTIMAL, Status.OPTIMAL, "infeasible") and lim.nominal[1] == "n-12.0"
    assert lim.to_dict()["bound_db"][2] is None
    # N=8 against N=16: 1 dB apart at -30 dB (not converged), equal at -20 dB, one certified bound at -10 dB
    assert lim.converged == (False, True, None) and lim.order == (5, 5, 5)
    assert "NOT converged" in lim.convergence[0] and "not shown" in lim.convergence[2]
    assert lim.label == "limit N=16 (converged at some bounds)"


@pytest.fixture(scope="module")
def chatter_sweep():
    return tradeoff(Problem(), Spec(noise_bound_db=None), "-20dB", FAMILIES, limit_n=N, chatter_bounds="5mNm,20mNm")


def test_chatter_sweep_limit_is_no_worse_than_the_families_and_says_it_has_not_converged(chatter_sweep):
    """Under each chatter budget: the Youla limit (N=8, order 9) beside the families, its convergence in N stated.

    N=8 beats both families here (at N=4 it does not: a limit at a stated order, see dobopt.bound).
    """
    t = chatter_sweep
    lim = t.limit
    assert lim.swept == "chatter_bound" and lim.status == (Status.OPTIMAL,) * 2, lim.messages
    best = np.nanmin([c.disturbance_db for c in t.curves], axis=0)
    assert np.all(lim.bound_db <= best + TOL_DB), (lim.bound_db, best)
    assert np.diff(lim.bound_db)[0] <= TOL_DB  # a looser budget never a worse limit
    # on the paper's problem the budget alone does not stop the bound falling with N (dobopt.bound)
    assert lim.converged == (False, False) and lim.label == f"limit N={N} (not converged)"
    d = t.to_dict(timing=False)["limit"]
    assert d["chatter_bounds_nm"] == [5e-3, 20e-3] and d["converged"] == [False, False]
    # the figure: against the budget in mNm (log), the limit's legend saying it has not converged
    from dobopt.figures import tradeoff_figure

    fig = tradeoff_figure(t, [], None)
    ax = fig.axes[0]
    limit_line = next(x for x in ax.get_lines() if "limit" in x.get_label())
    assert "not converged" in limit_line.get_label() and ax.get_xscale() == "log"
    assert list(limit_line.get_xdata()) == [5.0, 20.0] and list(limit_line.get_ydata()) == list(lim.bound_db)


def test_tradeoff_command_prints_the_limit_beside_a_chatter_sweep(chatter_sweep, monkeypatch, capsys, tmp_path):
    import dobopt.tradeoff as tradeoff_module
    from dobopt.cli import main

    asked = {}

    def fake(problem, spec, **kw):
        asked.update(kw)
        return chatter_sweep

    monkeypatch.setattr(tradeoff_module, "tradeoff", fake)
    png = tmp_path / "t.png"
    args = ["tradeoff", "--chatter-bounds", "5mNm,20mNm", "--limit-n", str(N), "--png", str(png), "-q"]
    assert main([*args, *(a for f in FAMILIES for a in ("--family", f))]) == 0
    out = capsys.readouterr().out.splitlines()
    assert asked["limit_n"] == N and list(asked["chatter_bounds"]) == [5e-3, 20e-3]
    head = out[1].split("  ")
    assert f"limit N={N} dB" in out[1] and "converged" in head[-1]
    for row, value in zip(out[3:5], chatter_sweep.limit.bound_db, strict=True):
        cells = row.split()
        assert float(cells[3]) == pytest.approx(value, abs=0.006) and cells[-2:] == ["not", "converged"]
    assert any(line.startswith("limit: NOT converged in N at 2 of 2 budgets") for line in out)
    assert png.stat().st_size > 0


def test_limit_n_is_checked():
    for bad in (0, -1, 2.5, True, "8"):
        with pytest.raises(ValueError, match="limit_n"):
            tradeoff(Problem(), Spec(), "-20dB", ["conventional"], limit_n=bad)


def test_the_report_data_holds_the_limit_curve():
    data = build_report(
        None, Spec(noise_bound_db=-20.0), bounds_db="-30dB,-20dB", families=FAMILIES, include_baselines=False, limit_n=N
    )
    lim = data.tradeoff.limit
    assert lim is not None and lim.n == N and lim.bound_db.shape == (2,)
    d = data.to_dict()
    assert d["tradeoff"]["limit"]["bound_db"] == [float(x) for x in lim.bound_db]
    md = render_markdown(data)
    assert f"limit (FIR N={N}) dB" in md and "not a limit over all LTI controllers" in md


def test_without_limit_n_the_report_json_has_no_limit_key():
    from dobopt.report import _tradeoff_dict

    t = types.SimpleNamespace(to_dict=lambda timing: {"noise_bounds_db": [], "limit": None})
    assert "limit" not in _tradeoff_dict(t)
