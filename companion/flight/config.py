"""What one vehicle's flight needs to know (the daemon's part of its configuration), and the flight
core's constants."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion.control.controller import ControllerConfig
from companion.control.failsafe import FailsafeConfig
from companion.mavlink.measurements import CameraMeasurement
from companion.mavlink.odometry import OdometryEstimate
from companion.models import quadrotor as quad

CAMERA_PERIOD_S = 1.0 / 30.0  # the overhead camera's frame period
# the IMU's accelerometer and gyro alone: what it adds to an autopilot's own estimate (its magnetometer
# and barometer are in that estimate already, and a real barometer's altitude is not the height above
# the floor)
INERTIAL_COMPONENTS = np.r_[quad.Z_G.start : quad.Z_G.stop]
RETRY_AFTER_S = 1.0  # vehicle time after a refused OFFBOARD/GUIDED_NOGPS or arm before asking again
BOOTING = (mavlink2.MAV_STATE_UNINIT, mavlink2.MAV_STATE_BOOT, mavlink2.MAV_STATE_CALIBRATING)
# a measurement this much newer (vehicle s) than the estimate restarts the filter's clock there (its
# position and velocity back to their prior uncertainty) instead of predicting across the gap
MAX_PREDICTION_GAP_S = 0.5
QUEUE_EXPIRY_S = 120.0  # vehicle time a mission may wait to start (mission_queued) before it is dropped
CONTACT_CHECK_S = 0.1  # vehicle time between two checks of the estimate against the obstacles


@dataclass(frozen=True)
class FlightConfig:
    """What one vehicle's flight needs to know (the daemon's part of ``CompanionConfig``)."""

    vehicle_id: int = 1
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    estimate: str = "camera"  # one of companion.mavlink.measurements.ESTIMATES
    camera_timeout_s: float = 1.0  # vehicle time without a camera frame before HOLDING (+ failsafe event)
    camera_descend_s: float = 0.5  # vehicle time HOLDING without the camera before descending to the floor
    descent_lookahead_m: float = 1.0  # the descent's target at most this far (m) ahead of the estimate
    start_frames: int = 10  # setpoint frames streamed before asking for OFFBOARD
    ekf_noise_scale: float = 1.0  # until a mission says what noise to expect
    warm_wait_s: float = 1.0  # a mission swapped in at a hover waits at most this (runner's clock)
    fault_report_s: float = 1.0  # a fault that persists is reported at most this often

    @property
    def on_autopilot(self) -> bool:
        """Flying on the autopilot's own estimate (--estimate odometry or autopilot)."""
        return self.estimate != "camera"

    @property
    def frame_type(self) -> type:
        """What a control cycle answers: the camera's frames, or the autopilot's estimate."""
        return OdometryEstimate if self.on_autopilot else CameraMeasurement

    @property
    def failsafe(self) -> FailsafeConfig:
        return FailsafeConfig(
            descend_after_s=self.camera_descend_s, descent_lookahead_m=self.descent_lookahead_m
        )
