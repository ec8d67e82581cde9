"""Independent searches in worker processes: the same results as one after another, progress and errors back."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path

import pytest

import dobopt
from dobopt import Problem, Spec, parallel
from dobopt.observers import FAMILIES, nesting_groups
from dobopt.output import json_safe

FAMILIES_HERE = ["first-order", "conventional", "velocity-based"]  # two groups; the slow second-order left out


def _square(x, tick):
    tick(x)
    return x * x, os.getpid()


def _fresh(code: str):
    """What ``code`` (defining ``out``) computes in a fresh interpreter, through JSON.

    A process that has run a numba parallel kernel (an earlier test in this
    worker) never forks (``test_no_fork_where_it_is_unsafe``): the parallel
    paths are run where nothing has.
    """
    script = f"import json, os, dobopt\nfrom dobopt import parallel\n{textwrap.dedent(code)}\nprint(json.dumps(out))"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.splitlines()[-1])


def test_jobs_run_in_other_processes_and_come_back_in_order():
    out = _fresh(
        """
        def job(x, tick):
            tick(x)
            return x * x, os.getpid()
        ticks = []
        res = parallel.run([lambda tick, x=x: job(x, tick) for x in range(5)], 2, ticks.append)
        out = {"results": res, "me": os.getpid(), "ticks": ticks}
        """
    )
    assert [r[0] for r in out["results"]] == [x * x for x in range(5)]
    assert out["me"] not in {r[1] for r in out["results"]}
    assert sorted(out["ticks"]) == list(range(5))


def test_one_worker_runs_the_jobs_here():
    out = parallel.run([lambda tick, x=x: _square(x, tick) for x in range(3)], 1)
    assert {r[1] for r in out} == {os.getpid()}


def test_an_error_in_a_job_is_raised_at_once_and_stops_the_others():
    out = _fresh(
        """
        import time
        def fail(tick):
            raise ValueError("spec.ms = 0.5 is out of range")
        clock = time.perf_counter()
        try:
            parallel.run([lambda tick: time.sleep(60), fail], 2)
        except ValueError as exc:
            import multiprocessing
            out = [str(exc), time.perf_counter() - clock, len(multiprocessing.active_children())]
        """
    )
    assert out[0] == "spec.ms = 0.5 is out of range"
    assert out[1] < 30 and out[2] == 0  # not after the other job's minute; no child left


def test_a_worker_that_dies_is_an_error_not_a_hang():
    out = _fresh(
        """
        import signal
        try:
            parallel.run([lambda tick: os.kill(os.getpid(), signal.SIGKILL), lambda tick: 1], 2)
        except parallel.WorkerDied as exc:
            out = str(exc)
        """
    )
    assert out == "a worker process died (signal 9): killed, or out of memory?"


def test_an_interrupt_stops_every_worker_at_once():
    code = (  # Ctrl-C's own handler: a shell's background job (a CI script's) starts with SIGINT ignored
        "import multiprocessing, os, signal, time\nfrom dobopt import parallel\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "print('ready', flush=True)\n"
        "try:\n    parallel.run([lambda tick: time.sleep(60)] * 4, 2)\n"
        "except KeyboardInterrupt:\n    print('interrupted', len(multiprocessing.active_children()), flush=True)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(1.0)  # the workers are forked and sleeping
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert stdout.split() == ["interrupted", "0"]
    assert "Traceback" not in stderr  # the workers ignore Ctrl-C: no traceback of theirs


@pytest.mark.parametrize("why", ["daemon", "numba threads", "other threads"])
def test_no_fork_where_it_is_unsafe(monkeypatch, why):
    if why == "daemon":
        monkeypatch.setattr(parallel.multiprocessing, "current_process", lambda: types.SimpleNamespace(daemon=True))
    elif why == "numba threads":
        monkeypatch.setitem(sys.modules, "numba.np.ufunc.parallel", types.SimpleNamespace(_is_initialized=True))
    else:
        monkeypatch.setattr(parallel.threading, "active_count", lambda: 2)
    out = parallel.run([lambda tick, x=x: _square(x, tick) for x in range(2)], 2)
    assert {r[1] for r in out} == {os.getpid()}


def test_nested_families_stay_in_one_group():
    groups = nesting_groups(list(FAMILIES))
    assert sorted(n for g in groups for n in g) == sorted(FAMILIES)
    assert ["conventional", "first-order"] in groups  # the contained family first: its optimum is a known design
    assert all(len(g) == 1 for g in groups if "conventional" not in g)
    assert groups[0] in (["second-order"], ["velocity-based"])  # three parameters: the longer searches first


def test_design_in_two_processes_is_the_design_in_one():
    two = _fresh(
        f"""
        stages = []
        r = dobopt.design(dobopt.Problem(), dobopt.Spec(noise_bound_db=-20), {FAMILIES_HERE!r},
                          include_baselines=False, reference=True, workers=2,
                          progress=lambda what, done, total: stages.append([what, done, total]))
        out = {{"designs": [[d.name, str(d.status), d.params, d.evaluation.disturbance_db] for d in r.designs],
               "stages": stages}}
        """
    )
    one = dobopt.design(Problem(), Spec(noise_bound_db=-20), FAMILIES_HERE, include_baselines=False, reference=True)
    assert two["designs"] == [[d.name, str(d.status), d.params, d.evaluation.disturbance_db] for d in one.designs]
    assert [s[1:] for s in two["stages"]] == [[0, 4], [1, 4], [2, 4], [3, 4]]  # as each starts
    # the two groups side by side: each group's families in nesting order, and each family and the reference once
    labels = [s[0] for s in two["stages"]]
    assert sorted(labels) == sorted([*(f"family {n}" for n in FAMILIES_HERE), "reference"])
    assert labels.index("family conventional") < labels.index("family first-order")


def test_rounded_simulated_design_with_baselines_in_two_processes_is_the_design_in_one():
    """Every design rounded and its noise predicted in its own job, the fixed baselines a job: the serial results."""
    code = """
        from dobopt.scenarios import PositionScenario
        from dobopt.output import json_safe
        r = dobopt.design(dobopt.Problem(), dobopt.Spec(noise_bound_db=-20), ["first-order", "conventional"],
                          include_baselines=True, reference=True, digits=4, validation=PositionScenario(),
                          workers=WORKERS)
        out = json_safe({"designs": [{**d.to_dict(), "solve_time_s": None, "stats": None,
                                      "simulation": d.simulation.to_dict() if d.simulation else None}
                                     for d in r.designs],
                         "noise": [n.to_dict() if n is not None else None for n in r.noise]})
        """
    two, one = (_fresh(code.replace("WORKERS", str(w))) for w in (2, 1))
    assert [d["name"] for d in one["designs"]] == [
        "first-order", "conventional", "paper-conventional", "paper-proposed", "paper-butterworth",
        "paper-velocity-based", "pd-only",
    ]  # fmt: skip
    assert two == one
    rounded = [d for d in one["designs"] if d["params"] and d["kind"] != "baseline"]
    assert all(len(f"{v:g}") <= 8 for d in rounded for v in d["params"].values())  # short parameters: rounded
    assert sum(n is not None for n in one["noise"]) >= 5 and one["designs"][0]["simulation"] is not None


def test_a_standby_gets_ready_in_another_process_and_runs_the_call_there(tmp_path):
    go = tmp_path / "go"
    out = _fresh(
        f"""
        import time
        def prepare():  # waits for the parent: a standby that waited for prepare() would time out here
            for _ in range(600):
                if os.path.exists({str(go)!r}):
                    break
                time.sleep(0.05)
            else:
                raise TimeoutError("the parent waited for prepare()")
            os.environ["READY"] = "yes"  # in the child: the parent's environment stays as it was
        def ready():
            return os.environ.get("READY"), os.getpid()
        with parallel.standby(prepare) as call:
            open({str(go)!r}, "w").close()
            there, pid = call(ready)
        out = {{"me": os.getpid(), "pid": pid, "there": there, "here": os.environ.get("READY")}}
        """
    )
    assert out["pid"] != out["me"]
    assert out["there"] == "yes" and out["here"] is None


def test_a_standby_raises_its_error_here_and_a_dead_one_is_worker_died():
    out = _fresh(
        """
        import multiprocessing, signal
        fork = multiprocessing.get_context("fork")
        made, process = [], fork.Process
        fork.Process = lambda *a, **k: made.append(process(*a, **k)) or made[-1]
        class Odd(Exception):  # pickles, but cannot be rebuilt from its pickle
            def __init__(self, a, b):
                super().__init__(f"{a} {b}")
        def odd():
            raise Odd("no", "rebuild")
        out = []
        with parallel.standby(lambda: None) as call:
            try:
                call(int, "sixty")
            except ValueError as exc:
                out.append(str(exc))
            try:
                call(os.getpid)
            except RuntimeError as exc:
                out.append(str(exc))
        with parallel.standby(lambda: None) as call:
            try:
                call(odd)
            except RuntimeError as exc:
                out.append(str(exc))
        with parallel.standby(lambda: 1 / 0) as call:  # a failed warm-up: the call still runs there
            out.append(call(os.getpid) != os.getpid())
        with parallel.standby(lambda: os.kill(os.getpid(), signal.SIGKILL)) as call:
            made[-1].join()  # gone before the call: it runs here
            out.append(call(os.getpid) == os.getpid())
        with parallel.standby(lambda: None):
            pass  # no call: the child sees the pipe close and ends by itself
        out.append([p.exitcode for p in made])
        out.append(len(multiprocessing.active_children()))
        """
    )
    assert out == [
        "invalid literal for int() with base 10: 'sixty'",
        "standby: call may be used once",
        "standby: Odd: no rebuild",
        True,
        True,
        [0, 0, 0, -9, 0],
        0,
    ]


def test_a_standby_whose_parent_is_killed_ends_by_itself(tmp_path):
    pid_file = tmp_path / "child"
    code = (
        "import os, time\nfrom dobopt import parallel\n"
        f"prepare = lambda: open({str(pid_file)!r}, 'w').write(str(os.getpid()))\n"
        "with parallel.standby(prepare):\n    time.sleep(600)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", code])
    for _ in range(600):  # a guard against a hang, not a measured time
        if pid_file.exists() and pid_file.read_text():
            break
        time.sleep(0.05)
    child = int(pid_file.read_text())
    parent.kill()
    parent.wait()
    for _ in range(600):
        stat = Path(f"/proc/{child}/stat")
        if not stat.exists() or stat.read_text().split(") ")[-1].startswith("Z"):  # gone, or a zombie: ended
            break
        time.sleep(0.05)
    else:
        os.kill(child, signal.SIGKILL)
        pytest.fail("the standby child outlived its killed parent")


def test_what_does_not_pickle_is_run_here():
    """A job's result or a standby's call that does not pickle (a python-control plant in a design) runs here."""
    out = _fresh(
        """
        def job(tick):
            return (lambda: os.getpid()), os.getpid()  # a lambda does not pickle
        res = parallel.run([job, lambda tick: os.getpid()], 2)
        with parallel.standby(lambda: None) as call:
            here = call(lambda f: f(), os.getpid)
        out = {"me": os.getpid(), "job": [res[0][0](), res[0][1]], "other": res[1], "here": here}
        """
    )
    assert out["job"] == [out["me"], out["me"]]  # run again here, after the child's result would not pickle
    assert out["other"] != out["me"] and out["here"] == out["me"]


def test_design_of_a_python_control_plant_in_two_processes_is_the_design_in_one():
    code = """
        import control
        from dobopt.scenarios import PositionScenario
        plant = control.tf([1.0], [2.72e-5, 1e-4, 0.0])  # the design's problem holds it: it does not pickle
        r = dobopt.design(dobopt.Problem(), dobopt.Spec(noise_bound_db=-20), ["conventional"], include_baselines=False,
                          reference=True, plant=plant, validation=PositionScenario(), workers=WORKERS)
        out = [[d.name, str(d.status), d.params, d.evaluation.disturbance_db, d.simulation.peak_error_rad]
               for d in r.designs]
        """
    two, one = (_fresh(code.replace("WORKERS", str(w))) for w in (2, 1))
    assert two == one


def test_a_standby_without_preparation_or_fork_runs_here(monkeypatch):
    with parallel.standby(None) as call:
        assert call(os.getpid) == os.getpid()
    monkeypatch.setattr(parallel.threading, "active_count", lambda: 2)
    with parallel.standby(lambda: None) as call:
        assert call(os.getpid) == os.getpid()


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled ahead", "numba"])
def test_design_simulated_beside_is_the_design_simulated_here(compiled):
    """With workers, this process never loads numba: the kernel compiled ahead of time or a standby child simulates.

    Without the compiled module (as where it cannot be built), numba gets ready in a standby child and
    simulates there.
    """
    from dobopt import ahead

    assert ahead.kernel() is not None  # built, so that both paths are taken
    code = """
        import sys
        import dobopt.ahead
        if not COMPILED:  # as where the module cannot be built
            dobopt.ahead.compiled = dobopt.ahead.kernel = lambda: None
        from dobopt.scenarios import PositionScenario
        r = dobopt.design(dobopt.Problem(), dobopt.Spec(noise_bound_db=-20), ["conventional"],
                          include_baselines=False, validation=PositionScenario(), workers=WORKERS)
        d = r.designs[0]
        out = {"sim": d.simulation.to_dict() if hasattr(d.simulation, "to_dict") else repr(d.simulation),
               "noise": repr(r.noise), "numba here": "numba" in sys.modules}
        """
    code = code.replace("COMPILED", str(compiled))
    two, one = (_fresh(code.replace("WORKERS", str(w))) for w in (2, 1))
    assert two["numba here"] is False and one["numba here"] is not compiled
    assert two["sim"] == one["sim"] and two["noise"] == one["noise"]


def test_tradeoff_in_two_processes_is_the_tradeoff_in_one():
    two = _fresh(
        f"""
        from dobopt.output import json_safe
        ticks = []
        t = dobopt.tradeoff(dobopt.Problem(), dobopt.Spec(), "-30dB,-20dB", {FAMILIES_HERE!r},
                            workers=2, progress=lambda *a: ticks.append(list(a)))
        out = {{"tradeoff": json_safe(t.to_dict(timing=False)), "ticks": ticks}}
        """
    )
    one = dobopt.tradeoff(Problem(), Spec(), "-30dB,-20dB", FAMILIES_HERE)
    assert two["tradeoff"] == json.loads(json.dumps(json_safe(one.to_dict(timing=False))))
    assert two["ticks"] == [[k, 6] for k in range(1, 7)]


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, 10**6])
def test_bad_workers_name_the_argument(bad):
    with pytest.raises(ValueError, match="workers"):
        parallel.run([lambda tick: 1], bad)


def test_serial_stages_name_what_is_being_solved():
    stages = []
    dobopt.design(Problem(), Spec(noise_bound_db=-20), ["first-order", "conventional"], include_baselines=False,
                  reference=True, progress=lambda what, done, total: stages.append((what, done, total)))  # fmt: skip
    assert stages == [("family conventional", 0, 3), ("family first-order", 1, 3), ("reference", 2, 3)]


def test_cli_bad_workers_is_one_line_and_exit_2():
    cmd = [sys.executable, "-m", "dobopt.cli", "design", "--noise-bound", "-20dB", "--workers", "0"]
    out = subprocess.run(cmd, capture_output=True, text=True)
    assert out.returncode == 2
    line = "dobopt: error: --workers = 0 is out of range: allowed integers in [1, 256]"
    assert out.stderr.strip().splitlines() == [line]


def test_cli_dead_worker_is_one_line_and_exit_3(monkeypatch, capsys):
    from dobopt import cli, designs

    def dies(*args, **kwargs):
        raise parallel.WorkerDied("a worker process died (signal 9): killed, or out of memory?")

    monkeypatch.setattr(designs, "design", dies)
    assert cli.main(["design", "--noise-bound", "-20dB", "--no-simulation", "-q"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dobopt: error: a worker process died (signal 9): killed, or out of memory?"]


def test_a_worker_s_error_carries_its_own_traceback():
    """Re-raised in the parent, a child's exception would show only the parent's frames; a note has the child's."""
    out = _fresh(
        """
        def bad(tick):
            return {}["missing"]
        try:
            parallel.run([bad, bad], 2)
        except KeyError as exc:
            out = {"notes": getattr(exc, "__notes__", []), "here": os.getpid()}
        """
    )
    notes = "\n".join(out["notes"])
    assert "raised in job" in notes and ", in bad" in notes  # the child's frame (the script has no source lines)


