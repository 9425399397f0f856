"""Flight recording as MCAP, JSON-encoded, with Foxglove's well-known schemas (PoseInFrame,
PosesInFrame, Log) so Foxglove's 3-D, Plot and Log panels show a flight without setup.

One frame throughout: "world", ENU (x east, y north, z up) about the mission origin, Foxglove's and
ROS's convention; velocity and error are ENU vectors, attitude ENU/FLU angles. The vehicle's NED
values are converted here, at the edge (frames.py). Log times are the vehicle's clock placed on the
epoch: `boot_epoch_ns` (in the file's Metadata record, with the mission, law, gain, iteration,
origin and vehicle of the flight) is the epoch instant the vehicle's clock read 0.

The file is chunked and zstd-compressed with a message index (the mcap library's writer), and a
chunk is closed and flushed to disk every `flush_interval` s of wall time: a process killed
mid-flight leaves every chunk up to the last flush, without the summary a closed file ends with.
`recover` rewrites such a file as a complete, indexed copy (`--resume` and `report` do it for every
recording of a run); `read_messages` reads either kind, and the recordings of releases before this
format (unchunked, NED velocity and error, a custom phase schema, log times from boot) as well.

The same messages can go to a live view (live.py, `fly --live`) as they are recorded; a recorder
with no file writes to the live view alone (between flights).
"""

from __future__ import annotations

import functools
import json
import math
import os
import struct
import time
from collections import deque
from pathlib import Path

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from . import __version__
from .frames import enu_attitude_quaternion, enu_point, enu_yaw_quaternion, wrap_angle

FRAME = "world"
METADATA_NAME = "ilc-companion.flight"
FORMAT = "2"  # what `format` in the Metadata says; recordings without it are format 1 (before 0.1.x's Foxglove port)
# foxglove.Log levels
INFO, WARNING = 2, 3

_VECTOR3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUATERNION = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_POSE = {"type": "object", "properties": {"position": _VECTOR3, "orientation": _QUATERNION}}
_IN_FRAME = {"timestamp": _TIME, "frame_id": {"type": "string"}}
SCHEMAS = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "type": "object", "properties": {**_IN_FRAME, "pose": _POSE},
    },
    "foxglove.PosesInFrame": {
        "title": "foxglove.PosesInFrame", "type": "object",
        "properties": {**_IN_FRAME, "poses": {"type": "array", "items": _POSE}},
    },
    "foxglove.Log": {
        "title": "foxglove.Log", "type": "object",
        "properties": {"timestamp": _TIME, "level": {"type": "integer", "minimum": 0, "maximum": 5},
                       "message": {"type": "string"}, "name": {"type": "string"}, "file": {"type": "string"},
                       "line": {"type": "integer", "minimum": 0}},
    },
    "ilc.Vector3InFrame": {
        "title": "ilc.Vector3InFrame", "type": "object",
        "description": "an ENU vector (velocity m/s, error m) in frame_id, and its length",
        "properties": {**_IN_FRAME, **{k: {"type": "number"} for k in ("x", "y", "z", "norm")}},
    },
    "ilc.AttitudeInFrame": {
        "title": "ilc.AttitudeInFrame", "type": "object",
        "description": "ENU/FLU Euler angles in degrees: roll about forward, pitch nose down positive "
                       "as FLU's, yaw anticlockwise from east",
        "properties": {**_IN_FRAME, **{k: {"type": "number"} for k in ("roll_deg", "pitch_deg", "yaw_deg")}},
    },
    "ilc.Waypoint": {
        "title": "ilc.Waypoint", "type": "object", "description": "the table row made active (0-based) of rows",
        "properties": {"timestamp": _TIME, "index": {"type": "integer"}, "rows": {"type": "integer"}},
    },
}
CHANNELS = {
    "/vehicle/pose": "foxglove.PoseInFrame",
    "/vehicle/velocity": "ilc.Vector3InFrame",
    "/vehicle/attitude": "ilc.AttitudeInFrame",
    "/setpoint": "foxglove.PoseInFrame",
    "/reference": "foxglove.PoseInFrame",
    "/reference/path": "foxglove.PosesInFrame",
    "/table": "foxglove.PosesInFrame",
    "/vehicle/path": "foxglove.PosesInFrame",
    "/waypoint": "ilc.Waypoint",
    "/phase": "foxglove.Log",
    "/error": "ilc.Vector3InFrame",
}
# Decimal places kept of every number (m, m/s, degrees, quaternion parts): a micrometre is far below
# what any vehicle reports (MAVLink's positions are float32), and the digits beyond it, noise to
# zstd, were two thirds of a recording.
DIGITS = 6
_MAGIC = b"\x89MCAP0\r\n"
# One encoder for every message: json.dumps with options builds a new one per call, which at a few
# hundred messages per second of flight is most of what recording costs.
_encode = json.JSONEncoder(separators=(",", ":"), check_circular=False).encode


