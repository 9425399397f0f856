"""A small client of Foxglove's WebSocket protocol, as Foxglove's app speaks it to `fly --live`:
the JSON serverInfo and advertise messages, a `subscribe`, then binary message data (opcode 1:
subscription id u32, log time u64 ns, the message). foxglove-sdk 0.30 names the subprotocol
`foxglove.sdk.v1`; `foxglove.websocket.v1` is offered too, as older clients name it."""

from __future__ import annotations

import json
import socket
import struct
import threading
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
MESSAGE_DATA = 1


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FoxgloveClient(threading.Thread):
    """Connects (retrying until `wait` s pass: the server starts with `fly`), subscribes to
    `topics` as they are advertised and keeps (topic, log time ns, decoded JSON, received at) of
    every message; with `read` False it subscribes and then reads nothing (a stalled client)."""

    def __init__(self, port: int, topics: list[str], read: bool = True, wait: float = 60.0):
        super().__init__(daemon=True)
        self.port, self.topics, self.read, self.wait = port, topics, read, wait
        self.received: list[tuple[str, int, dict, float]] = []
        self.server_info: dict | None = None
        self.subprotocol: str | None = None
        self.subscribed = threading.Event()
        self.stop = threading.Event()
        self.problem: BaseException | None = None
        self.closed = False

    def run(self) -> None:
        try:
            self._run()
        except ConnectionClosed:  # the server stopped: `fly` is over
            self.closed = True
        except BaseException as problem:  # noqa: BLE001 - the test reads it
            self.problem = problem

    def _connect(self):
        deadline = time.monotonic() + self.wait
        while True:
            try:
                return connect(f"ws://127.0.0.1:{self.port}", subprotocols=SUBPROTOCOLS, open_timeout=5,
                               max_size=None)
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    def _run(self) -> None:
        with self._connect() as ws:
            self.subprotocol = ws.subprotocol
            by_id: dict[int, str] = {}
            subscriptions: dict[int, str] = {}
            while not self.stop.is_set():
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    message = json.loads(frame)
                    if message["op"] == "serverInfo":
                        self.server_info = message
                    elif message["op"] == "advertise":
                        wanted = [c for c in message["channels"] if c["topic"] in self.topics]
                        by_id.update({c["id"]: c["topic"] for c in wanted})
                        if wanted:
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                                {"id": 100 + c["id"], "channelId": c["id"]} for c in wanted]}))
                            subscriptions.update({100 + c["id"]: c["topic"] for c in wanted})
                            if set(subscriptions.values()) >= set(self.topics):
                                self.subscribed.set()
                                if not self.read:
                                    self.stop.wait()  # never reads again: the server's queue for it fills
                                    return
                    continue
                if frame[0] == MESSAGE_DATA:
                    subscription, log_time = struct.unpack_from("<IQ", frame, 1)
                    self.received.append((subscriptions[subscription], log_time, json.loads(frame[13:]),
                                          time.monotonic()))
