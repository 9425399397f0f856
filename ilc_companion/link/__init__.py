"""The vehicle link: the only part of the companion that speaks MAVLink."""

from __future__ import annotations

from .base import VehicleLink
from .errors import LinkError
from .status import Sample, VehicleStatus
from .connection import Connection, ConnectionStringError, parse_connection

BACKENDS = ("pymavlink", "mavsdk")


def open_link(connection: Connection, backend: str = "pymavlink", signing_key: bytes | None = None,
              exact_lockstep: bool = False) -> VehicleLink:
    """A link to the vehicle; `exact_lockstep` only for the bundled SITL started with --exact-lockstep."""
    if backend == "pymavlink":
        from .pymavlink_link import PymavlinkLink

        return PymavlinkLink(connection, signing_key, exact_lockstep=exact_lockstep)
    if backend == "mavsdk":
        if signing_key is not None:
            raise LinkError("MAVSDK 4.1 cannot sign MAVLink 2 packets: use --backend pymavlink with --signing-key")
        from .mavsdk_link import MavsdkLink

        return MavsdkLink(connection)
    raise LinkError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")


__all__ = ["BACKENDS", "Connection", "ConnectionStringError", "LinkError", "Sample", "VehicleLink", "VehicleStatus",
           "open_link", "parse_connection"]
