"""`ilc-companion report RUN_DIR`: plots like the seed's Figures 9-11 and a short Markdown report,
from the run directory alone (tables, sampled rows, MCAP recordings, summary)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import extras
from .errors import BadInput
from .frames import enu_to_frame
from .missions import MissionError, load_mission
from .progress import format_floor, format_mse
from .recorder import read_messages
from .learning import row_errors
from .run_directory import IterationRecord, RunDirectory, RunDirectoryBusy, RunDirectoryError, Summary, read_rows
from .trajectory import reference_path

_REPORT_DIR = "report"


class ReportError(BadInput):
    pass


def _load(run_dir: Path):
    run = RunDirectory(run_dir)
    try:
        summary = run.read_summary()
        mission = load_mission(str(run_dir / "mission.yaml"))
    except (OSError, RunDirectoryError, MissionError) as problem:
        raise ReportError(f"{run_dir} is not a readable run directory ({problem})") from None
    try:
        run.check_mission(summary, mission)  # another mission's figures under this one's title: none
    except RunDirectoryError as problem:
        raise ReportError(str(problem)) from None
    if not summary.iterations:
        raise ReportError(f"{run_dir} has no completed flight to report on")
    return summary, mission


def _recover(run_dir: Path) -> list[Path]:
    """Complete, indexed copies of the run's recordings a kill cut short (not while a fly writes them)."""
    try:
        run = RunDirectory(run_dir)
        with run.lock():
            return run.recover()
    except RunDirectoryBusy:
        return []
    except (RunDirectoryError, OSError) as problem:  # no flights folder, or one that cannot be written
        raise ReportError(f"{run_dir}: cannot recover its recordings ({problem})") from None


def _row_errors(run_dir: Path, k: int, reference: np.ndarray) -> np.ndarray:
    """Flight k's row errors, its samples checked against the mission's row count."""
    path = RunDirectory(run_dir).rows_path(k)
    try:
        samples = read_rows(path)
    except RunDirectoryError as problem:
        raise ReportError(str(problem)) from None
    if len(samples) != len(reference) + 1:
        raise ReportError(f"{path} has {len(samples) - 1} rows, the mission {len(reference)}: restore it from a copy")
    return row_errors(reference, samples)


def _flown_path(mcap_path: Path | None, frame: str) -> tuple[np.ndarray, np.ndarray]:
    """(times, positions in the mission frame) of the vehicle while the table streamed; none if the
    recording is missing."""
    times, points = [], []
    if mcap_path is None or not mcap_path.is_file():
        return np.zeros(0), np.zeros((0, 3))
    streaming = False
    for topic, t, data in read_messages(mcap_path, topics=["/phase", "/vehicle/pose"]):
        if topic == "/phase":
            streaming = data["phase"] == "stream"
        elif streaming:
            p = data["pose"]["position"]
            times.append(t)
            points.append(enu_to_frame((p["x"], p["y"], p["z"]), frame))
    return np.array(times), np.array(points).reshape(-1, 3)


def noise_floor_sentence(floor: dict | None) -> str:
    if not isinstance(floor, dict):
        return "Noise floor: not measured (no flight of this run hovered still at its start)."
    return (f"Noise floor (the MSE no table removes on this vehicle; from below by the hover before each "
            f"flight, from above by the two most alike consecutive flights): {format_floor(floor)}. "
            f"Learning cannot bring the MSE much below it.")


def _learned_by(entry: IterationRecord, summary: Summary) -> str:
    """The law, Γ and options that learned a flight's table, as the report says it. Entries of
    releases that did not record them have the run's own (what that release knew)."""
    said = entry if entry.law is not None else summary
    return f"**{said.law}**, Γ = {said.gain}" + (f", options {said.options}" if said.options else "")


def _plant(entry: IterationRecord, summary: Summary) -> str:
    """What flew a flight, in a few words: the plant or connection, then the backend, wind and seed."""
    vehicle = entry.vehicle or summary.vehicle
    seeds = entry.seeds or summary.seeds
    words = [vehicle.get("plant") or vehicle.get("connect") or "not recorded", vehicle.get("backend"),
             f"wind {vehicle['sitl_wind']}" if "sitl_wind" in vehicle else None,
             f"seed {seeds['sitl_noise']}" if "sitl_noise" in seeds else None]
    return ", ".join(str(word) for word in words if word is not None)


