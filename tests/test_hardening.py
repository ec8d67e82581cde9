"""Issue 15, items 3-7: bad input and misuse end in one named line, before any work.

The reproducers of the issue are fixtures here; the property-based suite at
the end generates CLI arguments, problem-file fields and library calls and
checks the contract: exit status 2, one line naming the field, no traceback,
nothing written, and no optimisation or simulation started.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import stat
import tempfile
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dobopt
import dobopt.bound
import dobopt.designs
import dobopt.report
import dobopt.tradeoff
from dobopt import Implementation, Loop, Nominal, Outer, Plant, Problem, Spec, load_problem, spec_from_settings
from dobopt.bilateral import BilateralScenario, simulate_bilateral
from dobopt.cli import main
from dobopt.loop import ControllerLoop
from dobopt.robust import RobustSet
from dobopt.scenarios import PositionScenario, SineScenario, StepScenario
from dobopt.simulate import Scenario, simulate

DESIGN = "first-order:g_v=500,g_dis=1000"


class WorkStarted(AssertionError):
    """An optimisation or a sweep began although the input was bad."""


def _refuse(*args, **kwargs):
    raise WorkStarted("the command started computing before rejecting its input")


@contextlib.contextmanager
def no_work():
    """Any optimisation, sweep or report computation fails the test: errors must come first."""
    with pytest.MonkeyPatch.context() as mp:
        for module, name in (
            (dobopt.designs, "design"),
            (dobopt.designs, "optimise"),
            (dobopt.tradeoff, "tradeoff"),
            (dobopt.report, "design"),  # the report module's own names
            (dobopt.report, "tradeoff"),
        ):
            mp.setattr(module, name, _refuse)
        yield


def run(argv) -> tuple[int, str, str]:
    """``dobopt`` in-process: (status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def assert_refused(argv, *names: str) -> str:
    """Exit 2 with one line naming every one of ``names``; nothing computed. Returns the line."""
    with no_work():
        code, out, err = run(argv)
    assert code == 2, (argv, code, out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("dobopt: error: "), err
    assert "Traceback" not in err
    for n in names:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def write_toml(directory: Path, text: str | bytes, name: str = "p.toml") -> Path:
    path = directory / name
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


# -- item 3: output paths ----------------------------------------------------------


def _unwritable_dir(tmp_path: Path) -> Path:
    """A directory no file can be made in: /sys for root (who ignores modes), a read-only one otherwise."""
    if os.geteuid() == 0:
        if not Path("/sys/kernel").is_dir():
            pytest.skip("no read-only directory available to root")
        return Path("/sys/kernel")
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    return d


@pytest.mark.parametrize(
    "argv, option",
    [
        (["design", "--noise-bound", "-20dB", "--json"], "--json"),
        (["tradeoff", "--json"], "--json"),
        (["bound", "--noise-bound", "-20dB", "--json"], "--json"),
        (["simulate", "--design", DESIGN, "--json"], "--json"),
        (["simulate", "--design", DESIGN, "--save-series"], "--save-series"),
        (["export", "--design", DESIGN, "-o"], "--output"),
    ],
)
def test_unwritable_output_is_refused_before_the_work(tmp_path, argv, option):
    target = _unwritable_dir(tmp_path) / "out.json"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dobopt.scenarios.PositionScenario, "run", _refuse)
        line = assert_refused([*argv, target], option, "cannot write")
    assert not target.exists(), line


def test_unwritable_report_directory_is_refused_before_the_work(tmp_path):
    target = _unwritable_dir(tmp_path) / "report"
    assert_refused(["report", "--noise-bound", "-20dB", "--out", target], "--out", "cannot write")
    assert not target.exists()


def test_export_writes_through_a_symlink_to_its_target(tmp_path):
    real = tmp_path / "real" / "dob.h"
    real.parent.mkdir()
    real.write_text("old\n")
    real.chmod(0o640)
    link = tmp_path / "dob.h"
    link.symlink_to(real)
    code, out, err = run(["export", "--design", DESIGN, "--format", "c", "-o", link])
    assert (code, out, err) == (0, "", "")
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert "dobopt_step" in real.read_text()
    assert stat.S_IMODE(real.stat().st_mode) == 0o640  # the file keeps its permissions
    assert sorted(p.name for p in real.parent.iterdir()) == ["dob.h"]  # no temporary left


def test_a_dangling_symlink_creates_its_target(tmp_path):
    real = tmp_path / "new.json"
    link = tmp_path / "link.json"
    link.symlink_to(real)
    assert run(["export", "--design", DESIGN, "-o", link])[0] == 0
    assert link.is_symlink() and json.loads(real.read_text())["format"] == "dobopt-firmware-export"


def test_export_refuses_non_regular_files(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert_refused(["export", "--design", DESIGN, "-o", fifo], "--output", "not a regular file")
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    if Path("/dev/null").exists():
        assert_refused(["export", "--design", DESIGN, "-o", "/dev/null"], "--output", "not a regular file")
        assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    assert_refused(["export", "--design", DESIGN, "-o", loop], "--output", "symlink loop")


@pytest.mark.parametrize("option", ["-o", "--output"])
def test_export_to_an_empty_name_is_an_error(option):
    with no_work():
        code, out, err = run(["export", "--design", DESIGN, option, ""])
    assert code == 2 and out == "" and "--output ''" in err


def test_report_never_replaces_the_current_directory(tmp_path, monkeypatch):
    here = tmp_path / "here"
    here.mkdir()
    inode = here.stat().st_ino
    monkeypatch.chdir(here)
    for out in (".", str(here), "..", "./"):
        assert_refused(["report", "--noise-bound", "-20dB", "--out", out], "--out", "current directory")
    assert here.stat().st_ino == inode and list(here.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["here"]


def test_json_to_an_empty_name_or_a_directory_is_an_error(tmp_path):
    assert_refused(["design", "--noise-bound", "-20dB", "--json", ""], "--json ''")
    assert_refused(["design", "--noise-bound", "-20dB", "--json", tmp_path], "--json", "is a directory")
    assert_refused(["tradeoff", "--json", tmp_path / "missing" / "x.json"], "--json", "does not exist")


# -- item 4: extreme in-range values -----------------------------------------------

EXTREME_FILES = [
    ("[implementation]\nts = 1e-300", "implementation.ts"),
    ("[scenario.position]\nduration = 1e308", "scenario.position.duration"),
    ("[implementation]\ndelay = 9223372036854775807", "implementation.delay"),
    ("robust = []", "robust"),
    ("[plant]\nkt = 1e308", "plant.kt"),
    ("[plant]\ncurrent_lag = 1e-300", "plant.current_lag"),
]


@pytest.mark.parametrize("text, field", EXTREME_FILES)
def test_extreme_file_values_are_named(tmp_path, text, field):
    path = write_toml(tmp_path, text)
    assert_refused(["design", path, "--noise-bound", "-20dB", "--json", tmp_path / "o.json"], field, "p.toml")
    assert not (tmp_path / "o.json").exists()


@pytest.mark.parametrize(
    "argv, field",
    [
        (["design", "--noise-bound", "-20dB", "--pole-radius", "1e-300"], "pole_radius"),
        (["tradeoff", "--noise-bounds=-1e999:0:1"], "noise_bounds"),
        (["design", "--noise-bound", "1e999"], "noise_bound"),
        (["design", "--noise-bound", "-20dB", "--ms", "1e300dB"], "ms"),
        (["design", "--noise-bound", "-20dB", "--gain-margin", "1e300dB"], "gain_margin"),
    ],
)
def test_extreme_arguments_are_named(argv, field):
    assert_refused(argv, field, "allowed")


# -- item 5: limits on the amount of work ------------------------------------------


@pytest.mark.parametrize(
    "text, scenario, field, allowed",
    [
        ("[implementation]\ndelay = 1000000", "position", "implementation.delay", "[0, 32]"),
        ("[implementation]\ndelay = 300", "position", "implementation.delay", "[0, 32]"),
        ("[scenario.position]\nduration = 1e6", "position", "scenario.position.duration", "(0, 2000] s"),
        ("[scenario.sine]\nduration = 1e6", "sine", "scenario.sine.duration", "(0, 2000] s"),
        ("[scenario.bilateral]\nsubsteps = 1000", "bilateral", "scenario.bilateral.substeps", "[1, 100]"),
        (
            "[scenario.position]\nerror_window = [7.0, 7.0001]",
            "position",
            "scenario.position.error_window = [7, 7.0001] s holds no sample",
            "at least 0.0002 s long",
        ),
        ("[scenario.bilateral]\nduration = 500", "bilateral", "scenario.bilateral.duration", "(0, 200] s"),
        ("[scenario.bilateral]\nwindow = 10.0", "bilateral", "scenario.bilateral.window", "after the earliest contact"),
        ("[scenario.bilateral]\ng_reac = 1e9", "bilateral", "scenario.bilateral.g_reac", "Nyquist frequency 15708.0"),
        (
            "[scenario.sine]\nfrequencies_hz = [" + "10.0, " * 101 + "]",
            "sine",
            "scenario.sine.frequencies_hz",
            "allowed 1 to 100",
        ),
    ],
)
def test_work_limits_are_stated_as_ranges(tmp_path, text, scenario, field, allowed):
    path = write_toml(tmp_path, text)
    assert_refused(["design", path, "--noise-bound", "-20dB"], field, allowed)
    assert_refused(["simulate", path, "--design", DESIGN, "--scenario", scenario], field, allowed)


def test_default_scenarios_too_long_for_a_fast_sampler_fail_only_when_run(tmp_path):
    # 10 s of position control: 1e8 samples (the band starts at 10 rad/s: w*ts >= 1e-6, what the loop resolves)
    path = write_toml(tmp_path, '[implementation]\nts = 1e-7\n[spec]\ndisturbance_band = "10rad/s:100rad/s"')
    assert load_problem(path).problem.implementation.ts == 1e-7
    assert_refused(["design", path, "--noise-bound", "-20dB"], "scenario.position.duration", "(0, 1] s")


@pytest.mark.parametrize(
    "argv, option",
    [
        (["tradeoff", "--limit-n", "1000"], "--limit-n"),
        (["report", "--noise-bound", "-20dB", "--limit-n", "1000", "--out", "{tmp}/r"], "--limit-n"),
        (["design", "--noise-bound", "-20dB", "--bound", "1000"], "--bound"),
        (["bound", "--noise-bound", "-20dB", "--n", "8,1000"], "--n"),
    ],
)
def test_fir_lengths_are_capped(tmp_path, argv, option):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert_refused(argv, option, "allowed integers in [1, 256]")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "argv, words",
    [
        (["tradeoff", "--noise-bounds=-20dB:-10dB:5dB", "--chatter-bounds=1mNm:50mNm:3"], ["not both"]),
        (
            ["design", "--noise-bound", "-20dB", "--disturbance-band=0.001rad/s:100rad/s"],
            ["disturbance_band lower edge 0.001 rad/s", ">= 0.005 rad/s"],
        ),
        (["design", "--noise-bound", "-20dB", "--noise-band=1e-6rad/s:1rad/s"], ["noise_band lower edge", "0.005"]),
    ],
)
def test_options_that_cannot_both_apply_or_cannot_be_evaluated(argv, words):
    """Before: the chatter sweep dropped --noise-bounds silently; a band reaching 0.001 rad/s made every family
    'infeasible ... even without the noise bound' (the sampled response is 0/0 there)."""
    assert_refused(argv, *words)


def test_bounds_name_a_parameter_of_some_family_and_apply_to_the_families_that_have_it(tmp_path, capsys):
    path = write_toml(tmp_path, '[bounds]\ng_vv = ["10rad/s", "5000rad/s"]\n')
    assert_refused(["design", path, "--noise-bound", "-20dB"], "bounds.g_vv", "no family has", "g_v, g_dis, k1")
    # a box for second-order's k1 while only conventional is designed or swept: not an error (it was)
    path = write_toml(tmp_path, "[bounds]\nk1 = [1, 1e6]\n", "k1.toml")
    assert main(["design", str(path), "--noise-bound", "-20dB", "--family", "conventional", "--no-simulation"]) == 0
    assert main(["tradeoff", str(path), "--noise-bounds=-20dB:-10dB:10dB", "--family", "conventional"]) == 0
    assert "conventional dB" in capsys.readouterr().out


def test_library_work_limits():
    with pytest.raises(ValueError, match=r"limit_n .*\[1, 256\]"):
        dobopt.report.build_report(None, Spec(), limit_n=1000)
    with pytest.raises(ValueError, match=r"^n = 1000 .*\[1, 256\]"):
        dobopt.bound.bound(Problem(), Spec(), n=1000)
    loop = Loop(Problem(), "first-order", {"g_v": 500.0, "g_dis": 1000.0})
    with pytest.raises(ValueError, match=r"scenario\.steps .*\[1, 10000000\]"):
        Scenario(loop, 10**8)


def _traced_peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_simulator_memory_does_not_grow_with_the_steps():
    loop = Loop(Problem(), "first-order", {"g_v": 500.0, "g_dis": 1000.0})
    simulate([Scenario(loop, 10)])  # compile outside the measurement
    steps = 1_000_000  # one float array of this length is 8 MB
    peak = _traced_peak(lambda: simulate([Scenario(loop, steps)]))
    assert peak < 1_000_000, peak
    peak_series = _traced_peak(lambda: simulate([Scenario(loop, steps)], series=[0]))
    assert peak_series > 5 * 8 * steps  # a series is asked for: it is allocated


def test_bilateral_memory_does_not_grow_with_the_steps():
    pf = load_problem(Path(__file__).parent.parent / "problems" / "paper-bilateral.toml")
    loop = Loop(pf.problem, "first-order", {"g_v": 500.0, "g_dis": 1000.0})
    sc = BilateralScenario(duration=200.0, substeps=1)  # 1e6 samples
    simulate_bilateral([loop], BilateralScenario(substeps=1))  # compile outside the measurement
    assert _traced_peak(lambda: simulate_bilateral([loop], sc)) < 1_000_000


# -- item 6: errors that name the field --------------------------------------------


@pytest.mark.parametrize(
    "text, names",
    [
        ('[scenario.position]\nload_start = "7"', ["scenario.position.load_start"]),
        ('[scenario.position]\nerror_window = [7.0, "8"]', ["scenario.position.error_window"]),
        ("[scenario.position]\nerror_window = [7.0]", ["scenario.position.error_window"]),
        ("[scenario.position]\nchatter_window = 1.0", ["scenario.position.chatter_window"]),
        ("[scenario.sine]\nfrequencies_hz = [[10.0]]", ["scenario.sine.frequencies_hz"]),
        ("[scenario.step]\nload = []", ["scenario.step.load"]),
        ("[scenario]\nvalidate = []", ["scenario.validate"]),
        ('[scenario.bilateral]\ninitial_velocity = "fast"', ["scenario.bilateral.initial_velocity"]),
        ("[scenario.bilateral]\ncontroller = 1", ["scenario.bilateral.controller"]),
        ('[robust]\nj_ratio = [0.5, "2"]', ["robust.j_ratio"]),
        ("[robust]\nj_ratio = 0.5", ["robust.j_ratio"]),
        ("[robust]\nkt_ratio = [0.9]", ["robust.kt_ratio"]),
        ("[robust]\nsamples = [3]", ["robust.samples"]),
        ('[spec]\nnoise_channel = ""', ["noise_channel", "position, torque"]),
        ("[spec]\nnoise_channel = []", ["noise_channel", "position, torque"]),
        ("[scenario.position]\nload_start = true", ["scenario.position.load_start", "not a number"]),
        ("[scenario.step]\nstart = false", ["scenario.step.start", "not a number"]),
        ("[scenario.sine]\nsettle = true", ["scenario.sine.settle", "not a number"]),
        ("[scenario.bilateral]\nstep_time = true", ["scenario.bilateral.step_time", "not a number"]),
        ('[implementation]\nmethod = ["tustin"]', ["implementation.method"]),
        ("[implementation]\ncounts_per_rev = 2000.0", ["implementation.counts_per_rev = 2000.0 is not an integer"]),
        ("[implementation]\ndelay = true", ["implementation.delay = True is not an integer", "[0, 32]"]),
    ],
)
def test_wrongly_typed_values_name_the_field(tmp_path, text, names):
    assert_refused(["design", write_toml(tmp_path, text), "--noise-bound", "-20dB"], *names)


def test_a_non_utf8_problem_file_is_named(tmp_path):
    path = write_toml(tmp_path, b"\xff\xfe[plant]\n", "latin.toml")
    assert_refused(["design", path, "--noise-bound", "-20dB"], "latin.toml", "not UTF-8", "0xff")


# -- item 7: library misuse ----------------------------------------------------------

LOOP_PARAMS = {"g_v": 500.0, "g_dis": 1000.0}
VELOCITY_1E300 = {"g_v": 1e3, "g_disv": 1e2, "d": 1e300}  # d had no upper limit: numpy's "infs or NaNs" error


@pytest.mark.parametrize(
    "call, error, name",
    [
        (lambda: Loop(Problem(), 5, LOOP_PARAMS), TypeError, "family"),
        (lambda: Loop("x", "first-order", LOOP_PARAMS), TypeError, "problem"),
        (lambda: Loop(Problem(), "first-order", [500.0, 1000.0]), TypeError, "params"),
        (lambda: Loop(Problem(), "first-order", LOOP_PARAMS, discrete="yes"), TypeError, "discrete"),
        (lambda: simulate(["x"]), TypeError, "scenarios[0]"),
        (lambda: simulate("x"), TypeError, "scenarios[0]"),
        (lambda: simulate(5), TypeError, "scenarios"),
        (lambda: Spec(noise_band=(3000,)), ValueError, "noise_band"),
        (lambda: Spec(disturbance_band=1.0), ValueError, "disturbance_band"),
        (lambda: Spec(bounds={"g_v": 10.0}), ValueError, "bounds.g_v"),
        (lambda: Spec(bounds=[("g_v", 1, 2)]), TypeError, "bounds"),
        (lambda: spec_from_settings(5), TypeError, "settings"),
        (lambda: load_problem(5), TypeError, "path"),
        (lambda: RobustSet(j_ratio=0.5), ValueError, "robust.j_ratio"),
        (lambda: RobustSet(plants=5), TypeError, "robust.plants"),
        (lambda: dobopt.get_family(["first-order"]), TypeError, "family"),
        (lambda: dobopt.problems.parse_problem([]), TypeError, "data"),
        (lambda: Loop(Problem(), "first-order", LOOP_PARAMS).response(0.0), ValueError, "omega must be finite and > 0"),
        (lambda: Loop(Problem(), "first-order", LOOP_PARAMS).response("100rad/s"), TypeError, "omega must be"),
        (lambda: Loop(Problem(), "velocity-based", VELOCITY_1E300), ValueError, "velocity-based.d = 1e+300"),
        (lambda: dobopt.design(families="conventional"), TypeError, "families must be a list of family names"),
        (lambda: dobopt.design(families=["conventional"], robust="x"), TypeError, "robust must be"),
        (lambda: dobopt.design(families=["conventional"], settings="x"), TypeError, "settings must be"),
    ],
)
def test_library_misuse_names_the_argument(call, error, name):
    with pytest.raises(error) as info:
        call()
    assert name in str(info.value)


def test_simulate_checks_series_and_chunk():
    sc = Scenario(Loop(Problem(), "first-order", LOOP_PARAMS), 10)
    with pytest.raises(ValueError, match=r"series index = 3 .*\[0, 0\]"):
        simulate([sc], series=[3])
    with pytest.raises(ValueError, match=r"chunk = 0"):
        simulate([sc], chunk=0)


@pytest.mark.parametrize(
    "call, name",
    [
        pytest.param(
            lambda: dobopt.design(problem="x"),
            "problem",
        ),
        pytest.param(
            lambda: dobopt.evaluate(Loop(Problem(), "first-order", LOOP_PARAMS), "x"),
            "spec",
        ),
        pytest.param(
            lambda: dobopt.evaluate(Loop(Problem(), "first-order", LOOP_PARAMS), Spec(), points=0),
            "points",
        ),
        pytest.param(
            lambda: dobopt.optimise(Problem(), "first-order", Spec(), fixed={"g_v": -1}),
            "fixed",
        ),
    ],
)
def test_library_misuse_in_the_optimisation_core(call, name):
    with pytest.raises((TypeError, ValueError)) as info:
        call()
    assert name in str(info.value)


# -- the property-based suite ----------------------------------------------------------
#
# Generated bad input: the value is always outside what the field takes, so a
# case that got past validation would start the work and fail on ``no_work``.

SEEDED = settings(
    derandomize=True,
    max_examples=300,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

JUNK = st.one_of(
    st.booleans(),
    st.text(alphabet="xyzq !#", max_size=8),  # never a number, nor inf or nan
    st.lists(st.integers(-5, 5), max_size=3),
    st.dictionaries(st.sampled_from("ab"), st.integers(0, 3), max_size=2),
)
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])


def outside(lo: float, hi: float, zero: bool = False):
    """Finite floats below ``lo`` or above ``hi`` (never 0 if 0 is allowed)."""
    below = st.floats(max_value=lo, exclude_max=True, allow_nan=False, allow_infinity=False)
    above = st.floats(min_value=hi, exclude_min=True, allow_nan=False, allow_infinity=False)
    if zero:
        below = below.filter(lambda x: x != 0)
    return st.one_of(below, above)


def bad_number(lo=-math.inf, hi=math.inf, zero=False):
    parts = [JUNK, NON_FINITE]
    if math.isfinite(lo) or math.isfinite(hi):
        parts.append(outside(lo, hi, zero))
    return st.one_of(*parts)


def bad_int(lo: int, hi: int):
    return st.one_of(
        JUNK,
        st.integers(max_value=lo - 1).filter(lambda n: n >= -(2**63)),
        st.integers(min_value=hi + 1, max_value=2**63 - 1),
        st.floats(allow_nan=False, allow_infinity=False).filter(lambda x: x != int(x)),
    )


def bad_choice(allowed):
    return st.one_of(
        st.booleans(),
        st.integers(),
        st.lists(st.sampled_from(allowed), max_size=2),
        st.text(max_size=10).filter(lambda t: t not in allowed),
    )


def bad_pair():
    return st.one_of(
        st.booleans(),
        st.floats(),
        st.text(max_size=5),
        st.lists(st.floats(0.5, 2.0), max_size=4).filter(lambda v: len(v) != 2),
        st.tuples(st.floats(0.5, 2.0), st.text(max_size=3)).map(list),
    )


PHYS = (1e-12, 1e12)
# (table, key, bad values, names the message must hold)
FILE_FIELDS = [
    ("plant", "j", bad_number(*PHYS)),
    ("plant", "kt", bad_number(*PHYS)),
    ("plant", "b", bad_number(*PHYS, zero=True)),
    ("plant", "current_lag", bad_number(*PHYS, zero=True)),
    ("plant", "model", bad_choice(["inertia", "two-inertia"])),
    ("nominal", "jn", bad_number(*PHYS)),
    ("nominal", "ktn", bad_number(*PHYS)),
    ("controller", "kp", bad_number(*PHYS)),
    ("controller", "kv", bad_number(*PHYS, zero=True)),
    ("implementation", "ts", bad_number(1e-7, 0.1)),
    ("implementation", "delay", bad_int(0, 32)),
    ("implementation", "counts_per_rev", bad_int(1, 2**32)),
    ("implementation", "method", bad_choice(["tustin", "backward"])),
    ("implementation", "dob_input", bad_choice(["current", "previous"])),
    ("implementation", "torque_limit", st.one_of(JUNK, st.just(math.nan), st.floats(max_value=0))),
    ("scenario.position", "duration", bad_number(0, 2000).filter(lambda v: not isinstance(v, float) or v != 0)),
    ("scenario.position", "load", bad_number()),
    ("scenario.position", "omega", bad_number()),
    ("scenario.position", "load_start", st.one_of(JUNK, NON_FINITE, st.floats(max_value=0, exclude_max=True))),
    ("scenario.position", "error_window", bad_pair()),
    (
        "scenario.sine",
        "frequencies_hz",
        st.one_of(
            st.booleans(), st.floats(), st.just([]), st.lists(st.one_of(JUNK, NON_FINITE), min_size=1, max_size=2)
        ),
    ),
    ("scenario.sine", "settle", st.one_of(JUNK, NON_FINITE, st.floats(max_value=0, exclude_max=True))),
    ("scenario.step", "steady", bad_number(0, 1.5).filter(lambda v: not isinstance(v, float) or v != 0)),
    ("scenario.bilateral", "substeps", bad_int(1, 100)),
    ("scenario.bilateral", "controller", st.one_of(st.integers(), st.text(max_size=4), st.floats())),
    ("scenario.bilateral", "kf", st.one_of(JUNK, NON_FINITE, st.floats(max_value=0, exclude_max=True))),
    ("robust", "j_ratio", bad_pair()),
    ("robust", "samples", bad_int(1, 20)),
    ("spec", "noise_bound", st.one_of(bad_number(-400, 400), st.text(alphabet="xyz!#", max_size=5))),
    ("spec", "ms", st.one_of(JUNK, NON_FINITE, st.floats(max_value=1.0, allow_nan=False))),
    ("spec", "noise_channel", bad_choice(["position", "torque"])),
    ("spec", "pole_radius", bad_number(1e-3, 1.0)),
    ("spec", "phase_margin", bad_number(0, 90)),
]


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):  # a TOML basic string: JSON's escapes, and DEL escaped too
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + "}"


