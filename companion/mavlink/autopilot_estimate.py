"""The autopilot's own estimate as each firmware publishes it (``--estimate odometry|autopilot``),
in the mission's world.

PX4 publishes ODOMETRY (``--estimate odometry`` reads it from any autopilot); ArduPilot only
receives ODOMETRY, and publishes its EKF3's state as LOCAL_POSITION_NED (position, velocity) and
ATTITUDE_QUATERNION (attitude, body rates), which are joined here: each LOCAL_POSITION_NED with the
newest ATTITUDE_QUATERNION, its covariance stated (companion.mavlink.odometry.from_local_position).
The autopilot's frame has its origin at the vehicle's home, which is at ``origin_enu_m`` in the
mission's world (``--origin``): the frame changes here, the axes are the same.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink import odometry
from companion.mavlink.autopilots import AutopilotDialect
from companion.mavlink.measurements import NonFiniteField
from companion.mavlink.odometry import OdometryError, OdometryEstimate


class AutopilotEstimate:
    """Reads the estimate ``estimate`` (companion.mavlink.measurements.ESTIMATES) says to fly on;
    every method returns None for a message that is not read (the caller counts it ignored) and
    raises NonFiniteField for one that is not finite."""

    def __init__(self, estimate: str, origin_enu_m: tuple[float, float, float]) -> None:
        self.estimate = estimate
        self._origin_enu_m = np.asarray(origin_enu_m, dtype=float)
        # the newest ATTITUDE_QUATERNION (q w, x, y, z NED/FRD; body rates FRD), for ArduPilot's estimate
        self.attitude_q: tuple[float, ...] | None = None

    def from_odometry(self, dialect: AutopilotDialect) -> bool:
        """The estimate is ODOMETRY: --estimate odometry, or autopilot on PX4."""
        return self.estimate == "odometry" or (
            self.estimate == "autopilot" and not self.from_local_position(dialect)
        )

    def from_local_position(self, dialect: AutopilotDialect) -> bool:
        """The estimate is LOCAL_POSITION_NED with ATTITUDE_QUATERNION: --estimate autopilot on
        ArduPilot (it only receives ODOMETRY)."""
        return self.estimate == "autopilot" and dialect.name == "ardupilot"

    def odometry(
        self, msg: mavlink2.MAVLink_odometry_message, dialect: AutopilotDialect
    ) -> OdometryEstimate | None:
        """ODOMETRY when it is the estimate and in frames it can read; no covariance: NonFiniteField."""
        if not (self.from_odometry(dialect) and odometry.readable_frames(msg)):
            return None
        try:
            return self._in_world(odometry.decode(msg))
        except OdometryError:
            raise NonFiniteField from None

    def attitude_quaternion(
        self, msg: mavlink2.MAVLink_attitude_quaternion_message, dialect: AutopilotDialect
    ) -> None:
        """Kept for the next LOCAL_POSITION_NED (flying on ArduPilot's estimate); not an item."""
        values = (msg.q1, msg.q2, msg.q3, msg.q4, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        if self.from_local_position(dialect) and all(math.isfinite(v) for v in values):
            self.attitude_q = values

    def local_position(
        self, msg: mavlink2.MAVLink_local_position_ned_message, dialect: AutopilotDialect
    ) -> OdometryEstimate | None:
        """ArduPilot's estimate: LOCAL_POSITION_NED with the newest ATTITUDE_QUATERNION."""
        if not self.from_local_position(dialect) or self.attitude_q is None:
            return None
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if not all(math.isfinite(v) for v in values):
            raise NonFiniteField(values)
        q, rates = self.attitude_q[:4], self.attitude_q[4:]
        return self._in_world(
            odometry.from_local_position(msg.time_boot_ms, values[:3], values[3:], q, rates)
        )

    def _in_world(self, estimate: OdometryEstimate) -> OdometryEstimate:
        return odometry.moved(estimate, self._origin_enu_m)
