"""The command-line workflow: every value printed, the PD reference, a table that fits,
designs passed between commands, progress, exit status."""

import dataclasses
import io
import json
import math

import numpy as np
import pytest

from dobopt.certify import evaluate
from dobopt.cli import BAD_INPUT, MEETS, NONE_MEETS, main
from dobopt.designs import DesignReport, _fixed, design_from_file, is_paper_problem
from dobopt.header import header, implausible, pd_bandwidth
from dobopt.loop import Loop
from dobopt.model import Implementation, Outer, Plant, Problem
from dobopt.output import comparison_rows, design_text
from dobopt.problems import load_problem
from dobopt.progress import Progress
from dobopt.spec import Spec

SAME_DB = 1e-9  # the same design evaluated twice
REF_DB = 0.05  # the PD loop's discrete figure against the continuous algebra


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """``dobopt design`` on the default problem, first-order only, with simulation and --json."""
    out = tmp_path_factory.mktemp("design") / "d.json"
    import contextlib

    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        status = main(["design", "--noise-bound", "-20dB", "--family", "first-order", "--json", str(out)])
    return status, buf.getvalue(), err.getvalue(), out


def _table_rows(text: str) -> dict[str, list[str]]:
    """The default table's rows by their design cell (the first column)."""
    lines = text.splitlines()
    rule = next(i for i, line in enumerate(lines) if line.startswith("---"))
    rows = {}
    for line in lines[rule + 1 :]:
        if not line.strip() or line.startswith("sim: "):
            break
        cells = line.split()
        rows[cells[0]] = cells
    return rows


def test_design_exits_0_and_the_table_fits_100_columns(designed):
    status, out, err, _ = designed
    assert status == MEETS
    assert err == ""  # stderr is not a terminal here: no progress
    lines = out.splitlines()
    top = next(i for i, line in enumerate(lines) if line.startswith("design "))
    table = lines[top : lines.index("", top)]
    assert max(len(line) for line in table) <= 100
    assert table[0].split() == ["design", "status", "dist", "noise", "Ms", "PM", "sim", "peak", "meets"]


def test_notes_wrap_in_a_terminal_and_stay_one_line_in_a_pipe(designed, monkeypatch):
    import shutil
    import sys

    from dobopt.output import prose

    _, out, _, _ = designed
    long = [line for line in out.splitlines() if len(line) > 100]
    assert any(line.startswith("sim: ") for line in long)  # piped: one line per note, for grep
    monkeypatch.setattr(sys.stdout, "isatty", lambda: True)
    monkeypatch.setattr(shutil, "get_terminal_size", lambda fallback=None: shutil.os.terminal_size((80, 24)))
    for line in long:
        wrapped = prose(line).split("\n")
        assert len(wrapped) > 1 and max(map(len, wrapped)) <= 80
        assert all(w.startswith("  ") and not w.startswith("   ") for w in wrapped[1:])
        assert " ".join(wrapped).split() == line.split()  # every word, in order, none broken


