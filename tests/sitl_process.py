"""Run the bundled SITL as a subprocess for MAVLink tests, and a small pymavlink client for it.

    with MavClient(speed=10) as client, SitlProcess(api_port=client.port, speed=10) as sitl:
        client.wait_heartbeat()
        ...

The client binds its UDP port first (port 0: the kernel picks a free one) and the SITL is told to
send there (--api-port), so no port is guessed and no test collides with anything on 14540/14550
(the ground-station link is always disabled with --gcs-port 0).

Tests normally get both from the `mavlink_sitl` fixture in conftest.py.

Timing in these tests is simulated time: the vehicle's time_boot_ms, which the client tracks from
every message that carries it. Wall-clock timeouts are only generous safety nets.
"""

from __future__ import annotations

import csv
import math
import os
import socket
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: speak MAVLink 2

from pymavlink import mavutil  # noqa: E402

from ilc_companion.sitl_child import SitlChildProcess  # noqa: E402

mavlink = mavutil.mavlink

REPO = Path(__file__).resolve().parents[1]

# PX4 custom_mode values (main_mode << 16 | sub_mode << 24)
PX4_POSCTL = 196608
PX4_OFFBOARD = 393216
PX4_AUTO_TAKEOFF = 33816576
PX4_AUTO_LOITER = 50593792  # "Hold"
PX4_AUTO_RTL = 84148224
PX4_AUTO_LAND = 100925440
# ArduCopter mode numbers
APM_STABILIZE = 0
APM_GUIDED = 4
APM_LOITER = 5
APM_RTL = 6
APM_LAND = 9
APM_BRAKE = 17

TYPE_MASK_POSITION_YAW = 0x09F8  # use x, y, z and yaw; ignore velocity, acceleration, yaw rate


def free_udp_port() -> int:
    """A UDP port that was free a moment ago (for clients, like MAVSDK, that must bind themselves)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def udp_counters() -> dict:
    """The kernel's UDP counters (InErrors, RcvbufErrors: datagrams dropped for a full buffer)."""
    try:
        with open("/proc/net/snmp", encoding="ascii") as f:
            rows = [line.split() for line in f if line.startswith("Udp:")]
        return {k: int(v) for k, v in zip(rows[0][1:], rows[1][1:]) if k in ("InErrors", "RcvbufErrors")}
    except (OSError, IndexError, ValueError):
        return {}


