"""A UDP relay between a SITL's API link and a companion, for link faults: cut it both ways, or
drop chosen messages on the way up (a command the vehicle never hears, so never acknowledges) or
on the way down (a stream the companion never receives, however often it asks).

    SITL --api-port P  ->  proxy.vehicle_port (P)  ->  proxy  ->  companion on 127.0.0.1:companion_port
"""

from __future__ import annotations

import os
import select
import socket
import threading

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402


class LinkProxy:
    def __init__(self, companion_port: int):
        self.companion = ("127.0.0.1", companion_port)
        self._vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._vehicle_side.bind(("127.0.0.1", 0))
        self._companion_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._companion_side.bind(("127.0.0.1", 0))
        self.vehicle_port = self._vehicle_side.getsockname()[1]
        self._vehicle_address = None
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.cut = threading.Event()  # set: nothing passes either way
        self.dropped_commands: set[int] = set()  # MAV_CMD ids not passed up (COMMAND_LONG/INT)
        self.dropped_types: set[str] = set()  # message types not passed up
        self.dropped_down: set[str] = set()  # message types not passed down to the companion
        # Called with every message passed down to the companion / up to the vehicle, before it goes
        # (in the relay's thread); a message on_down answers False for is held back.
        self.on_down = None
        self.on_up = None
        # Single datagrams lost on the way: message type -> which of that type (1 = the first) are
        # not passed on, up to the vehicle or down to the companion.
        self.lost_up: dict[str, set[int]] = {}
        self.lost_down: dict[str, set[int]] = {}
        self._seen_up: dict[str, int] = {}
        self._seen_down: dict[str, int] = {}
        self._down_parser = mavlink.MAVLink(None)
        self._down_parser.robust_parsing = True
        self.dropped: list[str] = []  # what was held back, by message type
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._relay, name="link-proxy", daemon=True)

    def __enter__(self) -> "LinkProxy":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._vehicle_side.close()
        self._companion_side.close()

    @staticmethod
    def _lost(kind: str, lost: dict[str, set[int]], seen: dict[str, int]) -> bool:
        if kind not in lost:
            return False
        seen[kind] = seen.get(kind, 0) + 1
        return seen[kind] in lost[kind]

    def _passes_up(self, data: bytes) -> bool:
        for message in self._parser.parse_buffer(data) or ():
            kind = message.get_type()
            if self._lost(kind, self.lost_up, self._seen_up):
                self.dropped.append(f"lost {kind}")
                return False
            if kind in self.dropped_types:
                self.dropped.append(kind)
                return False
            if kind in ("COMMAND_LONG", "COMMAND_INT") and message.command in self.dropped_commands:
                self.dropped.append(f"{kind} {message.command}")
                return False
            if self.on_up is not None:
                self.on_up(message)
        return True

    def _down(self, data: bytes) -> bytes | None:
        """What of a datagram from the vehicle goes on to the companion: None if it is lost whole
        (lost_down), else it without the messages held back (dropped_down, on_down). The vehicle
        coalesces what it sends in exact lockstep, so a stream or a message is held back alone,
        not with the datagram it shares."""
        if not self.dropped_down and not self.lost_down and self.on_down is None:
            return data
        messages = self._down_parser.parse_buffer(data) or ()
        for message in messages:
            kind = message.get_type()
            if self._lost(kind, self.lost_down, self._seen_down):
                self.dropped.append(f"lost {kind} down")
                return None
        kept = []
        for message in messages:
            if message.get_type() in self.dropped_down:
                continue
            if self.on_down is not None and self.on_down(message) is False:
                self.dropped.append(f"{message.get_type()} down")
                continue
            kept.append(bytes(message.get_msgbuf()))
        if len(kept) == len(messages):
            return data
        return b"".join(kept) or None

    def _relay(self) -> None:
        sockets = [self._vehicle_side, self._companion_side]
        while not self._stop.is_set():
            readable, _, _ = select.select(sockets, [], [], 0.05)
            for sock in readable:
                data, address = sock.recvfrom(65536)
                if self.cut.is_set():
                    continue
                if sock is self._vehicle_side:
                    self._vehicle_address = address
                    passed = self._down(data)
                    if passed is not None:
                        self._companion_side.sendto(passed, self.companion)
                elif self._vehicle_address is not None and self._passes_up(data):
                    self._vehicle_side.sendto(data, self._vehicle_address)