def test_pasted_row_runs_in_simulate_and_export_with_the_same_figures(designed, tmp_path, capsys):
    _, out, _, path = designed
    data = json.loads(path.read_text())
    fo = next(d for d in data["designs"] if d["name"] == "first-order")
    cell = design_text("first-order", fo["params"])
    row = _table_rows(out)[cell]  # the printed cell is the design of the JSON, every digit
    assert row[1] == "optimal" and row[-2:] == ["yes", "*"]
    assert float(row[2]) == pytest.approx(fo["disturbance_db"], abs=0.005)
    sim = tmp_path / "s.json"
    assert main(["simulate", "--design", cell, "--json", str(sim)]) == MEETS
    (run,) = json.loads(sim.read_text())["runs"]
    assert run["peak_error_rad"] == fo["sim_peak_error_rad"]  # the same loop, the same quantised run
    assert run["chatter_nm"] == fo["sim_chatter_nm"]
    # the certified figures of the pasted design are the reported ones (an independent evaluation)
    ev = evaluate(Loop(Problem(), "first-order", fo["params"]), Spec(noise_bound_db=-20.0).resolve(Implementation()))
    assert abs(ev.disturbance_db - fo["disturbance_db"]) <= SAME_DB and ev.meets_spec
    capsys.readouterr()
    assert main(["export", "--design", cell]) == MEETS
    pasted = json.loads(capsys.readouterr().out)
    assert main(["export", "--from", str(path), "--pick", "best"]) == MEETS
    picked = json.loads(capsys.readouterr().out)
    assert pasted == picked
    assert main(["simulate", "--from", str(path), "--pick", "first-order", "--pick", "pd-only"]) == MEETS
    rows = _table_rows(capsys.readouterr().out)
    ref = next(d for d in data["designs"] if d["name"] == "pd-only")
    assert set(rows) == {cell, design_text("pd-only", ref["params"])}


def test_the_pd_reference_row(designed):
    _, out, _, path = designed
    data = json.loads(path.read_text())
    ref = next(d for d in data["designs"] if d["kind"] == "reference")
    assert ref["family"] == "pd-only" and data["best"] != "pd-only"
    # without observer the load sees the PD alone: |theta/tau_l| = 1/|J(kp - w^2 + j kv w)|, largest at 1 rad/s
    c, j = Outer(), Plant().j
    algebra_db = -20 * math.log10(j * abs(c.kp - 1.0 + 1j * c.kv))
    assert ref["disturbance_db"] == pytest.approx(algebra_db, abs=REF_DB)
    # and a 0.05 Nm load pulse deflects it by about its static compliance, 0.05/(J kp)
    assert ref["sim_peak_error_rad"] == pytest.approx(0.05 / (j * c.kp), rel=0.05)
    fo = next(d for d in data["designs"] if d["name"] == "first-order")
    assert not fo["no_better_than_reference"] and fo["sim_peak_error_rad"] < 0.1 * ref["sim_peak_error_rad"]
    assert "reference: pd-only, the PD loop alone" in out


def test_flags_unstable_and_no_better_designs():
    problem = Problem()
    spec = Spec(noise_bound_db=-20.0).resolve(problem.implementation)
    ref = dataclasses.replace(_fixed(problem, "pd-only", "pd-only", {"g_v": 500.0}, spec), kind="reference")
    other_pd = _fixed(problem, "pd-slow", "pd-only", {"g_v": 3000.0}, spec)  # the PD alone again: no better
    dob = _fixed(problem, "dob", "first-order", {"g_v": 500.0, "g_dis": 1200.0}, spec)
    unstable = _fixed(problem, "bad", "first-order", {"g_v": 50.0, "g_dis": 1000.0}, spec)
    assert not unstable.evaluation.stable  # python-control's poles agree (tests/test_design.py)
    assert np.max(np.abs(unstable.closed_loop().poles())) > 1
    report = DesignReport(problem, spec, (dob, other_pd, unstable, ref))
    assert report.no_better_than_reference(other_pd) and not report.no_better_than_reference(dob)
    rows = comparison_rows(report, wide=False)
    by_name = {r[0]: r for r in rows[2:]}
    bad = by_name[design_text("first-order", unstable.params)]
    assert bad[2] == "unstable" and set(bad[3:6]) == {"-"} and bad[-1] == "no"
    assert by_name[design_text("pd-only", other_pd.params)][-1] == "yes * !"  # the best here, and useless
    assert by_name[design_text("first-order", dob.params)][-1] == "no"  # Ms 8.46 dB > 6.02 dB
    wide = comparison_rows(report, wide=True)
    assert wide[0][:2] == ("design", "family") and "time s" in wide[0] and len(wide) == 5


