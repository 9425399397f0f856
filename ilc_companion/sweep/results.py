"""A sweep's results: one table with a row per trial (results.csv, and results.parquet where
pyarrow is installed, as Ray Tune brings it) and sweep.md, the configurations ranked by the
spec's figure with their spread over seeds, with plots where matplotlib is installed."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from .. import extras
from ..progress import format_mse
from ..run_directory import atomic_write
from .spec import Spec

_FIGURES = ("rms_continuous", "lag_s", "floor_hover", "floor_flights", "stop", "stop_reason", "wall_s",
            "exit_code", "error", "run_dir")


def figure(spec: Spec, row: dict) -> float | None:
    """The figure the spec ranks by, of one trial; None if the trial did not fly far enough."""
    mse = row.get("mse") or []
    if spec.rank_by == "rms-last":
        return row.get("rms_continuous")
    if not mse:
        return None
    if spec.rank_by == "mse-best":
        return min(mse)
    if spec.rank_by == "mse-sum":
        return sum(mse)
    at = spec.rank_iteration()
    if at is None:
        return mse[-1]
    if at < len(mse):
        return mse[at]
    return mse[-1] if row.get("stop") == "criterion" else None  # met before K: the table stays what flew


def table(spec: Spec, rows: list[dict]) -> tuple[list[str], list[dict]]:
    """The columns and the flat rows of results.csv: the trial, its axes, MSE per iteration, figures."""
    axes = [a.name for a in spec.axes]
    flights = max((len(r.get("mse") or []) for r in rows), default=0)
    columns = ["trial", *axes, *(f"mse_{k}" for k in range(flights)), "mse_last", "mse_best", "figure", *_FIGURES]
    flat = []
    for row in rows:
        mse = row.get("mse") or []
        entry = {"trial": row["trial"], **{a: _cell(row.get(f"axis:{a}")) for a in axes},
                 **{f"mse_{k}": mse[k] if k < len(mse) else None for k in range(flights)},
                 "mse_last": mse[-1] if mse else None, "mse_best": min(mse) if mse else None,
                 "figure": figure(spec, row), **{name: row.get(name) for name in _FIGURES}}
        flat.append(entry)
    for axis in axes:  # a column of numbers and texts (gain 0.3 and [0.3, 0.3, 0, 0]): all texts, as the CSV
        kinds = {type(entry[axis]) for entry in flat if entry[axis] is not None}
        if len(kinds - {int, float}) > 1 or (kinds - {int, float} and kinds & {int, float}):
            for entry in flat:
                entry[axis] = None if entry[axis] is None else str(entry[axis])
    return columns, flat


def _cell(value):
    return json.dumps(value) if isinstance(value, (list, dict)) else value


def write_results(spec: Spec, rows: list[dict], out: Path) -> list[Path]:
    """results.csv, results.parquet (with pyarrow) and sweep.md (with its plots) in `out`."""
    columns, flat = table(spec, rows)
    text = io.StringIO()
    writer = csv.DictWriter(text, columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: ("" if v is None else v) for k, v in entry.items()} for entry in flat)
    written = [out / "results.csv"]
    atomic_write(written[0], text.getvalue())
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError:
        pass
    else:
        pyarrow.parquet.write_table(pyarrow.Table.from_pylist(flat), out / "results.parquet")
        written.append(out / "results.parquet")
    written.append(_summary(spec, rows, out))
    return written


def configurations(spec: Spec, rows: list[dict]) -> list[tuple[dict, list[dict]]]:
    """Trials grouped by their settings other than the seed: (settings, trials), best first by
    the mean of the spec's figure over the group's seeds (groups with no figure last)."""
    groups: dict[str, tuple[dict, list[dict]]] = {}
    for row in rows:
        settings = {a.name: row.get(f"axis:{a.name}") for a in spec.axes if a.name != "seed"}
        groups.setdefault(json.dumps(settings, sort_keys=True), (settings, []))[1].append(row)

    def mean_figure(group):
        values = [v for v in (figure(spec, r) for r in group[1]) if v is not None]
        return (0, float(np.mean(values))) if values and len(values) == len(group[1]) else (1, math.inf)
    return sorted(groups.values(), key=mean_figure)


def _summary(spec: Spec, rows: list[dict], out: Path) -> Path:
    failed = [r for r in rows if r.get("error")]
    ranked = configurations(spec, rows)
    lines = [f"# Sweep {spec.source.name}", "",
             f"Mission `{Path(spec.mission).name}`, plant {spec.plant}, search {spec.search}: {len(rows)} trials, "
             f"{len(failed)} failed. Ranked by {spec.rank_by} (MSE in m², RMS in m), mean over each "
             f"configuration's trials (its seeds), lowest first.", "",
             "| rank | configuration | trials | mean | best | worst | MSE per iteration (mean) |",
             "|---:|---|---:|---:|---:|---:|---|"]
    for rank, (settings, group) in enumerate(ranked, start=1):
        values = [v for v in (figure(spec, r) for r in group) if v is not None]
        spread = (f"{format_mse(float(np.mean(values)))} | {format_mse(min(values))} | {format_mse(max(values))}"
                  if values else "– | – | –")
        curve = _mean_curve(group)
        lines.append(f"| {rank} | {said(settings)} | {len(group)} | {spread} | "
                     + " ".join(format_mse(m) for m in curve) + " |")
    if failed:
        lines += ["", "Failed trials:", ""] + [f"- {r['trial']}: {r['error']}" for r in failed]
    plots = _plots(spec, ranked, out)
    lines += [""] + [f"![{name}]({name}.png)" for name in plots] + [""]
    path = out / "sweep.md"
    atomic_write(path, "\n".join(lines))
    return path


def said(settings: dict) -> str:
    """A configuration in words: its settings, numbers to 4 significant digits."""
    return ", ".join(f"{k} {f'{v:.4g}' if isinstance(v, float) else v}" for k, v in settings.items()) or \
        "(the mission as written)"


def _mean_curve(group: list[dict]) -> list[float]:
    """MSE per iteration, the mean over the trials that flew that iteration."""
    longest = max((len(r.get("mse") or []) for r in group), default=0)
    return [float(np.mean([r["mse"][k] for r in group if len(r.get("mse") or []) > k])) for k in range(longest)]


def _plots(spec: Spec, ranked: list[tuple[dict, list[dict]]], out: Path) -> list[str]:
    if not extras.installed("report"):
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made = []
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for settings, group in ranked[:8]:
        longest = max((len(r.get("mse") or []) for r in group), default=0)
        if not longest:
            continue
        k = np.arange(longest)
        per = [[r["mse"][i] for r in group if len(r.get("mse") or []) > i] for i in k]
        line, = ax.semilogy(k, [np.mean(v) for v in per], "o-", ms=3, label=said(settings))
        ax.fill_between(k, [min(v) for v in per], [max(v) for v in per], color=line.get_color(), alpha=0.15)
    if ax.lines:
        ax.set_xlabel("iteration k")
        ax.set_ylabel("MSE [m²] (band: over the seeds)")
        ax.set_title("MSE over iterations, the best configurations")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "mse.png", dpi=110)
        made.append("mse")
    plt.close(fig)
    varied = [a for a in spec.axes if a.name != "seed" and len(a.values) > 1]
    if spec.search == "grid" and len(varied) == 2:
        first, second = varied
        grid = np.full((len(first.values), len(second.values)), np.nan)
        for settings, group in ranked:
            values = [v for v in (figure(spec, r) for r in group) if v is not None]
            if values:
                grid[first.values.index(settings[first.name]), second.values.index(settings[second.name])] = \
                    np.mean(values)
        fig, ax = plt.subplots(figsize=(6, 4.5))
        shown = ax.imshow(np.log10(grid), origin="lower", aspect="auto", cmap="viridis_r")
        ax.set_xticks(range(len(second.values)), [str(v) for v in second.values])
        ax.set_yticks(range(len(first.values)), [str(v) for v in first.values])
        ax.set_xlabel(second.name)
        ax.set_ylabel(first.name)
        fig.colorbar(shown, label=f"log10 {spec.rank_by} (mean over seeds)")
        fig.tight_layout()
        fig.savefig(out / "heatmap.png", dpi=110)
        plt.close(fig)
        made.append("heatmap")
    return made
