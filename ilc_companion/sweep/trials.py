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


def trial_id(spec: Spec, trial: dict[str, Any]) -> str:
    """A trial's folder name: a digest of everything that decides what it flies (the spec's base
    settings and the trial's own), so a resume of an edited or re-ordered spec flies what changed
    and never takes one trial's result for another's."""
    flown = {"mission": spec.mission, "iterations": spec.iterations, "plant": spec.plant, "connect": spec.connect,
             "wind": spec.wind, "seed": spec.seed, "trial": trial}
    return "trial-" + hashlib.sha256(json.dumps(flown, sort_keys=True).encode()).hexdigest()[:12]


def finished(folder: Path) -> dict | None:
    """The row a trial already wrote, or None: a trial without a row as this release writes it
    is flown (again)."""
    try:
        row = json.loads((folder / RESULT_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(row, dict) or row.get("trial") != folder.name:
        return None
    mse = row.get("mse")
    numbers = isinstance(mse, list) and all(isinstance(m, (int, float)) and not isinstance(m, bool) for m in mse)
    texts = all(isinstance(row.get(k), (str, type(None))) for k in ("error", "stop", "stop_reason", "run_dir"))
    figures = all(isinstance(row.get(k), (int, float, type(None))) and not isinstance(row.get(k), bool)
                  for k in ("rms_continuous", "lag_s", "floor_hover", "floor_flights", "wall_s"))
    return row if numbers and texts and figures and isinstance(row.get("exit_code"), int) else None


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
