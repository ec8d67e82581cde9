"""The dobopt command: output, JSON, and one-line errors with exit status 2."""

import json
import subprocess
import sys

import pytest

from dobopt.cli import main

FAST = ["--family", "first-order", "--family", "conventional", "--no-baselines"]


def test_design_prints_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "result.json"
    assert main(["design", "--noise-bound", "-20dB", *FAST, "--json", str(out)]) == 0
    text = capsys.readouterr().out
    for expected in (
        "minimise max |theta/tau_l| over 1..100 rad/s",
        "<= -20 dB over 3000..15708.0",
        "|S| <= 2",
        "first-order",
        "conventional",
        "g_dis > g_v",
        "better than the best conventional design",
    ):
        assert expected in text
    data = json.loads(out.read_text())
    assert data["spec"]["noise_bound_db"] == -20.0
    assert data["spec"]["noise_band_rad_s"][1] == pytest.approx(3.14159265e4 / 2)
    assert data["best"] == "first-order"
    assert [d["name"] for d in data["designs"]] == ["first-order", "conventional", "pd-only"]
    assert all(d["meets_spec"] and d["stable"] for d in data["designs"])
    assert data["designs"][-1]["kind"] == "reference" and data["designs"][-1]["family"] == "pd-only"
    assert not list(tmp_path.glob(".*.tmp"))


def test_options_reach_the_spec(tmp_path):
    out = tmp_path / "r.json"
    args = [
        "design",
        "--noise-bound",
        "-15dB",
        "--noise-band",
        "2000rad/s:1kHz",
        "--disturbance-band",
        "1Hz:10Hz",
        "--ms",
        "5dB",
        "--family",
        "first-order",
        "--no-baselines",
        "--json",
        str(out),
    ]
    assert main(args) == 0
    spec = json.loads(out.read_text())["spec"]
    assert spec["noise_band_rad_s"] == pytest.approx([2000.0, 2000 * 3.141592653589793])
    assert spec["disturbance_band_rad_s"] == pytest.approx([2 * 3.141592653589793, 20 * 3.141592653589793])
    assert spec["ms_db"] == pytest.approx(5.0)


