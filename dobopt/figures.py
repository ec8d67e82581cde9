"""Report figures: matplotlib drawing, styling and reproducible PNG files.

Each ``*_figure`` function turns the plain values ``dobopt.report`` builds
(``BodeData``, ``SimulationData``, the ``Tradeoff`` and the design points)
into a matplotlib ``Figure``; each ``draw_*`` saves one as a PNG file:

- ``bode_figure``: |theta/tau_l| and the noise map of every design, with the
  disturbance band, the noise band and the noise bound;
- ``sensitivity_figure``: |S| with the Ms limit;
- ``tradeoff_figure``: each family's best certified low-band figure against
  the noise bound, the limit over all LTI controllers if computed, and the
  designs of the report as labelled points (labels placed so that no two
  overlap, nor a label and a point);
- ``simulation_figure``: the validation run, side by side: position error
  around the load pulse (master-slave difference around contact in
  bilateral control) and the torque reference's moving mean. The top row is
  scaled to the designs that meet the spec; the others (missing the spec,
  diverged, or with a peak error over ``OUTLIER_FACTOR`` times the median of
  those that meet it, which would squash the scale) are drawn apart in a
  second row on their own scale (``simulation_groups``).

Every shaded band, limit line and design has a legend entry; a design that
misses the spec or is unstable says so in its entry. Call the functions
inside ``figure_style()`` (matplotlib's default style, whatever the user's
matplotlibrc says). matplotlib is imported only inside these functions, on
an Agg canvas, so ``import dobopt`` stays light; ``save_png`` writes no
software tag, so the same figure gives byte-identical files.
"""

from __future__ import annotations

import contextlib
import os
import textwrap
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: report imports this module
    from .report import BodeData, SimulationData
    from .tradeoff import Tradeoff

__all__ = [
    "DPI",
    "FIGURE_MODULES",
    "OUTLIER_FACTOR",
    "figure_style",
    "save_png",
    "bode_figure",
    "sensitivity_figure",
    "tradeoff_figure",
    "simulation_figure",
    "simulation_groups",
    "SIM_GROUPS",
    "draw_bode",
    "draw_sensitivity",
    "draw_tradeoff",
    "draw_simulation",
]

DPI = 100
# What drawing imports: loaded once before figures are drawn in forked processes (``dobopt.parallel.run``'s preload)
FIGURE_MODULES = ("matplotlib.figure", "matplotlib.backends.backend_agg", "matplotlib.lines", "matplotlib.ticker")
OUTLIER_FACTOR = 4.0  # a peak error above this times the median of the designs meeting the spec is drawn apart
_LEGEND = {"fontsize": 7, "framealpha": 0.9}
SUPTITLE_CHARS = 150  # the simulation figure's title, per line


@contextlib.contextmanager
def figure_style() -> Iterator[None]:
    """matplotlib's default style and a fixed SVG hash salt, for reproducible figures."""
    import matplotlib
    import matplotlib.style  # a submodule: ``import matplotlib`` alone does not load it

    with matplotlib.style.context("default"), matplotlib.rc_context({"svg.hashsalt": "dobopt"}):
        yield


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)  # text is measured with the renderer that draws it
    return fig


def save_png(fig, path: str | os.PathLike) -> None:
    """Save a matplotlib figure as PNG, reproducibly (Agg, no software tag), drawn once.

    ``savefig`` draws a figure that has a layout engine twice, once to lay it
    out and once to render it; one draw of the canvas does both, with the same
    pixels (the same bytes; 5-15 % of a figure's time).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.image import imsave

    canvas = FigureCanvasAgg(fig)
    if fig.dpi != DPI:  # savefig renders at DPI whatever the figure's own
        fig.savefig(path, format="png", dpi=DPI, metadata={"Software": None})
        return
    canvas.draw()
    imsave(path, canvas.buffer_rgba(), format="png", origin="upper", dpi=DPI, metadata={"Software": None})


def _styles(names: Sequence[str], kinds: Sequence[str]) -> dict[str, dict]:
    colours = [f"C{i % 10}" for i in range(len(names))]
    return {
        n: {"color": c, "linestyle": "-" if k != "baseline" else "--", "linewidth": 1.4 if k != "baseline" else 1.1}
        for n, k, c in zip(names, kinds, colours, strict=True)
    }


def _label(name: str, meets_spec: bool, stable: bool = True) -> str:
    """A design's legend entry: its name, and what is wrong with it."""
    return name if meets_spec else f"{name} (unstable)" if not stable else f"{name} (misses the spec)"