@SEEDED
@given(
    case=st.sampled_from(range(len(FILE_FIELDS))).flatmap(
        lambda i: st.tuples(st.just(FILE_FIELDS[i][:2]), FILE_FIELDS[i][2])
    )
)
def test_generated_problem_file_fields(case):
    (table, key), value = case
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        path = write_toml(d, f"[{table}]\n{key} = {toml_value(value)}\n")
        out = d / "out.json"
        # a relation between fields (load_start <= load_end) is named with its scenario: "scenario.position: need"
        relation = table.startswith("scenario") and key in ("load_start", "settle", "steady")
        names = [key] if table == "spec" else [table, key] if relation else [f"{table}.{key}"]
        assert_refused(["design", path, "--noise-bound", "-20dB", "--json", out], "p.toml", *names)
        assert sorted(p.name for p in d.iterdir()) == ["p.toml"]


DB_TEXT = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False).filter(lambda x: abs(x) > 400).map(lambda x: f"{x!r}dB"),
    st.sampled_from(["inf", "-1e999dB", "nan", "dB", "", "20 Hz", "-20dBx", "twenty"]),
    st.text(alphabet="qwrtz!@#", min_size=1, max_size=6),
)
BAND_TEXT = st.one_of(
    st.sampled_from(["3000", "1:2:3", "a:b", ":", "0:100", "-5:100", "100:10", "1rad/s:nyquistx", "1e999:2e999"]),
    st.text(alphabet="qz!:", max_size=6),
)
# (commands, option, bad values, what the message must name: any one of these)
CLI_OPTIONS = [
    (("design", "bound", "report"), "--noise-bound", DB_TEXT, ("noise_bound",)),
    (
        ("design", "tradeoff", "bound", "report"),
        "--ms",
        st.one_of(
            st.sampled_from(["1", "0.5", "0dB", "-3dB", "2x", "nan", "inf"]),
            st.floats(max_value=1.0, allow_nan=False).map(repr),
        ),
        ("ms",),
    ),
    (("design", "tradeoff", "bound", "report"), "--noise-band", BAND_TEXT, ("noise_band",)),
    (("design", "tradeoff", "bound", "report"), "--disturbance-band", BAND_TEXT, ("disturbance_band",)),
    (
        ("design", "tradeoff", "bound", "report"),
        "--noise-channel",
        st.text(max_size=6).filter(lambda t: t not in ("position", "torque")),
        ("--noise-channel",),
    ),
    (("design",), "--gain-margin", st.one_of(DB_TEXT, st.sampled_from(["0dB", "-3dB", "101dB"])), ("gain_margin",)),
    (
        ("design",),
        "--phase-margin",
        st.one_of(st.text(alphabet="ab!", max_size=3), outside(0, 90).map(repr)),
        ("phase_margin", "--phase-margin"),
    ),
    (
        ("design",),
        "--pole-radius",
        st.one_of(st.text(alphabet="ab!", max_size=3), outside(1e-3, 1.0).map(repr)),
        ("pole_radius", "--pole-radius"),
    ),
    (
        ("design",),
        "--bound",
        st.one_of(st.integers(max_value=0), st.integers(min_value=257), st.just("x")).map(str),
        ("--bound",),
    ),
    (
        ("tradeoff", "report"),
        "--limit-n",
        st.one_of(st.integers(max_value=0), st.integers(min_value=257), st.just("1.5")).map(str),
        ("--limit-n",),
    ),
    (
        ("bound",),
        "--n",
        st.one_of(
            st.sampled_from(["", "8,x", "0", "8,,16", "1.5"]), st.integers(min_value=257).map(lambda n: f"8,{n}")
        ),
        ("--n",),
    ),
    (
        ("tradeoff", "report"),
        "--noise-bounds",
        st.one_of(DB_TEXT, st.sampled_from(["-40dB:0dB:0dB", "0:-40:2", "-40:0:-2", "-400:400:0.001", ","])),
        ("noise_bounds",),
    ),
    (
        ("design", "tradeoff", "bound"),
        "--json",
        st.sampled_from(["", "{tmp}", "{tmp}/missing/x.json", "/dev/null"]),
        ("--json",),
    ),
    (("report",), "--out", st.sampled_from(["", ".", "{tmp}/file", "{tmp}/missing/r", "{tmp}/full"]), ("--out",)),
]
REQUIRED = {
    "design": ["--noise-bound=-20dB"],
    "bound": ["--noise-bound=-20dB"],
    "report": ["--noise-bound=-20dB"],
    "tradeoff": [],
}


