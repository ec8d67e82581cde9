"""Bad input gets a ValueError naming the field and the allowed range."""

import math
import re

import pytest

from dobopt import Implementation, Loop, Nominal, Outer, Plant, Problem, Spec, spec_from_settings
from dobopt.problems import parse_problem
from dobopt.spec import parse_band, parse_db, parse_frequency, parse_ms


@pytest.mark.parametrize("value", [-1.0, 0.0, math.nan, math.inf, "abc", True])
def test_inertia_must_be_positive_and_finite(value):
    with pytest.raises(ValueError, match=r"plant\.j"):
        Plant(j=value)


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: Nominal(jn=0.0), "nominal.jn"),
        (lambda: Plant(b=-1e-6), "plant.b"),
        (lambda: Outer(kp=-1.0), "controller.kp"),
        (lambda: Implementation(ts=0.0), "implementation.ts"),
        (lambda: Implementation(ts=-2e-4), "implementation.ts"),
        (lambda: Implementation(method="zoh"), "implementation.method"),
        (lambda: Implementation(delay=-1), "implementation.delay"),
        (lambda: Implementation(delay=1.5), "implementation.delay"),
        (lambda: Implementation(counts_per_rev=0), "implementation.counts_per_rev"),
        (lambda: Implementation(dob_input="next"), "implementation.dob_input"),
    ],
)
def test_model_fields_are_named(make, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()


def test_range_is_in_the_message():
    with pytest.raises(ValueError, match=r"allowed \[1e-12, 1e\+12\]"):
        Plant(j=-1)


@pytest.mark.parametrize(
    "text, expected",
    [("-20dB", -20.0), ("-20 dB", -20.0), ("+3.5dB", 3.5), ("-1e1dB", -10.0), (-6, -6.0)],
)
def test_parse_db(text, expected):
    assert parse_db(text) == expected


@pytest.mark.parametrize("text", ["-20dBx", "dB", "-20 Hz", "twenty", ""])
def test_parse_db_rejects(text):
    with pytest.raises(ValueError, match="noise_bound"):
        parse_db(text)


@pytest.mark.parametrize(
    "text, expected",
    [("3000rad/s", 3000.0), ("3krad/s", 3000.0), ("50Hz", 100 * math.pi), ("1kHz", 2000 * math.pi), (42, 42.0)],
)
def test_parse_frequency(text, expected):
    assert parse_frequency(text) == pytest.approx(expected, rel=1e-15)


@pytest.mark.parametrize("text", ["-5rad/s", "0Hz", "5 furlongs", "5rad/ss"])
def test_parse_frequency_rejects(text):
    with pytest.raises(ValueError, match="frequency"):
        parse_frequency(text)


def test_parse_ms_absolute_and_db():
    assert parse_ms(2.0) == 2.0
    assert parse_ms("6dB") == pytest.approx(10 ** (6 / 20))
    for bad in ("0.5", "0dB", "-3dB", "2x"):
        with pytest.raises(ValueError, match="ms"):
            parse_ms(bad)


def test_parse_band():
    assert parse_band("3000rad/s:nyquist", "noise_band") == (3000.0, None)
    assert parse_band("1:100", "disturbance_band") == (1.0, 100.0)
    with pytest.raises(ValueError, match="noise_band"):
        parse_band("3000", "noise_band")


def test_noise_band_outside_nyquist_is_rejected():
    impl = Implementation()
    for band in ((2e4, None), (100.0, 2e4)):
        with pytest.raises(ValueError, match="noise_band"):
            Spec(noise_band=band).resolve(impl)
    with pytest.raises(ValueError, match="noise_band"):
        Spec(noise_band=(0.0, None))
    with pytest.raises(ValueError, match="disturbance_band"):
        Spec(disturbance_band=(100.0, 10.0))


def test_bands_below_what_the_sampled_loop_resolves_are_rejected_and_the_floor_itself_works():
    from dobopt import Problem
    from dobopt.model import LOWEST_WTS
    from dobopt.solve import Search

    impl = Implementation()
    floor = LOWEST_WTS / impl.ts  # 0.005 rad/s at 0.2 ms
    for spec, field in (
        (Spec(disturbance_band=(1e-3, 100.0)), "disturbance_band"),
        (Spec(noise_band=(1e-6, 1.0)), "noise_band"),
    ):
        with pytest.raises(ValueError, match=rf"{field} lower edge .* must be >= 0.005 rad/s"):
            spec.resolve(impl)
    # |theta/tau_l| of a loop with integral action rises with w below the band's top: widening the band
    # down to the floor leaves the optimum where it was (before the floor, everything was "infeasible")
    low, usual = (Search(Problem(), "first-order", Spec(disturbance_band=(lo, 100.0))).solve() for lo in (floor, 1.0))
    assert low.status == usual.status == "optimal"
    assert low.evaluation.disturbance_db == pytest.approx(usual.evaluation.disturbance_db, abs=1e-3)


def test_spec_settings_reject_unknown_keys():
    with pytest.raises(ValueError, match="noise_bund"):
        spec_from_settings({"noise_bund": "-20dB"})


def test_unknown_family_is_named():
    with pytest.raises(ValueError, match="family 'third-order' is unknown"):
        Loop(Problem(), "third-order", {})


def test_cutoff_above_nyquist_is_rejected():
    nyq = Implementation().nyquist
    with pytest.raises(ValueError, match=r"first-order\.g_dis"):
        Loop(Problem(), "first-order", {"g_v": 500.0, "g_dis": 1.01 * nyq})
    from dobopt.designs import optimise

    with pytest.raises(ValueError, match=r"bounds\.g_v upper"):
        optimise(Problem(), "first-order", Spec(bounds={"g_v": (10.0, 2 * nyq)}))


def test_wrong_parameter_names():
    with pytest.raises(ValueError, match="missing g_dis"):
        Loop(Problem(), "first-order", {"g_v": 500.0})
    with pytest.raises(ValueError, match="unknown k1"):
        Loop(Problem(), "first-order", {"g_v": 500.0, "g_dis": 500.0, "k1": 1.0})


@pytest.mark.parametrize(
    "doc, field",
    [
        ({"plant": {"j": -1.0}}, r"plant\.j"),
        ({"plant": {"mass": 1.0}}, r"plant\.mass"),
        ({"plants": {}}, r"plants"),
        ({"spec": {"noise_bound": "-20dBx"}}, r"noise_bound"),
        ({"spec": {"colour": "red"}}, r"spec\.colour"),
        ({"implementation": {"ts": "0.2ms"}}, r"implementation\.ts"),
        ({"bounds": {"g_v": [10.0]}}, r"bounds\.g_v"),
    ],
)
def test_problem_document_errors_name_the_field(doc, field):
    with pytest.raises(ValueError, match=field):
        parse_problem(doc, "test.toml")


def test_a_value_that_is_not_one_is_shown_in_its_own_kind():
    """One generic 'write e.g. -20dB, 3000rad/s, 50Hz' served dB levels, frequencies and Ms alike."""
    for parse, example in (
        (parse_db, "-20dB (a level in dB"),
        (parse_frequency, "3000rad/s or 50Hz"),
        (parse_ms, "2.0 or 6dB"),
    ):
        with pytest.raises(ValueError, match=re.escape(f"x = 'nan' is not a value: write e.g. {example}")):
            parse("nan", "x")


def test_a_design_parameter_has_one_range_from_the_physical_floor_to_its_nyquist_limit():
    """g_v = 1e-300 was accepted (and exported as a C float constant that underflows), 1e300 refused."""
    for g_v in (1e-300, 1e300):
        with pytest.raises(ValueError, match=re.escape("first-order.g_v = ") + ".*allowed \\[1e-12, 15708\\)"):
            Loop(Problem(), "first-order", {"g_v": g_v, "g_dis": 1000.0})
