"""Connection strings in pymavlink form (udpin:0.0.0.0:14540, tcp:127.0.0.1:5760,
/dev/ttyACM0,57600) and MAVSDK form (udpin://0.0.0.0:14540, serial:///dev/ttyACM0:57600), parsed
into one description that either backend can use."""

from __future__ import annotations

import re
from dataclasses import dataclass

from ..errors import BadInput

EXAMPLES = ("udpin:0.0.0.0:14540, udpout:192.168.1.10:14550, tcp:127.0.0.1:5760, /dev/ttyACM0,57600, "
            "or the MAVSDK forms udpin://0.0.0.0:14540, tcpout://127.0.0.1:5760, serial:///dev/ttyACM0:57600")
DEFAULT_BAUD = 57600


class ConnectionStringError(BadInput):
    pass


@dataclass(frozen=True)
class Connection:
    kind: str  # udpin | udpout | tcpout | tcpin | serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def pymavlink(self) -> tuple[str, int | None]:
        """(device string, baud) for pymavlink.mavutil.mavlink_connection."""
        if self.kind == "serial":
            return self.device, self.baud
        prefix = {"udpin": "udpin", "udpout": "udpout", "tcpout": "tcp", "tcpin": "tcpin"}[self.kind]
        return f"{prefix}:{self.host}:{self.port}", None

    def mavsdk(self) -> str:
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        host = self.host or "0.0.0.0"
        return f"{self.kind}://{host}:{self.port}"

    def __str__(self) -> str:
        return self.pymavlink()[0] if self.kind != "serial" else f"{self.device},{self.baud}"


_HOST_PORT = re.compile(r"^(?P<host>\[[^\]]*\]|[^:]*):(?P<port>\d+)$")
_PYMAVLINK_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "udpbcast": "udpout",
                    "tcp": "tcpout", "tcpin": "tcpin"}
_MAVSDK_KINDS = {"udpin": "udpin", "udp": "udpin", "udpout": "udpout", "tcpout": "tcpout", "tcp": "tcpout",
                 "tcpin": "tcpin"}


def _bad(text: str, why: str) -> ConnectionStringError:
    return ConnectionStringError(f"connection {text!r}: {why}; write e.g. {EXAMPLES}")


def _host_port(text: str, rest: str, kind: str) -> Connection:
    match = _HOST_PORT.match(rest)
    if not match:
        raise _bad(text, "expected HOST:PORT after the scheme")
    port = int(match["port"])
    if not 1 <= port <= 65535:
        raise _bad(text, f"port {port} is outside 1..65535")
    host = match["host"].strip("[]")
    if kind in ("udpout", "tcpout") and host in ("", "0.0.0.0"):
        raise _bad(text, f"{kind} needs the vehicle's address, not {host or 'an empty host'}")
    return Connection(kind, host or "0.0.0.0", port)


def _baud(text: str, value: str) -> int:
    if not value.isdigit() or not 50 <= int(value) <= 20_000_000:
        raise _bad(text, f"baud rate {value!r} is not a number in 50..20000000")
    return int(value)


def parse_connection(text: str) -> Connection:
    text = text.strip()
    if not text:
        raise _bad(text, "empty")
    if "://" in text:
        scheme, rest = text.split("://", 1)
        scheme = scheme.lower()
        if scheme == "serial":
            device, _, baud = rest.rpartition(":")
            if not device:
                device, baud = rest, str(DEFAULT_BAUD)
            if not device.startswith("/") and not device.upper().startswith("COM"):
                raise _bad(text, "expected serial:///dev/DEVICE:BAUD")
            return Connection("serial", device=device, baud=_baud(text, baud))
        if scheme not in _MAVSDK_KINDS:
            raise _bad(text, f"unknown scheme {scheme!r}")
        return _host_port(text, rest, _MAVSDK_KINDS[scheme])
    if text.startswith("/") or text.upper().startswith("COM"):
        device, _, baud = text.partition(",")
        return Connection("serial", device=device, baud=_baud(text, baud) if baud else DEFAULT_BAUD)
    scheme, sep, rest = text.partition(":")
    if not sep or scheme.lower() not in _PYMAVLINK_KINDS:
        raise _bad(text, f"unknown scheme {scheme!r}" if sep else "not understood")
    return _host_port(text, rest, _PYMAVLINK_KINDS[scheme.lower()])
