"""One trial of a sweep: one learning session, flown exactly as `fly` flies it (the same command
line, checks, plants, session and run directory), and the row of results it gives. No Ray here:
a trial runs the same in a Ray worker, in a Tune trainable and in a test."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

from ..run_directory import RunDirectory, RunDirectoryError, atomic_write
from .spec import Spec, fly_arguments

RESULT_FILE = "result.json"


def trial_id(index: int, trial: dict[str, Any]) -> str:
    """A trial's folder name: its place in the spec's order and a digest of its settings, so a
    resume of an edited spec never takes one trial's result for another's."""
    digest = hashlib.sha256(json.dumps(trial, sort_keys=True).encode()).hexdigest()[:8]
    return f"trial-{index:05d}-{digest}"


def finished(folder: Path) -> dict | None:
    """The row a trial already wrote, or None: a trial without one is flown (again)."""
    try:
        row = json.loads((folder / RESULT_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return row if isinstance(row, dict) and "trial" in row else None


def run_trial(spec: Spec, trial: dict[str, Any], folder: Path, on_iteration=lambda info: None,
              vehicle: str | None = None) -> dict:
    """Fly one trial into `folder` and return its row; an error is the row's, never raised.
    The row is written to folder/result.json unless the trial was interrupted (it is then flown
    again by a resume). `vehicle`: the --connect of a trial of plant connect."""
    from ..commands import fly_quietly  # the command line's own module: imported where a trial runs

    folder.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    outcome = fly_quietly(fly_arguments(spec, trial, folder / "runs", vehicle), on_iteration)
    row = {"trial": folder.name, **{f"axis:{k}": v for k, v in trial.items()}, "wall_s": time.monotonic() - started,
           "error": outcome.message if outcome.code else None, "exit_code": outcome.code,
           "run_dir": str(outcome.run_dir) if outcome.run_dir else None}
    row.update(_figures(outcome.run_dir))
    if outcome.code < 128:  # not interrupted: this trial is done, failed or not
        atomic_write(folder / RESULT_FILE, json.dumps(row, indent=1) + "\n")
    return row


def _figures(run_dir: Path | None) -> dict:
    """What the trial's summary.json says of its flights (whatever of them flew before a failure)."""
    empty = {"mse": [], "rms_continuous": None, "lag_s": None, "floor_hover": None, "floor_flights": None,
             "stop": None, "stop_reason": None, "law": None, "gain": None}
    if run_dir is None:
        return empty
    try:
        summary = RunDirectory(run_dir).read_summary()
    except (OSError, RunDirectoryError):
        return empty
    last = summary.iterations[-1] if summary.iterations else None
    floor = summary.noise_floor or {}
    return {"mse": [r.mse for r in summary.iterations], "rms_continuous": last.rms_continuous if last else None,
            "lag_s": last.lag_s if last else None, "floor_hover": floor.get("hover"),
            "floor_flights": floor.get("flights"), "stop": summary.stop, "stop_reason": summary.stop_reason,
            "law": summary.law, "gain": summary.gain}
