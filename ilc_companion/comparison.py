"""`ilc-companion report RUN1 RUN2 ...`: runs side by side, two laws or two vehicles on one
mission: their MSE curves overlaid (log scale) and a table of what flew each and how it learned,
into a folder of the user's choice. Runs of different paths are compared too, and said to be."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import extras
from .progress import format_mse
from .report import ReportError, RunView, floor_bracket, options_words, plant_words, read_run

COMPARISON_NAME_LIMIT = 120  # characters of the default folder's name: runs' names joined, then cut


@dataclass
class Compared:
    name: str  # as the figure and the table say it: the run directory's name
    view: RunView

    @property
    def mse(self) -> list[float]:
        return [e.mse for e in self.view.entries]

    @property
    def index(self) -> list[int]:
        return [e.index for e in self.view.entries]


def default_comparison_dir(run_dirs: list[Path]) -> Path:
    """Beside the first run: comparison-A-vs-B(-vs-C ...), cut to a sane length."""
    names = [Path(r).resolve().name for r in run_dirs]
    name = "comparison-" + "-vs-".join(names)
    if len(name) > COMPARISON_NAME_LIMIT:
        name = f"comparison-{names[0]}-and-{len(names) - 1}-more"[:COMPARISON_NAME_LIMIT]
    return Path(run_dirs[0]).resolve().parent / name


def _names(run_dirs: list[Path]) -> list[str]:
    """Each run's folder name; the parent's too where two share a name (runs/a/X and runs/b/X)."""
    paths = [Path(r).resolve() for r in run_dirs]
    names = [p.name for p in paths]
    return [f"{p.parent.name}/{p.name}" if names.count(p.name) > 1 else p.name for p in paths]


def _same_path(views: list[RunView]) -> bool:
    first = views[0].mission
    return all(v.mission.rows.shape == first.rows.shape and np.allclose(v.mission.rows, first.rows, atol=1e-9)
               and v.mission.timing.waypoint_rate == first.timing.waypoint_rate for v in views[1:])


def write_comparison(run_dirs: list[Path], out: Path | None = None) -> Path:
    """mse.png and comparison.md of `run_dirs` into `out` (default: beside the first run);
    ReportError (one line, naming the run and its file) for one that cannot be read."""
    if not extras.installed("report"):
        raise ReportError(f"{extras.ExtraMissing('report')}; then 'ilc-companion report RUN1 RUN2' compares them")
    resolved = [Path(r).resolve() for r in run_dirs]
    if len(set(resolved)) < len(resolved):
        raise ReportError("report: a run is given twice; give each run directory once to compare them")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [Compared(name, read_run(Path(r), recordings=False)) for name, r in zip(_names(run_dirs), run_dirs)]
    out = Path(out) if out is not None else default_comparison_dir(run_dirs)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as problem:
        raise ReportError(f"{out}: cannot write the comparison there ({problem.strerror or problem}); give --out "
                          f"a folder that can be written") from None
    same = _same_path([c.view for c in runs])
    _mse_figure(plt, runs, same, out)
    (out / "comparison.md").write_text("\n".join(_markdown(runs, same)) + "\n", encoding="utf-8")
    return out


def _mse_figure(plt, runs: list[Compared], same: bool, out: Path) -> None:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    colours = plt.get_cmap("tab10")
    for i, run in enumerate(runs):
        colour = colours(i % 10)
        summary = run.view.summary
        last = run.view.entries[-1] if run.view.entries else None
        said = last if last is not None and last.law is not None else summary
        # The options are in comparison.md: a legend line of them would be wider than the figure.
        label = f"{run.name}: {said.law}, Γ = {said.gain}; {plant_words(last, summary)}"
        if run.view.entries:
            ax.semilogy(run.index, run.mse, "o-", color=colour, lw=1.6, label=label)
        else:
            ax.plot([], [], "o-", color=colour, label=label + " (no flight finished)")
        if run.view.unfinished is not None and run.view.entries:
            ax.semilogy([run.index[-1]], [run.mse[-1]], "x", ms=12, mew=2.5, color=colour)
        bracket = floor_bracket(summary.noise_floor)
        if bracket:
            ax.axhspan(bracket[0], bracket[1] if bracket[1] > bracket[0] else bracket[0] * 1.05,
                       color=colour, alpha=0.12)
    if any(run.view.entries for run in runs):
        ax.set_yscale("log")
    ax.set_xlabel("iteration k")
    ax.set_ylabel("MSE of row errors [m²]")
    ax.set_title("MSE per iteration" + ("" if same else " (different missions: different paths)"))
    ax.grid(True, which="both", alpha=0.3)
    aborted = any(run.view.unfinished is not None for run in runs)
    ax.text(0.99, 0.01, "bands: each run's noise floor" + ("; ×: the last finished flight before one that did not"
                                                            if aborted else ""),
            transform=ax.transAxes, ha="right", va="bottom", fontsize=7, color="0.3")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=1, frameon=False)
    fig.savefig(out / "mse.png", dpi=110, bbox_inches="tight")
    plt.close(fig)


def _markdown(runs: list[Compared], same: bool) -> list[str]:
    missions = sorted({run.view.mission.name for run in runs})
    lines = [f"# Comparison of {len(runs)} runs", ""]
    if same:
        lines += [f"Every run flew the same path ({', '.join(missions)}): their MSEs compare directly.", ""]
    else:
        lines += [f"**These runs flew different missions** ({', '.join(missions)}; not the same reference rows "
                  f"and waypoint rate): their MSEs are of different paths, so compare how each learned, not the "
                  f"figures themselves.", ""]
    lines += ["| run | mission | law | gain Γ | options | plant / vehicle | flights | best (iteration: MSE m²) | "
              "last MSE / first | noise floor [m²] | stopped by |",
              "|---|---|---|---|---|---|---:|---|---:|---|---|"]
    for run in runs:
        view, summary = run.view, run.view.summary
        last = view.entries[-1] if view.entries else None
        said = last if last is not None and last.law is not None else summary
        best = summary.best_iteration
        best_mse = next((e.mse for e in view.entries if e.index == best), None)
        ratio = f"{run.mse[-1] / run.mse[0]:.3g}" if len(run.mse) > 1 and run.mse[0] > 0 else "–"
        bracket = floor_bracket(summary.noise_floor)
        floor = "–" if bracket is None else (format_mse(bracket[0]) if bracket[0] == bracket[1]
                                             else f"{format_mse(bracket[0])} to {format_mse(bracket[1])}")
        flights = f"{len(view.entries)}" + (" + 1 unfinished" if view.unfinished is not None else "")
        stop = str(summary.stop_reason).replace("|", "\\|")
        lines.append(f"| `{run.name}` | {view.mission.name} | {said.law} | {said.gain} | "
                     f"{options_words(said.options)} | {plant_words(last, summary)} | {flights} | "
                     + (f"{best}: {format_mse(best_mse)}" if best is not None else "–")
                     + f" | {ratio} | {floor} | {stop} |")
    longest = max((max(run.index) + 1 for run in runs if run.index), default=0)
    if longest:
        lines += ["", "MSE [m²] per iteration (**bold**: each run's best):", "",
                  "| run | " + " | ".join(str(k) for k in range(longest)) + " |",
                  "|---|" + "---:|" * longest]
        for run in runs:
            by_index = dict(zip(run.index, run.mse))
            best = run.view.summary.best_iteration
            cells = [("**" + format_mse(by_index[k]) + "**" if k == best else format_mse(by_index[k]))
                     if k in by_index else "–" for k in range(longest)]
            lines.append(f"| `{run.name}` | " + " | ".join(cells) + " |")
    lines += ["", "Each run's own report (`ilc-companion report RUN`) has its per-axis terms, corrections and "
              "paths.", "", "![MSE per iteration, every run](mse.png)"]
    return lines
