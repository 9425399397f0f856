"""pymavlink, speaking MAVLink 2 with its default message set (ardupilotmega: the common messages
and ArduPilot's own, such as EKF_STATUS_REPORT): the one place the companion chooses it. pymavlink
reads its wire protocol from the MAVLINK20 environment variable when a dialect is set, so it is set
here and the dialect set again explicitly: whichever module imported pymavlink first, every link
speaks MAVLink 2 (signing needs it)."""

from __future__ import annotations

import os

from pymavlink import mavutil

os.environ["MAVLINK20"] = "1"
if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    mavutil.set_dialect("ardupilotmega")

mavlink = mavutil.mavlink
