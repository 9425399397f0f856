"""Real-time factor of the bundled SITL at --speed max, with every default telemetry stream sent to
a live pymavlink client that parses all of it, and the vehicle flying (armed, hovering).

    python benchmarks/sitl_speed.py [--seconds 120]

Prints simulated seconds per wall second, and the client's parse rate.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time

from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from ilc_companion.sitl_child import SitlChildProcess  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=120.0, help="simulated seconds to run (default 120)")
    args = parser.parse_args()
    link = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = link.port.getsockname()[1]
    with SitlChildProcess(port, "max", duration=args.seconds + 10.0, cwd=REPO):
        link.wait_heartbeat(timeout=30)
        counts: dict[str, int] = {}
        first_boot_ms = last_boot_ms = None
        armed = takeoff_sent = False
        wall_start = None
        while True:
            msg = link.recv_match(blocking=True, timeout=5)
            if msg is None:
                break
            kind = msg.get_type()
            counts[kind] = counts.get(kind, 0) + 1
            boot_ms = getattr(msg, "time_boot_ms", None)
            if boot_ms is not None:
                if first_boot_ms is None:
                    first_boot_ms, wall_start = boot_ms, time.monotonic()
                last_boot_ms = boot_ms
            if kind == "LOCAL_POSITION_NED" and not armed:
                link.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                armed = True
            elif kind == "HEARTBEAT" and armed and not takeoff_sent and msg.base_mode & 128:
                link.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan,
                                           math.nan, math.nan, math.nan)
                takeoff_sent = True
            if last_boot_ms is not None and last_boot_ms - first_boot_ms >= args.seconds * 1000:
                break
        wall = time.monotonic() - wall_start
        simulated = (last_boot_ms - first_boot_ms) / 1000.0
        total = sum(counts.values())
        print(f"simulated {simulated:.1f} s in {wall:.2f} s wall: real-time factor {simulated / wall:.0f}x")
        print(f"client parsed {total} messages ({total / wall:.0f}/s wall, {total / simulated:.0f}/s simulated); "
              f"vehicle {'flew (take-off sent)' if takeoff_sent else 'did not take off'}")
        print("per simulated second: " + ", ".join(f"{k} {v / simulated:.1f}" for k, v in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
