"""The Monte Carlo store and its summary, in bounded memory.

A store is a directory::

    manifest.json             the run: design, problem, scenario, variations, samples, seed, chunk size
    chunks/chunk-000000.parquet   one file per finished chunk, one row per sample, written atomically

so a file that exists is complete and ``--resume`` simulates only the missing
chunks. The summary reads the store chunk by chunk: exact percentiles come
from histogram passes that narrow down to the bin holding each rank
(``order_statistics``), so nothing of the size of the run is held at once.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .output import json_safe, write_atomic

__all__ = [
    "Store",
    "MonteCarloResult",
    "summarise",
    "order_statistics",
    "plan_from_manifest",
    "draw_distributions",
    "summary_text",
]

FORMAT = "dobopt-montecarlo/1"
SUMMARY_METRICS = ("peak_error_rad", "rms_error_rad", "chatter_nm")
PERCENTILES = (50.0, 90.0, 99.0)


def _canonical(data) -> dict:
    return json.loads(json.dumps(json_safe(data)))


class Store:
    """A run's directory: its manifest and one Parquet file per finished chunk."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        manifest = self.path / "manifest.json"
        if not manifest.is_file():
            raise ValueError(f"{str(path)!r} holds no Monte Carlo run (no manifest.json)")
        try:
            self.manifest = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{manifest}: unreadable ({exc})") from None
        if self.manifest.get("format") != FORMAT:
            raise ValueError(f"{manifest}: not a {FORMAT} store")
        self.token = hashlib.sha256(json.dumps(self.manifest, sort_keys=True).encode()).hexdigest()[:16]

    @classmethod
    def open(cls, path: str | os.PathLike, plan, resume: bool = False, create: bool = True) -> Store | None:
        """The store for ``plan`` at ``path``: the same run's (``resume``, checked to match) or a new one.

        With ``create=False`` only the checks run, and None stands for a store still to create.
        """
        target = Path(path)
        manifest = {"format": FORMAT, **_canonical(plan.to_dict())}
        if target.exists() and not target.is_dir():
            raise ValueError(f"--out {str(path)!r} is a file, not a directory")
        if (target / "manifest.json").is_file():
            store = cls(target)
            if not resume:
                raise ValueError(f"--out {str(path)!r} holds a Monte Carlo run: add --resume to continue it")
            if store.manifest != manifest:
                diff = sorted(k for k in manifest if store.manifest.get(k) != manifest[k])
                raise ValueError(f"--resume: {str(path)!r} holds a different run ({', '.join(diff)} differ)")
            return store
        if target.is_dir() and any(target.iterdir()):
            raise ValueError(f"--out {str(path)!r} exists and is not a Monte Carlo store")
        if not target.resolve().parent.is_dir():
            raise ValueError(f"--out {str(path)!r}: directory {str(target.parent)!r} does not exist")
        if not create:
            return None
        (target / "chunks").mkdir(parents=True, exist_ok=True)
        text = json.dumps(manifest, indent=2) + "\n"
        write_atomic(target / "manifest.json", lambda fh: fh.write(text), option="--out")
        return cls(target)

    @property
    def chunk(self) -> int:
        return int(self.manifest["chunk"])

    @property
    def samples(self) -> int:
        return int(self.manifest["samples"])

    def _file(self, index: int) -> Path:
        return self.path / "chunks" / f"chunk-{index:06d}.parquet"

    def done(self) -> set[int]:
        """Indices of the chunks stored."""
        return {int(p.stem.split("-")[1]) for p in (self.path / "chunks").glob("chunk-*.parquet")}

    def write_chunk(self, index: int, columns: Mapping[str, np.ndarray]) -> None:
        """Store one chunk's rows atomically (a temporary file and a rename)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({k: np.asarray(v) for k, v in columns.items()})
        write_atomic(self._file(index), lambda fh: pq.write_table(table, fh), mode="wb", option="--out")

    def tables(self, columns: Iterable[str] | None = None) -> Iterator:
        """The stored chunks as pyarrow tables, in sample order, one at a time."""
        import pyarrow.parquet as pq

        for index in sorted(self.done()):
            yield pq.read_table(self._file(index), columns=None if columns is None else list(columns))

    def row(self, sample: int) -> dict:
        """The stored row of one sample."""
        import pyarrow.parquet as pq

        if isinstance(sample, bool) or not isinstance(sample, int) or not 0 <= sample < self.samples:
            raise ValueError(f"--replay index {sample!r} is out of range: allowed 0..{self.samples - 1}")
        index = sample // self.chunk
        if index not in self.done():
            raise ValueError(f"--replay: sample {sample} is in chunk {index}, not yet simulated (resume the run)")
        rows = pq.read_table(self._file(index)).to_pylist()
        return rows[sample - index * self.chunk]


def plan_from_manifest(manifest: Mapping):
    """The MonteCarloPlan a store was made by (to replay its samples)."""
    import control

    from .loop import Loop
    from .model import Implementation, Nominal, Outer, Problem
    from .montecarlo import MonteCarloPlan, parse_montecarlo
    from .plants import LtiPlant, plant_from_table
    from .scenarios import SCENARIOS

    p = manifest["problem"]
    plant = dict(p["plant"])
    if plant.get("model") == "lti":
        plant = LtiPlant(control.ss(*(np.array(plant[k], float) for k in "ABCD"), plant["dt"]))
    else:
        plant = plant_from_table(plant)
    impl = dict(p["implementation"])
    impl["torque_limit"] = math.inf if impl["torque_limit"] is None else impl["torque_limit"]
    problem = Problem(plant, Nominal(**p["nominal"]), Outer(**p["controller"]), Implementation(**impl))
    sc = dict(manifest["scenario"])
    cls = SCENARIOS[sc.pop("name")]
    kind = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in sc.items()})
    mc = dict(manifest["montecarlo"])
    table = {**mc.pop("variations"), **{k: v for k, v in mc.items() if v is not None}}
    settings = parse_montecarlo(table, "manifest")
    loop = Loop(problem, manifest["design"]["family"], manifest["design"]["params"])
    return MonteCarloPlan(loop, kind, settings, manifest["samples"], manifest["seed"])


def order_statistics(
    read: Callable[[], Iterable[np.ndarray]], ranks: Iterable[int], bins: int = 4096, cap: int = 65536
) -> dict[int, float]:
    """Exact order statistics (0-based ranks) of values read chunk by chunk.

    ``read()`` gives a fresh iterator over arrays of finite values. Each pass
    either histograms the interval known to hold a rank (4096 bins, with each
    bin's smallest and largest value) and narrows the interval to the bin that
    holds it, or, once that bin has at most ``cap`` values, collects and sorts
    them. Memory is O(bins + cap), whatever the number of values.
    """
    lo, hi, n = math.inf, -math.inf, 0
    for x in read():
        if x.size:
            lo, hi, n = min(lo, float(x.min())), max(hi, float(x.max())), n + x.size
    ranks = sorted(set(int(r) for r in ranks))
    if any(not 0 <= r < n for r in ranks):
        raise ValueError(f"order_statistics: ranks must lie in [0, {n - 1}]")
    state = {r: ("collect" if n <= cap else "hist", lo, hi, 0) for r in ranks}
    out = {}
    while state:
        hist = {
            (a, b): [np.zeros(bins, np.int64), np.full(bins, np.inf), np.full(bins, -np.inf), 0]
            for m, a, b, _ in state.values()
            if m == "hist"
        }
        coll = {(a, b): [] for m, a, b, _ in state.values() if m == "collect"}
        for x in read():
            for (a, b), acc in hist.items():
                acc[3] += int(np.count_nonzero(x < a))
                sel = x[(x >= a) & (x <= b)]
                k = np.minimum(((sel - a) / (b - a) * bins).astype(np.int64), bins - 1)
                acc[0] += np.bincount(k, minlength=bins)
                np.minimum.at(acc[1], k, sel)
                np.maximum.at(acc[2], k, sel)
            for (a, b), acc in coll.items():
                acc.append(x[(x >= a) & (x <= b)])
        for r, (mode, a, b, below) in list(state.items()):
            if mode == "collect":
                out[r] = float(np.sort(np.concatenate(coll[(a, b)]))[r - below])
                del state[r]
                continue
            counts, mins, maxs, _ = hist[(a, b)]
            cum = below + np.cumsum(counts)
            j = int(np.searchsorted(cum, r, side="right"))
            below2, a2, b2 = int(cum[j] - counts[j]), float(mins[j]), float(maxs[j])
            if a2 == b2:
                out[r] = a2
                del state[r]
            else:
                state[r] = ("collect" if counts[j] <= cap else "hist", a2, b2, below2)
    return out


def _percentiles(read, n: int, percentiles=PERCENTILES) -> dict[str, float]:
    """numpy's default (linear) percentiles, from exact order statistics."""
    if n == 0:
        return {f"p{p:g}": None for p in percentiles}
    pos = {p: p / 100 * (n - 1) for p in percentiles}
    stats = order_statistics(read, [r for x in pos.values() for r in (math.floor(x), math.ceil(x))])
    out = {}
    for p, x in pos.items():
        a, b, t = stats[math.floor(x)], stats[math.ceil(x)], x - math.floor(x)
        out[f"p{p:g}"] = b - (b - a) * (1 - t) if t >= 0.5 else a + (b - a) * t  # numpy's lerp
    return out


@dataclass(frozen=True)
class MonteCarloResult:
    """What a Monte Carlo run found.

    ``metrics``: per figure [rad, Nm], the number of samples with a value and
    its p50, p90, p99 and max (numpy's linear percentiles, exact); diverged
    samples have no value. ``diverged_probability``: the share of samples
    that diverged. ``limits``: per limit, the value and the share of samples
    exceeding it or diverging. ``worst``: the worst samples (diverged first,
    then by peak error), each a stored row with its chunk and seed for replay.
    """

    store: str | None
    samples: int
    seed: int
    chunk: int
    scenario: str
    design: dict
    variations: dict
    metrics: dict
    diverged: int
    diverged_probability: float
    limits: dict
    worst: tuple
    elapsed_s: float = 0.0
    histograms: dict = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict:
        out = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "histograms"}
        out["worst"] = list(self.worst)
        return out


