"""The vehicle's own view of its flights, for the report: the PX4 ULog `fly --fetch-ulog`
downloaded, read with pyulog (PX4's own reader), its estimate (vehicle_local_position) and, where
the log has it (a simulator's), the ground truth (vehicle_local_position_groundtruth), drawn beside
what the companion was told (the positions sampled at the end of the hover and of each row).

A section of its own, apart from the report's other figures: a log covers every flight of one
`fly` (PX4 logs from arming to disarming), and only some runs have one."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .frames import positions_from_ned
from .run_directory import RunDirectoryError, Summary, read_rows

ESTIMATE = "vehicle_local_position"
TRUTH = "vehicle_local_position_groundtruth"


def vehicle_log_section(run_dir: Path, summary: Summary, mission, out: Path, plt) -> list[str]:
    """Markdown lines (and a figure in `out` per log) for the vehicle logs the run's flights name;
    none when no flight has one. A log that cannot be read is said, never an error of the report."""
    logs: dict[str, list] = {}
    for entry in summary.iterations:
        if entry.vehicle_log:
            logs.setdefault(entry.vehicle_log, []).append(entry)
    lines = []
    for number, (name, entries) in enumerate(logs.items()):
        flights = f"flight{'s' if len(entries) > 1 else ''} {', '.join(str(e.index) for e in entries)}"
        path = run_dir / name
        said = _vehicle_log(path, summary, mission, entries, out / f"vehicle_log_{number}.png", plt)
        lines += [f"Vehicle log of {flights}: `{name}`. {said}", ""]
        if (out / f"vehicle_log_{number}.png").is_file() and said.startswith("PX4"):
            lines += [f"![The vehicle's own view, {flights}](vehicle_log_{number}.png)", ""]
    return lines


def _vehicle_log(path: Path, summary: Summary, mission, entries, figure: Path, plt) -> str:
    if not path.is_file():
        return "It is missing from the run directory."
    if path.suffix != ".ulg":
        return "Not a ULog (an ArduPilot dataflash log: MAVExplorer and mavlogdump read it)."
    try:
        from pyulog import ULog
    except ImportError:
        return "pyulog is not installed, so it is not drawn: pip install 'ilc-companion[report]'."
    try:
        ulog = ULog(str(path), [ESTIMATE, TRUTH])
        estimate = _positions(ulog, ESTIMATE)
    except Exception as problem:  # pyulog raises what its parser meets (IndexError, struct.error, ...)
        return f"pyulog cannot read it ({type(problem).__name__}: {problem})."
    if estimate is None:
        return f"It has no {ESTIMATE} topic."
    truth = _positions(ulog, TRUTH)
    origin = np.array((summary.origin or {}).get("local_ned", (0.0, 0.0, 0.0)), dtype=float)
    start = float(entries[0].t0)
    rows = len(mission.rows)

    def in_frame(ned):
        return positions_from_ned(ned - origin, mission.frame)

    t, p = estimate[0] - start, in_frame(estimate[1])
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    shown = (t >= -5) & (t <= _end(entries, rows) - start + 5)
    for axis, name in enumerate("xyz"):
        ax = axes[axis]
        ax.plot(t[shown], p[shown, axis], lw=1, label=f"PX4 estimate ({ESTIMATE})")
        if truth is not None:
            # The simulator's truth has its own origin: moved onto the estimate where the log begins,
            # on the ground, so the two differ by what the estimator got wrong since.
            tt = truth[0] - start
            offset = in_frame(estimate[1][:1]) - in_frame(truth[1][:1])
            pt = in_frame(truth[1]) + offset
            near = (tt >= t[shown][0]) & (tt <= t[shown][-1]) if shown.any() else tt < 0
            ax.plot(tt[near], pt[near, axis], lw=1, ls="--", label=f"ground truth ({TRUTH})")
        for entry in entries:
            times, samples = _companion_samples(path.parent.parent, entry, rows)
            if times is not None:
                ax.plot(times - start, samples[:, axis], "k.", ms=3,
                        label="what the companion sampled" if entry is entries[0] else None)
        ax.set_ylabel(f"{name} [m] ({mission.frame.upper()})")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[2].set_xlabel(f"time since flight {entries[0].index}'s row 0 [s, the vehicle's clock]")
    fig.suptitle(f"{mission.name}: the vehicle's own log beside the companion's samples")
    fig.tight_layout()
    fig.savefig(figure, dpi=120)
    plt.close(fig)
    covered = all(t[0] <= float(e.t0) - start and t[-1] >= _end([e], rows) - start for e in entries)
    said = (f"PX4's estimate{' and the ground truth' if truth is not None else ''} from its ULog, "
            f"{len(t)} estimates over {t[-1] - t[0]:.0f} s of its clock")
    if truth is not None:
        error = _estimate_error(estimate, truth, entries, rows)
        said += f"; the estimate's RMS distance to the truth during the streams: {error:.3f} m"
    return said + ("." if covered else "; it does not cover every stream of these flights.")


def _positions(ulog, topic: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(vehicle s, (N, 3) NED m) of a position topic, or None if the log has none."""
    try:
        data = ulog.get_dataset(topic).data
    except (KeyError, IndexError, ValueError):
        return None
    times = np.asarray(data["timestamp"], dtype=float) / 1e6
    ned = np.c_[data["x"], data["y"], data["z"]].astype(float)
    finite = np.isfinite(ned).all(axis=1)
    return (times[finite], ned[finite]) if finite.any() else None


def _end(entries, rows: int) -> float:
    """The vehicle time the last of `entries` ended its stream."""
    last = entries[-1]
    return float(last.t0) + rows / float(last.waypoint_rate or 1.0)


def _companion_samples(run_dir: Path, entry, rows: int):
    """(vehicle s, (N, 3) mission-frame positions) the companion sampled in a flight: the hover's
    end at its row 0's start, then each row's end; (None, None) without its file."""
    try:
        samples = read_rows(run_dir / entry.rows)[:, :3]
    except (RunDirectoryError, OSError):
        return None, None
    rate = float(entry.waypoint_rate or 1.0)
    return float(entry.t0) + np.arange(len(samples)) / rate, samples


def _estimate_error(estimate, truth, entries, rows: int) -> float:
    """RMS of |estimate - truth| (truth moved onto the estimate where the log begins) during the streams."""
    t, p = estimate
    tt, pt = truth
    pt = pt + (p[0] - pt[0])
    during = np.zeros(len(t), dtype=bool)
    for entry in entries:
        during |= (t >= float(entry.t0)) & (t <= _end([entry], rows))
    if not during.any():
        return float("nan")
    at = np.c_[[np.interp(t[during], tt, pt[:, axis]) for axis in range(3)]].T
    return float(np.sqrt(np.mean(np.sum((p[during] - at) ** 2, axis=1))))