@SEEDED
@given(data=st.data())
def test_generated_cli_arguments(data):
    commands, option, values, names = data.draw(st.sampled_from(CLI_OPTIONS))
    command = data.draw(st.sampled_from(commands))
    value = data.draw(values)
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        d = Path(tmp)
        (d / "file").write_text("x")
        (d / "full").mkdir()
        (d / "full" / "mine.txt").write_text("keep")
        value = value.replace("{tmp}", tmp)
        argv = [command, *(a for a in REQUIRED[command] if not a.startswith(option + "="))]
        argv.append(f"{option}={value}")
        if command == "report" and option != "--out":
            argv.append(f"--out={d / 'r'}")
        before = sorted(str(p) for p in d.rglob("*"))
        line = assert_refused(argv)
        assert any(n in line for n in names), (argv, line)
        assert sorted(str(p) for p in d.rglob("*")) == before  # nothing written
        assert (d / "full" / "mine.txt").read_text() == "keep"


PROBLEM = Problem()
# (call with one bad argument, argument name the error must give)
LIBRARY_CALLS = [
    (
        lambda v: Loop(PROBLEM, v, LOOP_PARAMS),
        st.one_of(st.integers(), st.floats(), st.none(), st.lists(st.text())),
        "family",
    ),
    (lambda v: Loop(v, "first-order", LOOP_PARAMS), st.one_of(JUNK, st.none()), "problem"),
    (lambda v: Loop(PROBLEM, "first-order", v), st.one_of(st.lists(st.floats()), st.text(), st.integers()), "params"),
    (
        lambda v: Loop(PROBLEM, "first-order", {"g_v": v, "g_dis": 1000.0}),
        bad_number(0, math.pi / 2e-4),
        "first-order.g_v",
    ),
    (lambda v: Spec(noise_band=v), bad_pair(), "noise_band"),
    (lambda v: Spec(disturbance_band=v), bad_pair(), "disturbance_band"),
    (lambda v: Spec(noise_bound_db=v), bad_number(-400, 400), "noise_bound"),
    (lambda v: Spec(ms=v), st.one_of(JUNK, st.floats(max_value=1.0)), "ms"),
    (lambda v: Spec(noise_channel=v), bad_choice(["position", "torque"]), "noise_channel"),
    (lambda v: Spec(pole_radius=v), bad_number(1e-3, 1.0), "pole_radius"),
    (lambda v: Spec(bounds={"g_v": v}), bad_pair(), "bounds.g_v"),
    (lambda v: Implementation(ts=v), bad_number(1e-7, 0.1), "implementation.ts"),
    (lambda v: Implementation(delay=v), bad_int(0, 32), "implementation.delay"),
    (lambda v: Plant(j=v), bad_number(*PHYS), "plant.j"),
    (lambda v: Plant(current_lag=v), bad_number(*PHYS, zero=True), "plant.current_lag"),
    (lambda v: Nominal(jn=v), bad_number(*PHYS), "nominal.jn"),
    (lambda v: Outer(kv=v), bad_number(*PHYS, zero=True), "controller.kv"),
    (lambda v: RobustSet(j_ratio=v), bad_pair(), "robust.j_ratio"),
    (lambda v: RobustSet(samples=v), bad_int(1, 20), "robust.samples"),
    (lambda v: PositionScenario(load=v), bad_number(), "scenario.position.load"),
    (lambda v: PositionScenario(chatter_window=v), bad_pair(), "scenario.position.chatter_window"),
    (
        lambda v: SineScenario(frequencies_hz=v),
        st.one_of(st.floats(), st.lists(JUNK, min_size=1)),
        "scenario.sine.frequencies_hz",
    ),
    (lambda v: StepScenario(duration=v), st.one_of(JUNK, NON_FINITE, st.floats(max_value=0)), "scenario.step.duration"),
    (lambda v: BilateralScenario(substeps=v), bad_int(1, 100), "scenario.bilateral.substeps"),
    (lambda v: simulate([v]), JUNK, "scenarios[0]"),
    (lambda v: load_problem(v), st.one_of(st.integers(), st.lists(st.text())), "path"),
    (lambda v: spec_from_settings(v), st.one_of(st.integers(), st.lists(st.integers(), min_size=1)), "settings"),
    (lambda v: dobopt.get_family(v), st.one_of(st.integers(), st.none(), st.lists(st.text())), "family"),
    (lambda v: ControllerLoop(PROBLEM, v, (1.0, -1.0)), st.one_of(st.integers(), st.lists(JUNK, min_size=1)), "num"),
    (lambda v: dobopt.bound.bound(PROBLEM, Spec(), n=v), bad_int(1, 256), "n"),
    (lambda v: dobopt.bound.bound(v, Spec()), JUNK, "problem"),
    (lambda v: dobopt.report.build_report(None, v), JUNK, "spec"),
    (lambda v: dobopt.report.build_report(None, Spec(), limit_n=v), bad_int(1, 256), "limit_n"),
    (lambda v: dobopt.report.build_report(None, Spec(), bounds_db=v), DB_TEXT, "noise_bounds"),
]