def test_when_idle_forks_its_standby_once_a_worker_of_a_run_has_no_job_left(tmp_path):
    """The standby starts while the run's last job still runs (that job waits for it), not before the run."""
    flag = tmp_path / "prepared"
    out = _fresh(
        f"""
        import time
        def prepare():
            open({str(flag)!r}, "w").close()
            os.environ["READY"] = "yes"  # in the child only
        def quick(tick):
            return "quick"
        def last(tick):  # ends only once the standby has prepared, i.e. was forked during this run
            for _ in range(600):
                if os.path.exists({str(flag)!r}):
                    return "last"
                time.sleep(0.05)
            raise TimeoutError("the standby did not start while a worker was idle")
        def ready():
            return os.environ.get("READY"), os.getpid()
        with parallel.when_idle(prepare) as call:
            before = os.path.exists({str(flag)!r})
            done = parallel.run([last, quick], workers=2)
            result = call.start(ready)  # sent; the answer is read below
            there, pid = result()
            here = call.here
        out = {{"before": before, "done": done, "pid": pid, "me": os.getpid(), "there": there, "here": here,
                "mine": os.environ.get("READY")}}
        """
    )
    assert out["before"] is False and out["done"] == ["last", "quick"]
    assert out["pid"] != out["me"] and out["there"] == "yes" and out["mine"] is None and out["here"] is False


def test_when_idle_without_a_run_forks_at_the_call_and_without_preparation_runs_here():
    out = _fresh(
        """
        def prepare():
            os.environ["READY"] = "yes"
        def ready():
            return os.environ.get("READY"), os.getpid()
        with parallel.when_idle(prepare) as call:
            there, pid = call(ready)
        with parallel.when_idle(None) as call:
            here, here_pid = call.start(ready)(), call.here
        out = {"pid": pid, "me": os.getpid(), "there": there, "here": [here[0], here[1], here_pid]}
        """
    )
    assert out["pid"] != out["me"] and out["there"] == "yes"
    assert out["here"] == [None, out["me"], True]
