"""The vehicle link: the only part of the companion that speaks MAVLink."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from .errors import LinkError
from .connection import Connection, ConnectionStringError, parse_connection

BACKENDS = ("pymavlink", "mavsdk")
# Imported when first asked for: the bundled SITL takes the MAVLink helpers it shares with the
# companion (signing, framing, the lockstep protocol) from this package, and need not load the
# link itself (pymavlink's dialects) as it starts.
_LATER = {"VehicleLink": ".base", "Sample": ".status", "VehicleStatus": ".status"}
if TYPE_CHECKING:
    from .base import VehicleLink


def __getattr__(name: str):
    if name in _LATER:
        return getattr(importlib.import_module(_LATER[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
