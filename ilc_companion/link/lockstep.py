"""Exact lockstep between `fly` and the bundled SITL: simulated time advances only as far as the
companion has said it is done with, so every run with the same seed is the same run, on any
machine and under any load, and the SITL runs as fast as the two processes allow.

The protocol is two uses of NAMED_VALUE_INT named LOCKSTEP (a real autopilot ignores them; only a
SITL started with --exact-lockstep answers):
- a *grant*, companion to vehicle: value = the vehicle time (ms) the vehicle may run to. Whatever
  the companion sent before it (setpoints, commands) is handled at the time the vehicle stands at.
- a *reached*, vehicle to companion: time_boot_ms = value = the vehicle time (ms) it now stands at,
  sent after that tick's telemetry. The companion's clock is this time, exactly.
The vehicle answers every grant with a reached, also one it had already reached. The companion
grants the time of its next action (a row switch, the next re-send of the setpoint, the end of a
wait), so each action lands on its scheduled tick.
- a *release*, companion to vehicle: a grant of RELEASE when the companion closes the link. The
  vehicle then runs on its own clock (at its --speed), as a real one does when its companion is
  gone: its failsafes, a landing it was told to make, a ground station's commands go on. A later
  grant takes it back into lockstep at the tick it has reached.

Who may drive it: one companion, the vehicle's for the life of the SITL: the peer where its API
link sends (--api-port, where `fly` listens for its own SITL), or the address given with
--lockstep-companion, or with `--lockstep-companion any` the first peer whose grant it takes; its
system and component ids are pinned at its first grant. Grants and releases from anyone else are
refused (the vehicle counts them), and with signing on each of them must be signed. The companion,
for its part, takes answers only from its vehicle: the system and component ids of its heartbeat
and, on UDP, the address it came from.

A grant may carry the vehicle at most MAX_GRANT_AHEAD_MS past the tick it stands at: a vehicle
stepping towards a later one would read none of its links for as long (a grant of 2e9 ms is 23
days). The companion grants 100 ms at most (the setpoint's keepalive), so it never meets the limit.
A grant or an answer lost on the way (a flooded socket) is sent again: the companion grants the
same time again every RESEND_S of the wall while no answer comes, and the vehicle answers every
grant, also one it already stands at.

Both ends coalesce what they send in lockstep (the order kept, as MAVLink packets back to back in
datagrams of at most DATAGRAM_BYTES): the companion its setpoint, heartbeat and commands with the
grant; the vehicle the telemetry of the ticks it stepped, sent when it stands, its answer last
(a datagram lost loses the telemetry in it either way; the answer comes again to the grant sent
again). Every message is handled at the same tick and in the same order as one datagram each
would be; each end pays a system call and the other a wake-up per grant instead of per message.
"""

from __future__ import annotations

import time
from typing import Callable

NAME = b"LOCKSTEP"  # NAMED_VALUE_INT.name, char[10]
RELEASE = -1  # the grant that lets the vehicle's time run on its own
MAX_GRANT_AHEAD_MS = 1000  # vehicle ms a grant may reach past the tick the vehicle stands at
RESEND_S = 0.2  # wall s without an answer before the companion grants the same time again
# Bytes of MAVLink packets one coalesced datagram carries at most (a UDP payload that fits a
# 1500-byte Ethernet MTU).
DATAGRAM_BYTES = 1472


def datagrams(packets: list[bytes]) -> list[bytes]:
    """`packets` back to back, in order, in as few datagrams of at most DATAGRAM_BYTES as they fit
    (a packet longer than that goes alone)."""
    out, datagram, size = [], [], 0
    for packet in packets:
        if size + len(packet) > DATAGRAM_BYTES and datagram:
            out.append(b"".join(datagram))
            datagram, size = [], 0
        datagram.append(packet)
        size += len(packet)
    if datagram:
        out.append(b"".join(datagram))
    return out


def is_lockstep(message) -> bool:
    name = message.name
    return (name.encode() if isinstance(name, str) else bytes(name)).rstrip(b"\x00") == NAME


# Wall s one end of the lockstep polls for the other's datagram before it blocks (Spinner).
SPIN_BUDGET_S = 0.001
_MOST_SKIPPED = 1024  # waits blocked at once, at most, after polling kept missing


class Spinner:
    """How each end waits for the other's datagram: by polling for up to SPIN_BUDGET_S before it
    blocks, while polling pays. Woken from a blocked wait, a process runs tens of microseconds
    after the datagram came (more on a virtual machine), twice a grant: as much as a grant's whole
    turn of either end. With a core for each end the datagram is seen at once. On a busy machine
    the other end is often not running: the poll misses, spends its budget and takes a core others
    need, so each miss doubles the number of waits that block at once (up to _MOST_SKIPPED) before
    polling is tried again, and each catch halves it."""

    def __init__(self, budget: float = SPIN_BUDGET_S):
        self.budget = budget
        self._skip = 0  # waits left to block at once
        self._backoff = 1  # how many to skip after the next miss

    def poll(self, pending: Callable[[], bool]) -> bool:
        """Whether `pending()` came true within the budget (False: block now, it did not, or this
        wait is one to skip)."""
        if self._skip:
            self._skip -= 1
            return False
        deadline = time.monotonic() + self.budget
        while not pending():
            if time.monotonic() >= deadline:
                self._skip = self._backoff
                self._backoff = min(2 * self._backoff, _MOST_SKIPPED)
                return False
        self._backoff = max(1, self._backoff // 2)
        return True
