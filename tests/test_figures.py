"""Report figures: properties a reader relies on, measured on the drawn figure (no pixel goldens).

Every shaded band and limit has a legend entry; point labels of the
trade-off do not overlap each other, a point or the axes' edge (text boxes
from the renderer that draws them); the simulation figure's first row is
scaled to the designs that meet the spec, and a diverging or far worse
design is drawn apart, labelled with the reason.
"""

import itertools
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.text import Text

from dobopt.figures import (
    OUTLIER_FACTOR,
    bode_figure,
    figure_style,
    sensitivity_figure,
    simulation_figure,
    simulation_groups,
    tradeoff_figure,
)
from dobopt.report import BodeData, SimulationData

NAMES = ("first-order", "conventional", "second-order", "velocity-based", "paper-conventional", "paper-proposed")
KINDS = ("optimal",) * 4 + ("baseline",) * 2


@pytest.fixture(autouse=True)
def _style():
    with figure_style():
        yield


def _bode() -> BodeData:
    omega = np.geomspace(0.1, 15708.0, 400)
    rows = len(NAMES)
    shape = [np.log10(omega) * (k + 1) - 20.0 for k in range(rows)]
    return BodeData(
        omega=omega,
        names=NAMES,
        kinds=KINDS,
        meets_spec=(True, True, True, True, False, False),
        stable=(True, True, True, True, True, False),
        disturbance_db=np.array(shape),
        noise_db=np.array(shape) - 10.0,
        sensitivity_db=np.array(shape) / 4,
        noise_channel="position",
        disturbance_band=(1.0, 100.0),
        noise_band=(3000.0, 15708.0),
        noise_bound_db=-20.0,
        ms_db=6.02,
    )


def _legend_texts(fig) -> set[str]:
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)]
    return {t.get_text() for leg in legends for t in leg.get_texts()}


def _rendered(fig):
    fig.draw_without_rendering()
    return fig.canvas.get_renderer()


def _boxes_overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _assert_no_text_overlaps(fig):
    """Titles, axis labels, the suptitle and the figure legends: no two boxes overlap."""
    renderer = _rendered(fig)
    items = [fig._suptitle] if fig._suptitle is not None else []
    for ax in fig.axes:
        items += [ax.title, ax.xaxis.label, ax.yaxis.label]
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in items if t.get_text()]
    boxes += [(f"legend {i}", leg.get_window_extent(renderer)) for i, leg in enumerate(fig.legends)]
    for (na, a), (nb, b) in itertools.combinations(boxes, 2):
        assert not _boxes_overlap(a, b), (na, nb)


def test_every_shaded_band_and_limit_has_a_legend_entry():
    fig = bode_figure(_bode())
    texts = _legend_texts(fig)
    shaded = [p for ax in fig.axes for p in ax.patches]
    assert len(shaded) == 2  # the disturbance band and the noise band
    for patch in shaded:
        assert not patch.get_label().startswith("_") and patch.get_label() in texts
    assert "disturbance band 1..100 rad/s" in texts and "noise band 3000..15708 rad/s" in texts
    assert "noise bound -20 dB" in texts
    # every design is in the legend, and one that misses the spec or is unstable says so
    assert {"first-order", "paper-conventional (misses the spec)", "paper-proposed (unstable)"} <= texts
    for ax in fig.axes:
        assert ax.get_xlabel() == "" or "[rad/s]" in ax.get_xlabel()
        assert "[dB" in ax.get_ylabel() and ax.get_title()
    _assert_no_text_overlaps(fig)
    fig = sensitivity_figure(_bode())
    assert "Ms limit 6.02 dB" in _legend_texts(fig) and "paper-proposed (unstable)" in _legend_texts(fig)
    _assert_no_text_overlaps(fig)


def _tradeoff(points):
    bounds = np.arange(-32.0, 1.0, 2.0)
    curves = [
        SimpleNamespace(family=f, bounds_db=bounds, disturbance_db=-0.5 * bounds + k)
        for k, f in enumerate(("first-order", "conventional", "second-order", "velocity-based"))
    ]
    return tradeoff_figure(SimpleNamespace(curves=curves, limit=None), points, -20.0)


# a cluster as on the ball-screw axis: two coincident optima and two within 3 dB, all at the bound,
# and three unstable baselines close together at the edge
CLUSTER = [
    ("first-order", -20.0, 8.95, True, True),
    ("conventional", -20.0, 8.95, True, True),
    ("second-order", -20.0, 10.0, True, True),
    ("velocity-based", -20.0, 11.9, True, True),
    ("paper-conventional", 6.7, -10.1, False, False),
    ("paper-butterworth", 5.9, -11.3, False, False),
    ("paper-proposed", 5.6, -16.2, False, False),
]


def test_tradeoff_point_labels_overlap_nothing():
    points = [
        dict(zip(("name", "noise_db", "disturbance_db", "meets_spec", "stable"), p, strict=True)) for p in CLUSTER
    ]
    fig = _tradeoff(points)
    renderer = _rendered(fig)
    (ax,) = fig.axes
    labels = [t for t in ax.texts]
    assert sorted(t.get_text() for t in labels) == sorted(
        p["name"] + ("" if p["stable"] else " (unstable)") for p in points
    )
    boxes = [Text.get_window_extent(t, renderer) for t in labels]  # the text's box (an annotation's adds its leader)
    for a, b in itertools.combinations(boxes, 2):
        assert not _boxes_overlap(a, b)
    frame = ax.get_window_extent(renderer)
    centres = ax.transData.transform([(p["noise_db"], p["disturbance_db"]) for p in points])
    for box in boxes:
        assert frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1
        for cx, cy in centres:  # no label covers a point's marker (7 pt across)
            assert not (box.x0 < cx + 3 and cx - 3 < box.x1 and box.y0 < cy + 3 and cy - 3 < box.y1)
    texts = _legend_texts(fig)
    assert {"design of this report, meets the spec", "design of this report, misses the spec"} <= texts
    assert "spec bound -20 dB" in texts
    _assert_no_text_overlaps(fig)


