"""Telemetry streams and their rates, changed at run time with MAV_CMD_SET_MESSAGE_INTERVAL.

A stream is due when its clock reaches ``next_due_s``. Sensor and truth streams run on simulated
time and are offered at the instants their data exist (IMU samples at 60 Hz, camera frames at
30 Hz), so the fastest rate of each is the rate its data are produced at. HEARTBEAT, SYS_STATUS
and EXTENDED_SYS_STATE carry no timestamp and run on wall time, so a lock-step vehicle that waits
for a companion still shows up ~1 Hz in a ground station.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.autopilot import ACCEPTED, Outcome


class StreamClock(enum.Enum):
    SIM = "sim"
    WALL = "wall"


@dataclass
class Stream:
    """One periodic message: its default and fastest interval (s), and the clock it runs on."""

    name: str
    msg_id: int
    default_interval_s: float
    min_interval_s: float
    clock: StreamClock
    interval_s: float | None = field(init=False)  # None: disabled
    next_due_s: float = field(init=False)

    def __post_init__(self) -> None:
        self.interval_s = self.default_interval_s
        self.next_due_s = self.default_interval_s  # first message one interval after boot

    def due(self, now_s: float, tolerance_s: float = 0.0) -> bool:
        """True (and the next send scheduled) when the stream should send at ``now_s``."""
        if self.interval_s is None or now_s < self.next_due_s - tolerance_s:
            return False
        self.next_due_s += self.interval_s
        if self.next_due_s <= now_s:  # fell behind (idle clock, changed rate): restart from now
            self.next_due_s = now_s + self.interval_s
        return True

    def set_interval(self, interval_us: float, now_s: float) -> Outcome:
        """MAV_CMD_SET_MESSAGE_INTERVAL param2: -1 disables, 0 restores the default, else microseconds."""
        if interval_us == -1:
            self.interval_s = None
            return ACCEPTED
        interval_s = self.default_interval_s if interval_us == 0 else interval_us * 1e-6
        if interval_s < self.min_interval_s - 1e-6:  # whole microseconds: 33333 us means 30 Hz
            return Outcome(False, f"{self.name}: fastest is {1 / self.min_interval_s:.0f} Hz")
        self.interval_s = interval_s
        self.next_due_s = now_s + interval_s
        return ACCEPTED

    @property
    def interval_us(self) -> int:
        """MESSAGE_INTERVAL's interval_us: -1 when disabled."""
        return -1 if self.interval_s is None else int(round(self.interval_s * 1e6))


def default_streams(imu_rate_hz: float, camera_rate_hz: float) -> dict[int, Stream]:
    """The streams of docs/wire-protocol.md at their default rates, keyed by message id."""
    imu, frame = 1.0 / imu_rate_hz, 1.0 / camera_rate_hz
    streams = [
        Stream("HEARTBEAT", mavlink2.MAVLINK_MSG_ID_HEARTBEAT, 1.0, 0.1, StreamClock.WALL),
        Stream("SYS_STATUS", mavlink2.MAVLINK_MSG_ID_SYS_STATUS, 1.0, 0.1, StreamClock.WALL),
        Stream("EXTENDED_SYS_STATE", mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1.0, 0.1, StreamClock.WALL),
        Stream("HIGHRES_IMU", mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, imu, imu, StreamClock.SIM),
        Stream("SCALED_IMU", mavlink2.MAVLINK_MSG_ID_SCALED_IMU, imu, imu, StreamClock.SIM),
        Stream("ATTITUDE", mavlink2.MAVLINK_MSG_ID_ATTITUDE, frame, imu, StreamClock.SIM),
        Stream("ODOMETRY", mavlink2.MAVLINK_MSG_ID_ODOMETRY, frame, frame, StreamClock.SIM),
        Stream("LANDING_TARGET", mavlink2.MAVLINK_MSG_ID_LANDING_TARGET, frame, frame, StreamClock.SIM),
        Stream("LOCAL_POSITION_NED", mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, frame, imu, StreamClock.SIM),
        Stream("NAMED_VALUE_INT", mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT, 1.0, frame, StreamClock.SIM),
    ]
    by_id = {s.msg_id: s for s in streams}
    by_id[mavlink2.MAVLINK_MSG_ID_SCALED_IMU].interval_s = None  # only when asked (HIGHRES_IMU's fallback)
    return by_id


# the autopilot's own streams (not the camera's or the truth monitor's): quiet until asked on a
# personality that does not stream unasked
AUTOPILOT_STREAMS = frozenset(
    {
        mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU,
        mavlink2.MAVLINK_MSG_ID_ATTITUDE,
        mavlink2.MAVLINK_MSG_ID_ODOMETRY,
    }
)
# REQUEST_DATA_STREAM's groups, as ArduPilot fills them (of the messages the simulator streams;
# HIGHRES_IMU is in none: ArduPilot sends it only when asked by SET_MESSAGE_INTERVAL)
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    ),
    mavlink2.MAV_DATA_STREAM_EXTRA1: (mavlink2.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink2.MAV_DATA_STREAM_RAW_SENSORS: (mavlink2.MAVLINK_MSG_ID_SCALED_IMU,),
}


def quiet_until_asked(streams: dict[int, Stream]) -> None:
    """The autopilot's streams off (interval None) until a SET_MESSAGE_INTERVAL or a
    REQUEST_DATA_STREAM turns them on, as ArduPilot's are on a new link."""
    for msg_id in AUTOPILOT_STREAMS:
        streams[msg_id].interval_s = None
