"""Report figures: matplotlib drawing, styling and reproducible PNG files.

Each ``draw_*`` function turns the plain values ``dobopt.report`` builds
(``BodeData``, ``SimulationData``, the ``Tradeoff`` and the design points)
into one PNG file:

- ``draw_bode``: |theta/tau_l| and the noise map of every design, with the
  disturbance band, the noise band and the noise bound;
- ``draw_sensitivity``: |S| with the Ms limit;
- ``draw_tradeoff``: each family's best certified low-band figure against
  the noise bound, the limit over all LTI controllers if computed, and the
  designs of the report as points;
- ``draw_simulation``: the validation run, side by side: position error
  around the load pulse (master-slave difference around contact in
  bilateral control) and the torque reference.

Call them inside ``figure_style()`` (matplotlib's default style, whatever
the user's matplotlibrc says). matplotlib is imported only inside these
functions, on an Agg canvas, so ``import dobopt`` stays light; ``save_png``
writes no software tag, so the same figure gives byte-identical files.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: report imports this module
    from .report import BodeData, SimulationData
    from .tradeoff import Tradeoff

__all__ = [
    "DPI",
    "figure_style",
    "save_png",
    "draw_bode",
    "draw_sensitivity",
    "draw_tradeoff",
    "draw_simulation",
]

DPI = 100


@contextlib.contextmanager
def figure_style() -> Iterator[None]:
    """matplotlib's default style and a fixed SVG hash salt, for reproducible figures."""
    import matplotlib
    import matplotlib.style  # a submodule: ``import matplotlib`` alone does not load it

    with matplotlib.style.context("default"), matplotlib.rc_context({"svg.hashsalt": "dobopt"}):
        yield


def _figure(width: float, height: float):
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), dpi=DPI, layout="constrained")