def _values(store: Store, name: str) -> Callable[[], Iterator[np.ndarray]]:
    def read():
        for t in store.tables([name]):
            x = t.column(name).to_numpy()
            yield x[np.isfinite(x)]

    return read


def summarise(
    store: Store,
    limits: Mapping[str, float] | None = None,
    worst: int = 10,
    elapsed_s: float = 0.0,
    keep_store: bool = True,
) -> MonteCarloResult:
    """Summary of a store, reading it chunk by chunk.

    Parameters
    ----------
    store : Store
    limits : mapping
        ``{metric: limit}`` [rad, Nm]; metric one of ``dobopt.montecarlo.METRICS``.
    worst : int
        Number of worst samples to report.
    """
    limits = dict(limits or {})
    m = store.manifest
    n = diverged = 0
    exceed = dict.fromkeys(limits, 0)
    counts = dict.fromkeys(SUMMARY_METRICS, 0)
    spans = {k: [math.inf, -math.inf] for k in SUMMARY_METRICS}
    top = None
    for t in store.tables():
        cols = {k: t.column(k).to_numpy(zero_copy_only=False) for k in t.column_names}
        n += len(cols["sample"])
        div = cols["diverged"]
        diverged += int(div.sum())
        for k, lim in limits.items():
            exceed[k] += int(np.count_nonzero(cols[k] > lim)) + int(div.sum())
        for k in SUMMARY_METRICS:
            x = cols[k][np.isfinite(cols[k]) & (cols[k] > 0)]
            counts[k] += int(np.isfinite(cols[k]).sum())
            if x.size:
                spans[k] = [min(spans[k][0], float(x.min())), max(spans[k][1], float(x.max()))]
        peak = np.where(np.isfinite(cols["peak_error_rad"]), cols["peak_error_rad"], -np.inf)
        score = np.where(div, np.inf, peak)
        best = np.lexsort((cols["sample"], -score))[:worst]  # only these can enter the worst
        rows = [{k: v[i].item() for k, v in cols.items()} | {"_score": float(score[i])} for i in best]
        top = sorted([*(top or []), *rows], key=lambda r: (-r["_score"], r["sample"]))[:worst]
    if n != store.samples:
        raise ValueError(f"{store.path}: {n} of {store.samples} samples stored; resume the run to complete it")
    metrics, histograms = {}, {}
    for k in SUMMARY_METRICS:
        read = _values(store, k)
        stats = _percentiles(read, counts[k])
        mx = max((float(x.max()) for x in read() if x.size), default=None)
        metrics[k] = {"count": counts[k], **stats, "max": mx}
        lo, hi = spans[k]
        if lo < hi:
            edges = np.linspace(lo, hi, 61)
            h = sum(np.histogram(x, edges)[0] for x in read())
            histograms[k] = (edges, np.asarray(h), counts[k])
    worst_rows = []
    for r in top or []:
        r.pop("_score")
        chunk = r["sample"] // store.chunk
        r["chunk"] = chunk
        r["seed"] = {"run_seed": m["seed"], "spawn_key": [chunk]}
        if keep_store:
            r["replay"] = f"dobopt simulate --replay {store.path}:{r['sample']}"
        worst_rows.append(json_safe(r))
    return MonteCarloResult(
        str(store.path) if keep_store else None,
        n,
        m["seed"],
        store.chunk,
        m["scenario"]["name"],
        m["design"],
        m["montecarlo"]["variations"],
        metrics,
        diverged,
        diverged / n,
        {k: {"limit": v, "probability": exceed[k] / n} for k, v in limits.items()},
        tuple(worst_rows),
        elapsed_s,
        histograms,
    )