def _point(position_ned) -> dict:
    return {key: round(value, DIGITS) for key, value in enu_point(position_ned).items()}


def _yaw_quaternion(yaw_ned: float) -> dict:
    return {key: round(value, DIGITS) for key, value in enu_yaw_quaternion(yaw_ned).items()}


def _attitude_quaternion(attitude) -> dict:
    return {key: round(value, DIGITS) for key, value in enu_attitude_quaternion(*attitude).items()}


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vector(stamp: int, x: float, y: float, z: float) -> dict:
    return {"timestamp": _stamp(stamp), "frame_id": FRAME, "x": round(x, DIGITS), "y": round(y, DIGITS),
            "z": round(z, DIGITS), "norm": round(math.sqrt(x * x + y * y + z * z), DIGITS)}


def _poses(rows_ned) -> list[dict]:
    return [{"position": _point(r[:3]), "orientation": _yaw_quaternion(r[3])} for r in rows_ned]


def _deferrable(record):
    """A recording method that, on a recorder that defers, is called later by `catch_up`: what it
    records, and the order, stay the same; its arguments must not change meanwhile. On a recorder
    with no file, nothing is built while no live client is subscribed."""
    @functools.wraps(record)
    def recorded(self, *args):
        if self._file is None and not self._live.subscribed():
            return
        pending = self._deferred
        if pending is None:
            record(self, *args)
            return
        if len(pending) >= self.max_behind:  # never far behind: a kill loses little more than unflushed
            oldest, oldest_args = pending.popleft()
            oldest(self, *oldest_args)
        pending.append((record, args))
    return recorded


