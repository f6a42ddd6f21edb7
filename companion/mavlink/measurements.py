"""What the vehicle's link delivers, as data: each MAVLink message the companion uses, converted to
the paper's frames (world ENU, body FLU, SI units, field in gauss) by ``companion.frames``.

No sockets and no parser state here: :class:`companion.link.VehicleLink` decodes, filters and
delivers these; the flight core (:mod:`companion.flight`) and the in-process runners take them as
they are. Each measurement has ``observation()`` -> (z values, component indices) for ``EKF.update``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Union

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.mavlink.autopilots import AutopilotDialect, dialect_for
from companion.mavlink.odometry import OdometryEstimate
from companion.mavlink.setpoint import AnsweredFrame
from companion.models.quadrotor import CAMERA_COMPONENTS, IMU_COMPONENTS, axis_angle, yaw_of

Array = NDArray[np.float64]
# What the companion may fly on (--estimate): the overhead camera's frames (with the IMU: the paper's
# EKF); the autopilot's ODOMETRY (the IMU between); or the autopilot's own estimate as each firmware
# publishes it (PX4: ODOMETRY; ArduPilot: LOCAL_POSITION_NED and ATTITUDE_QUATERNION)
ESTIMATES = ("camera", "odometry", "autopilot")


def enum_name(enum: str, value: int) -> str:
    """The MAVLink name of ``value`` in ``enum`` (e.g. MAV_RESULT_DENIED), else the number."""
    entry = mavlink2.enums[enum].get(value)
    return entry.name if entry is not None else str(value)


@dataclass(frozen=True)
class CameraMeasurement(AnsweredFrame):
    """LANDING_TARGET: the ball's normalized image position b (world x east, y north) and radius rho."""

    time_usec: int  # vehicle time of the frame
    b: Array  # (2,) = tan(angle_x), tan(angle_y)
    rho_rad: float  # = size_x / 2

    def observation(self) -> tuple[Array, NDArray[np.int_]]:
        return np.array([self.b[0], self.b[1], self.rho_rad]), CAMERA_COMPONENTS


@dataclass(frozen=True)
class ImuMeasurement:
    """HIGHRES_IMU: specific force a, magnetic field d, rates g (body FLU) and altimeter eta = p_z
    (SCALED_IMU and ArduPilot's RAW_IMU carry no altimeter: ``altitude_m`` None, no eta)."""

    time_usec: int
    accel_flu_mps2: Array
    mag_flu_gauss: Array
    gyro_flu_radps: Array
    altitude_m: float | None

    @property
    def time_s(self) -> float:
        return self.time_usec * 1e-6

    def observation(self) -> tuple[Array, NDArray[np.int_]]:
        z = np.concatenate([self.accel_flu_mps2, self.mag_flu_gauss, self.gyro_flu_radps])
        if self.altitude_m is None:
            return z, IMU_COMPONENTS[:-1]
        return np.append(z, self.altitude_m), IMU_COMPONENTS


@dataclass(frozen=True)
class AttitudeReport:
    """ATTITUDE: the vehicle's own attitude estimate, as body (FLU) -> world (ENU) rotation."""

    time_boot_ms: int
    R_enu_flu: Array  # (3, 3)
    rates_flu_radps: Array

    @property
    def r(self) -> Array:
        """The paper's axis-angle attitude."""
        return axis_angle(self.R_enu_flu)

    @property
    def yaw_rad(self) -> float:
        """Heading about world z (up), counter-clockwise from east."""
        return yaw_of(self.r)


@dataclass(frozen=True)
class VehicleStatus:
    armed: bool
    mode: str  # the autopilot's name, e.g. "OFFBOARD", "AUTO.LAND" (PX4), "GUIDED_NOGPS" (ArduPilot)
    dialect: AutopilotDialect  # from HEARTBEAT.autopilot
    custom_mode: int
    base_mode: int
    system_status: int
    received_s: float  # local monotonic clock


@dataclass(frozen=True)
class CommandAck:
    command: int
    result: int  # MAV_RESULT


@dataclass(frozen=True)
class CommandResult:
    """The outcome of a command sent with ``VehicleLink.start_command``: its final MAV_RESULT, or
    None when no final COMMAND_ACK came after every attempt. ``poll`` delivers it."""

    command: int
    result: int | None

    @property
    def accepted(self) -> bool:
        return self.result == mavlink2.MAV_RESULT_ACCEPTED

    def describe(self) -> str:
        if self.result is None:
            return f"no COMMAND_ACK for {enum_name('MAV_CMD', self.command)}"
        return f"{enum_name('MAV_CMD', self.command)}: {enum_name('MAV_RESULT', self.result)}"


@dataclass(frozen=True)
class VehicleReboot:
    """The vehicle's clock restarted (a reboot) or jumped for good: the link restarted its stamps;
    the estimator must start over. ``time_usec`` is the new vehicle time."""

    time_usec: int  # 0 for a HEARTBEAT's boot (the new clock is not known yet)
    cause: str  # "reboot" (time went back), "jump" (forward, confirmed) or "boot" (MAV_STATE_BOOT)