def write_report(run_dir: Path) -> Path:
    if not extras.installed("report"):
        raise ReportError(f"{extras.ExtraMissing('report')}; then 'ilc-companion report {run_dir}' writes it")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    try:
        is_run = (run_dir / "summary.json").is_file()
    except OSError as problem:  # a name over 255 bytes, a symlink loop
        raise ReportError(f"{run_dir}: {problem.strerror or problem}; give the run directory 'fly' printed") from None
    if not is_run:
        raise ReportError(f"{run_dir} is not a run directory (no summary.json there); give the folder 'fly' printed")
    recovered = _recover(run_dir)
    try:
        summary, mission = _load(run_dir)
    except ReportError as problem:
        if recovered:
            raise ReportError(f"{problem} (recordings cut short were recovered as "
                              f"{', '.join(str(p.relative_to(run_dir)) for p in recovered)})") from None
        raise
    reference = mission.rows
    entries = summary.iterations
    try:
        index = [e.index for e in entries]
        mse = np.array([e.mse for e in entries])
        best = int(summary.best_iteration)
        chosen = sorted({index[0], best, index[-1]})
        errors = {k: _row_errors(run_dir, k, reference) for k in chosen}
        recordings = {k: entries[index.index(k)].flight for k in chosen}
        paths = {k: _flown_path(run_dir / recordings[k] if recordings[k] else None, mission.frame) for k in chosen}
        learned_by = [_learned_by(entry, summary) for entry in entries]
        plants = [_plant(entry, summary) for entry in entries]
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError, OSError) as problem:
        raise ReportError(f"{run_dir / 'summary.json'} is not one fly wrote ({type(problem).__name__}: {problem}); "
                          f"restore it from a copy") from None
    out = run_dir / _REPORT_DIR
    out.mkdir(exist_ok=True)
    unit = "m"

    # Figure 9: MSE per iteration.
    fig, ax = plt.subplots(figsize=(7, 4))
    one_law = len(set(learned_by)) == 1
    first_law = entries[0].law or summary.law
    ax.semilogy(index, mse, "o-", label=f"{first_law} (this run)" if one_law else "this run")
    ax.axhline(mission.learning.stop_mse, color="tab:red", ls="--", label=f"stop criterion {mission.learning.stop_mse}")
    ax.set_xlabel("iteration k")
    ax.set_ylabel("MSE of row errors [m²]")
    ax.set_title(f"{mission.name}: MSE per iteration")
    ax.set_xticks(index)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "mse.png", dpi=120)
    plt.close(fig)

    # Figures 10-11: top view of reference and flown paths.
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.plot(reference[:, 0], reference[:, 1], "k--", lw=2, label="reference")
    for k in chosen:
        names = [n for i, n in [(index[0], "first"), (best, "best"), (index[-1], "last")] if i == k]
        ax.plot(paths[k][1][:, 0], paths[k][1][:, 1], lw=1.2,
                label=f"flown, iteration {k} ({'/'.join(names)}, MSE {format_mse(mse[index.index(k)])} m²)")
    ax.set_xlabel(f"x [{unit}] ({mission.frame.upper()})")
    ax.set_ylabel(f"y [{unit}] ({mission.frame.upper()})")
    ax.set_title(f"{mission.name}: top view")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "top_view.png", dpi=120)
    plt.close(fig)

    # The distance to the reference at the same instant, over every report of the stream: what the
    # continuous RMS sums, row errors and between them.
    fig, ax = plt.subplots(figsize=(7, 4))
    for k in chosen:
        times, points = paths[k]
        entry = entries[index.index(k)]
        if not len(times) or not entry.waypoint_rate:
            continue
        path = reference_path(reference, float(entry.t0), 1.0 / float(entry.waypoint_rate))
        distance = np.linalg.norm(points - path.positions(times), axis=1)
        ax.plot(times - float(entry.t0), distance * 100, lw=1,
                label=f"iteration {k} (RMS {float(entry.rms_continuous) * 100:.1f} cm)")
    ax.set_xlabel("time since row 0 [s]")
    ax.set_ylabel("distance to the reference [cm]")
    ax.set_title(f"{mission.name}: tracking error over time")
    ax.grid(True, alpha=0.3)
    if ax.lines:  # a plant that recorded no poses (a test's) draws none
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "tracking_error.png", dpi=120)
    plt.close(fig)

    # Per-axis position and row error over time.
    rate = mission.timing.waypoint_rate
    row_time = (np.arange(len(reference)) + 1) / rate
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True)
    for axis, name in enumerate("xyz"):
        ax = axes[axis, 0]
        ax.step(np.arange(len(reference)) / rate, reference[:, axis], where="post", color="k", ls="--",
                label="reference (held rows)")
        for k in chosen:
            t, p = paths[k]
            t0 = entries[index.index(k)].t0
            ax.plot(t - t0, p[:, axis], lw=1, label=f"iteration {k}")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(True, alpha=0.3)
        err = axes[axis, 1]
        for k in chosen:
            err.plot(row_time, errors[k][:, axis] * 100, "o-", ms=3, lw=1, label=f"iteration {k}")
        err.set_ylabel(f"e_{name} [cm]")
        err.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[0, 1].legend(fontsize=8)
    axes[0, 0].set_title("position over time")
    axes[0, 1].set_title("row error at the end of each hold")
    axes[2, 0].set_xlabel("time since row 0 [s]")
    axes[2, 1].set_xlabel("time since row 0 [s]")
    fig.suptitle(f"{mission.name}: per-axis position and error")
    fig.tight_layout()
    fig.savefig(out / "axes.png", dpi=120)
    plt.close(fig)

    # A resume may have changed the law or the plant: then the table says each flight's.
    one_plant = len(set(plants)) == 1
    one_speed = len({e.speed for e in entries}) == 1  # a speed schedule: say each flight's
    laws_line = f"Law {learned_by[0]}" if one_law else "Laws: each table's below, the first learned by " + learned_by[0]
    lines = [
        f"# {mission.name}: learning report", "",
        f"{laws_line}; stop criterion {mission.learning.stop_mse} m², "
        f"{mission.timing.waypoint_rate:g} waypoint/s, {len(reference)} rows.", "",
        f"Stopped by {summary.stop_reason}. Best iteration: {best} "
        f"(table `{summary.best_table}`).", "",
        noise_floor_sentence(summary.noise_floor), "",
        "| iteration |" + ("" if one_speed else " speed |") + " MSE [m²] | continuous RMS [m] | largest error [m] "
        "| behind the path [s] | yaw RMS [°] | table |" + ("" if one_law else " law |")
        + ("" if one_plant else " plant |"),
        "|---:|" + ("" if one_speed else "---:|") + "---:|---:|---:|---:|---:|---|" + ("" if one_law else "---|")
        + ("" if one_plant else "---|"),
    ]
    lines += [f"| {e.index} |" + ("" if one_speed else f" {e.speed:g}x |")
              + f" {format_mse(e.mse)} | {_figure(e.rms_continuous, '.4f')} | {_figure(e.max_error, '.4f')} | "
              f"{_figure(e.lag_s, '.2f')} | {_figure(e.yaw_rms_deg, '.3f')} | `{e.table}` |"
              + ("" if one_law else f" {law} |") + ("" if one_plant else f" {plant} |")
              for e, law, plant in zip(entries, learned_by, plants)]
    vehicle = entries[-1].vehicle or summary.vehicle
    seeds = entries[-1].seeds or summary.seeds
    lines += ["", f"Vehicle{'' if one_plant else ' of the last flight'}: {vehicle}; seeds: {seeds}.", "",
              "![MSE per iteration](mse.png)", "", "![Top view](top_view.png)", "",
              "![Tracking error over time](tracking_error.png)", "", "![Per axis](axes.png)", ""]
    (out / "report.md").write_text("\n".join(lines), encoding="utf-8")
    return out


def _figure(value: float | None, form: str) -> str:
    return "–" if value is None else format(value, form)