def bode_figure(b: BodeData):
    """The disturbance and noise maps of every design (a ``Figure``)."""
    fig = _figure(10, 7)
    top, bottom = fig.subplots(2, 1, sharex=True)
    st = _styles(b.names, b.kinds)
    for i, n in enumerate(b.names):
        label = _label(n, b.meets_spec[i], b.stable[i])
        top.semilogx(b.omega, b.disturbance_db[i], label=label, **st[n])
        bottom.semilogx(b.omega, b.noise_db[i], **st[n])
    lo, hi = b.disturbance_band
    top.axvspan(lo, hi, color="0.88", zorder=0, label=f"disturbance band {lo:g}..{hi:g} rad/s")
    lo, hi = b.noise_band
    bottom.axvspan(lo, hi, color="0.88", zorder=0, label=f"noise band {lo:g}..{hi:.0f} rad/s")
    if b.noise_bound_db is not None:  # a chatter/jitter-only spec has no dB band bound to draw
        bottom.hlines(b.noise_bound_db, lo, hi, colors="k", linewidth=2, label=f"noise bound {b.noise_bound_db:g} dB")
    top.set_ylabel("|theta/tau_l| [dB re rad/Nm]")
    bottom.set_ylabel("|theta/eps| [dB]" if b.noise_channel == "position" else "|u/eps| [dB re Nm/rad]")
    bottom.set_xlabel("frequency [rad/s]")
    top.set_title("Disturbance sensitivity (discrete loop)")
    bottom.set_title(
        "Noise sensitivity (discrete loop)" + (", torque channel" if b.noise_channel != "position" else "")
    )
    for ax in (top, bottom):
        ax.grid(True, which="both", alpha=0.3)
    for ax, y in ((top, b.disturbance_db), (bottom, b.noise_db)):  # the notch at Nyquist would set the scale
        hi = float(np.nanmax(y))
        ax.set_ylim(max(float(np.nanmin(y)), hi - 100.0) - 5, hi + 5)
    designs, band = top.get_legend_handles_labels()
    fig.legend(designs[:-1], band[:-1], loc="outside right upper", title="designs", **_LEGEND)
    top.legend([designs[-1]], [band[-1]], loc="lower right", **_LEGEND)
    bottom.legend(loc="lower left", **_LEGEND)
    return fig


def sensitivity_figure(b: BodeData):
    """|S| of every design with the Ms limit (a ``Figure``)."""
    fig = _figure(10, 4.5)
    ax = fig.subplots()
    st = _styles(b.names, b.kinds)
    for i, n in enumerate(b.names):
        ax.semilogx(b.omega, b.sensitivity_db[i], label=_label(n, b.meets_spec[i], b.stable[i]), **st[n])
    ax.axhline(b.ms_db, color="k", linewidth=2, label=f"Ms limit {b.ms_db:.2f} dB")
    ax.set_xlabel("frequency [rad/s]")
    ax.set_ylabel("|S| [dB]")
    ax.set_title("Sensitivity (discrete loop)")
    ax.set_ylim(max(np.nanmin(b.sensitivity_db) - 5, -80), max(np.nanmax(b.sensitivity_db), b.ms_db) + 3)
    ax.grid(True, which="both", alpha=0.3)
    fig.legend(loc="outside right upper", **_LEGEND)
    return fig


_DIRECTIONS = ((1, 1), (1, -1), (-1, 1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1))
_RINGS = (4, 12, 22, 34, 48, 64, 82)  # label offsets tried [points]; beyond the first, a leader line


def _label_box(anchor, offset, size, direction):
    """Display-space (x0, y0, x1, y1) of a label of ``size`` placed at ``anchor + offset`` as annotate aligns it."""
    (x, y), (ox, oy), (w, h), (dx, dy) = anchor, offset, size, direction
    x0 = x + ox - (0.0 if dx > 0 else w if dx < 0 else w / 2)
    y0 = y + oy - (0.0 if dy > 0 else h if dy < 0 else h / 2)
    return np.array([x0 - 2, y0 - 2, x0 + w + 2, y0 + h + 2])  # the label's white backing, and a gap


def _hits(box, boxes: np.ndarray) -> bool:
    """Whether ``box`` overlaps any row of ``boxes`` (x0, y0, x1, y1)."""
    if not len(boxes):
        return False
    b = np.asarray(boxes)
    return bool(np.any((box[0] < b[:, 2]) & (b[:, 0] < box[2]) & (box[1] < b[:, 3]) & (b[:, 1] < box[3])))