@dataclass(frozen=True)
class LandedState:
    """EXTENDED_SYS_STATE: the autopilot's land detector (MAV_LANDED_STATE: ON_GROUND, IN_AIR,
    TAKEOFF, LANDING; UNDEFINED where it has none)."""

    landed_state: int


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True)
class ParamValue:
    """A PARAM_VALUE: the parameter's name, its value as sent (an integer still encoded: decode it
    with the dialect) and its MAV_PARAM_TYPE."""

    name: str
    wire_value: float
    param_type: int


Item = Union[
    CameraMeasurement,
    ImuMeasurement,
    AttitudeReport,
    VehicleStatus,
    CommandAck,
    CommandResult,
    VehicleReboot,
    StatusText,
    LandedState,
    ParamValue,
    OdometryEstimate,
]


@dataclass(frozen=True)
class Streams:
    """The newest message of each stream seen by ``VehicleLink.connect``: the camera's, or the
    autopilot's ODOMETRY when connecting for it (the other None)."""

    status: VehicleStatus
    attitude: AttitudeReport
    imu: ImuMeasurement
    camera: CameraMeasurement | None
    odometry: OdometryEstimate | None = None


# ----- decoding: a received message to its item (the link's, and the in-process runners') ----------
class NonFiniteField(ValueError):
    """A used field of a received message is NaN or inf."""


def _require_finite(*values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise NonFiniteField(values)


def camera_of(msg: mavlink2.MAVLink_landing_target_message) -> CameraMeasurement:
    """LANDING_TARGET: b = tan(angle) per image axis, rho = size_x / 2."""
    _require_finite(msg.angle_x, msg.angle_y, msg.size_x)
    b = np.array([math.tan(msg.angle_x), math.tan(msg.angle_y)])
    return CameraMeasurement(msg.time_usec, b, msg.size_x / 2.0)


def imu_of(msg: mavlink2.MAVLink_highres_imu_message) -> ImuMeasurement:
    """HIGHRES_IMU, FRD on the wire, FLU here."""
    values = (msg.xacc, msg.yacc, msg.zacc, msg.xmag, msg.ymag, msg.zmag, msg.xgyro, msg.ygyro, msg.zgyro)
    _require_finite(*values, msg.pressure_alt)
    accel, mag, gyro = (frames.frd_to_flu(np.array(values[i : i + 3])) for i in (0, 3, 6))
    return ImuMeasurement(msg.time_usec, accel, mag, gyro, float(msg.pressure_alt))


# SCALED_IMU's units to SI: mG (of standard gravity), mrad/s, mgauss
MILLI_G_MPS2, MILLI = 9.80665e-3, 1e-3


def scaled_imu_of(
    msg: mavlink2.MAVLink_scaled_imu_message | mavlink2.MAVLink_raw_imu_message,
) -> ImuMeasurement:
    """SCALED_IMU (accel mG, gyro mrad/s, field mgauss, FRD; time_boot_ms), or ArduPilot's RAW_IMU,
    which ArduPilot fills in the same units (time_usec; companion.mavlink.imu_source): FLU, SI
    and gauss here, without an altimeter (neither carries one)."""
    values = (msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro, msg.xmag, msg.ymag, msg.zmag)
    scale = (MILLI_G_MPS2, MILLI, MILLI)
    accel, gyro, mag = (
        frames.frd_to_flu(np.array(values[i : i + 3], dtype=float)) * scale[i // 3] for i in (0, 3, 6)
    )
    time_usec = msg.time_usec if hasattr(msg, "time_usec") else msg.time_boot_ms * 1000
    return ImuMeasurement(time_usec, accel, mag, gyro, None)


def attitude_of(msg: mavlink2.MAVLink_attitude_message) -> AttitudeReport:
    """ATTITUDE: NED/FRD Euler angles on the wire, the ENU/FLU rotation here."""
    _require_finite(msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
    R_ned_frd = frames.matrix_from_euler(msg.roll, msg.pitch, msg.yaw)
    rates = frames.frd_to_flu(np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed]))
    return AttitudeReport(msg.time_boot_ms, frames.attitude_ned_frd_to_enu_flu(R_ned_frd), rates)


def status_of(msg: mavlink2.MAVLink_heartbeat_message, received_s: float) -> VehicleStatus:
    """HEARTBEAT: armed, the mode by the autopilot's own name; ``received_s`` on the local clock."""
    dialect = dialect_for(msg.autopilot)
    return VehicleStatus(
        armed=bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
        mode=dialect.mode_name(msg.custom_mode),
        dialect=dialect,
        custom_mode=msg.custom_mode,
        base_mode=msg.base_mode,
        system_status=msg.system_status,
        received_s=received_s,
    )
