"""Fly a fast path on each plant, with and without feed-forward, and print for each plant x
feed-forward x law: the continuous RMS per iteration (distance to the reference at the same
instant, over every report), the largest error, the row MSE and the wall time.

    python benchmarks/fast_paths.py [--mission lemniscate-fast] [--plants in-process,bundled,px4-rtk,arducopter]
                                    [--feed-forward none,velocity+acceleration] [--laws mission]
                                    [--iterations 5] [--speed 3] [--lead measured|none|S] [--wind calm]

`none` flies the mission's rows as today's staircase (interpolation hold, no feed-forward): what
a position-only companion does; `velocity` and `velocity+acceleration` fly them as a spline with
that much of its motion sent along. The real autopilots (../shared/autopilots) run at --speed
(default 3) and are skipped where they are absent. The in-process plant's session is the
baseline the others' wall times are compared with, in the same run.

A vehicle's loops lag even a setpoint that carries its motion; every flight reports by how much
(`lag_s`, the shift that brings the flown path nearest the reference). With `--lead measured`
(the default) each session of a moving path is followed by one on the same plant with
`timing.lead` set to what its first flight measured: what a user does after a first session on a
vehicle. `--lead S` flies that lead instead; `none` flies no second session.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from autopilots import ArduCopter, Px4Sih, missing  # noqa: E402
from reproduce_seed import run_session  # noqa: E402

from ilc_companion.progress import format_mse  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PLANTS = ("in-process", "bundled", "px4-rtk", "arducopter")
FEED_FORWARDS = ("none", "velocity", "velocity+acceleration")


def mission_text(base: str, feed_forward: str, iterations: int, tracking_limit: float | None,
                 lead: float = 0.0) -> str:
    text = (REPO / "missions" / f"{base}.yaml").read_text()
    if "interpolation:" not in text:  # a mission of today's staircase (the seed's): the two keys added
        text = text.replace("\ntiming:\n", "\ntiming:\n  interpolation: hold\n  feed_forward: none\n", 1)
    interpolation = "hold" if feed_forward == "none" else "spline"
    text = re.sub(r"interpolation: \S+", f"interpolation: {interpolation}", text)
    lead_line = f"\n  lead: {lead:.2f}" if lead else ""
    text = re.sub(r"feed_forward: \S+", f"feed_forward: {feed_forward}{lead_line}", text)
    text = re.sub(r"iterations: \d+", f"iterations: {iterations}", text)
    if tracking_limit is not None:
        text = re.sub(r"max_tracking_error: \S+", f"max_tracking_error: {tracking_limit}", text)
    return text


def fly(folder: Path, plant: str, text: str, speed: float, wind: str | None, law: str):
    """One session; a law other than the mission's is flown as `fly --law` flies it, with its tuned gain."""
    chosen = ("--law", law) if law != "mission" else ()
    bundled = (*chosen, "--wind", wind) if wind else chosen
    if plant == "in-process":
        return run_session(folder, text, None, ("--plant", "in-process", *bundled), check=False)
    if plant == "bundled":
        return run_session(folder, text, None, bundled, check=False)
    workdir = folder / f"{plant}-{time.monotonic_ns()}"
    autopilot = (Px4Sih(workdir, speed=speed, sensors="rtk") if plant == "px4-rtk"
                 else ArduCopter(workdir, speed=speed))
    with autopilot:
        return run_session(folder, text, None, ("--connect", autopilot.connect, *chosen), check=False)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default="lemniscate-fast")
    parser.add_argument("--plants", default=",".join(PLANTS))
    parser.add_argument("--feed-forward", default="none,velocity+acceleration")
    parser.add_argument("--laws", default="mission",
                        help="mission (its own), or law names (each with its tuned gain, as fly --law)")
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--speed", type=float, default=3.0, help="the real autopilots' --speed (default 3)")
    parser.add_argument("--tracking-limit", type=float, default=None,
                        help="max_tracking_error for every session (default: the mission's)")
    parser.add_argument("--wind", default=None, help="the bundled SITL's wind profile (default: its own, lab)")
    parser.add_argument("--lead", default="measured",
                        help="a second session of each moving path with timing.lead: measured (flight 0's lag), "
                             "none, or seconds")
    args = parser.parse_args()
    plants = args.plants.split(",")
    if missing() and any(p in ("px4-rtk", "arducopter") for p in plants):
        print(f"benchmarks/fast_paths.py: skipping the real autopilots: {missing()}", file=sys.stderr)
        plants = [p for p in plants if p not in ("px4-rtk", "arducopter")]
    baseline: dict[str, float] = {}  # the in-process session's wall s, by feed-forward
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for plant in plants:
            for feed_forward in args.feed_forward.split(","):
                for law in args.laws.split(","):
                    leads = [0.0]
                    while leads:
                        lead = leads.pop()
                        text = mission_text(args.mission, feed_forward, args.iterations, args.tracking_limit, lead)
                        summary, _, wall = fly(folder, plant, text, args.speed, args.wind, law)
                        if plant == "in-process" and not lead:
                            baseline.setdefault(feed_forward, wall)
                        entries = summary["iterations"]
                        compared = feed_forward in baseline and plant != "in-process"
                        ratio = f", {wall / baseline[feed_forward]:.1f}x the in-process session" if compared else ""
                        label = f"{plant:10s} {feed_forward:21s} {summary.get('law', law):12s} lead {lead:.2f} s"
                        if not entries:
                            print(f"{label} no flight finished ({wall:.0f} s wall{ratio}): {summary['stop_reason']}",
                                  flush=True)
                            continue
                        rms = " ".join(f"{e['rms_continuous']:.3f}" for e in entries)
                        lags = " ".join("–" if e.get("lag_s") is None else f"{e['lag_s']:.2f}" for e in entries)
                        largest = max(e.get("max_error") or 0.0 for e in entries[-1:])
                        mse = " ".join(format_mse(e["mse"]) for e in entries)
                        print(f"{label} continuous RMS [m] {rms}; behind the path [s] {lags}; largest error at the "
                              f"last {largest:.3f} m; row MSE {mse}; {len(entries)} flights, {wall:.0f} s wall{ratio}; "
                              f"stop: {summary['stop_reason']}", flush=True)
                        if not lead and feed_forward != "none" and args.lead != "none":
                            measured = entries[0].get("lag_s")
                            chosen = measured if args.lead == "measured" else float(args.lead)
                            if chosen and chosen > 0.0:
                                leads.append(round(chosen, 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