def _place_labels(fig, ax, xy: Sequence[tuple[float, float]], texts: Sequence[str], fontsize: float = 7) -> list:
    """Annotate each point so that no label overlaps another label, a point or the axes' edge.

    Offsets in eight directions at growing distances (a thin leader line
    beyond the nearest ring) are tried in turn, first avoiding the plotted
    lines as well, then not; the first free one is kept. The layout is fixed
    first, so the boxes computed are those drawn.
    """
    from matplotlib.font_manager import FontProperties

    renderer = fig.canvas.get_renderer()
    fig.draw_without_rendering()
    fig.set_layout_engine("none")  # positions measured now stay where they are
    ax.set_xlim(ax.get_xlim())
    ax.set_ylim(ax.get_ylim())
    frame = ax.get_window_extent(renderer)
    px = fig.dpi / 72.0
    centres = ax.transData.transform(np.asarray(xy, float).reshape(-1, 2))
    taken = [np.array([cx - 5 * px, cy - 5 * px, cx + 5 * px, cy + 5 * px]) for cx, cy in centres]
    lines = [ax.transData.transform(np.column_stack(ln.get_data())) for ln in ax.get_lines()]
    dense = [
        np.column_stack(
            [np.interp(np.linspace(0, len(v) - 1, 20 * len(v)), np.arange(len(v)), v[:, k]) for k in (0, 1)]
        )
        for v in lines
        if len(v) > 1 and np.all(np.isfinite(v))
    ]
    curve = np.concatenate(dense) if dense else np.zeros((0, 2))
    props = FontProperties(size=fontsize)
    out = []
    for (x, y), anchor, text in zip(xy, centres, texts, strict=True):
        w, h, _ = renderer.get_text_width_height_descent(text, props, ismath=False)
        choice = None
        for avoid_lines in (True, False):
            for ring, r in enumerate(_RINGS):
                for d in _DIRECTIONS:
                    offset = (d[0] * r * px, d[1] * r * 0.6 * px)
                    box = _label_box(anchor, offset, (w, h), d)
                    inside = frame.x0 <= box[0] and box[2] <= frame.x1 and frame.y0 <= box[1] and box[3] <= frame.y1
                    on_line = avoid_lines and bool(
                        np.any(
                            (curve[:, 0] > box[0])
                            & (curve[:, 0] < box[2])
                            & (curve[:, 1] > box[1])
                            & (curve[:, 1] < box[3])
                        )
                    )
                    if inside and not on_line and not _hits(box, taken):
                        choice = (ring, d, offset, box)
                        break
                if choice:
                    break
            if choice:
                break
        if choice is None:  # nowhere free: the nearest place, which may overlap
            d = _DIRECTIONS[0]
            choice = (0, d, (_RINGS[0] * px, _RINGS[0] * 0.6 * px), _label_box(anchor, (4 * px, 2.4 * px), (w, h), d))
        ring, d, offset, box = choice
        taken.append(box)
        out.append(
            ax.annotate(
                text,
                (x, y),
                xytext=(offset[0] / px, offset[1] / px),
                textcoords="offset points",
                fontsize=fontsize,
                ha="left" if d[0] > 0 else "right" if d[0] < 0 else "center",
                va="bottom" if d[1] > 0 else "top" if d[1] < 0 else "center",
                arrowprops={"arrowstyle": "-", "color": "0.45", "linewidth": 0.6, "shrinkA": 0, "shrinkB": 4}
                if ring
                else None,
                bbox={"boxstyle": "square,pad=0.05", "facecolor": "white", "edgecolor": "none", "alpha": 0.7},
            )
        )
    return out


def _convergence_note(limit) -> str:
    """``, not converged`` and the like for a limit curve's legend (``Limit.label``)."""
    state = limit.label.partition("(")[2].rstrip(")")
    return f", {state}" if state else ""