def draw_distributions(result: MonteCarloResult, path: str | os.PathLike) -> None:
    """Histogram (top) and CDF (bottom) of peak error, RMS error and chatter, as a PNG."""
    from matplotlib.figure import Figure

    from .figures import figure_style, save_png

    labels = {"peak_error_rad": "peak error [mrad]", "rms_error_rad": "RMS error [mrad]", "chatter_nm": "chatter [mNm]"}
    with figure_style():
        fig = Figure(figsize=(12, 6))
        axes = fig.subplots(2, 3)
        for col, k in enumerate(SUMMARY_METRICS):
            top, bottom = axes[0, col], axes[1, col]
            if k in result.histograms:
                edges, h, total = result.histograms[k]
                top.stairs(h / max(total, 1), 1e3 * edges, fill=True, alpha=0.5)
                bottom.stairs(np.cumsum(h) / max(total, 1), 1e3 * edges, baseline=None, color="C1")
            for p in ("p50", "p90", "p99"):
                v = result.metrics[k].get(p)
                if v is not None:
                    for ax in (top, bottom):
                        ax.axvline(1e3 * v, color="k", linestyle=":", linewidth=0.8)
            top.set_title(f"{labels[k]}; p50/p90/p99 dotted", fontsize=9)
            top.set_ylabel("share of samples")
            bottom.set_ylabel("CDF")
            bottom.set_ylim(0, 1.02)
            bottom.set_xlabel(labels[k])
            for ax in (top, bottom):
                ax.grid(True, alpha=0.3)
        fig.suptitle(
            f"{result.samples} samples, {result.scenario} scenario, {result.design['family']}; "
            f"diverged {100 * result.diverged_probability:.2f} %",
            fontsize=10,
        )
        fig.subplots_adjust(left=0.06, right=0.98, bottom=0.09, top=0.9, wspace=0.3, hspace=0.3)
        save_png(fig, path)


