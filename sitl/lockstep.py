"""Lockstep with an offboard companion (`--lockstep`): simulated time does not run ahead of a
companion that fell behind.

A SITL at 7x turns every 100 ms the companion's process is descheduled into 0.7 s of vehicle time
flown on a stale row: a trajectory no real-time flight would give. With lockstep, while the vehicle
flies a setpoint stream, simulated time stops `lead` seconds (the stream's period and a few ms)
past the vehicle time the companion stamped on its newest setpoint
(SET_POSITION_TARGET_LOCAL_NED.time_boot_ms) until the next one comes. The wait is bounded: after
`patience` wall seconds without a setpoint time runs on, so a companion that died meets the
offboard-loss failsafe as on a real vehicle. Stamps that are not on the vehicle's clock (MAVSDK
stamps its own) never engage it.

Off by default: a real vehicle waits for nobody. `ilc-companion fly` turns it on for its own SITL.
"""

from __future__ import annotations

import math
import select
import statistics
import time
from collections import deque

from ilc_companion.link import lockstep

# A stamp further than this from simulated time is not on the vehicle's clock.
_STAMP_WINDOW_S = 0.5


class Lockstep:
    def __init__(self, speed: float = 1.0, margin: float = 0.005, wall_margin: float = 0.003,
                 first_lead: float = 0.075, patience: float = 0.5):
        # Simulated s past the newest stamp that time may run: the stream's period and a margin.
        # A sender that keeps its period is never waited for; one that falls behind costs the
        # vehicle at most the margin (a row switch due just then arrives at most that late). The
        # margin is a few wall ms at high speeds, where a few vehicle ms are less than the sender's
        # jitter. Until the period is known (its median over the last intervals), `first_lead`.
        self.margin = max(margin, wall_margin * speed)
        self.lead = first_lead
        self.patience = patience  # wall s to wait for a setpoint before time runs on
        self._stamp = -math.inf  # simulated s: the newest setpoint's stamp
        self._arrived = -math.inf  # wall s it arrived
        self._intervals: deque[float] = deque(maxlen=40)  # simulated s between stamps
        self.holds = 0  # times time was held for the companion
        self.held_wall = 0.0  # wall s spent holding

    def setpoint(self, stamp_ms: int, sim_time: float) -> None:
        """A setpoint the vehicle accepted, stamped `stamp_ms` by its sender."""
        stamp = stamp_ms / 1000.0
        if abs(stamp - sim_time) <= _STAMP_WINDOW_S:
            stamp = min(stamp, sim_time)  # a sender ahead of the vehicle is on time
            if 0.0 < stamp - self._stamp < 1.0:
                self._intervals.append(stamp - self._stamp)
                if len(self._intervals) >= 10:
                    self.lead = statistics.median(self._intervals) + self.margin
            self._stamp = max(self._stamp, stamp)
            self._arrived = time.monotonic()

    def wait(self, sim_time: float, streaming: bool, sockets, on_input) -> bool:
        """Hold simulated time at `sim_time` while the stream is late; True if it held."""
        if not streaming or sim_time <= self._stamp + self.lead:
            return False
        give_up = self._arrived + self.patience
        started = time.monotonic()
        if started >= give_up:
            return False
        self.holds += 1
        while sim_time > self._stamp + self.lead:
            remaining = give_up - time.monotonic()
            if remaining <= 0:
                break
            readable, _, _ = select.select(sockets, [], [], remaining)
            if readable:
                on_input()
        self.held_wall += time.monotonic() - started
        return True


class ExactLockstep:
    """`--exact-lockstep`: simulated time runs only up to what the companion granted
    (ilc_companion/link/lockstep.py has the protocol). Between grants the vehicle stands still at a
    tick, and only there does it read its links, so every message is handled at a known tick and
    a run is repeated exactly by the same inputs. Released (the companion closed its link), time
    runs on its own until the next grant.

    One companion drives it: the peer at the address `companion` (by default where the API link
    sends), or if that is None the first whose grant it takes; its system and component ids are
    pinned at its first grant, for the life of the vehicle. Anyone else's grants and releases are
    refused and counted."""

    announce_period = 1.0  # wall s

    def __init__(self, endpoint, sim, companion: tuple[str, int] | None = None):
        self.granted_us = 0
        self.released = False
        self.refused = 0  # lockstep messages from peers other than the companion
        self._sim = sim
        self._companion_address = companion
        self._companion = None  # (link, address, system, component) of the companion, from its first grant
        self._unanswered = 0  # grants not answered yet
        self._endpoint = endpoint
        endpoint.lockstep_grant_listener = self._grant
        endpoint.hold_outgoing(True)  # what the vehicle sends while it steps goes out where it stands
        self.waits = 0
        self.waited_wall = 0.0  # wall s spent standing still for the companion
        self._released_at: float | None = None
        self._released_wall = 0.0  # wall s run on its own after releases ended
        self._announced = time.monotonic()  # the runner sends the first heartbeat at tick 0
        self._spinner = lockstep.Spinner()  # the companion's next grant, polled for before blocking

    def _grant(self, link, address, message) -> None:
        peer = (link, address, message.get_srcSystem(), message.get_srcComponent())
        unpinned = self._companion is None and self._companion_address in (None, address)
        if peer != self._companion and not unpinned:
            self.refused += 1
            return
        granted_ms = message.value
        if granted_ms == lockstep.RELEASE:
            if peer == self._companion and not self.released:
                self._answer()  # nobody is left waiting for an answer that would never come
                self._endpoint.hold_outgoing(False)  # time runs on its own: telemetry goes as it comes
                self.released, self._released_at = True, time.monotonic()
            return
        if granted_ms > self._sim.time_us // 1000 + lockstep.MAX_GRANT_AHEAD_MS:
            self._endpoint.warn_once(f"Lockstep: refused a grant over {lockstep.MAX_GRANT_AHEAD_MS} ms ahead")
            return
        self._companion = peer  # the first grant taken pins its sender: a refused one pins nobody
        if self.released:
            self.released = False
            self._released_wall += time.monotonic() - self._released_at
            self._endpoint.hold_outgoing(True)
        self.granted_us = max(self.granted_us, int(granted_ms) * 1000)
        self._unanswered += 1

    def released_seconds(self) -> float:
        """Wall s the vehicle ran on its own after a release, until now."""
        running = time.monotonic() - self._released_at if self.released else 0.0
        return self._released_wall + running

    def _answer(self) -> None:
        if self._unanswered:
            link, address = self._companion[:2]
            for _ in range(self._unanswered):
                self._endpoint.lockstep_reached(link, address)
            self._unanswered = 0

    def may_step(self, time_us: int) -> bool:
        return time_us < self.granted_us

    def stand(self, time_us: int, timeout: float) -> None:
        """At a granted time: answer every grant, then wait up to `timeout` wall s for the next.
        Until a first grant came, the heartbeat goes out again every `announce_period` wall s."""
        endpoint = self._endpoint
        self._answer()
        started = time.monotonic()
        if not self.granted_us and started - self._announced >= self.announce_period:
            self._announced = started
            endpoint.announce()
        endpoint.send_held()  # what it sent while stepping, if nobody waits for an answer
        endpoint.wait_for_input(timeout, self._spinner)
        endpoint.send_held()  # its replies to what it just read, at once
        self.waits += 1
        self.waited_wall += time.monotonic() - started