def tradeoff_figure(t: Tradeoff, points: Sequence[dict], noise_bound_db: float | None):
    """The trade-off curves and the design points (a ``Figure``).

    ``points`` are dicts with ``name``, ``noise_db``, ``disturbance_db`` [dB],
    ``meets_spec`` and ``stable`` (an unstable design's label says so);
    ``noise_bound_db`` [dB] is the spec's bound (None: no dB bound, no line).
    A chatter sweep (``t.swept == "chatter_bound"``) is drawn against the
    budget [mNm RMS, log scale]; its points, if any, need ``chatter_nm`` [N m].
    """
    from matplotlib.lines import Line2D

    chatter = getattr(t, "swept", "noise_bound_db") == "chatter_bound"  # duck-typed sweeps are dB sweeps
    scale = 1e3 if chatter else 1.0
    x_key = "chatter_nm" if chatter else "noise_db"
    fig = _figure(10, 5.5)
    ax = fig.subplots()
    markers = "osD^v<>"
    for i, c in enumerate(t.curves):
        ax.plot(scale * c.bounds_db, c.disturbance_db, marker=markers[i % len(markers)], markersize=4, label=c.family)
    if t.limit is not None:
        ax.plot(
            scale * t.limit.bounds_db,
            t.limit.bound_db,
            color="k",
            linestyle="--",
            marker=".",
            label=(
                f"limit, all LTI controllers (FIR N={t.limit.n}{_convergence_note(t.limit)})"
                if t.limit.converged and all(c is True for c in t.limit.converged)
                else f"Youla bound at FIR N={t.limit.n}{_convergence_note(t.limit)} (no limit)"
            ),
        )
    for p in points:
        ax.plot(scale * p[x_key], p["disturbance_db"], "k*" if p["meets_spec"] else "kx", markersize=7)
    if chatter:
        if t.spec.chatter_bound is not None:
            ax.axvline(1e3 * t.spec.chatter_bound, color="0.5", linestyle=":", label="spec chatter budget")
        ax.set_xscale("log")
        from matplotlib.ticker import FuncFormatter

        def plain(x, _, minor=False):  # 2, 5, 10, 20 mNm, not 2x10^0; minor ticks labelled at 2 and 5 only
            mantissa = round(x / 10 ** np.floor(np.log10(x))) if x > 0 else 0
            return f"{x:g}" if not minor or mantissa in (2, 5) else ""

        ax.xaxis.set_major_formatter(FuncFormatter(plain))
        ax.xaxis.set_minor_formatter(FuncFormatter(lambda x, pos: plain(x, pos, True)))
    elif noise_bound_db is not None:
        ax.axvline(noise_bound_db, color="0.5", linestyle=":", label=f"spec bound {noise_bound_db:g} dB")
    handles, labels = ax.get_legend_handles_labels()
    handles += [Line2D([], [], color="k", marker="*", linestyle="", markersize=7)] * any(
        p["meets_spec"] for p in points
    )
    labels += ["design of this report, meets the spec"] * any(p["meets_spec"] for p in points)
    handles += [Line2D([], [], color="k", marker="x", linestyle="", markersize=7)] * any(
        not p["meets_spec"] for p in points
    )
    labels += ["design of this report, misses the spec"] * any(not p["meets_spec"] for p in points)
    if chatter:
        q = t.problem.implementation.counts_per_rev
        ax.set_xlabel(f"encoder chatter budget [mNm RMS] ({q} counts/rev, white model, exact H2)")
        ax.set_title("Trade-off: certified optimum of each family against the chatter budget")
    else:
        ax.set_xlabel("noise bound: max noise map over the noise band [dB]")
        ax.set_title("Trade-off: certified optimum of each family against the noise bound")
    ax.set_ylabel("max |theta/tau_l| over the disturbance band [dB re rad/Nm]")
    ax.grid(True, alpha=0.3)
    ax.margins(x=0.08, y=0.1)  # room for the labels of points at the edges
    fig.legend(handles, labels, loc="outside right upper", **_LEGEND)
    texts = [p["name"] + ("" if p.get("stable", True) else " (unstable)") for p in points]
    _place_labels(fig, ax, [(scale * p[x_key], p["disturbance_db"]) for p in points], texts)
    return fig


SIM_GROUPS = (
    ("meet", "designs that meet the spec"),
    ("miss", "designs that miss the spec (own scale)"),
    ("outlier", "designs that would squash the top row's scale (own scale)"),
)


def simulation_groups(s: SimulationData) -> dict[str, list[tuple[int, str]]]:
    """Which designs go into which row of the simulation figure, with the note each one's legend entry gets.

    ``meet``: row indices of ``s`` that meet the spec, stay finite over the
    plotted window and whose peak |error| there is at most ``OUTLIER_FACTOR``
    times the median of those (they set the first row's scale); ``miss``:
    the finite ones that miss the spec; ``outlier``: those above the factor
    and those that diverged inside the window (traced up to it); ``hidden``:
    those that diverged before the window (nothing to draw). With no design
    meeting the spec, the median is over the finite ones.
    """
    n = len(s.names)
    finite = [i for i in range(n) if np.all(np.isfinite(s.error[i]))]
    meeting = [i for i in finite if s.meets_spec[i]]
    peak = {i: float(np.max(np.abs(s.error[i]))) for i in finite}
    median = float(np.median([peak[i] for i in meeting or finite])) if finite else 0.0
    groups: dict[str, list[tuple[int, str]]] = {"meet": [], "miss": [], "outlier": [], "hidden": []}
    for i in range(n):
        at = s.diverged_at_s[i]
        diverged = f"diverged at {at:.4g} s" if at is not None else "diverged"
        if i not in finite:
            inside = bool(np.any(np.isfinite(s.error[i])))
            groups["outlier" if inside else "hidden"].append((i, diverged))
        elif median > 0 and peak[i] > OUTLIER_FACTOR * median:
            note = f"peak error {peak[i] / median:.0f}x the median"
            groups["outlier"].append((i, note if s.meets_spec[i] else f"misses the spec, {note}"))
        else:
            groups["meet" if s.meets_spec[i] else "miss"].append((i, "" if s.meets_spec[i] else "misses the spec"))
    return groups