def udp_ports_of(pid: int) -> set[int]:
    """The local UDP ports process `pid` has open (Linux: its fds' socket inodes in /proc/net/udp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed meanwhile
            continue
        if target.startswith("socket:["):
            inodes.add(target[len("socket:["):-1])
    rows = [line.split() for line in Path("/proc/net/udp").read_text().splitlines()[1:]]
    return {int(row[1].rsplit(":", 1)[1], 16) for row in rows if row[9] in inodes}


def child_pids(pid: int) -> list[int]:
    """The processes `pid` started (Linux /proc)."""
    return [int(child) for task in Path(f"/proc/{pid}/task").iterdir()
            for child in (task / "children").read_text().split()]


def ports_of_fly(process) -> tuple[int, tuple[int, ...]]:
    """(the companion's UDP port, its bundled SITL's: its API link's and, unless `fly --gcs-port 0`,
    its ground-station link's, in no order) of a running `fly` (a Popen); ValueError while they are
    not all open yet."""
    (sitl,) = child_pids(process.pid)
    (companion,) = udp_ports_of(process.pid)
    vehicle = tuple(sorted(udp_ports_of(sitl)))
    if not vehicle or companion in vehicle:  # forked, not yet the SITL: the child holds the companion's socket
        raise ValueError("the bundled SITL has not opened its ports yet")
    return companion, vehicle


class SitlProcess(SitlChildProcess):
    """The one launcher of the bundled SITL (ilc_companion/sitl_child.py, what `fly` starts its own
    with) with the tests' defaults: 10x, calm air, this checkout's own `sitl`, a minute to be ready;
    and its truth log read back."""

    def __init__(self, api_port: int, *, speed="10", seed: int = 0, wind: str = "calm", autopilot: str = "px4",
                 ready_timeout: float = 60.0, **options):
        super().__init__(api_port, speed, wind, seed, autopilot, cwd=REPO, ready_timeout=ready_timeout, **options)

    def read_truth(self) -> list[dict]:
        """Rows of the truth log (numbers as floats, mode as text) written so far."""
        return read_truth_log(self.truth_log)


def read_setpoint_times(path) -> list[float]:
    """Vehicle times at which the SITL accepted each setpoint (its --setpoint-log)."""
    return [float(line.split(",")[0]) for line in Path(path).read_text().splitlines()[1:]]


def read_truth_log(path) -> list[dict]:
    rows = []
    with open(path, encoding="utf-8") as f:
        lines = [line for line in f if not line.startswith("#")]
    for row in csv.DictReader(lines):
        if None in row.values() or row.get("mode") in (None, ""):
            continue  # a partly written last line
        parsed = {}
        for key, value in row.items():
            if key == "mode":
                parsed[key] = value
            else:
                try:
                    parsed[key] = float(value)
                except ValueError:
                    parsed[key] = math.nan
        rows.append(parsed)
    return rows


class MavClient:
    """A pymavlink ground-control/offboard client on a UDP port of its own (udpin, port 0).

    Every received message passes through `_handle`, which keeps the vehicle's clock (time_boot_ms),
    the last message of each type and the last heartbeat, and streams the current offboard setpoint
    (if any) at `setpoint_rate_hz` simulated.
    """

    def __init__(self, speed: float = 10.0, source_system: int = 255, source_component: int = 190,
                 setpoint_rate_hz: float = 20.0, target_system: int = 1, target_component: int = 1):
        self.mav = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=source_system,
                                              source_component=source_component)
        self.port = self.mav.port.getsockname()[1]
        self.speed = float(speed)
        self.source_system = source_system
        self.source_component = source_component
        self.target_system = target_system
        self.target_component = target_component
        self.boot_ms: int | None = None
        self.heartbeat = None
        self.heartbeat_boot_ms: int | None = None
        self.heartbeats = 0
        self.last: dict = {}
        self.counts: Counter = Counter()
        self.statustext: list[str] = []
        self._chunks: dict = {}
        self.acks: list = []
        self.listeners: list = []  # callables(msg) called for each vehicle message
        self.setpoint = None  # (n, e, d, yaw) streamed while not None
        self.setpoint_period_ms = 1000.0 / setpoint_rate_hz
        self.setpoints_sent = 0
        self.last_setpoint_ms: int | None = None  # vehicle time when the last setpoint was sent
        self.max_setpoint_gap_ms = 0  # longest gap (vehicle time) between streamed setpoints
        self.max_setpoint_wall_gap = 0.0  # and in wall seconds (a stalled client shows here)
        self._sp_wall = 0.0
        self.vehicle_address = None

    def close(self) -> None:
        self.mav.close()

    def __enter__(self) -> "MavClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- receiving ----------------------------------------------------------------------------

    def poll(self, timeout: float = 0.02):
        """Receive at most one message (waiting up to `timeout` wall seconds); stream setpoints."""
        msg = self.mav.recv_match(blocking=True, timeout=timeout)
        if msg is not None:
            self._handle(msg)
        self.pump()
        return msg

    def _handle(self, msg) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counts["BAD_DATA"] += 1
            return
        if msg.get_srcSystem() != self.target_system:
            return
        self.counts[mtype] += 1
        if self.vehicle_address is None and self.mav.clients:
            self.vehicle_address = next(iter(self.mav.clients))
        t = getattr(msg, "time_boot_ms", None)
        if t is not None and mtype != "SET_POSITION_TARGET_LOCAL_NED":
            self.boot_ms = t if self.boot_ms is None else max(self.boot_ms, t)
        if mtype == "HEARTBEAT":
            if msg.get_srcComponent() == self.target_component:
                self.heartbeat = msg
                self.heartbeat_boot_ms = self.boot_ms
                self.heartbeats += 1
        elif mtype == "STATUSTEXT":
            self._statustext(msg)
        elif mtype == "COMMAND_ACK":
            self.acks.append(msg)
        self.last[mtype] = msg
        for listener in self.listeners:
            listener(msg)

    def _statustext(self, msg) -> None:
        """Collect texts; MAVLink 2 chunks (id != 0) are joined until one is shorter than 50."""
        if not msg.id:
            self.statustext.append(msg.text)
            return
        self._chunks.setdefault(msg.id, {})[msg.chunk_seq] = msg.text
        if len(msg.text) < 50:
            parts = self._chunks.pop(msg.id)
            self.statustext.append("".join(parts[k] for k in sorted(parts)))

    def spin(self, wall_seconds: float) -> None:
        end = time.monotonic() + wall_seconds
        while time.monotonic() < end:
            self.poll(min(0.02, max(0.0, end - time.monotonic())))

    def wait_msg(self, mtype, condition=None, timeout: float = 10.0, what: str = ""):
        """The next message of type `mtype` (a name or a tuple of names) satisfying `condition`."""
        types = (mtype,) if isinstance(mtype, str) else tuple(mtype)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.poll(0.02)
            if (msg is not None and msg.get_type() in types and msg.get_srcSystem() == self.target_system
                    and (condition is None or condition(msg))):
                return msg
        raise AssertionError(f"timed out after {timeout} s wall waiting for {what or types}; {self.summary()}")

    def wait_until(self, predicate, timeout: float = 10.0, what: str = "", sim_timeout: float | None = None):
        """Spin until predicate() is true; fail after `timeout` wall or `sim_timeout` simulated seconds."""
        end = time.monotonic() + timeout
        start_ms = self.boot_ms
        while True:
            if predicate():
                return
            now = time.monotonic()
            if now >= end:
                raise AssertionError(f"timed out after {timeout} s wall waiting for {what}; {self.summary()}")
            if (sim_timeout is not None and start_ms is not None and self.boot_ms is not None
                    and self.boot_ms - start_ms > sim_timeout * 1000):
                raise AssertionError(f"not within {sim_timeout} s simulated: {what}; {self.summary()}")
            self.poll(0.02)

    def sim_wait(self, seconds: float, timeout: float | None = None) -> None:
        """Keep receiving (and streaming) for `seconds` of the vehicle's time."""
        self.wait_until(lambda: self.boot_ms is not None, timeout=30, what="the vehicle's clock")
        target = self.boot_ms + seconds * 1000.0
        wall = timeout if timeout is not None else 10.0 + 3.0 * seconds / self.speed
        self.wait_until(lambda: self.boot_ms >= target, timeout=wall, what=f"{seconds} s simulated")

    def wait_heartbeat(self, timeout: float = 30.0):
        self.wait_until(lambda: self.heartbeat is not None, timeout=timeout, what="a heartbeat")
        return self.heartbeat

    @property
    def sim_time(self) -> float:
        return math.nan if self.boot_ms is None else self.boot_ms / 1000.0

    # -- state --------------------------------------------------------------------------------

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat is not None and self.heartbeat.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.custom_mode

    @property
    def position(self):
        """(n, e, d) of the last LOCAL_POSITION_NED, or None."""
        m = self.last.get("LOCAL_POSITION_NED")
        return None if m is None else (m.x, m.y, m.z)

    @property
    def landed_state(self) -> int | None:
        m = self.last.get("EXTENDED_SYS_STATE")
        return None if m is None else m.landed_state

    def distance_to(self, point) -> float:
        p = self.position
        if p is None:
            return math.inf
        return math.dist(p, point)

    def summary(self) -> str:
        hb = self.heartbeat
        hb_text = ("none" if hb is None
                   else f"base_mode={hb.base_mode} custom_mode={hb.custom_mode} status={hb.system_status}")
        return (f"sim t={self.sim_time:.3f} s, heartbeat {hb_text}, position={self.position}, "
                f"landed_state={self.landed_state}, last statustext={self.statustext[-5:]}, "
                f"setpoints sent={self.setpoints_sent} (max gap {self.max_setpoint_gap_ms} ms simulated, "
                f"{self.max_setpoint_wall_gap * 1000:.0f} ms wall), udp={udp_counters()}, "
                f"counts={dict(self.counts)}")

    # -- sending ------------------------------------------------------------------------------

    def pump(self) -> None:
        """Send the offboard setpoint when it is due (by vehicle time, or by wall time scaled by speed)."""
        if self.setpoint is None or not self.mav.clients:
            return
        due_sim = (self.last_setpoint_ms is None or self.boot_ms is None
                   or self.boot_ms - self.last_setpoint_ms >= self.setpoint_period_ms)
        due_wall = time.monotonic() - self._sp_wall >= self.setpoint_period_ms / 1000.0 / self.speed
        if due_sim or due_wall:
            self.send_setpoint(*self.setpoint)

    def send_setpoint(self, n, e, d, yaw=0.0, type_mask=TYPE_MASK_POSITION_YAW, frame=None) -> None:
        frame = mavlink.MAV_FRAME_LOCAL_NED if frame is None else frame
        self.mav.mav.set_position_target_local_ned_send(
            self.boot_ms or 0, self.target_system, self.target_component, frame, type_mask,
            n, e, d, 0, 0, 0, 0, 0, 0, yaw, 0)
        self.setpoints_sent += 1
        now = time.monotonic()
        if self.setpoint is not None and self.last_setpoint_ms is not None and self.boot_ms is not None:
            self.max_setpoint_gap_ms = max(self.max_setpoint_gap_ms, self.boot_ms - self.last_setpoint_ms)
            self.max_setpoint_wall_gap = max(self.max_setpoint_wall_gap, now - self._sp_wall)
        self.last_setpoint_ms = self.boot_ms
        self._sp_wall = now

    def start_streaming(self, n, e, d, yaw=0.0) -> None:
        self.setpoint = None  # a new stream: its first gap is not a gap
        self.send_setpoint(n, e, d, yaw)
        self.setpoint = (n, e, d, yaw)

    def stop_streaming(self) -> None:
        self.setpoint = None

    def command(self, command: int, *params: float, timeout: float = 5.0, target_component=None,
                use_int: bool = False):
        """COMMAND_LONG (or COMMAND_INT) and its COMMAND_ACK; retries twice as MAVSDK does."""
        p = list(params) + [0.0] * (7 - len(params))
        tc = self.target_component if target_component is None else target_component
        for _ in range(3):
            n_acks = len(self.acks)
            if use_int:
                self.mav.mav.command_int_send(self.target_system, tc, mavlink.MAV_FRAME_GLOBAL, command, 0, 0,
                                              p[0], p[1], p[2], p[3], int(p[4]), int(p[5]), p[6])
            else:
                self.mav.mav.command_long_send(self.target_system, tc, command, 0, *p)
            end = time.monotonic() + timeout / 3
            while time.monotonic() < end:
                self.poll(0.02)
                for ack in self.acks[n_acks:]:
                    if ack.command == command:
                        return ack
        raise AssertionError(f"no COMMAND_ACK for command {command}; {self.summary()}")

    def arm(self, arm: bool = True, force: bool = False):
        """Arm as a careful client does: once the vehicle's pre-arm checks pass (SYS_STATUS), since PX4
        turns an earlier arm down as temporarily rejected."""
        if arm and not force:
            self.wait_until(self.prearm_passed, timeout=30, sim_timeout=20, what="SYS_STATUS pre-arm checks passed")
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, 21196.0 if force else 0.0)

    def prearm_passed(self) -> bool:
        status = self.last.get("SYS_STATUS")
        return status is not None and bool(status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)

    def request_telemetry(self) -> None:
        """Ask for the streams a client needs, at their usual rates (ArduPilot sends none unasked)."""
        for msgid, interval_us in ((mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000),
                                   (mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000),
                                   (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 1_000_000),
                                   (mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1_000_000),
                                   (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000),
                                   (mavlink.MAVLINK_MSG_ID_HOME_POSITION, 2_000_000)):
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, interval_us)

    def set_px4_mode(self, main_mode: int, sub_mode: int = 0):
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, 1.0, float(main_mode), float(sub_mode))

    def param_read(self, name: str, timeout: float = 5.0):
        for _ in range(3):
            self.mav.mav.param_request_read_send(self.target_system, self.target_component, name.encode(), -1)
            try:
                return self.wait_msg("PARAM_VALUE", lambda m: m.param_id == name, timeout=timeout / 3,
                                     what=f"PARAM_VALUE {name}")
            except AssertionError:
                continue
        raise AssertionError(f"no PARAM_VALUE for {name}; {self.summary()}")

    def param_set(self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32):
        self.mav.mav.param_set_send(self.target_system, self.target_component, name.encode(), value, param_type)

    # -- composite steps ----------------------------------------------------------------------

    def wait_position_estimate(self, timeout: float = 30.0):
        if self.heartbeat is not None and self.heartbeat.autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            self.request_telemetry()
        self.wait_msg("LOCAL_POSITION_NED", timeout=timeout, what="LOCAL_POSITION_NED")
        return self.position

    def wait_mode(self, custom_mode: int, timeout: float = 15.0, sim_timeout: float | None = None) -> None:
        self.wait_until(lambda: self.custom_mode == custom_mode, timeout=timeout, sim_timeout=sim_timeout,
                        what=f"heartbeat custom_mode {custom_mode}")

    def wait_disarmed(self, timeout: float = 20.0, sim_timeout: float | None = None) -> None:
        self.wait_until(lambda: self.heartbeat is not None and not self.armed, timeout=timeout,
                        sim_timeout=sim_timeout, what="heartbeat disarmed")
