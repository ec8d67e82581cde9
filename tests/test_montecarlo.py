"""Monte Carlo validation on dask.distributed: determinism, the store, resume, a killed worker, bad tables.

The tests start their own LocalCluster (two worker processes on the loopback
interface) and run short scenarios (0.2 s = 1000 steps) so that the file stays
well under a minute on two cores.
"""

import json
import os
import signal
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from distributed import Client, LocalCluster

import dobopt
from dobopt import Loop
from dobopt.cli import main
from dobopt.montecarlo_store import order_statistics
from dobopt.problems import load_problem

DESIGN = {"g_v": 767.2, "g_dis": 1034.0}
DESIGN_ARG = "first-order:g_v=767.2,g_dis=1034"
SAMPLES = 80  # 20 chunks of 4
SCENARIO = """
[scenario.position]
duration = 0.2
load_start = 0.1
load_end = 0.12
error_window = [0.1, 0.15]
chatter_window = [0.02, 0.1]
"""
VARIED = """
[montecarlo]
chunk = 4
j_ratio = {distribution = "uniform", low = 0.7, high = 1.4}
kt_ratio = {distribution = "normal", std = 0.05, bounds = [0.85, 1.15]}
friction = {distribution = "log-normal", median = 1e-4, sigma = 1.0, bounds = [0, 1e-2]}
delay = {distribution = "uniform", low = 0, high = 1.45}
load = {distribution = "normal", std = 0.01}
load_time = {distribution = "uniform", low = -0.02, high = 0.02}
"""
OFFSET = 'encoder_offset = {distribution = "uniform", low = 0, high = 1}\n'


def _problem_file(tmp_path, text, name="p.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def local():
    """The tests' own LocalCluster: two worker processes on the loopback interface."""
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=":0") as lc,
        Client(lc) as client,
    ):
        client.wait_for_workers(2)
        yield lc, client


@pytest.fixture(scope="module")
def cluster(local):
    return local[1]


def _run(client, path, out, samples=SAMPLES, **kw):
    pf = load_problem(path)
    loop = Loop(pf.problem, "first-order", DESIGN)
    kind = pf.scenarios.get(pf.montecarlo.scenario)
    return dobopt.montecarlo(loop, pf.montecarlo, samples, seed=7, kind=kind, out=out, scheduler=client, **kw)


def _store(out) -> pa.Table:
    files = sorted((out / "chunks").glob("chunk-*.parquet"))
    return pa.concat_tables([pq.read_table(f) for f in files])


def _same_bits(a: pa.Table, b: pa.Table) -> bool:
    """Equal column names and bit-identical values (NaN included, where Table.equals says NaN != NaN)."""
    return a.column_names == b.column_names and all(
        a.column(k).to_numpy().tobytes() == b.column(k).to_numpy().tobytes() for k in a.column_names
    )


@pytest.fixture(scope="module")
def reference(cluster, tmp_path_factory):
    """One uninterrupted run on the two workers, with every variation including the encoder offset."""
    tmp = tmp_path_factory.mktemp("reference")
    path = _problem_file(tmp, SCENARIO + VARIED + OFFSET)
    result = _run(cluster, path, tmp / "out")
    return path, tmp / "out", result


def test_store_holds_one_row_per_sample_and_summary_is_exact(reference):
    _, out, result = reference
    table = _store(out)
    assert table.column("sample").to_pylist() == list(range(SAMPLES))
    assert len(list((out / "chunks").glob("*.parquet"))) == SAMPLES // 4
    for name in ("j_ratio", "kt_ratio", "friction", "delay", "load", "load_time", "encoder_offset"):
        x = table.column(name).to_numpy()
        assert np.ptp(x) > 0, name  # really varied
    j = table.column("j_ratio").to_numpy()
    assert j.min() >= 0.7 and j.max() <= 1.4
    assert set(table.column("delay").to_pylist()) <= {0, 1}
    assert 0.85 <= table.column("kt_ratio").to_numpy().min() <= table.column("kt_ratio").to_numpy().max() <= 1.15
    peak = table.column("peak_error_rad").to_numpy()
    assert result.samples == SAMPLES and result.diverged == 0
    for p in (50, 90, 99):
        assert result.metrics["peak_error_rad"][f"p{p}"] == pytest.approx(np.percentile(peak, p), rel=1e-12)
    assert result.metrics["peak_error_rad"]["max"] == peak.max()
    assert result.worst[0]["sample"] == int(np.argmax(peak))
    assert result.worst[0]["peak_error_rad"] == peak.max()