def test_header_prints_every_value_and_warns_on_implausible_ones(tmp_path):
    f = tmp_path / "lag.toml"
    f.write_text(
        "[plant]\ncurrent_lag = 0.2\nb = 1e-4\n[nominal]\njn = 2.72e-2\n[controller]\nkp = 4e8\nkv = 4e4\n"
        "[implementation]\ntorque_limit = 0.01\n[spec]\nnoise_bound = \"-20dB\"\n[scenario.position]\n"
    )
    pf = load_problem(f)
    spec = pf.spec().resolve(pf.problem.implementation)
    text = header(pf, spec, ["first-order"], load=0.05)
    for obj in (pf.problem.plant, pf.problem.nominal, pf.problem.controller):
        for fld in dataclasses.fields(obj):
            assert f"{fld.name} = {getattr(obj, fld.name):g}" in text
    for name in ("method", "delay", "dob_input", "counts_per_rev", "torque_limit"):
        assert f"{name} = " in text
    assert "search box: g_v 10..7854 rad/s, g_dis 10..7854 rad/s" in text
    warnings = [line for line in text.splitlines() if line.startswith("warning: ")]
    fields = [w.split()[1] for w in warnings]
    assert fields == ["plant.current_lag", "implementation.torque_limit", "controller:", "nominal.jn"]
    assert "above Nyquist" in warnings[2]
    # the PD bandwidth: s^2 + 4e4 s + 4e8 = (s + 2e4)^2
    assert pd_bandwidth(pf.problem) == pytest.approx(2e4)
    paper = Problem()
    assert implausible(paper, Spec().resolve(paper.implementation), load=0.05) == []
    # damping whose time constant j/b is under a sampling period: the motor is no inertia at this rate
    edge = paper.plant.j / paper.implementation.ts  # j/b = ts
    for b, warned in ((1e6, True), (edge * 1.01, True), (edge * 0.99, False), (0.01, False)):
        damped = dataclasses.replace(paper, plant=dataclasses.replace(paper.plant, b=b))
        lines = implausible(damped, Spec().resolve(damped.implementation))
        assert [w.split()[0] for w in lines] == (["plant.b"] if warned else []), (b, lines)


def test_an_infeasible_design_exits_1_and_still_writes(tmp_path, capsys):
    f = tmp_path / "lag.toml"
    f.write_text("[plant]\ncurrent_lag = 0.2\n")
    out = tmp_path / "r.json"
    args = ["design", str(f), "--noise-bound", "-20dB", "--family", "first-order", "--no-simulation"]
    assert main([*args, "--json", str(out)]) == NONE_MEETS
    text = capsys.readouterr().out
    assert "warning: plant.current_lag = 0.2 s is 1000 sampling periods" in text
    assert "no design meets the spec" in text and "first-order  infeasible" in text
    data = json.loads(out.read_text())
    assert data["best"] is None and not any(d["meets_spec"] for d in data["designs"])
    assert "not shown here (--baselines)" in text  # not the paper's machine


def test_baselines_only_on_the_papers_problems():
    assert is_paper_problem(load_problem().problem)
    assert is_paper_problem(load_problem("problems/paper-position-500.toml").problem)
    assert not is_paper_problem(load_problem("problems/two-inertia.toml").problem)
    assert not is_paper_problem(Problem(controller=Outer(kp=2500.0)))


def _write(path, data) -> str:
    path.write_text(data if isinstance(data, str) else json.dumps(data))
    return str(path)


@pytest.mark.parametrize(
    "content, args, expected",
    [
        (None, [], "no such file"),
        ("{not json", [], "not JSON"),
        ({"spec": {}}, [], "not a dobopt design file"),
        ({"designs": [{"name": "a", "family": "first-order"}], "best": None}, [], "--pick best: no design"),
        (
            {"designs": [{"name": "a", "family": "first-order", "params": {"g_v": 500, "g_dis": 900}}]},
            ["--pick", "b"],
            "choices: best, a",
        ),
    ],
)
def test_from_errors_are_one_line_and_exit_2(content, args, expected, tmp_path, capsys):
    path = tmp_path / "d.json"
    if content is not None:
        _write(path, content)
    for command in (["simulate"], ["export"]):
        assert main([*command, "--from", str(path), *args, "--json" if command == ["simulate"] else "-o",
                     str(tmp_path / "o")]) == BAD_INPUT  # fmt: skip
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and expected in err, err
        assert not (tmp_path / "o").exists()
    assert main(["export", "--pick", "a"]) == BAD_INPUT
    assert "--pick: give --from" in capsys.readouterr().err