def simulation_figure(s: SimulationData):
    """The validation run, error and torque reference (a ``Figure``), one row per group of ``simulation_groups``.

    The first row is scaled to the designs that meet the spec; the others
    each have their own scale. Legend entries give each design's RMS torque
    chatter (the reference minus its moving mean over the window plotted).
    """
    groups = simulation_groups(s)
    rows = [(key, title) for key, title in SIM_GROUPS if groups[key] or key == "meet"]
    fig = _figure(13, 1.0 + 3.8 * len(rows))
    axes = fig.subplots(len(rows), 2, squeeze=False)
    st = _styles(s.names, s.kinds)
    bil = s.scenario == "bilateral"
    for (key, title), (left, right) in zip(rows, axes, strict=True):
        for i, note in groups[key]:
            n = s.names[i]
            chatter = float(np.sqrt(np.nanmean((s.torque[i] - s.torque_mean[i]) ** 2)))
            left.plot(s.time, 1e3 * s.error[i], label=f"{n}{f' ({note})' if note else ''}", **st[n])
            right.plot(s.time, s.torque_mean[i], label=f"{n}: chatter {1e3 * chatter:.3g} mNm RMS", **st[n])
        for label, t in s.events:
            for ax in (left, right):
                ax.axvline(t, color="0.5", linestyle=":", linewidth=1)
            left.annotate(
                label,
                (t, 1.0),
                xycoords=("data", "axes fraction"),
                fontsize=7,
                va="top",
                xytext=(2, -2),
                textcoords="offset points",
            )
        what = "Position difference around contact" if bil else "Position error around the load pulse"
        left.set_title(f"{what}\n{title}", fontsize=9)
        right.set_title(f"Torque reference, {1e3 * s.mean_window_s:g} ms moving mean\n{title}", fontsize=9)
        left.set_ylabel("theta_master - theta_slave [mrad]" if bil else "theta - theta_cmd [mrad]")
        right.set_ylabel("master torque reference u [Nm]" if bil else "torque reference u [Nm]")
        for ax in (left, right):
            ax.set_xlabel("time [s]")
            ax.grid(True, alpha=0.3)
            ax.set_xlim(s.time[0], s.time[-1])
            if groups[key]:
                ax.legend(**_LEGEND)
        if not groups[key]:
            left.text(0.5, 0.5, "no design meets the spec", transform=left.transAxes, ha="center")
    lines = [f"Validation: {s.description} ({'quantised encoder' if s.quantised else 'ideal sensing'})"]
    if groups["hidden"]:
        lines.append(
            "not drawn, diverged before this window: "
            + ", ".join(f"{s.names[i]} ({note})" for i, note in groups["hidden"])
        )
    # wrapped to the figure's width (about 170 characters of 9 pt on 13 inches): a longer line was cut at both sides
    fig.suptitle("\n".join(textwrap.fill(line, SUPTITLE_CHARS) for line in lines), fontsize=9)
    return fig


def draw_bode(b: BodeData, path: str | os.PathLike) -> None:
    """Draw ``bode_figure`` into ``path``."""
    save_png(bode_figure(b), path)


def draw_sensitivity(b: BodeData, path: str | os.PathLike) -> None:
    """Draw ``sensitivity_figure`` into ``path``."""
    save_png(sensitivity_figure(b), path)


def draw_tradeoff(t: Tradeoff, points: Sequence[dict], noise_bound_db: float | None, path: str | os.PathLike) -> None:
    """Draw ``tradeoff_figure`` into ``path``."""
    save_png(tradeoff_figure(t, points, noise_bound_db), path)


def draw_simulation(s: SimulationData, path: str | os.PathLike) -> None:
    """Draw ``simulation_figure`` into ``path``."""
    save_png(simulation_figure(s), path)