def test_samples_equal_dobopt_simulate_with_the_sampled_parameters(cluster, tmp_path, capsys):
    path = _problem_file(tmp_path, SCENARIO + VARIED)
    _run(cluster, path, tmp_path / "out", samples=12)
    rows = _store(tmp_path / "out").to_pylist()
    for r in rows[:: len(rows) // 3]:
        shift = r["load_time"]
        text = f"""
[plant]
j = {r["j_ratio"] * 2.72e-5!r}
kt = {r["kt_ratio"] * 1.0!r}
b = {r["friction"]!r}
[implementation]
delay = {r["delay"]}
[scenario.position]
duration = 0.2
load = {r["load"]!r}
load_start = {0.1 + shift!r}
load_end = {0.12 + shift!r}
error_window = [{0.1 + shift!r}, {0.15 + shift!r}]
chatter_window = [0.02, 0.1]
"""
        sample = _problem_file(tmp_path, text, f"s{r['sample']}.toml")
        js = tmp_path / f"s{r['sample']}.json"
        assert main(["simulate", str(sample), "--design", DESIGN_ARG, "--json", str(js)]) == 0
        (run,) = json.loads(js.read_text())["runs"]
        for k in ("peak_error_rad", "rms_error_rad", "chatter_nm", "steady_error_rad"):
            assert run[k] == r[k], k  # bit for bit
    capsys.readouterr()


def test_cli_run_writes_summary_figure_and_replays_a_sample(reference, cluster, tmp_path, capsys):
    path, ref_out, _ = reference
    out, js = tmp_path / "mc", tmp_path / "summary.json"
    args = ["montecarlo", str(path), "--design", DESIGN_ARG, "--samples", str(SAMPLES), "--seed", "7"]
    args += ["--scheduler", cluster.scheduler_info()["address"], "--out", str(out), "--limit", "peak_error=5mrad"]
    assert main([*args, "--json", str(js)]) == 0
    text = capsys.readouterr().out
    assert "peak error mrad" in text and "P(peak error > 5 mrad or diverged)" in text
    assert _same_bits(_store(out), _store(ref_out))
    summary = json.loads(js.read_text())
    assert summary == json.loads((out / "summary.json").read_text()) | {"elapsed_s": summary["elapsed_s"]}
    peak = _store(out).column("peak_error_rad").to_numpy()
    assert summary["limits"]["peak_error_rad"]["probability"] == np.mean(peak > 0.005)
    assert (out / "distributions.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    worst = summary["worst"][0]
    assert main(["simulate", "--replay", f"{out}:{worst['sample']}", "--json", str(tmp_path / "r.json")]) == 0
    (note,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("sim: ")]
    assert "sample-to-sample" in note  # a replay has no ideal-sensing twin: its chatter column is that figure
    (run,) = json.loads((tmp_path / "r.json").read_text())["runs"]
    assert run["peak_error_rad"] == worst["peak_error_rad"] and run["chatter_nm"] == worst["chatter_nm"]
    capsys.readouterr()
    for extra in (["--scenario", "sine"], ["--no-quantise"], [str(path)], ["--design", DESIGN_ARG], ["--pick", "x"]):
        # the stored sample has its own problem, scenario and sensing: an option that cannot apply is an error
        assert main(["simulate", "--replay", f"{out}:{worst['sample']}", *extra]) == 2
        assert f"not with {extra[0] if extra[0].startswith('--') else 'PROBLEM'}" in capsys.readouterr().err
    # the same store again without --resume is refused, and with --resume it has nothing left to do
    assert main([*args]) == 2
    assert "add --resume" in capsys.readouterr().err
    assert main([*args, "--resume"]) == 0


def test_resume_after_an_interruption_gives_the_same_store(reference, cluster):
    path, ref_out, _ = reference
    out = ref_out.parent / "resumed"
    stored = []

    def stop(index):
        stored.append(index)
        if len(stored) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _run(cluster, path, out, on_chunk=stop)
    files = sorted((out / "chunks").glob("*.parquet"))
    assert 3 <= len(files) < SAMPLES // 4
    before = {f.name: f.read_bytes() for f in files}
    _run(cluster, path, out, resume=True)
    assert _same_bits(_store(out), _store(ref_out))
    assert all((out / "chunks" / name).read_bytes() == data for name, data in before.items())  # nothing redone


def test_a_killed_worker_is_retried_and_the_results_are_identical(reference, cluster):
    path, ref_out, _ = reference
    out = ref_out.parent / "killed"
    pids = cluster.run(os.getpid)
    victim = max(pids.values())
    after_kill = []

    def kill(index):
        if not after_kill:
            os.kill(victim, signal.SIGKILL)
        after_kill.append(index)

    _run(cluster, path, out, on_chunk=kill)
    assert len(after_kill) == SAMPLES // 4  # the kill came after the first of 20 chunks
    assert _same_bits(_store(out), _store(ref_out))


def test_one_worker_gives_the_same_bits_as_two(reference, local):
    """Last: the cluster shrinks to one worker (after the killed one's replacement)."""
    path, out, _ = reference
    lc, client = local
    lc.scale(1)
    deadline = time.monotonic() + 60
    while len(client.scheduler_info()["workers"]) != 1 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert len(client.scheduler_info()["workers"]) == 1
    one = out.parent / "one"
    _run(client, path, one)
    assert len(client.scheduler_info()["workers"]) == 1
    assert _same_bits(_store(one), _store(out))
    assert json.loads((one / "manifest.json").read_text()) == json.loads((out / "manifest.json").read_text())


BAD = {
    "unknown distribution": (
        'j_ratio = {distribution = "gamma", low = 0.8, high = 1.2}',
        "montecarlo.j_ratio.distribution",
    ),
    "negative spread": ('kt_ratio = {distribution = "normal", std = -0.1}', "montecarlo.kt_ratio.std"),
    "bounds exclude the nominal": (
        'j_ratio = {distribution = "normal", std = 0.1, bounds = [1.1, 1.5]}',
        "montecarlo.j_ratio: bounds [1.1, 1.5] exclude the nominal 1",
    ),
    "uniform excludes the nominal": ('delay = {distribution = "uniform", low = 1, high = 2}', "montecarlo.delay"),
    "delay beyond the implementation's": (
        'delay = {distribution = "uniform", low = 0, high = 100}',
        "montecarlo.delay: low, high [0, 100] leave the allowed range [0, 32]",
    ),
    "unknown quantity": ('inertia = {distribution = "uniform", low = 0.8, high = 1.2}', "montecarlo.inertia"),
    "no shaft": ('stiffness = {distribution = "uniform", low = 1, high = 2}', "montecarlo.stiffness"),
    "ratio not positive": ('j_ratio = {distribution = "normal", std = 0.1}', "montecarlo.j_ratio"),
}


@pytest.mark.parametrize("case", BAD)
def test_bad_montecarlo_tables_are_one_line_errors_and_write_nothing(case, tmp_path, capsys):
    line, expected = BAD[case]
    path = _problem_file(tmp_path, SCENARIO + "[montecarlo]\n" + line + "\n")
    out, js = tmp_path / "out", tmp_path / "s.json"
    args = ["montecarlo", str(path), "--design", DESIGN_ARG, "--samples", "10", "--out", str(out), "--json", str(js)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err and "Traceback" not in err
    assert not out.exists() and not js.exists()


@pytest.mark.parametrize(
    "extra, expected",
    [
        (["--limit", "peak_error=-2mrad"], "--limit"),
        (["--limit", "overshoot=2mrad"], "--limit"),
        (["--samples", "0"], "--samples"),
        (["--samples", "1000000000000"], "--samples = 1000000000000 is out of range: allowed integers in [1, 1000"),
        (["--workers", "0"], "--workers"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not both"),
        (["--seed", "-1"], "--seed"),
    ],
)
def test_bad_options_are_one_line_errors_and_write_nothing(extra, expected, tmp_path, capsys):
    path = _problem_file(tmp_path, SCENARIO + VARIED)
    out = tmp_path / "out"
    args = ["montecarlo", str(path), "--design", DESIGN_ARG, "--samples", "10", "--out", str(out), *extra]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err
    assert not out.exists()


def test_order_statistics_are_exact_in_bounded_passes():
    rng = np.random.default_rng(3)
    data = np.concatenate([rng.lognormal(0, 2, 5000), np.full(700, 3.0), [0.0] * 5])
    chunks = np.array_split(rng.permutation(data), 37)
    ranks = [0, 1, 2499, 2500, 5000, len(data) - 1]
    got = order_statistics(lambda: iter(chunks), ranks, bins=16, cap=50)  # forces several narrowing passes
    assert got == {r: float(np.sort(data)[r]) for r in ranks}


KINDS = {
    "sine": ("problems/paper-position.toml", 'scenario = "sine"\nload = {distribution = "log-normal", sigma = 0.2}\n'),
    "step": (
        "problems/paper-position.toml",
        'scenario = "step"\nload_time = {distribution = "uniform", low = -0.05, high = 0.05}\n',
    ),
    "bilateral": (
        "problems/paper-bilateral.toml",
        'scenario = "bilateral"\nkt_ratio = {distribution = "uniform", low = 0.9, high = 1.1}\n',
    ),
    "two-inertia shaft": (
        "problems/two-inertia.toml",
        'stiffness = {distribution = "log-normal", sigma = 0.3, bounds = [10, 100]}\n'
        'damping = {distribution = "uniform", low = 0, high = 1e-3}\n',
    ),
}
SHORT_KINDS = """
[scenario.sine]
duration = 0.2
settle = 0.1
frequencies_hz = [10.0, 50.0]
[scenario.step]
duration = 0.3
start = 0.1
steady = 0.1
[scenario.bilateral]
duration = 0.3
steady = 0.1
"""


@pytest.mark.parametrize("case", KINDS)
def test_every_scenario_kind_runs_and_a_chunk_equals_its_samples_run_alone(case, tmp_path):
    """In process (no cluster): a chunk's batched rows are the samples' single runs, bit for bit."""
    import tomllib

    from dobopt.montecarlo import MonteCarloPlan, run_chunk, run_sample
    from dobopt.problems import parse_problem

    source, varied = KINDS[case]
    data = tomllib.loads(open(source).read())
    data.pop("scenario", None)
    data |= tomllib.loads(SHORT_KINDS + SCENARIO)
    data["montecarlo"] = tomllib.loads('j_ratio = {distribution = "uniform", low = 0.9, high = 1.1}\n' + varied)
    pf = parse_problem(data, source)
    plan = MonteCarloPlan(Loop(pf.problem, "first-order", DESIGN), pf.scenarios.get(pf.montecarlo.scenario),
                          pf.montecarlo, 3, 5)  # fmt: skip
    _, cols = run_chunk(plan, 0)
    assert not cols["diverged"].any() and np.ptp(cols["j_ratio"]) > 0
    for i in range(3):
        runs, _ = run_sample(plan, {k: cols[k][i] for k in plan.names})
        assert cols["peak_error_rad"][i] == max(r.peak_error_rad for _, _, r in runs)
        assert cols["chatter_nm"][i] == max(r.chatter_nm for _, _, r in runs)


def test_from_a_design_json_picks_the_best_or_a_named_design(tmp_path, capsys):
    from dobopt.montecarlo import design_from_json

    path = tmp_path / "d.json"
    designs = [
        {"name": "first-order", "family": "first-order", "params": DESIGN},
        {"name": "conventional", "family": "conventional", "params": {"g_v": 1000.0, "g_dis": 600.0}},
        {"name": "paper-velocity-based", "family": "velocity-based", "params": {}},
    ]
    path.write_text(json.dumps({"best": "first-order", "designs": designs}))
    assert design_from_json(path) == ("first-order", DESIGN)
    assert design_from_json(path, "conventional") == ("conventional", {"g_v": 1000.0, "g_dis": 600.0})
    problem = _problem_file(tmp_path, SCENARIO + VARIED)
    args = ["montecarlo", str(problem), "--from", str(path), "--samples", "4", "--out", str(tmp_path / "o")]
    assert main([*args, "--pick", "paper-velocity-based"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--pick" in err and "conventional" in err
    assert not (tmp_path / "o").exists()