class FlightRecorder:
    """One MCAP file per flight (or none: `path` None with a live view writes to it alone).

    `boot_epoch` is the epoch second at which the vehicle's clock read 0: every time given to the
    methods is the vehicle's, logged as boot_epoch + t (a plant that knows no clock of its own gives
    none: its time 0 is then the recorder's creation). `about` is the flight's Metadata record
    (mission, law, gain, iteration, origin, vehicle; values JSON-encoded unless they are strings).
    With `deferred` what it is given is written when `catch_up()` is called (or at `close`): a
    link in exact lockstep calls it while the vehicle steps, so that the recording costs the
    companion's turn nothing (the vehicle waits for that turn, not for the file)."""

    flush_interval = 0.5  # s of wall time between chunks closed and flushed to disk
    max_behind = 1000  # deferred calls at most not written yet (a few seconds of flight)

    def __init__(self, path: Path | None, deferred: bool = False, *, boot_epoch: float | None = None,
                 about: dict | None = None, live=None):
        self._deferred: deque | None = deque() if deferred and path is not None else None
        self.path = Path(path) if path is not None else None
        self._live = live
        # On the millisecond (a vehicle's clock counts them): the timestamps keep round digits.
        self.boot_epoch_ns = int(round((time.time() if boot_epoch is None else boot_epoch) * 1e3)) * 1_000_000
        self._sequence = 0
        self._last_flush = time.monotonic()
        self._path_points: list[dict] = []
        self._closed = False
        self._file = None
        if self.path is None:
            if live is None:
                raise ValueError("a recorder needs a file or a live view")  # a bug of the caller, not input
            return
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"ilc-companion {__version__}")
        metadata = {"format": FORMAT, "frame": f"{FRAME}: ENU (x east, y north, z up) about the mission origin",
                    "boot_epoch_ns": str(self.boot_epoch_ns), "companion": __version__}
        metadata.update({key: value if isinstance(value, str) else json.dumps(value)
                         for key, value in (about or {}).items()})
        # First in the file, outside any chunk: a file cut short by a kill still has it.
        self._writer.add_metadata(METADATA_NAME, metadata)
        schema_ids = {name: self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
                      for name, schema in SCHEMAS.items()}
        self._channels = {topic: self._writer.register_channel(topic, "json", schema_ids[schema])
                          for topic, schema in CHANNELS.items()}
        self._writer.flush()

    def _log_time(self, t: float) -> int:
        return self.boot_epoch_ns + int(round(t * 1e9))

    def _write(self, topic: str, stamp: int, message: dict) -> None:
        data = _encode(message).encode()
        if self._live is not None:
            self._live.publish(topic, stamp, data)
        if self._file is None:
            return
        self._sequence += 1
        self._writer.add_message(self._channels[topic], stamp, data, stamp, self._sequence)
        if time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and write it out: on disk whatever happens next."""
        if self._file is not None and not self._closed:
            self._writer.flush()
        self._last_flush = time.monotonic()

    def _pose(self, topic: str, t: float, position_ned, yaw: float) -> None:
        stamp = self._log_time(t)
        pose = {"position": _point(position_ned), "orientation": _yaw_quaternion(yaw)}
        self._write(topic, stamp, {"timestamp": _stamp(stamp), "frame_id": FRAME, "pose": pose})

    @_deferrable
    def reference_path(self, t: float, rows_ned: np.ndarray) -> None:
        stamp = self._log_time(t)
        self._write("/reference/path", stamp, {"timestamp": _stamp(stamp), "frame_id": FRAME,
                                               "poses": _poses(rows_ned)})

    @_deferrable
    def table(self, t: float, table_ned: np.ndarray) -> None:
        """The table being flown: its start, then its rows."""
        stamp = self._log_time(t)
        self._write("/table", stamp, {"timestamp": _stamp(stamp), "frame_id": FRAME, "poses": _poses(table_ned)})

    @_deferrable
    def vehicle(self, t: float, position, velocity, attitude) -> None:
        stamp = self._log_time(t)
        pose = {"position": _point(position), "orientation": _attitude_quaternion(attitude)}
        self._write("/vehicle/pose", stamp, {"timestamp": _stamp(stamp), "frame_id": FRAME, "pose": pose})
        north, east, down = (float(v) for v in velocity)
        self._write("/vehicle/velocity", stamp, _vector(stamp, east, north, -down))
        if self._file is not None:
            self._path_points.append(pose)

    @_deferrable
    def attitude(self, t: float, attitude) -> None:
        roll, pitch, yaw = (float(v) for v in attitude)
        stamp = self._log_time(t)
        self._write("/vehicle/attitude", stamp, {
            "timestamp": _stamp(stamp), "frame_id": FRAME, "roll_deg": round(math.degrees(roll), DIGITS),
            "pitch_deg": round(-math.degrees(pitch), DIGITS),
            "yaw_deg": round(math.degrees(float(wrap_angle(math.pi / 2 - yaw))), DIGITS)})

    @_deferrable
    def setpoint(self, t: float, position_ned, yaw: float) -> None:
        self._pose("/setpoint", t, position_ned, yaw)

    @_deferrable
    def reference(self, t: float, row_ned) -> None:
        self._pose("/reference", t, row_ned[:3], row_ned[3])

    @_deferrable
    def waypoint(self, t: float, index: int, rows: int) -> None:
        stamp = self._log_time(t)
        self._write("/waypoint", stamp, {"timestamp": _stamp(stamp), "index": int(index), "rows": int(rows)})

    @_deferrable
    def phase(self, t: float, phase: str) -> None:
        self._log(t, phase, INFO, "phase")

    def _log(self, t: float, text: str, level: int, name: str) -> None:
        stamp = self._log_time(t)
        self._write("/phase", stamp, {"timestamp": _stamp(stamp), "level": level, "message": text, "name": name,
                                      "file": "", "line": 0})

    @_deferrable
    def error(self, t: float, error_ned) -> None:
        north, east, down = (float(v) for v in error_ned)
        stamp = self._log_time(t)
        self._write("/error", stamp, _vector(stamp, east, north, -down))

    def catch_up(self, at_most: int | None = None) -> bool:
        """Write what was deferred, in order (the `at_most` oldest calls, if given); whether there
        was anything to write."""
        pending = self._deferred
        if not pending:
            return False
        for _ in range(len(pending) if at_most is None else min(at_most, len(pending))):
            record, args = pending.popleft()
            record(self, *args)
        return True

    def close(self, t: float) -> None:
        if self._closed:
            return
        self.catch_up()
        self._closed = True
        if self._file is None:
            return
        # The flown path as one message too, decimated so the panel stays quick.
        step = max(1, len(self._path_points) // 2000)
        stamp = self._log_time(t)
        self._write("/vehicle/path", stamp, {"timestamp": _stamp(stamp), "frame_id": FRAME,
                                             "poses": self._path_points[::step]})
        self._writer.finish()
        self._file.close()


def is_complete(path: Path) -> bool:
    """Whether a recording was closed (it ends with the MCAP magic after its index and summary)."""
    with open(path, "rb") as handle:
        handle.seek(0, 2)
        size = handle.tell()
        handle.seek(max(0, size - len(_MAGIC)))
        return size > 2 * len(_MAGIC) and handle.read() == _MAGIC


def recovered_path(path: Path) -> Path:
    return path.with_name(f"{path.stem}.recovered.mcap")


def recover(path: Path) -> Path | None:
    """A recording cut short (the process was killed: no summary, the last chunk unwritten)
    rewritten as a complete, indexed MCAP file next to it, `NAME.recovered.mcap`, with its Metadata
    and every whole record it holds; the original is left as it is. None if there is nothing to
    recover (it is complete, or holds no whole header)."""
    target = recovered_path(path)
    temporary = target.with_name(f".{target.name}.tmp")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    with open(path, "rb") as source, open(temporary, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library=f"ilc-companion {__version__} (recovered)")
        try:
            for record in StreamReader(source).records:
                if isinstance(record, Metadata):
                    writer.add_metadata(record.name, record.metadata)
                elif isinstance(record, Schema):
                    schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    channels[record.id] = writer.register_channel(record.topic, record.message_encoding,
                                                                  schemas.get(record.schema_id, 0), record.metadata)
                elif isinstance(record, Message) and record.channel_id in channels:
                    writer.add_message(channels[record.channel_id], record.log_time, record.data,
                                       record.publish_time, record.sequence)
        except (McapError, EOFError, struct.error, ValueError):
            pass  # the kill cut the last record: everything before it is kept
        writer.finish()
    if not channels:
        temporary.unlink()
        return None
    os.replace(temporary, target)
    return target


def recover_unfinished(folder: Path) -> list[Path]:
    """Recover every recording in `folder` that was cut short and has no recovered copy yet."""
    made = []
    for path in sorted(folder.glob("*.mcap")):
        if (not path.is_file() or path.name.endswith(".recovered.mcap") or recovered_path(path).exists()
                or is_complete(path)):
            continue
        if (recovered := recover(path)) is not None:
            made.append(recovered)
    return made


def read_metadata(path: Path) -> dict[str, str]:
    """The flight's Metadata record (mission, law, gain, iteration, origin, vehicle, boot_epoch_ns,
    format); empty for a recording of a release before it was written."""
    for record in _records(path, metadata_only=True):
        return record
    return {}


def read_messages(path: Path, topics=None):
    """(topic, vehicle time s, decoded JSON) of every message, also from a file cut short by a kill.

    The time is the vehicle's clock (the log time less the recorded boot epoch), as the flight's
    own figures (`t0` in summary.json) count it. Messages are in this format whatever release wrote
    the file: one of format 1 has its NED velocity, error and attitude turned ENU, its phases as
    foxglove.Log, its `time` fields as `timestamp`s (on the vehicle's clock, as its log times were)."""
    yield from _records(path, topics=topics)


def _records(path: Path, topics=None, metadata_only: bool = False):
    """A finished file (it ends with the MCAP magic) is read through its index; one without a
    footer record by record in the order written, up to the last whole record."""
    wanted = None if topics is None else set(topics)
    with open(path, "rb") as handle:
        if is_complete(path):
            try:
                reader = make_reader(handle)
                about = next((m.metadata for m in reader.iter_metadata() if m.name == METADATA_NAME), {})
                if metadata_only:
                    yield about
                    return
                boot, upgrade = _timeline(about)
                for schema, channel, message in reader.iter_messages(topics=topics):
                    yield _decoded(channel.topic, schema.name if schema else "", message, boot, upgrade)
            except (McapError, EOFError):
                return  # damaged past its magic: what came before it is what there is
            return
        about: dict = {}
        schema_names: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        boot, upgrade = _timeline(about)
        try:
            for record in StreamReader(handle).records:
                if isinstance(record, Metadata) and record.name == METADATA_NAME:
                    about = record.metadata
                    if metadata_only:
                        yield about
                        return
                    boot, upgrade = _timeline(about)
                elif isinstance(record, Schema):
                    schema_names[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schema_names.get(record.schema_id, ""))
                elif isinstance(record, Message) and not metadata_only and record.channel_id in channels:
                    topic, schema = channels[record.channel_id]
                    if wanted is None or topic in wanted:
                        yield _decoded(topic, schema, record, boot, upgrade)
        except (McapError, EOFError, struct.error, ValueError):
            return  # the kill cut the last record


def _timeline(about: dict) -> tuple[int, bool]:
    """(the boot epoch in ns, whether messages are of format 1 and need upgrading)."""
    if "boot_epoch_ns" in about:
        return int(about["boot_epoch_ns"]), False
    return 0, True


def _decoded(topic: str, schema: str, message, boot: int, upgrade: bool):
    data = json.loads(message.data)
    if upgrade and schema in _UPGRADES:
        data = _UPGRADES[schema](data)
    return topic, (message.log_time - boot) / 1e9, data


def _old_stamp(data: dict) -> dict:
    return _stamp(max(0, int(round(data["time"] * 1e9))))


def _old_vector(data: dict) -> dict:
    vector = _vector(0, float(data["east"]), float(data["north"]), -float(data["down"]))
    vector["timestamp"] = _old_stamp(data)
    return vector


# Format 1 (releases up to 10f1737) to this one, by schema name; its pose schemas were the same.
_UPGRADES = {
    "ilc.Velocity": _old_vector,
    "ilc.Error": _old_vector,
    "ilc.Attitude": lambda d: {"timestamp": _old_stamp(d), "frame_id": FRAME, "roll_deg": d["roll_deg"],
                               "pitch_deg": -d["pitch_deg"],
                               "yaw_deg": math.degrees(float(wrap_angle(math.radians(90 - d["yaw_deg"]))))},
    "ilc.Waypoint": lambda d: {"timestamp": _old_stamp(d), "index": d["index"], "rows": d["rows"]},
    "ilc.Phase": lambda d: {"timestamp": _old_stamp(d), "level": INFO, "message": d["phase"], "name": "phase",
                            "file": "", "line": 0},
}
