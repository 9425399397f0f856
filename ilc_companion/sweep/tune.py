"""`search: tune`: Ray Tune looks for the best settings of the spec's axes (a range drawn
uniformly or log-uniformly, a list as a choice). Every flight of a trial is one Tune step, its
MSE the metric, so the ASHA scheduler stops a poor configuration after `grace` flights instead
of flying its whole session (with rank_by mse-sum the metric is the sum so far, which ranks how
fast a configuration learns). A trial's row is what it reported, stopped or not."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from .spec import Spec
from .trials import finished, run_trial


def search_space(spec: Spec) -> dict:
    from ray import tune

    space = {}
    for axis in spec.axes:
        if axis.is_range:
            space[axis.name] = (tune.loguniform if axis.log else tune.uniform)(axis.low, axis.high)
        elif len(axis.values) > 1:
            space[axis.name] = tune.choice(list(axis.values))
        else:
            space[axis.name] = axis.values[0]
    return space


def run_search(spec: Spec, out: Path, ray, workers: int | None, say) -> list[dict]:
    """Every configuration Tune tried, as rows (with `stopped_early` where ASHA ended it)."""
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler, FIFOScheduler
    from ray.tune.search.basic_variant import BasicVariantGenerator

    flights = (spec.iterations if spec.iterations is not None else _mission_iterations(spec)) + 1
    trials = out / "trials"

    def trainable(config: dict) -> None:
        settings = {name: config[name] for name in sorted(config)}
        folder = trials / f"tune-{tune.get_context().get_trial_id()}"

        flown = []

        def step(info: dict) -> None:
            flown.append(info["mse"])
            tune.report({"mse": info["mse"], "flight": info["index"],
                         "figure": sum(flown) if spec.rank_by == "mse-sum" else info["mse"]})
        row = run_trial(spec, settings, folder, on_iteration=step)
        if row["error"]:  # a configuration the mission refuses, or a failed flight: the worst figure
            tune.report({"mse": math.inf, "figure": math.inf, "flight": len(row["mse"])})
        elif flown:  # the session's end, once its row is written: a step of its own, so max_t comes after it
            tune.report({"mse": flown[-1], "flight": len(flown),
                         "figure": sum(flown) if spec.rank_by == "mse-sum" else flown[-1]})

    scheduler = (ASHAScheduler(time_attr="training_iteration", max_t=flights + 1,
                               grace_period=min(spec.grace, flights))
                 if spec.scheduler == "asha" else FIFOScheduler())
    tuner = tune.Tuner(
        tune.with_resources(trainable, {"cpu": 1}),
        param_space=search_space(spec),
        tune_config=tune.TuneConfig(metric="figure", mode="min", num_samples=spec.samples, scheduler=scheduler,
                                    search_alg=BasicVariantGenerator(random_state=spec.random_seed,
                                                                     max_concurrent=workers or 0)),
        run_config=tune.RunConfig(storage_path=str(out / "tune"), name="search", verbose=0))
    os.environ["TUNE_DISABLE_SIGINT_HANDLER"] = "1"  # Ctrl-C stops the sweep as it stops a grid (exit 130)
    grid = tuner.fit()
    rows = []
    for result in grid:
        if not result.config:  # a trial a signal ended before it started
            continue
        settings = {name: result.config[name] for name in sorted(result.config)}
        history = result.metrics_dataframe
        folder = trials / f"tune-{result.metrics.get('trial_id')}" if result.metrics else None
        row = finished(folder) if folder is not None else None
        if row is None:  # stopped by the scheduler (or a signal) mid-session: what it reported
            mse = [float(m) for m in history["mse"]] if history is not None and "mse" in history else []
            row = {"trial": folder.name if folder is not None else None,
                   **{f"axis:{k}": v for k, v in settings.items()},
                   "mse": [m for m in mse if math.isfinite(m)][:flights],
                   "error": str(result.error)[:200] if result.error else None, "exit_code": 1 if result.error else 0}
        row["stopped_early"] = not row.get("error") and len(row["mse"]) < flights
        rows.append(row)
        how = " (stopped early)" if row["stopped_early"] else f" (failed: {row['error']})" if row.get("error") else ""
        say(f"tried {json.dumps(settings)}: MSE " + " ".join(f"{m:.3g}" for m in row["mse"]) + how)
    return rows


def finished_rows(out: Path) -> list[dict]:
    """The rows of the search's trials that flew to their end (after an interrupted search)."""
    return [row for row in map(finished, sorted((out / "trials").glob("tune-*"))) if row is not None]


def _mission_iterations(spec: Spec) -> int:
    from ..missions import load_mission

    return load_mission(spec.mission).learning.iterations