CHATTER = 1e-3  # amplitude of the torque's sample-to-sample noise [Nm]


def _simulation() -> SimulationData:
    """Three good designs (~15 mrad), one 30x worse that meets the spec, one that misses it, one diverging
    inside the window, one diverged before it."""
    t = np.linspace(6.95, 7.7, 751)
    pulse = np.where((t >= 7.0) & (t < 7.5), 1.0, 0.0)
    good = [(-0.015 * k) * pulse * np.exp(-(t - 7.0).clip(0) * 20) for k in (1.0, 1.1, 0.9)]
    worse = 0.45 * (t - 6.95)
    missing = 0.8 * good[0]
    growing = np.where(t < 7.3, 1e-3 * np.exp((t - 6.95) * 25), np.nan)
    gone = np.full_like(t, np.nan)
    error = np.array([*good, worse, missing, growing, gone])
    mean = 0.05 * pulse * np.ones((7, 1))
    mean[6] = np.nan
    mean[5, t >= 7.3] = np.nan
    torque = mean + CHATTER * np.sin(2e3 * t)
    return SimulationData(
        scenario="position",
        description="synthetic load pulse",
        quantised=True,
        time=t,
        names=("a", "b", "c", "worse", "missing", "growing", "gone"),
        kinds=("optimal",) * 4 + ("baseline",) * 3,
        meets_spec=(True, True, True, True, False, False, False),
        diverged_at_s=(None, None, None, None, None, 7.3, 0.2),
        error=error,
        torque=torque,
        torque_mean=mean,
        mean_window_s=0.01,
        events=(("load on", 7.0), ("load off", 7.5)),
    )


def test_simulation_is_scaled_to_the_designs_that_meet_the_spec():
    s = _simulation()
    groups = simulation_groups(s)
    assert [i for i, _ in groups["meet"]] == [0, 1, 2]
    assert [i for i, _ in groups["miss"]] == [4]
    assert dict(groups["outlier"]) == {3: pytest.approx(groups["outlier"][0][1]), 5: "diverged at 7.3 s"}
    assert groups["outlier"][0][1].startswith("peak error") and groups["hidden"] == [(6, "diverged at 0.2 s")]
    fig = simulation_figure(s)
    _rendered(fig)
    rows = np.array(fig.axes).reshape(-1, 2)
    assert rows.shape == (3, 2)
    top_error = rows[0, 0]
    assert [ln.get_label() for ln in top_error.get_lines() if not ln.get_label().startswith("_")] == ["a", "b", "c"]
    lo, hi = top_error.get_ylim()
    good_peak = 1e3 * np.nanmax(np.abs(s.error[:3]))
    assert hi - lo < 3 * good_peak  # the scale is the good designs', not a larger one
    assert lo <= 1e3 * np.nanmin(s.error[:3]) and hi >= 1e3 * np.nanmax(s.error[:3])
    for k in (3, 5):  # the far worse and the diverging design lie outside the first row's limits
        assert np.nanmax(np.abs(1e3 * s.error[k])) > max(abs(lo), abs(hi))
    apart = {ln.get_label() for ax in rows[1:, 0] for ln in ax.get_lines()}
    assert "missing (misses the spec)" in apart and "growing (diverged at 7.3 s)" in apart
    assert any(label.startswith("worse (peak error") and "x the median" in label for label in apart)
    assert "gone (diverged at 0.2 s)" in fig._suptitle.get_text()
    torque_labels = {ln.get_label() for ln in rows[0, 1].get_lines()}
    rms = np.sqrt(np.mean((CHATTER * np.sin(2e3 * s.time)) ** 2))  # close to CHATTER / sqrt(2)
    assert f"a: chatter {1e3 * rms:.3g} mNm RMS" in torque_labels and abs(rms - CHATTER / np.sqrt(2)) < 1e-5
    for ax in rows.ravel():
        assert ax.get_legend() is not None and "[" in ax.get_ylabel() and ax.get_xlabel() == "time [s]"
    _assert_no_text_overlaps(fig)


def test_the_outlier_factor_is_the_boundary():
    s = _simulation()
    # the median over the four designs that meet the spec, design 3 above the others whatever its size
    median = float(np.median([*(np.max(np.abs(s.error[i])) for i in range(3)), np.inf]))
    for factor, group in ((0.99, "meet"), (1.01, "outlier")):
        error = s.error.copy()
        error[3] = error[0] / np.max(np.abs(error[0])) * factor * OUTLIER_FACTOR * median
        groups = simulation_groups(SimulationData(**{**s.__dict__, "error": error}))
        assert 3 in [i for i, _ in groups[group]]


@pytest.mark.parametrize("make", ["bode", "simulation"])
def test_a_figure_drawn_once_is_the_bytes_savefig_writes(make, tmp_path):
    """``save_png`` draws once where ``savefig`` lays out in a draw of its own: the PNG is savefig's, byte for byte."""
    from dobopt.figures import DPI, save_png

    figure = {"bode": lambda: bode_figure(_bode()), "simulation": lambda: simulation_figure(_simulation())}[make]
    save_png(figure(), tmp_path / "once.png")
    figure().savefig(tmp_path / "savefig.png", format="png", dpi=DPI, metadata={"Software": None})
    assert (tmp_path / "once.png").read_bytes() == (tmp_path / "savefig.png").read_bytes()
