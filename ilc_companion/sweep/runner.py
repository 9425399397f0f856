"""Running a sweep's trials as Ray tasks: a Ray started for the sweep on this machine's CPUs (or
`workers` of them), or an existing cluster at `address`. Finished trials (their result.json) are
not flown again; a failing trial is a row with its error; Ctrl-C cancels every trial and stops the
Ray this sweep started."""

from __future__ import annotations

import contextlib
import re
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any, Callable

from .. import extras
from ..errors import BadInput, CompanionError
from ..progress import one_line
from .spec import Spec
from .trials import finished, run_trial, trial_id


class SweepError(CompanionError):
    pass


class RayAddressError(SweepError, BadInput):
    """--address names no Ray cluster this machine can join."""


def planned(spec: Spec, out: Path) -> list[tuple[str, dict[str, Any], dict | None]]:
    """(trial id, settings, its row if it already finished) for every trial of the spec."""
    rows = []
    for trial in spec.trials():
        name = trial_id(spec, trial)
        rows.append((name, trial, finished(out / "trials" / name)))
    return rows


def run_sweep(spec: Spec, out: Path, address: str | None = None, workers: int | None = None,
              say: Callable[[str], None] = lambda text: None) -> list[dict]:
    """Every trial's row, in the spec's order: those finished before are read back, the others
    flown as Ray tasks. KeyboardInterrupt cancels the trials in flight (their rows are not written)."""
    plan = planned(spec, out)
    todo = [(name, trial) for name, trial, row in plan if row is None]
    rows = {name: row for name, _, row in plan if row is not None}
    if spec.search == "tune":  # Tune chooses the trials as it goes: each search is new
        with _ray_session(spec, address, workers) as ray:
            from .tune import run_search

            return run_search(spec, out, ray, workers, say)
    if rows:
        say(f"{len(rows)} of {len(plan)} trials finished before: not flown again")
    if todo:
        rows.update(_fly_on_ray(spec, out, todo, address, workers, say, len(plan)))
    return [rows[name] for name, _, _ in plan if name in rows]


def _ray():
    extras.require("sweep")
    import ray

    return ray


def check_address(address: str) -> None:
    """RayAddressError at once for HOST:PORT where nothing listens (Ray itself retries for minutes)."""
    if address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=5):
            pass
    except (OSError, ValueError) as problem:
        why = getattr(problem, "strerror", None) or problem
        raise RayAddressError(f"--address {address}: no Ray cluster there ({why}); start one with 'ray start "
                              f"--head' and give the address it prints, or leave --address out to sweep on this "
                              f"machine") from None


@contextlib.contextmanager
def _ray_session(spec: Spec, address: str | None, workers: int | None):
    """Ray for one sweep: started here (and stopped after, whatever happens), or the cluster at `address`."""
    ray = _ray()
    if address is not None:
        check_address(address)
    vehicles = {f"vehicle-{i}": 1.0 for i in range(len(spec.connect))}
    handlers = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        if address is None:  # "local": a Ray of its own, whatever RAY_ADDRESS says
            ray.init(address="local", num_cpus=workers, resources=vehicles or None, include_dashboard=False,
                     log_to_driver=False, configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError) as problem:
        raise RayAddressError(f"--address {address}: no Ray cluster there ({str(problem).splitlines()[0][:160]}); "
                              f"start one with 'ray start --head' and give its address, or leave --address out "
                              f"to sweep on this machine") from None
    for signum, handler in handlers.items():  # Ray sets its own: SIGTERM must stop the sweep in order too
        if handler is not None:
            signal.signal(signum, handler)
    try:
        missing = [v for v in vehicles if v not in ray.cluster_resources()]
        if missing:
            raise SweepError(f"the Ray cluster has no resource {missing[0]}: start each node that reaches a "
                             f"vehicle with ray start --resources '{{\"{missing[0]}\": 1}}'")
        yield ray
    finally:
        ray.shutdown()


def _fly_on_ray(spec, out, todo, address, workers, say, total) -> dict[str, dict]:
    with _ray_session(spec, address, workers) as ray:
        return _fly_trials(ray, spec, out, todo, say, total)


def _fly_trials(ray, spec, out, todo, say, total) -> dict[str, dict]:
    rows: dict[str, dict] = {}
    pending = {}
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_trial_task)
        for index, (name, trial) in enumerate(todo):
            vehicle = spec.connect[index % len(spec.connect)] if spec.connect else None
            options = {"resources": {f"vehicle-{index % len(spec.connect)}": 1.0}} if spec.connect else {}
            ref = task.options(**options).remote(spec, trial, str(out / "trials" / name), vehicle)
            pending[ref] = name
        done_before = total - len(todo)
        started, failed = time.monotonic(), 0
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                name = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except ray.exceptions.RayError as problem:  # the worker died: the trial is a row with why
                    row = {"trial": name, "error": f"the trial's worker failed: {_cause(problem)}", "exit_code": 1,
                           "mse": [], **{f"axis:{k}": v for k, v in dict(todo)[name].items()}}
                rows[name] = row
                failed += bool(row.get("error"))
                finished_now = len(rows)
                elapsed = time.monotonic() - started
                left = elapsed / finished_now * len(pending)
                say(f"trial {done_before + finished_now}/{total} {name}: "
                    + (f"failed: {row['error']}" if row.get("error") else _figures_said(row))
                    + f" ({failed} failed; {elapsed:.0f} s, about {left:.0f} s left)")
    except KeyboardInterrupt:
        _cancel(ray, list(pending), CANCEL_GRACE_S if spec.plant != "in-process" else 2.0)
        raise
    elapsed = time.monotonic() - started
    say(f"flew {len(rows)} trials in {elapsed:.1f} s: {len(rows) / elapsed * 60:.1f} trials per minute")
    return rows


# Seconds a trial in flight is given, once cancelled, to tell its vehicle to hold and land (as fly
# does on Ctrl-C) before its worker is killed.
CANCEL_GRACE_S = 30.0


def _cancel(ray, refs: list, grace: float) -> None:
    """Cancel the trials in flight: first as Ctrl-C reaches `fly` (the vehicle told to hold), then,
    after `grace` s or a second Ctrl-C, by killing their workers."""
    for ref in refs:
        ray.cancel(ref, force=False)
    try:
        unfinished = ray.wait(refs, num_returns=len(refs), timeout=grace)[1]
    except KeyboardInterrupt:  # a second Ctrl-C: kill them all now
        unfinished = refs
    # Only those still running: Ray 2.61's core worker aborts ("Tried to complete task that was not
    # pending") when a task is force-cancelled while its reply comes in.
    for ref in unfinished:
        ray.cancel(ref, force=True)


def _cause(problem: Exception) -> str:
    """What made a Ray task fail, in one line without the terminal's colours."""
    cause = getattr(problem, "cause", None) or problem
    text = re.sub(r"\x1b\[[0-9;]*m", "", f"{type(cause).__name__}: {cause}")
    return one_line(text.strip().splitlines()[-1] if text.strip() else type(cause).__name__)[:300]


def _trial_task(spec: Spec, trial: dict, folder: str, vehicle: str | None) -> dict:
    return run_trial(spec, trial, Path(folder), vehicle=vehicle)


def _figures_said(row: dict) -> str:
    mse = row.get("mse") or []
    return "MSE " + " ".join(f"{m:.3g}" for m in mse) if mse else "no flight"


def print_line(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