def summary_text(result: MonteCarloResult) -> str:
    """The summary as lines for a terminal (mrad, mNm)."""
    lines = [
        f"montecarlo: {result.samples} samples of {result.design['family']}:"
        + ",".join(f"{k}={v:g}" for k, v in result.design["params"].items())
        + f" in the {result.scenario} scenario; seed {result.seed}, {result.chunk} samples per chunk",
        "varied: " + (", ".join(f"{k} ({v['distribution']})" for k, v in result.variations.items()) or "nothing"),
    ]
    rows = [("figure", "samples", "p50", "p90", "p99", "max")]
    for k, label in (
        ("peak_error_rad", "peak error mrad"),
        ("rms_error_rad", "rms error mrad"),
        ("chatter_nm", "chatter mNm"),
    ):
        m = result.metrics[k]
        rows.append(
            (
                label,
                str(m["count"]),
                *("-" if m[p] is None else f"{1e3 * m[p]:.4g}" for p in ("p50", "p90", "p99", "max")),
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    table = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    table.insert(1, "  ".join("-" * w for w in widths))
    lines += table
    lines.append(f"diverged: {result.diverged} of {result.samples} ({100 * result.diverged_probability:.3g} %)")
    for k, v in result.limits.items():
        name, unit = k.rsplit("_", 1)
        lines.append(
            f"P({name.replace('_', ' ')} > {1e3 * v['limit']:g} m{'rad' if unit == 'rad' else 'Nm'} or diverged)"
            f" = {v['probability']:.4g}"
        )
    if result.worst:
        lines.append("worst samples (diverged first, then by peak error):")
        for r in result.worst:
            varied = " ".join(f"{k}={r[k]:.6g}" for k in result.variations if k in r)
            fig = (
                "diverged"
                if r["diverged"]
                else f"peak {1e3 * r['peak_error_rad']:.4g} mrad"
                if r["peak_error_rad"] is not None
                else "no peak"
            )
            lines.append(
                f"  #{r['sample']} (chunk {r['chunk']}): {fig}; {varied}"
                + (f"; {r['replay']}" if "replay" in r else "")
            )
    return "\n".join(lines)
