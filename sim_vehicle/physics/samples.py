"""What a physics backend produces per camera period: sensor samples, truth and collisions.

Every backend (:mod:`sim_vehicle.physics`) returns the same records, in the paper's frames (world
x east, y north, z up; body x forward, y left, z up; SI units); the server turns them into MAVLink.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Array = np.ndarray


@dataclass(frozen=True)
class ImuSample:
    """One on-board sample (body FLU): specific force (m/s^2), rates (rad/s), field (gauss), eta (m)."""

    time_s: float
    accel_flu_mps2: Array
    gyro_flu_radps: Array
    mag_flu_gauss: Array
    altitude_m: float


@dataclass(frozen=True)
class CameraSample:
    """One overhead-camera sample: normalized image position b (x east, y north) and radius rho (rad)."""

    time_s: float
    b: Array
    rho_rad: float


@dataclass(frozen=True)
class TruthSample:
    """The true 13-D state at an IMU sample time and the wind (world ENU, m/s) that acted on the
    vehicle over the sub-step ending then: for monitoring only, never for the companion."""

    time_s: float
    state: Array
    wind_enu_mps: Array


@dataclass(frozen=True)
class CollisionEvent:
    """An entry into contact with an obstacle: the n-th collision, when and where (paper frame)."""

    number: int
    time_s: float
    position_enu_m: Array


@dataclass(frozen=True)
class PeriodResult:
    """What one camera period produced, in time order within each field."""

    imu: tuple[ImuSample, ...]
    camera: CameraSample
    truth: tuple[TruthSample, ...]
    collisions: tuple[CollisionEvent, ...] = ()
