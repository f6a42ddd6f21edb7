"""Which message carries the IMU, as the autopilot's answers decide.

The companion asks for HIGHRES_IMU (SI units, with the altimeter), which PX4 sends unasked and
ArduCopter 4.6.2 sends when asked; ArduCopter 4.5.5 denies it. Where the autopilot refuses it
(its COMMAND_ACK to SET_MESSAGE_INTERVAL is not ACCEPTED) or it has not come ``WAIT_S`` after it
was first asked for, the companion asks for the next, and reads only that one from then on:

1. HIGHRES_IMU: m/s^2, rad/s, gauss, and the altimeter.
2. SCALED_IMU: mG, mrad/s, mgauss (MAVLink's units); no altimeter.
3. RAW_IMU, from ArduPilot only: MAVLink defines it as raw sensor counts, whose scale the message
   does not carry, so it is unreadable in general; ArduPilot fills it in SCALED_IMU's units
   (its GCS_MAVLINK::send_raw_imu: accel * 1000 / g, gyro * 1000, the field in mgauss), which is
   why it is read from ArduPilot and from no other autopilot.

No sockets here: the link reports what it asked and what came back.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink import streams
from companion.mavlink.measurements import enum_name

# wall s after first asking for an IMU message before the next is asked for: past the stream
# asker's SET_MESSAGE_INTERVAL, its REQUEST_DATA_STREAM fallback and one repeat (streams.StreamAsker)
WAIT_S = 8.0
CANDIDATES = (streams.HIGHRES_IMU, streams.SCALED_IMU, streams.RAW_IMU)
ARDUPILOT_ONLY = frozenset({"RAW_IMU"})
ANSWERED = (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_IN_PROGRESS)


@dataclass
class ImuSource:
    """The IMU message the link reads now (``name``) and asks for (``request``, at ``rate_hz``)."""

    rate_hz: float
    _index: int = 0
    _asked_s: float | None = None
    # the SET_MESSAGE_INTERVALs sent and not yet answered, oldest first: an autopilot answers one
    # link's commands in order (a lost answer is covered by the wait)
    _unanswered: deque[str] = field(default_factory=deque)

    @property
    def name(self) -> str:
        return CANDIDATES[self._index].name

    @property
    def request(self) -> streams.StreamRequest:
        return replace(CANDIDATES[self._index], rate_hz=self.rate_hz)

    def asked(self, name: str, now_s: float) -> None:
        """The link sent SET_MESSAGE_INTERVAL for message ``name`` at ``now_s`` (wall s); the
        current IMU message's wait runs from the first time it was asked for."""
        self._unanswered.append(name)
        if name == self.name and self._asked_s is None:
            self._asked_s = now_s

    def answered(self, result: int, ardupilot: bool) -> str | None:
        """A COMMAND_ACK to SET_MESSAGE_INTERVAL (the oldest unanswered one's): a sentence saying
        what the IMU now comes from if it refused the current IMU message, else None."""
        name = self._unanswered.popleft() if self._unanswered else None
        if name != self.name or result in ANSWERED:
            return None
        return self._next(f"refused {name} ({enum_name('MAV_RESULT', result)})", ardupilot)

    def done(self) -> None:
        """The streams have come: later answers are not matched."""
        self._unanswered.clear()

    def waited(self, now_s: float, ardupilot: bool) -> str | None:
        """Nothing of the current one ``WAIT_S`` after asking: the sentence of the switch, or None."""
        if self._asked_s is None or now_s - self._asked_s < WAIT_S:
            return None
        return self._next(f"sent no {self.name} within {WAIT_S:g} s of being asked", ardupilot)

    def _next(self, why: str, ardupilot: bool) -> str | None:
        following = [
            i
            for i in range(self._index + 1, len(CANDIDATES))
            if ardupilot or CANDIDATES[i].name not in ARDUPILOT_ONLY
        ]
        if not following:
            return None  # the last one: the connect's timeout names it
        self._index, self._asked_s = following[0], None
        self._unanswered.clear()  # the answers still to come are to requests that no longer matter
        return f"the autopilot {why}: the IMU comes from {self.name} (no altimeter)"
