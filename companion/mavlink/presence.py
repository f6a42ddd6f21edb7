"""What the companion sends of its own accord: its HEARTBEAT (with its state), its TIMESYNC
requests, and its STATUSTEXTs for the ground station, each when due on the caller's monotonic
clock (ns). A ground station sees the companion (component 191) by these; the vehicle streams
only to an address it has heard from in the last 5 s, so the HEARTBEAT also keeps the streams on."""

from __future__ import annotations

from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

STATUSTEXT_CHARS = 50  # MAVLink's STATUSTEXT.text


class Presence:
    """HEARTBEAT every ``heartbeat_period_s``, TIMESYNC every ``timesync_period_s``, at most
    ``statustext_per_s`` STATUSTEXTs a second, through ``mav`` (the link's encoder)."""

    def __init__(
        self,
        mav: mavlink2.MAVLink,
        clock_ns: Callable[[], int],
        heartbeat_period_s: float,
        timesync_period_s: float,
        statustext_per_s: float,
    ) -> None:
        self._mav, self._clock_ns = mav, clock_ns
        self._heartbeat_ns, self._timesync_ns = int(heartbeat_period_s * 1e9), int(timesync_period_s * 1e9)
        self._statustext_ns = int(1e9 / statustext_per_s)
        self.next_heartbeat_ns = self.next_timesync_ns = self._next_statustext_ns = 0
        # the companion's state in its HEARTBEAT (MAV_STATE): what a ground station shows for it
        self.state = mavlink2.MAV_STATE_STANDBY

    @property
    def next_due_ns(self) -> int:
        return min(self.next_heartbeat_ns, self.next_timesync_ns)

    def send_due(self) -> bool:
        """Send what is due; True if that was a HEARTBEAT (the caller flushes its log then)."""
        now_ns, heartbeat = self._clock_ns(), False
        if now_ns >= self.next_heartbeat_ns:
            onboard, no_autopilot = mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID
            self._mav.heartbeat_send(onboard, no_autopilot, 0, 0, self.state)
            self.next_heartbeat_ns, heartbeat = now_ns + self._heartbeat_ns, True
        if now_ns >= self.next_timesync_ns:
            self._mav.timesync_send(0, now_ns)
            self.next_timesync_ns = now_ns + self._timesync_ns
        return heartbeat

    def statustext(self, severity: int, text: str) -> bool:
        """A STATUSTEXT (the text cut to MAVLink's 50 characters), unless one went out less than
        1 / ``statustext_per_s`` ago (a radio link is narrow): False then."""
        now_ns = self._clock_ns()
        if now_ns < self._next_statustext_ns:
            return False
        self._next_statustext_ns = now_ns + self._statustext_ns
        self._mav.statustext_send(severity, text.encode("ascii", "replace")[:STATUSTEXT_CHARS])
        return True
