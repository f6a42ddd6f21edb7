"""The streams the companion asks an autopilot for, when it does not send them unasked.

ArduPilot streams only HEARTBEAT, TIMESYNC and STATUSTEXT to a new link until asked (its SR*_
rates are 0); PX4 streams what an onboard link needs by default. The companion first asks for
each missing message by MAV_CMD_SET_MESSAGE_INTERVAL (what MAVSDK does, and both autopilots take),
and for what still does not come, by REQUEST_DATA_STREAM (the older per-group request, which
every ArduPilot takes): the group that carries it. Rates in Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

REQUEST_AFTER_S = 1.0  # wall time after the first HEARTBEAT before a missing stream is asked for
FALLBACK_AFTER_S = 2.0  # then this long more before the data-stream request
REPEAT_S = 3.0  # a stream still missing is asked for again this often


@dataclass(frozen=True)
class StreamRequest:
    """One message the companion needs: its id, the rate it asks for and the REQUEST_DATA_STREAM
    group that carries it on ArduPilot."""

    name: str
    message_id: int
    rate_hz: float
    data_stream: int

    def set_message_interval(self) -> tuple[float, ...]:
        """COMMAND_LONG (command, param1, param2): the message id and its interval (us)."""
        return (mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(self.message_id), 1e6 / self.rate_hz)


ATTITUDE = StreamRequest("ATTITUDE", mavlink2.MAVLINK_MSG_ID_ATTITUDE, 50.0, mavlink2.MAV_DATA_STREAM_EXTRA1)
HIGHRES_IMU = StreamRequest(
    "HIGHRES_IMU", mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, 50.0, mavlink2.MAV_DATA_STREAM_RAW_SENSORS
)
ODOMETRY = StreamRequest(
    "ODOMETRY", mavlink2.MAVLINK_MSG_ID_ODOMETRY, 30.0, mavlink2.MAV_DATA_STREAM_POSITION
)
EXTENDED_SYS_STATE = StreamRequest(
    "EXTENDED_SYS_STATE",
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    2.0,
    mavlink2.MAV_DATA_STREAM_EXTENDED_STATUS,
)


@dataclass
class StreamAsker:
    """When to ask for the streams still missing, counted from the first HEARTBEAT (``heard_s``,
    wall s): each by SET_MESSAGE_INTERVAL after REQUEST_AFTER_S; what still misses FALLBACK_AFTER_S
    later by its data-stream group too; both again every REPEAT_S while anything misses."""

    heard_s: float
    _asked_s: float | None = None
    _fell_back: bool = False

    def due(self, now_s: float, missing: list[StreamRequest]) -> tuple[list[StreamRequest], list[int]]:
        """(the messages to ask for by interval now, the data-stream groups to ask for now)."""
        if not missing or now_s - self.heard_s < REQUEST_AFTER_S:
            return [], []
        if self._asked_s is None or now_s - self._asked_s >= REPEAT_S:
            groups = sorted({r.data_stream for r in missing}) if self._asked_s is not None else []
            self._asked_s, self._fell_back = now_s, self._asked_s is not None
            return missing, groups
        if not self._fell_back and now_s - self._asked_s >= FALLBACK_AFTER_S:
            self._fell_back = True
            return [], sorted({r.data_stream for r in missing})
        return [], []


LOCAL_POSITION_NED = StreamRequest(
    "LOCAL_POSITION_NED", mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 30.0, mavlink2.MAV_DATA_STREAM_POSITION
)
ATTITUDE_QUATERNION = StreamRequest(
    "ATTITUDE_QUATERNION", mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 50.0, mavlink2.MAV_DATA_STREAM_EXTRA1
)
# the IMU where HIGHRES_IMU is refused (companion.mavlink.imu_source)
SCALED_IMU = StreamRequest(
    "SCALED_IMU", mavlink2.MAVLINK_MSG_ID_SCALED_IMU, 50.0, mavlink2.MAV_DATA_STREAM_RAW_SENSORS
)
RAW_IMU = StreamRequest(
    "RAW_IMU", mavlink2.MAVLINK_MSG_ID_RAW_IMU, 50.0, mavlink2.MAV_DATA_STREAM_RAW_SENSORS
)