@SEEDED
@given(data=st.data())
def test_generated_library_calls(data):
    call, values, name = data.draw(st.sampled_from(LIBRARY_CALLS))
    value = data.draw(values)
    with no_work(), pytest.raises((TypeError, ValueError)) as info:
        call(value)
    assert name in str(info.value), (value, str(info.value))


def test_a_problem_file_that_is_no_file_is_refused_at_once(tmp_path):
    """A FIFO blocked the read forever; /dev/null and '' were taken as the paper's problem or a directory."""
    fifo = tmp_path / "p.toml"
    os.mkfifo(fifo)
    assert_refused(["design", str(fifo), "--noise-bound", "-20dB"], "p.toml", "not a regular file")
    assert_refused(["design", "/dev/null", "--noise-bound", "-20dB"], "/dev/null", "not a regular file")
    assert_refused(["design", "", "--noise-bound", "-20dB"], "problem file ''", "give a file name")


def test_an_empty_problem_file_and_a_box_given_twice_are_refused(tmp_path):
    """An empty file (or one of comments) silently meant the paper's problem; [bounds] beside spec.bounds won
    silently over it."""
    for text in ("", "# only a comment\n"):
        empty = tmp_path / "empty.toml"
        empty.write_text(text)
        assert_refused(["design", str(empty), "--noise-bound", "-20dB"], "empty.toml", "no tables")
    twice = tmp_path / "twice.toml"
    twice.write_text('[spec]\nbounds = {g_v = [10, 500]}\n[bounds]\ng_v = [100, 5000]\n')
    assert_refused(["design", str(twice), "--noise-bound", "-20dB"], "twice.toml", "[bounds]", "spec.bounds")
    with pytest.raises(ValueError, match="no tables"):
        load_problem(empty)


