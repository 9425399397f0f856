"""Flight recording as MCAP, JSON-encoded, with Foxglove's well-known schemas for poses and paths
so Foxglove's 3-D panel shows the flown path against the reference without setup.

The file is written unchunked and flushed as it goes: a process killed mid-flight leaves every
message up to the last flush on disk, without the index and summary a closed file ends with.
`recover` rewrites such a file as a complete, indexed copy (`--resume` and `report` do it for every
recording of a run); `read_messages` reads either kind. Poses are stored in an ENU frame called "world" (Foxglove is
z-up); the vehicle's NED values are converted here, at the edge.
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
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .frames import enu_attitude_quaternion, enu_point, enu_yaw_quaternion

_VECTOR3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUATERNION = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_POSE = {"type": "object", "properties": {"position": _VECTOR3, "orientation": _QUATERNION}}
SCHEMAS = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    },
    "foxglove.PosesInFrame": {
        "title": "foxglove.PosesInFrame", "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "poses": {"type": "array", "items": _POSE}},
    },
    "ilc.Velocity": {"title": "ilc.Velocity", "type": "object",
                     "properties": {"time": {"type": "number"}, "north": {"type": "number"},
                                    "east": {"type": "number"}, "down": {"type": "number"}}},
    "ilc.Attitude": {"title": "ilc.Attitude", "type": "object",
                     "properties": {"time": {"type": "number"}, "roll_deg": {"type": "number"},
                                    "pitch_deg": {"type": "number"}, "yaw_deg": {"type": "number"}}},
    "ilc.Waypoint": {"title": "ilc.Waypoint", "type": "object",
                     "properties": {"time": {"type": "number"}, "index": {"type": "integer"},
                                    "rows": {"type": "integer"}}},
    "ilc.Phase": {"title": "ilc.Phase", "type": "object",
                  "properties": {"time": {"type": "number"}, "phase": {"type": "string"}}},
    "ilc.Error": {"title": "ilc.Error", "type": "object",
                  "properties": {"time": {"type": "number"}, "north": {"type": "number"},
                                 "east": {"type": "number"}, "down": {"type": "number"},
                                 "norm": {"type": "number"}}},
}
CHANNELS = {
    "/vehicle/pose": "foxglove.PoseInFrame",
    "/vehicle/velocity": "ilc.Velocity",
    "/vehicle/attitude": "ilc.Attitude",
    "/setpoint": "foxglove.PoseInFrame",
    "/reference": "foxglove.PoseInFrame",
    "/reference/path": "foxglove.PosesInFrame",
    "/vehicle/path": "foxglove.PosesInFrame",
    "/waypoint": "ilc.Waypoint",
    "/phase": "ilc.Phase",
    "/error": "ilc.Error",
}
FRAME = "world"
_MAGIC = b"\x89MCAP0\r\n"
# One encoder for every message: json.dumps with options builds a new one per call, which at a few
# hundred messages per second of flight is most of what recording costs.
_encode = json.JSONEncoder(separators=(",", ":"), check_circular=False).encode


def _stamp(t: float) -> dict:
    sec = math.floor(t)
    return {"sec": sec, "nsec": int(round((t - sec) * 1e9)) % 1_000_000_000}


def _deferrable(record):
    """A recording method that, on a recorder that defers, is called later by `catch_up`: what it
    records, and the order, stay the same; its arguments must not change meanwhile."""
    @functools.wraps(record)
    def recorded(self, *args):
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
    """One MCAP file per flight; log times are the vehicle's clock.

    With `deferred` what it is given is written when `catch_up()` is called (or at `close`): a
    link in exact lockstep calls it while the vehicle steps, so that the recording costs the
    companion's turn nothing (the vehicle waits for that turn, not for the file)."""

    flush_interval = 0.5  # s of wall time between flushes to disk
    max_behind = 1000  # deferred calls at most not written yet (a few seconds of flight)

    def __init__(self, path: Path, deferred: bool = False):
        self._deferred: deque | None = deque() if deferred else None
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.NONE, use_chunking=False)
        self._writer.start(profile="", library="ilc-companion")
        schema_ids = {name: self._writer.register_schema(name, "jsonschema", json.dumps(schema).encode())
                      for name, schema in SCHEMAS.items()}
        self._channels = {topic: self._writer.register_channel(topic, "json", schema_ids[schema])
                          for topic, schema in CHANNELS.items()}
        self._sequence = 0
        self._last_flush = time.monotonic()
        self._path_points: list[dict] = []
        self._closed = False

    def _write(self, topic: str, t: float, message: dict) -> None:
        self._sequence += 1
        stamp = max(0, int(t * 1e9))
        self._writer.add_message(self._channels[topic], stamp, _encode(message).encode(), stamp, self._sequence)
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval:
            self._file.flush()
            self._last_flush = now

    @_deferrable
    def reference_path(self, t: float, rows_ned: np.ndarray) -> None:
        poses = [{"position": enu_point(r[:3]), "orientation": enu_yaw_quaternion(r[3])} for r in rows_ned]
        self._write("/reference/path", t, {"timestamp": _stamp(t), "frame_id": FRAME, "poses": poses})

    @_deferrable
    def vehicle(self, t: float, position, velocity, attitude) -> None:
        pose = {"position": enu_point(position), "orientation": enu_attitude_quaternion(*attitude)}
        self._write("/vehicle/pose", t, {"timestamp": _stamp(t), "frame_id": FRAME, "pose": pose})
        self._write("/vehicle/velocity", t, {"time": t, "north": float(velocity[0]), "east": float(velocity[1]),
                                             "down": float(velocity[2])})
        self._path_points.append(pose)

    @_deferrable
    def attitude(self, t: float, attitude) -> None:
        roll, pitch, yaw = np.degrees(attitude)
        self._write("/vehicle/attitude", t, {"time": t, "roll_deg": float(roll), "pitch_deg": float(pitch),
                                             "yaw_deg": float(yaw)})

    @_deferrable
    def setpoint(self, t: float, position_ned, yaw: float) -> None:
        pose = {"position": enu_point(position_ned), "orientation": enu_yaw_quaternion(yaw)}
        self._write("/setpoint", t, {"timestamp": _stamp(t), "frame_id": FRAME, "pose": pose})

    @_deferrable
    def reference(self, t: float, row_ned) -> None:
        pose = {"position": enu_point(row_ned[:3]), "orientation": enu_yaw_quaternion(row_ned[3])}
        self._write("/reference", t, {"timestamp": _stamp(t), "frame_id": FRAME, "pose": pose})

    @_deferrable
    def waypoint(self, t: float, index: int, rows: int) -> None:
        self._write("/waypoint", t, {"time": t, "index": index, "rows": rows})

    @_deferrable
    def phase(self, t: float, phase: str) -> None:
        self._write("/phase", t, {"time": t, "phase": phase})

    @_deferrable
    def error(self, t: float, error_ned) -> None:
        e = [float(v) for v in error_ned]
        self._write("/error", t, {"time": t, "north": e[0], "east": e[1], "down": e[2],
                                  "norm": math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])})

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
        # The flown path as one message too, decimated so the panel stays quick.
        step = max(1, len(self._path_points) // 2000)
        self._write("/vehicle/path", t, {"timestamp": _stamp(t), "frame_id": FRAME,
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
    """A recording cut short (the process was killed: no index, no summary) rewritten as a complete,
    indexed MCAP file next to it, `NAME.recovered.mcap`, with every whole record it holds; the
    original is left as it is. None if there is nothing to recover (it is complete, or holds no
    whole header)."""
    target = recovered_path(path)
    temporary = target.with_name(f".{target.name}.tmp")
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    with open(path, "rb") as source, open(temporary, "wb") as out:
        writer = Writer(out, compression=CompressionType.NONE)
        writer.start(profile="", library="ilc-companion (recovered)")
        try:
            for record in StreamReader(source).records:
                if isinstance(record, Schema):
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


def read_messages(path: Path, topics=None):
    """(topic, log time s, decoded JSON) of every message, also from a file cut short by a kill.

    A finished file (it ends with the MCAP magic) is read through its index; one without a
    footer is read record by record in the order written, up to the last whole record."""
    finished = is_complete(path)
    with open(path, "rb") as handle:
        if finished:
            messages = make_reader(handle).iter_messages(topics=topics)
        else:
            messages = NonSeekingReader(handle).iter_messages(topics=topics, log_time_order=False)
        try:
            for _, channel, message in messages:
                yield channel.topic, message.log_time / 1e9, json.loads(message.data)
        except (McapError, EOFError):
            return  # the kill cut the last record