def save_png(fig, path: str | os.PathLike) -> None:
    """Save a matplotlib figure as PNG, reproducibly (Agg, no software tag)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.savefig(path, format="png", dpi=DPI, metadata={"Software": None})


def _styles(names: Sequence[str], kinds: Sequence[str]) -> dict[str, dict]:
    colours = [f"C{i % 10}" for i in range(len(names))]
    return {
        n: {"color": c, "linestyle": "-" if k != "baseline" else "--", "linewidth": 1.4 if k != "baseline" else 1.1}
        for n, k, c in zip(names, kinds, colours, strict=True)
    }


def draw_bode(b: BodeData, path: str | os.PathLike) -> None:
    """Draw the disturbance and noise maps of every design into ``path``."""
    fig = _figure(9, 7)
    top, bottom = fig.subplots(2, 1, sharex=True)
    st = _styles(b.names, b.kinds)
    for i, n in enumerate(b.names):
        top.semilogx(b.omega, b.disturbance_db[i], label=n, **st[n])
        bottom.semilogx(b.omega, b.noise_db[i], label=n, **st[n])
    top.axvspan(*b.disturbance_band, color="0.85", zorder=0, label="disturbance band")
    bottom.axvspan(*b.noise_band, color="0.85", zorder=0, label="noise band")
    bottom.hlines(
        b.noise_bound_db, *b.noise_band, colors="k", linewidth=2, label=f"noise bound {b.noise_bound_db:g} dB"
    )
    top.set_ylabel("|theta/tau_l| [dB re rad/Nm]")
    bottom.set_ylabel("|theta/eps| [dB]" if b.noise_channel == "position" else "|u/eps| [dB re Nm/rad]")
    bottom.set_xlabel("frequency [rad/s]")
    top.set_title("Disturbance sensitivity (discrete loop)")
    bottom.set_title("Noise sensitivity (discrete loop)")
    for ax in (top, bottom):
        ax.grid(True, which="both", alpha=0.3)
    top.legend(fontsize=7, ncol=2)
    for ax, y in ((top, b.disturbance_db), (bottom, b.noise_db)):  # the notch at Nyquist would set the scale
        hi = float(np.nanmax(y))
        ax.set_ylim(max(float(np.nanmin(y)), hi - 100.0) - 5, hi + 5)
    save_png(fig, path)


def draw_sensitivity(b: BodeData, path: str | os.PathLike) -> None:
    """Draw |S| of every design with the Ms limit into ``path``."""
    fig = _figure(9, 4)
    ax = fig.subplots()
    st = _styles(b.names, b.kinds)
    for i, n in enumerate(b.names):
        ax.semilogx(b.omega, b.sensitivity_db[i], label=n, **st[n])
    ax.axhline(b.ms_db, color="k", linewidth=2, label=f"Ms limit {b.ms_db:.2f} dB")
    ax.set_xlabel("frequency [rad/s]")
    ax.set_ylabel("|S| [dB]")
    ax.set_title("Sensitivity (discrete loop)")
    ax.set_ylim(max(np.nanmin(b.sensitivity_db) - 5, -80), max(np.nanmax(b.sensitivity_db), b.ms_db) + 3)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    save_png(fig, path)


def draw_tradeoff(t: Tradeoff, points: Sequence[dict], noise_bound_db: float, path: str | os.PathLike) -> None:
    """Draw the trade-off curves and the design points into ``path``.

    ``points`` are dicts with ``name``, ``noise_db``, ``disturbance_db`` [dB]
    and ``meets_spec``; ``noise_bound_db`` [dB] is the spec's bound.
    """
    fig = _figure(9, 5)
    ax = fig.subplots()
    markers = "osD^v<>"
    for i, c in enumerate(t.curves):
        ax.plot(c.bounds_db, c.disturbance_db, marker=markers[i % len(markers)], markersize=4, label=c.family)
    if t.limit is not None:
        ax.plot(
            t.limit.bounds_db,
            t.limit.bound_db,
            color="k",
            linestyle="--",
            marker=".",
            label=f"limit, all LTI controllers (FIR N={t.limit.n})",
        )
    for p in points:
        style = "k*" if p["meets_spec"] else "kx"
        ax.plot(p["noise_db"], p["disturbance_db"], style, markersize=6)
        ax.annotate(
            p["name"], (p["noise_db"], p["disturbance_db"]), fontsize=6, xytext=(3, 3), textcoords="offset points"
        )
    ax.axvline(noise_bound_db, color="0.5", linestyle=":", label=f"spec bound {noise_bound_db:g} dB")
    ax.set_xlabel("noise bound: max noise map over the noise band [dB]")
    ax.set_ylabel("best max |theta/tau_l| over the disturbance band [dB]")
    ax.set_title("Trade-off: certified optimum per family (designs of this report: *, x = misses the spec)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    save_png(fig, path)


def draw_simulation(s: SimulationData, kinds: dict[str, str], path: str | os.PathLike) -> None:
    """Draw the validation run (error, torque reference) into ``path``; ``kinds`` by design name."""
    fig = _figure(12, 4.5)
    left, right = fig.subplots(1, 2, sharex=True)
    st = _styles(s.names, [kinds[n] for n in s.names])
    for i, n in enumerate(s.names):
        left.plot(s.time, 1e3 * s.error[i], label=n, **st[n])
        right.plot(s.time, s.torque[i], **{**st[n], "linestyle": "-", "linewidth": 0.5, "alpha": 0.35})
        right.plot(s.time, s.torque_mean[i], label=n, **st[n])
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
    bil = s.scenario == "bilateral"
    left.set_ylabel("theta_master - theta_slave [mrad]" if bil else "theta - theta_cmd [mrad]")
    right.set_ylabel("master torque reference u [Nm]" if bil else "torque reference u [Nm]")
    left.set_title("Position difference around contact" if bil else "Position error around the load pulse")
    right.set_title(f"Torque reference (thin: samples, bold: {1e3 * s.mean_window_s:g} ms mean)")
    for ax in (left, right):
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
    left.legend(fontsize=7)
    save_png(fig, path)
