"""Reports: what the HTML references, the data behind each figure, reproducibility, atomic writes."""

import html.parser
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import dobopt.report as report_module
from dobopt import Loop, Problem, Spec
from dobopt.report import FIGURES, MANIFEST, write_directory_atomic, write_report

ROOT = Path(__file__).resolve().parents[1]
OPTIONS = {"families": ("first-order", "conventional"), "bounds_db": "-40dB:0dB:10dB"}
SPEC = Spec(noise_bound_db=-20.0)
RTOL = 1e-12  # figure data against a fresh evaluation of the same maps
FILES = {"report.html", "report.md", "report.json", *FIGURES}


class _Refs(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs = []

    def handle_starttag(self, tag, attrs):
        self.refs += [v for k, v in attrs if k in ("src", "href")]


def _refs(path: Path) -> list[str]:
    p = _Refs()
    p.feed(path.read_text(encoding="utf-8"))
    return p.refs


def _snapshot(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "out"
    data = write_report(out, None, SPEC, **OPTIONS)
    return out, data


def test_the_html_references_exactly_the_report_files(written):
    out, _ = written
    assert {p.name for p in out.iterdir()} == FILES | {MANIFEST}
    refs = _refs(out / "report.html")
    assert set(refs) == FILES - {"report.html"}  # nothing else, nothing external
    assert all((out / r).is_file() for r in refs)
    md_images = re.findall(r"!\[[^]]*\]\(([^)]+)\)", (out / "report.md").read_text(encoding="utf-8"))
    assert sorted(md_images) == sorted(FIGURES)
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_bode_data_holds_every_designs_maps(written):
    _, data = written
    b, problem = data.bode, Problem()
    shown = [d for d in data.designs.designs if d.params]
    assert b.names == tuple(d.name for d in shown)
    assert {"first-order", "conventional", "paper-conventional", "paper-proposed"} <= set(b.names)
    assert b.omega[0] <= SPEC.disturbance_band[0] and b.omega[-1] == pytest.approx(problem.implementation.nyquist)
    for i, d in enumerate(shown):
        m = Loop(problem, d.family, d.params).response(b.omega)
        np.testing.assert_allclose(b.disturbance_db[i], m.db("disturbance"), rtol=RTOL)
        np.testing.assert_allclose(b.noise_db[i], m.db("noise"), rtol=RTOL)
        np.testing.assert_allclose(b.sensitivity_db[i], m.db("sensitivity"), rtol=RTOL)
        band = (b.omega >= b.noise_band[0]) & (b.omega <= b.noise_band[1])
        low = (b.omega >= b.disturbance_band[0]) & (b.omega <= b.disturbance_band[1])
        # the plotted curves agree with the certified figures (a coarser grid sees no higher peak)
        assert b.noise_db[i][band].max() <= d.evaluation.noise_db + 1e-9
        assert b.disturbance_db[i][low].max() <= d.evaluation.disturbance_db + 1e-9
        assert b.sensitivity_db[i].max() == pytest.approx(d.evaluation.ms_db, abs=0.05)
    assert (b.noise_bound_db, b.ms_db) == (-20.0, SPEC.ms_db)
    assert b.disturbance_band == (1.0, 100.0)
    assert b.noise_band == (3000.0, pytest.approx(problem.implementation.nyquist))


def test_the_tradeoff_data_is_monotone_and_proposed_beats_conventional(written):
    out, data = written
    saved = json.loads((out / "report.json").read_text(encoding="utf-8"))["tradeoff"]
    assert saved["noise_bounds_db"] == [-40.0, -30.0, -20.0, -10.0, 0.0]
    fo, conv = (np.array(saved["families"][f]["disturbance_db"], float) for f in ("first-order", "conventional"))
    for curve in (fo, conv):
        assert np.all(np.diff(curve) <= 0.0)
    assert np.all(fo <= conv) and (conv - fo).max() > 0.5
    np.testing.assert_array_equal(fo, data.tradeoff.curve("first-order").disturbance_db)
    # the design at the spec's bound lies on its curve
    i = saved["noise_bounds_db"].index(-20.0)
    assert data.designs.get("first-order").evaluation.disturbance_db == pytest.approx(fo[i], abs=0.01)


def test_the_simulation_data_is_the_validation_run(written):
    out, data = written
    s = data.simulation
    assert s.scenario == "position" and s.quantised
    assert s.time[0] == pytest.approx(6.95) and s.time[-1] == pytest.approx(7.7, abs=1e-3)
    assert s.error.shape == s.torque.shape == (len(s.names), len(s.time))
    pulse = (s.time >= 7.0) & (s.time < 7.5)
    for i, name in enumerate(s.names):
        sim = data.designs.get(name).simulation
        assert not sim.diverged
        # the metric's window is 7..8 s; its peak (after the load comes off) is inside the plot
        assert np.abs(s.error[i][s.time >= 7.0]).max() == pytest.approx(sim.peak_error_rad, rel=1e-12)
        assert s.torque_mean[i][pulse].mean() == pytest.approx(0.05, rel=0.1)  # the observer cancels the load
    saved = json.loads((out / "report.json").read_text(encoding="utf-8"))["figures"]["simulation"]
    np.testing.assert_allclose(np.array(saved["error"], float), s.error, rtol=1e-7)


def test_two_runs_give_byte_identical_files(written, tmp_path):
    out, _ = written
    again = tmp_path / "again"
    code = (
        "import sys; from dobopt import Spec; from dobopt.report import write_report; "
        f"write_report(sys.argv[1], None, Spec(noise_bound_db=-20.0), families={OPTIONS['families']!r}, "
        f"bounds_db={OPTIONS['bounds_db']!r}, workers=2)"
    )
    # another process, another string-hash salt; searches, simulation and figures in worker processes
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-c", code, str(again)], check=True, env=env, cwd=tmp_path)
    first, second = _snapshot(out), _snapshot(again)
    assert first.keys() == second.keys()
    for name in first:
        assert first[name] == second[name], name


def test_a_run_that_fails_halfway_leaves_the_previous_report(written, tmp_path, monkeypatch):
    out, data = written
    target = tmp_path / "report"
    monkeypatch.setattr(report_module, "build_report", lambda *a, **k: data)
    write_report(target, None, SPEC)
    before = _snapshot(target)

    def broken(*args):
        raise RuntimeError("disk full")

    monkeypatch.setattr(report_module, "draw_simulation", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        write_report(target, None, SPEC)
    assert _snapshot(target) == before
    assert [p.name for p in tmp_path.iterdir()] == ["report"]  # no half-written directory beside it
    # a new location: nothing at all is left
    with pytest.raises(RuntimeError):
        write_report(tmp_path / "fresh", None, SPEC)
    assert [p.name for p in tmp_path.iterdir()] == ["report"]


def test_an_existing_report_is_replaced_only_by_a_complete_one(tmp_path):
    target = tmp_path / "out"
    write_directory_atomic(target, lambda d: (d / "a.txt").write_text("old"))
    write_directory_atomic(target, lambda d: (d / "b.txt").write_text("new"))
    assert sorted(p.name for p in target.iterdir()) == [MANIFEST, "b.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    empty = tmp_path / "empty"
    empty.mkdir()
    write_directory_atomic(empty, lambda d: (d / "c.txt").write_text("x"))
    assert (empty / "c.txt").read_text() == "x"


def test_a_failed_swap_restores_the_previous_report(tmp_path, monkeypatch):
    target = tmp_path / "out"
    write_directory_atomic(target, lambda d: (d / "a.txt").write_text("old"))
    real, calls = os.rename, []

    def flaky(src, dst):
        calls.append((src, dst))
        if len(calls) == 2:  # the old report is out of the way; the new one fails to move in
            raise OSError("device busy")
        real(src, dst)

    monkeypatch.setattr(report_module.os, "rename", flaky)
    with pytest.raises(OSError, match="device busy"):
        write_directory_atomic(target, lambda d: (d / "b.txt").write_text("new"))
    monkeypatch.undo()
    assert sorted(p.name for p in target.iterdir()) == [MANIFEST, "a.txt"]
    assert (target / "a.txt").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_a_directory_with_other_files_is_never_replaced(tmp_path):
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    with pytest.raises(ValueError, match="refusing"):
        write_directory_atomic(mine, lambda d: (d / "x").write_text("x"))
    with pytest.raises(ValueError, match="refusing"):
        write_report(mine, None, SPEC)  # refused before any work
    assert (mine / "thesis.tex").read_text() == "precious"
    # a report directory someone added a file to is not replaced either
    rep = tmp_path / "rep"
    write_directory_atomic(rep, lambda d: (d / "report.html").write_text("r"))
    (rep / "added.txt").write_text("mine")
    with pytest.raises(ValueError, match="refusing"):
        write_directory_atomic(rep, lambda d: (d / "report.html").write_text("s"))
    with pytest.raises(ValueError, match="does not exist"):
        write_directory_atomic(tmp_path / "missing" / "out", lambda d: None)
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="not a directory"):
        write_directory_atomic(tmp_path / "file", lambda d: None)


def test_the_benchmark_suite_runs_in_quick_mode(tmp_path):
    out = tmp_path / "bench"
    run = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "run_all.py"), "--quick", "--skip-perf", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    text = run.stdout
    for fig in ("Figs. 5-6", "Fig. 7", "Fig. 8", "Figs. 9-10", "Fig. 11", "Figs. 12-13", "Fig. 14"):
        assert fig in text, fig
    assert "claim" in text and "supported" in text
    refs = _refs(out / "index.html")
    assert refs and all((out / r).is_file() for r in refs)
    pngs = {p.name for p in out.glob("*.png")}
    assert pngs and pngs <= set(refs)


def test_figures_drawn_beside_the_sweep_raise_their_error_or_the_death_of_their_process(tmp_path):
    """With workers, the designs' figures are drawn in a process of their own: its error, or its being killed
    (WorkerDied), is raised by write_report, which then leaves nothing behind."""
    code = (
        "import os, signal, sys\n"
        "import dobopt.report as r\n"
        "from dobopt import Spec\n"
        "from dobopt.parallel import WorkerDied\n"
        "me = os.getpid()\n"
        "def broken(*args):\n"
        "    if os.getpid() == me:\n"
        "        raise AssertionError('drawn in the parent')\n"
        "    if sys.argv[2] == 'kill':\n"
        "        os.kill(os.getpid(), signal.SIGKILL)\n"
        "    raise RuntimeError('no fonts')\n"
        "r.draw_bode = broken\n"
        "try:\n"
        f"    r.write_report(sys.argv[1], None, Spec(noise_bound_db=-20.0), families={OPTIONS['families']!r},\n"
        f"                   bounds_db={OPTIONS['bounds_db']!r}, workers=2)\n"
        "except (RuntimeError, WorkerDied) as exc:\n"
        "    print(type(exc).__name__, exc)\n"
    )
    for how, said in (("raise", "RuntimeError no fonts"), ("kill", "WorkerDied")):
        done = subprocess.run([sys.executable, "-c", code, str(tmp_path / how), how], capture_output=True, text=True,
                              check=True, cwd=tmp_path)  # fmt: skip
        assert done.stdout.strip().splitlines()[-1].startswith(said), done.stdout + done.stderr
        assert not (tmp_path / how).exists() and [p.name for p in tmp_path.iterdir()] == []