def test_design_from_file_reads_the_pick_and_its_problem(designed, tmp_path, capsys):
    _, _, _, path = designed
    data = json.loads(path.read_text())
    best = design_from_file(path)
    assert best.name == data["best"] == "first-order" and best.params == data["designs"][0]["params"]
    assert best.problem == data["problem"] and best.problem_source == "paper-position (built in)"
    # another problem than the file's: it runs, with a one-line warning naming both
    assert main(["export", "problems/paper-position-500.toml", "--from", str(path)]) == MEETS
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "designed for paper-position (built in)" in err


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_progress_only_on_a_terminal_and_not_when_quiet():
    tty, pipe, quiet = _Tty(), io.StringIO(), _Tty()
    for stream, q in ((tty, False), (pipe, False), (quiet, True)):
        with Progress("design", q, stream) as bar:
            bar.stage("family first-order", 0, 4)
            bar.counter("noise bound")(3, 21)
    assert pipe.getvalue() == "" and quiet.getvalue() == ""
    text = tty.getvalue()
    assert "design: family first-order (1/4)" in text and "noise bound 3/21" in text
    assert text.endswith("\r")  # the line is cleared for the output that follows


def test_exit_status_is_documented():
    from dobopt.cli import _parser

    text = _parser().format_help()
    assert "exit status:" in text and "0  a design meets the spec" in text and "2  bad input" in text


def test_tradeoff_and_report_exit_1_when_no_design_meets_the_spec(tmp_path, capsys):
    f = tmp_path / "lag.toml"
    f.write_text("[plant]\ncurrent_lag = 0.2\n")  # no design is stable with |S| <= 2 (see the design test)
    out = tmp_path / "t.json"
    args = ["tradeoff", str(f), "--noise-bounds", "-20dB", "--family", "first-order", "--json", str(out)]
    assert main(args) == NONE_MEETS
    assert json.loads(out.read_text())["families"]["first-order"]["disturbance_db"] == [None]
    # a report needs designs to draw: the paper's fixed ones, none within -60 dB (the PD alone is, but is no design)
    rep = tmp_path / "rep"
    args = ["report", "--noise-bound", "-60dB", "--noise-bounds", "-60dB", "--family", "first-order"]
    assert main([*args, "--out", str(rep)]) == NONE_MEETS
    assert (rep / "report.html").exists()
    text = capsys.readouterr().out
    assert "no design meets the spec" in text and "fixed" in text


def test_report_takes_given_designs(designed, tmp_path, capsys):
    _, _, _, path = designed
    fo = json.loads(path.read_text())["designs"][0]
    rep = tmp_path / "rep"
    args = ["report", "--noise-bound", "-20dB", "--noise-bounds", "-20dB", "--family", "first-order", "--quiet"]
    assert main([*args, "--from", str(path), "--out", str(rep)]) == MEETS
    data = json.loads((rep / "report.json").read_text())
    given = next(d for d in data["designs"] if d["name"] == "first-order")
    assert given["kind"] == "given" and given["params"] == fo["params"]
    assert abs(given["disturbance_db"] - fo["disturbance_db"]) <= SAME_DB  # certified again, the same figure
    assert given["sim_peak_error_rad"] == fo["sim_peak_error_rad"]
    assert [d["kind"] for d in data["designs"]] == ["given", "reference"]
    assert capsys.readouterr().err == ""
