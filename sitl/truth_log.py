"""Ground-truth log of the simulator, CSV at a fixed simulated rate, written as it goes so a killed
process keeps everything up to the kill. Its columns separate what repeats between flights
(steady wind + gust field, estimator bias) from what does not (turbulence, estimator noise)."""

from __future__ import annotations

COLUMNS = (
    "time_s,true_n,true_e,true_d,est_n,est_e,est_d,true_vn,true_ve,true_vd,"
    "wind_repeatable_n,wind_repeatable_e,wind_repeatable_d,turbulence_n,turbulence_e,turbulence_d,"
    "bias_n,bias_e,bias_d,noise_n,noise_e,noise_d,armed,mode"
)


class TruthLog:
    def __init__(self, path: str, rate_hz: float = 50.0):
        self._file = open(path, "w", encoding="utf-8", buffering=1 << 16)
        self._file.write(f"# ground truth of the ilc-companion SITL; repeatable = steady wind + gust field\n"
                         f"{COLUMNS}\n")
        self._period_us = int(round(1e6 / rate_hz))
        self._next_us = 0
        self._next_flush_us = 0

    def record(self, sim) -> None:
        if sim.time_us < self._next_us:
            return
        self._next_us = sim.time_us + self._period_us
        d = sim.disturbances
        s = sim.physics.state
        e = sim.estimate.position
        fields = [sim.time, s[0], s[1], s[2], e[0], e[1], e[2], s[3], s[4], s[5],
                  d.steady_wind[0] + d.gust[0], d.steady_wind[1] + d.gust[1], d.steady_wind[2] + d.gust[2],
                  *d.turbulence, *d.bias, *d.position_noise]
        self._file.write(",".join(f"{v:.6g}" for v in fields))
        self._file.write(f",{int(sim.commander.armed)},{sim.commander.mode.value}\n")
        if sim.time_us >= self._next_flush_us:
            self._file.flush()
            self._next_flush_us = sim.time_us + 1_000_000

    def close(self) -> None:
        self._file.close()


class SetpointLog:
    """Every accepted offboard/guided setpoint with the simulated time it arrived: what the vehicle
    was actually told, and when, on its own clock (for timing measurements)."""

    def __init__(self, path: str, sim, clock=None):
        self._file = open(path, "w", encoding="utf-8", buffering=1 << 16)
        self._file.write("time_s,north,east,down,yaw\n")
        self._clock = clock or (lambda: sim.time)  # the vehicle's time at arrival
        sim.commander.setpoint_listener = self.record

    def record(self, position, yaw) -> None:
        yaw = "" if yaw is None else f"{yaw:.6g}"
        self._file.write(f"{self._clock():.6f},{position[0]:.6f},{position[1]:.6f},{position[2]:.6f},{yaw}\n")

    def close(self) -> None:
        self._file.close()