def test_a_conventional_design_outside_its_family_is_refused(tmp_path):
    """conventional is g_dis <= g_v; g_dis above it was simulated and exported under that name without a word."""
    bad = "conventional:g_v=600,g_dis=1000"
    assert_refused(["simulate", "--design", bad], "--design", "g_dis <= g_v", "g_dis = 1000 > g_v = 600")
    assert_refused(["export", "--design", bad, "-o", str(tmp_path / "k.c")], "g_dis <= g_v")
    assert not (tmp_path / "k.c").exists()
    assert run(["simulate", "--design", "conventional:g_v=600,g_dis=600", "--no-quantise"])[0] == 0  # the edge
    path = tmp_path / "d.json"  # a design file edited by hand
    entry = {"name": "conventional", "family": "conventional", "status": "optimal", "meets_spec": True}
    path.write_text(json.dumps({"designs": [{**entry, "params": {"g_v": 600.0, "g_dis": 1000.0}}]}))
    assert_refused(["simulate", "--from", path, "--pick", "conventional"], "--from", "conventional", "g_dis <= g_v")


def test_tradeoff_png_must_be_named_png(tmp_path):
    """PNG bytes were written under x.jpg."""
    assert_refused(["tradeoff", "--png", str(tmp_path / "x.jpg")], "--png", "*.png")
    assert not (tmp_path / "x.jpg").exists()


def test_a_refused_report_directory_prints_nothing_but_the_error(tmp_path):
    """The problem's header was printed before the error: a refused run is one line on stderr and nothing else."""
    code, out, err = run(["report", "--out", tmp_path / "missing" / "r", "--noise-bound", "-20dB"])
    assert (code, out) == (2, "") and err.count("\n") == 1 and "--out" in err and "does not exist" in err
