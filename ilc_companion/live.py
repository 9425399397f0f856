"""`fly --live`: the recording's channels served while the vehicle flies, by a Foxglove WebSocket
server (foxglove-sdk, the `[live]` extra), for Foxglove's app to open (Open connection, Foxglove
WebSocket, ws://HOST:PORT).

The recorder hands every message it writes here as the JSON it wrote (recorder.py: the same
topics, schemas and log times), and between flights the plant's telemetry goes here alone; the
session's figures of each flight go out on `/iteration`. Nothing is built or sent for a channel no
client subscribes to. A send never waits: the SDK queues each client's messages on its own thread
and drops a slow client's oldest (`BACKLOG`), so a client that stalls or leaves never delays the
setpoint stream (benchmarks/fly_timing.py measures a flight with a client attached).
"""

from __future__ import annotations

import json
import time

from .errors import BadInput
from .recorder import _TIME, CHANNELS, SCHEMAS, _encode, _stamp

DEFAULT_PORT = 8765  # Foxglove's
BACKLOG = 1024  # messages queued per client before its oldest are dropped
LIVE_SCHEMAS = {
    "ilc.Iteration": {
        "title": "ilc.Iteration", "type": "object",
        "description": "a flight's figures once it flew: MSE m^2, continuous RMS and largest error m, lag s",
        "properties": {"timestamp": _TIME, "index": {"type": "integer"},
                       **{key: {"type": ["number", "null"]}
                          for key in ("mse", "rms_continuous", "max_error", "lag_s", "yaw_rms_deg", "speed")}},
    },
}
LIVE_CHANNELS = {**CHANNELS, "/iteration": "ilc.Iteration"}


class LiveError(BadInput):
    """--live could not listen where it was asked to."""


def parse_address(text: str) -> tuple[str, int]:
    """`PORT` or `HOST:PORT` (host 127.0.0.1 unless given: 0.0.0.0 serves every interface)."""
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 < number < 65536:
        raise LiveError(f"--live {text}: give a port (1..65535), or HOST:PORT such as 0.0.0.0:{DEFAULT_PORT} to "
                        f"serve other machines")
    return host or "127.0.0.1", number


class LiveView:
    """A Foxglove WebSocket server with the recording's channels, for one `fly`."""

    def __init__(self, host: str, port: int):
        import foxglove  # the [live] extra: a missing one is one line (extras.missing_extra)
        from foxglove import Channel, Context, Schema

        self._context = Context()
        try:
            self._server = foxglove.start_server(name="ilc-companion", host=host, port=port, context=self._context,
                                                 message_backlog_size=BACKLOG)
        except Exception as problem:  # the SDK's own error types: a port taken, an address not this machine's
            raise LiveError(f"--live {host}:{port}: cannot serve there ({problem}); give a free port, or "
                            f"another address") from None
        self._channels = {
            topic: Channel(topic, schema=Schema(name=name, encoding="jsonschema",
                                                data=json.dumps({**SCHEMAS, **LIVE_SCHEMAS}[name]).encode()),
                           message_encoding="json", context=self._context)
            for topic, name in LIVE_CHANNELS.items()}
        self.address = f"ws://{host}:{self._server.port}"

    @property
    def port(self) -> int:
        return self._server.port

    def subscribed(self) -> bool:
        """Whether any client subscribes to any channel."""
        return any(channel.has_sinks() for channel in self._channels.values())

    def publish(self, topic: str, log_time_ns: int, data: bytes) -> None:
        channel = self._channels[topic]
        if channel.has_sinks():
            channel.base.log(data, log_time_ns)

    def watching(self, progress):
        """`progress` that also serves each flight's figures on /iteration as the session gives them."""
        def told(info: dict) -> None:
            progress(info)
            if info.get("phase") == "iteration" and self._channels["/iteration"].has_sinks():
                stamp = time.time_ns()
                figures = {key: info.get(key) for key in LIVE_SCHEMAS["ilc.Iteration"]["properties"]
                           if key not in ("timestamp", "index")}
                self.publish("/iteration", stamp, _encode({"timestamp": _stamp(stamp), "index": info["index"],
                                                           **figures}).encode())
        return told

    def close(self) -> None:
        self._server.stop()
