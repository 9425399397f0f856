"""Progress of a flight for people and for scripts: a live line on a terminal, plain log lines
otherwise, JSON lines with --json, nothing with --quiet."""

from __future__ import annotations

import json
import sys
import time


def one_line(text: str) -> str:
    """An error message as one line, whatever it quotes: a path with a line break or a control
    character in it is shown escaped, as Python would write it."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def format_lag(lag: float) -> str:
    """A flight's lag (trajectory.Tracking.lag) in words."""
    lag = round(lag, 2) + 0.0  # no "-0.00"
    return f"{lag:.2f} s behind the path" if lag >= 0 else f"{-lag:.2f} s ahead of the path"


def format_mse(value: float | None) -> str:
    """An MSE with three significant digits (0.0159, 0.0100, 2.80e-06): fixed decimals print a
    learned 2.8e-6 m^2 as 0.00000."""
    return "n/a" if value is None else f"{value:#.3g}"


def format_floor(floor: dict) -> str:
    """The noise floor's bracket (session.Session.noise_floor) for people: '8e-06 to 3.1e-05 m^2'."""
    hover, flights = floor.get("hover"), floor.get("flights")
    if hover is not None and flights is not None:
        low, high = sorted((hover, flights))
        return f"{format_mse(low)} to {format_mse(high)} m^2"
    if flights is not None:
        return f"at most {format_mse(flights)} m^2"
    return f"at least {format_mse(hover)} m^2 (hover)"


class Progress:
    def __init__(self, mode: str = "auto", stream=None):
        self.stream = stream or sys.stderr
        if mode == "auto":
            mode = "live" if self.stream.isatty() else "log"
        self.mode = mode  # live | log | json | quiet
        self._last_phase = None
        self._last_live = 0.0

    def __call__(self, info: dict) -> None:
        if self.mode == "quiet":
            return
        if self.mode == "json":
            if info.get("phase") != "stream" or info.get("row") != getattr(self, "_row", None):
                self._row = info.get("row")
                print(json.dumps(info), file=self.stream, flush=True)
            return
        if "warning" in info:
            self.message(f"warning: {info['warning']}")
            return
        phase = info.get("phase")
        if phase == "iteration":
            self._end_live()
            floor = f", noise floor {format_floor(info['noise_floor'])}" if info.get("noise_floor") else ""
            largest = f" (largest {info['max_error']:.3f} m)" if info.get("max_error") is not None else ""
            at = f" at {info['speed']:g}x speed" if info.get("speed", 1.0) != 1.0 else ""
            heading = f", yaw RMS {info['yaw_rms_deg']:.2f} deg" if info.get("yaw_rms_deg") is not None else ""
            lag = "" if info.get("lag_s") is None else f", {format_lag(info['lag_s'])}"
            print(f"iteration {info['index']}{at}: MSE {format_mse(info['mse'])} m^2, continuous RMS "
                  f"{info['rms_continuous']:.3f} m{largest}{lag}{heading}{floor}", file=self.stream, flush=True)
            return
        if phase == "stream" and "row" in info:
            if self.mode == "live":
                now = time.monotonic()
                if now - self._last_live >= 0.1:
                    self._last_live = now
                    self.stream.write(f"\r  flight {info['index']}: stream row {info['row'] + 1}/{info['rows']}  "
                                      f"t={info['time']:7.2f} s  error {info['error'] * 100:5.1f} cm   ")
                    self.stream.flush()
        elif phase != self._last_phase:
            self._end_live()
            print(f"  {phase} (vehicle t={info.get('time', 0.0):.2f} s)", file=self.stream, flush=True)
        self._last_phase = phase

    def message(self, text: str) -> None:
        if self.mode in ("live", "log"):
            self._end_live()
            print(text, file=self.stream, flush=True)
        elif self.mode == "json":
            print(json.dumps({"message": text}), file=self.stream, flush=True)

    def _end_live(self) -> None:
        if self.mode == "live" and self._last_phase == "stream":
            self.stream.write("\n")
            self._last_phase = None