@pytest.mark.parametrize(
    "args, field",
    [
        (["design", "--noise-bound", "-20dBx"], "noise_bound"),
        (["design", "--noise-bound", "-20dB", "--family", "third-order"], "family"),
        (["design", "--noise-bound", "-20dB", "--noise-band", "3000rad/s:30000rad/s"], "noise_band"),
        (["design", "--noise-bound", "-20dB", "--ms", "0.5"], "ms"),
        (["design"], "noise_bound"),
        (["design", "--noise-bound", "-20dB", "--bogus"], "unrecognized"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, field, capsys, tmp_path):
    out = tmp_path / "r.json"
    assert main([*args, "--json", str(out)] if args[0] == "design" else args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dobopt: error:") and field in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_bad_problem_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nj = -2.72e-5\n")
    assert main(["design", str(bad), "--noise-bound", "-20dB"]) == 2
    assert "plant.j" in capsys.readouterr().err
    bad.write_text("[plant\n")
    assert main(["design", str(bad), "--noise-bound", "-20dB"]) == 2
    assert "malformed TOML" in capsys.readouterr().err


def test_failed_run_keeps_the_previous_output(tmp_path, capsys):
    out = tmp_path / "r.json"
    out.write_text('{"previous": true}\n')
    assert main(["design", "--noise-bound", "-20dBx", "--json", str(out)]) == 2
    assert out.read_text() == '{"previous": true}\n'
    assert main(["design", "--noise-bound", "-20dB", "--json", str(tmp_path / "missing" / "r.json")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_console_entry_point_has_no_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "dobopt.cli", "design", "--noise-bound", "-20dBx"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1 and not proc.stdout


def test_design_json_has_simulation_figures(tmp_path):
    out = tmp_path / "r.json"
    assert (
        main(["design", "--noise-bound", "-20dB", "--family", "first-order", "--no-baselines", "--json", str(out)]) == 0
    )
    d, ref = json.loads(out.read_text())["designs"]
    assert ref["name"] == "pd-only" and ref["sim_peak_error_rad"] > d["sim_peak_error_rad"]
    assert d["sim_diverged"] is False
    assert 0 < d["sim_rms_error_rad"] <= d["sim_peak_error_rad"] < 0.1
    assert d["sim_chatter_nm"] > 0


def test_simulate_command(tmp_path, capsys):
    import numpy as np

    out, npz = tmp_path / "sim.json", tmp_path / "series.npz"
    args = [
        "simulate",
        "--design",
        "first-order:g_v=500,g_dis=1000",
        "--design",
        "first-order:g_v=50,g_dis=1000",
        "--scenario",
        "position",
        "--json",
        str(out),
        "--save-series",
        str(npz),
    ]
    assert main(args) == 0
    text = capsys.readouterr().out
    rows = {}
    for line in text.splitlines():  # the first table: the runs' figures (the encoder's table follows)
        if line.startswith("first-order:"):
            rows.setdefault(line.split()[0], line.split())
    assert rows["first-order:g_v=500,g_dis=1000"][-2:] == ["no", "-"]
    assert rows["first-order:g_v=50,g_dis=1000"][-2] == "yes"
    data = json.loads(out.read_text())
    assert data["scenario"]["name"] == "position" and data["scenario"]["load"] == 0.05
    ok, bad = data["runs"]
    assert ok["design"] == {"family": "first-order", "params": {"g_v": 500.0, "g_dis": 1000.0}}
    assert not ok["diverged"] and ok["peak_error_rad"] > ok["rms_error_rad"] > 0
    assert bad["diverged"] and bad["peak_error_rad"] is None
    series = np.load(npz)
    assert series["theta"].shape == (2, 50000) and series["time"][1] == pytest.approx(2e-4)


def test_simulate_sine_rows_per_frequency(tmp_path):
    out = tmp_path / "sim.json"
    assert (
        main(["simulate", "--design", "conventional:g_v=1000,g_dis=600", "--scenario", "sine", "--json", str(out)]) == 0
    )
    runs = json.loads(out.read_text())["runs"]
    assert [r["frequency_hz"] for r in runs] == [10.0, 20.0, 30.0, 50.0, 70.0, 100.0]


@pytest.mark.parametrize(
    "args, field",
    [
        (["--design", "first-order:g_v=500"], "missing g_dis"),
        (["--design", "first-order:g_v=500,g_dis=abc"], "g_dis"),
        (["--design", "fifth-order:g_v=500"], "family"),
        (["--design", "first-order:g_v=500,g_dis=1000", "--scenario", "circle"], "scenario"),
    ],
)
def test_simulate_bad_input(args, field, capsys, tmp_path):
    out = tmp_path / "s.json"
    assert main(["simulate", *args, "--json", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err
    assert not list(tmp_path.iterdir())


def test_robust_problem_file_and_robustness_interval(tmp_path, capsys):
    f = tmp_path / "robust.toml"
    f.write_text("[robust]\nj_ratio = [0.8, 1.25]\nkt_ratio = [1.0, 1.0]\nsamples = 2\n")
    out = tmp_path / "r.json"
    args = ["design", str(f), "--noise-bound", "-20dB", "--family", "first-order", "--no-baselines", "--no-simulation"]
    assert main([*args, "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "robust: every figure is the worst over the nominal plant and 2 more" in text
    assert "robustness of first-order: stable with |S| <= 2 for J/Jn in [" in text
    data = json.loads(out.read_text())
    lo, hi = data["robust_j_ratio_interval"]
    assert lo <= 0.8 and hi >= 1.25


def test_export_command(tmp_path, capsys):
    out = tmp_path / "dob.h"
    assert main(["export", "--design", "first-order:g_v=767.2,g_dis=1034", "--format", "c", "-o", str(out)]) == 0
    assert "dobopt_step" in out.read_text()
    assert main(["export", "--design", "first-order:g_v=767.2,g_dis=1034"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["implementation"]["counts_per_rev"] == 2000
    assert main(["export", "--design", "first-order:g_v=767.2", "-o", str(tmp_path / "x.json")]) == 2
    assert not (tmp_path / "x.json").exists()


def test_bound_command_and_design_bound_column(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert main(["bound", "--noise-bound", "-20dB", "--n", "8", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    (b,) = data["bounds"]
    assert b["status"] == "optimal" and b["n"] == 8
    assert not data["convergence"]["converged"]  # one N cannot show convergence, and the output says so
    assert data["convergence"]["text"] in capsys.readouterr().out
    for d in data["designs"]:
        assert d["gap_to_bound_db"]["8"] == pytest.approx(d["disturbance_db"] - b["bound_db"])
        assert d["gap_to_bound_db"]["8"] >= 0
    out2 = tmp_path / "d.json"
    args = [
        "design",
        "--noise-bound",
        "-20dB",
        "--family",
        "first-order",
        "--family",
        "conventional",
        "--no-baselines",
        "--no-simulation",
        "--bound",
        "8",
        "--json",
        str(out2),
    ]
    assert main(args) == 0
    d = json.loads(out2.read_text())
    assert d["bound_db"] == pytest.approx(b["bound_db"], abs=1e-3)
    assert all(x["gap_to_bound_db"] >= 0 for x in d["designs"])
    assert main(["bound", "--noise-bound", "-20dB", "--n", "0"]) == 2


def test_tradeoff_and_report_commands(tmp_path, capsys):
    out = tmp_path / "t.json"
    args = [
        "tradeoff",
        "--noise-bounds",
        "-30dB:-20dB:10dB",
        "--family",
        "first-order",
        "--family",
        "conventional",
        "--json",
        str(out),
    ]
    assert main(args) == 0
    assert "first-order beats conventional by" in capsys.readouterr().out
    data = json.loads(out.read_text())
    fo, conv = data["families"]["first-order"], data["families"]["conventional"]
    assert data["noise_bounds_db"] == [-30.0, -20.0]
    assert all(a <= b + 1e-9 for a, b in zip(fo["disturbance_db"], conv["disturbance_db"], strict=True))
    rep = tmp_path / "rep"
    args = [
        "report",
        "--noise-bound",
        "-20dB",
        "--noise-bounds",
        "-30dB:-20dB:10dB",
        "--family",
        "first-order",
        "--no-baselines",
        "--out",
        str(rep),
    ]
    capsys.readouterr()
    assert main(args) == 0
    assert (rep / "report.html").exists() and (rep / "report.md").exists()
    # the report simulates without an ideal-sensing twin: its chatter is the sample-to-sample figure, said so in
    # the summary and in report.md alike
    (note,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("sim: ")]
    assert "sample-to-sample" in note and "against the same run with ideal sensing" not in note
    assert note[len("sim: ") :] in (rep / "report.md").read_text()
    assert main(["tradeoff", "--noise-bounds", "-30dBx"]) == 2


def test_simulate_bilateral_command(capsys):
    """The two-axis scenario has no encoder twin table; its run prints its own figures."""
    assert main(["simulate", "--scenario", "bilateral", "--design", "conventional:g_v=1000,g_dis=600", "--quiet"]) == 0
    out = capsys.readouterr().out
    title, unit = out.splitlines()[1:3]  # two header rows: title, then unit, column by column
    at = title.index("contact torque")
    assert unit[at:].split()[0] == "mNm" and "conventional:g_v=1000,g_dis=600" in out and "encoder:" not in out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["bound", "--noise-bound", "none"], "none leaves no noise limit"),
        (["tradeoff", "--chatter-bounds", "5mNm", "--noise-bound", "-20dB"], "unrecognized arguments"),
    ],
)
def test_no_noise_limit_and_no_abbreviated_options(argv, message, capsys):
    """--noise-bound none alone bounds nothing; an option is never a prefix of another (tradeoff's --noise-bounds)."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_a_bug_is_exit_4_with_its_traceback_and_writes_nothing(tmp_path, monkeypatch, capsys):
    """Not exit 1 (which says "no design meets the spec"), and the traceback is there to report."""
    import dobopt.designs
    from dobopt.cli import INTERNAL_ERROR

    def broken(*args, **kwargs):
        raise IndexError("index 0 is out of bounds")

    monkeypatch.setattr(dobopt.designs, "design", broken)
    out = tmp_path / "d.json"
    assert main(["design", "--noise-bound", "-20dB", "--quiet", "--json", str(out)]) == INTERNAL_ERROR == 4
    err = capsys.readouterr().err
    assert "Traceback" in err and "IndexError: index 0 is out of bounds" in err
    assert err.rstrip().splitlines()[-1].startswith("dobopt: internal error (IndexError): a bug in dobopt")
    assert not out.exists()


def test_a_family_or_fir_length_given_twice_is_done_once(tmp_path):
    out = tmp_path / "d.json"
    argv = ["design", "--noise-bound", "-20dB", "--family", "conventional", "--family", "conventional"]
    assert main([*argv, "--no-simulation", "--quiet", "--json", str(out)]) == 0
    names = [d["name"] for d in json.loads(out.read_text())["designs"]]
    assert names.count("conventional") == 1
    out = tmp_path / "b.json"
    argv = ["bound", "--noise-bound", "-20dB", "--n", "4,4", "--quiet"]
    assert main([*argv, "--json", str(out)]) == 0
    assert [b["n"] for b in json.loads(out.read_text())["bounds"]] == [4]


@pytest.mark.parametrize("error", [BrokenPipeError, lambda: OSError(28, "No space left on device"), None])
def test_lost_stdout_still_writes_the_files(tmp_path, monkeypatch, capsys, error):
    """`dobopt design ... --json f | head`: the reader leaves; the design and its JSON are still made, exit status
    as usual. A full device (> /dev/full) or a closed stdout (>&-) loses the printed output: one warning says so."""
    import io
    import sys

    class Gone(io.StringIO):
        def write(self, text):
            raise error()

    monkeypatch.setattr(sys, "stdout", Gone() if error else None)
    out = tmp_path / "d.json"
    argv = ["design", "--noise-bound", "-20dB", "--family", "conventional", "--no-simulation", "--json", str(out)]
    assert main(argv) == 0
    assert json.loads(out.read_text())["designs"][0]["name"] == "conventional"
    err = capsys.readouterr().err
    if error is BrokenPipeError:
        assert err == ""
    else:
        assert err.count("\n") == 1 and err.startswith("dobopt: warning: the printed output was lost (")

def test_a_value_error_from_inside_numpy_is_a_bug_not_bad_input(monkeypatch, capsys):
    """Bad input raises ValueError from dobopt's own checks; one from numpy (a broadcast) is a bug: exit 4."""
    import numpy as np

    import dobopt.designs

    monkeypatch.setattr(dobopt.designs, "design", lambda *a, **k: np.broadcast_to(np.zeros(2), (3,)))
    assert main(["design", "--noise-bound", "-20dB", "--quiet"]) == 4
    assert "internal error (ValueError)" in capsys.readouterr().err
    assert main(["design", "--noise-bound", "-20dB", "--ms", "0.5", "--quiet"]) == 2  # a value: dobopt's check


def test_help_is_output_too(monkeypatch, capsys):
    """--help returns 0 from main (no SystemExit past it), and a help that could not be printed is said."""
    import io
    import sys

    assert main(["--help"]) == 0 and "exit status:" in capsys.readouterr().out

    class Full(io.StringIO):
        def write(self, text):
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(sys, "stdout", Full())
    assert main(["design", "--help"]) == 0
    assert capsys.readouterr().err.startswith("dobopt: warning: the printed output was lost (")


def test_the_summary_claims_only_what_was_run(capsys):
    """Without a conventional run there is nothing to compare the first-order optimum with (it said "no
    conventional design meets the spec"); with no design meeting the spec, none "rejects the load better"."""
    argv = ["design", "--family", "first-order", "--no-simulation", "--quiet", "--no-baselines", "--noise-bound"]
    assert main([*argv, "-20dB"]) == 0
    out = capsys.readouterr().out
    assert "no conventional design was run to compare" in out and "no conventional design meets" not in out
    assert main([*argv, "-80dB"]) == 1
    out = capsys.readouterr().out
    assert "no design meets the spec" in out and "rejects the load better" not in out
