"""MAVLink messages of the simulated vehicle, from samples in the paper's frames.

Every frame change goes through :mod:`companion.frames` (ENU/FLU -> NED/FRD). Times are the
vehicle's: time_usec / time_boot_ms = simulated time since boot.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.models import quadrotor as quad
from sim_vehicle.autopilot import Autopilot
from sim_vehicle.personality import Personality
from sim_vehicle.physics import CameraSample, ImuSample, TruthSample

# HIGHRES_IMU.fields_updated: accel, gyro and magnetometer (bits 0-8) and pressure_alt (bit 11).
HIGHRES_IMU_FIELDS = 0x1FF | 0x800
# SYS_STATUS sensor bits: 3-D gyro, accelerometer, magnetometer, absolute pressure (altimeter).
SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
)
UINT16_MAX = 0xFFFF


def usec(time_s: float) -> int:
    """time_usec of a sim time (rounded to the microsecond)."""
    return int(round(time_s * 1e6))


def msec(time_s: float) -> int:
    """time_boot_ms of a sim time: time_usec // 1000, so both fields of one instant agree."""
    return usec(time_s) // 1000


def highres_imu(mav: mavlink2.MAVLink, s: ImuSample) -> mavlink2.MAVLink_message:
    """Accelerometer (specific force, FRD m/s^2), gyro (FRD rad/s), magnetometer (FRD gauss), eta (m)."""
    a, g, d = (frames.flu_to_frd(v) for v in (s.accel_flu_mps2, s.gyro_flu_radps, s.mag_flu_gauss))
    return mav.highres_imu_encode(
        usec(s.time_s),
        *a,
        *g,
        *d,
        abs_pressure=0.0,
        diff_pressure=0.0,
        pressure_alt=s.altitude_m,
        temperature=0.0,
        fields_updated=HIGHRES_IMU_FIELDS,
    )


def scaled_imu(mav: mavlink2.MAVLink, s: ImuSample) -> mavlink2.MAVLink_message:
    """SCALED_IMU, HIGHRES_IMU's samples in MAVLink's integer units: mG, mrad/s, mgauss (FRD), no
    altimeter; for an autopilot that refuses HIGHRES_IMU (ArduCopter 4.5.5)."""
    a, g, d = (frames.flu_to_frd(v) for v in (s.accel_flu_mps2, s.gyro_flu_radps, s.mag_flu_gauss))
    milli = [v / 9.80665e-3 for v in a] + [v * 1e3 for v in g] + [v * 1e3 for v in d]
    clipped = [int(round(max(-32768.0, min(32767.0, v)))) for v in milli]
    return mav.scaled_imu_encode(msec(s.time_s), *clipped)


def attitude(mav: mavlink2.MAVLink, t: TruthSample) -> mavlink2.MAVLink_message:
    """Roll, pitch, yaw of the FRD body in NED and the FRD body rates (rad, rad/s)."""
    R_ned_frd = frames.attitude_enu_flu_to_ned_frd(quad.rotation(t.state[quad.R]))
    roll, pitch, yaw = frames.euler_from_matrix(R_ned_frd)
    p, q, r = frames.flu_to_frd(t.state[quad.W])
    return mav.attitude_encode(msec(t.time_s), roll, pitch, yaw, p, q, r)


def landing_target(mav: mavlink2.MAVLink, c: CameraSample) -> mavlink2.MAVLink_message:
    """The overhead camera's b and rho: angle = atan(b) per image axis (x east, y north), size = 2 rho."""
    return mav.landing_target_encode(
        usec(c.time_s),
        target_num=0,
        frame=mavlink2.MAV_FRAME_LOCAL_ENU,
        angle_x=math.atan(c.b[0]),
        angle_y=math.atan(c.b[1]),
        distance=0.0,
        size_x=2.0 * c.rho_rad,
        size_y=2.0 * c.rho_rad,
        type=mavlink2.LANDING_TARGET_TYPE_VISION_OTHER,
        position_valid=0,
    )


def local_position_ned(mav: mavlink2.MAVLink, t: TruthSample) -> mavlink2.MAVLink_message:
    """Ground truth position and velocity (NED, m and m/s): for monitoring only."""
    p, v = frames.enu_to_ned(t.state[quad.P]), frames.enu_to_ned(t.state[quad.V])
    return mav.local_position_ned_encode(msec(t.time_s), *p, *v)


def wind_cov(mav: mavlink2.MAVLink, t: TruthSample) -> mavlink2.MAVLink_message:
    """The true wind at the vehicle (NED, m/s), as PX4 publishes its estimate: for monitoring only.

    Truth has no spread and the simulator no MSL altitude: variabilities and altitude NaN, accuracies 0.
    """
    north, east, down = frames.enu_to_ned(t.wind_enu_mps)
    nan = math.nan
    return mav.wind_cov_encode(usec(t.time_s), north, east, down, nan, nan, nan, 0.0, 0.0)


def autopilot_version(mav: mavlink2.MAVLink, personality: Personality, uid: int) -> mavlink2.MAVLink_message:
    """AUTOPILOT_VERSION: the personality's capabilities and version numbering, ``uid`` (the run's seed)."""
    zero8 = bytes(8)
    return mav.autopilot_version_encode(
        personality.capabilities,
        personality.flight_sw_version,
        0,
        0,
        0,
        zero8,
        zero8,
        zero8,
        0,
        0,
        int(uid) & (2**64 - 1),
    )


def heartbeat(
    mav: mavlink2.MAVLink, personality: Personality, autopilot: Autopilot
) -> mavlink2.MAVLink_message:
    """HEARTBEAT: the personality's autopilot id, mode flags and custom_mode; CRITICAL in a failsafe."""
    base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | personality.base_mode_flags(autopilot.mode)
    if autopilot.armed:
        base_mode |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    if autopilot.in_failsafe:
        status = mavlink2.MAV_STATE_CRITICAL
    elif autopilot.armed:
        status = mavlink2.MAV_STATE_ACTIVE
    else:
        status = mavlink2.MAV_STATE_STANDBY
    return mav.heartbeat_encode(
        mavlink2.MAV_TYPE_QUADROTOR,
        personality.dialect.mav_autopilot,
        base_mode,
        autopilot.mode.custom_mode,
        status,
    )


def sys_status(
    mav: mavlink2.MAVLink,
    personality: Personality,
    load: float,
    received: int,
    dropped: int,
    error_counts: tuple[int, int, int, int],
) -> mavlink2.MAVLink_message:
    """Health (with the personality's extra health bits), CPU load (fraction of one core) and the
    dropped-packet counters.

    errors_comm = packets dropped, drop_rate_comm = dropped / received (centi-percent),
    errors_count1..4 = bad CRC, malformed, unknown message id, rejected (wrong target or bad field).
    """

    def u16(n: int) -> int:
        return min(int(n), UINT16_MAX)

    drop_rate = 0 if received == 0 else int(round(10000 * dropped / received))
    return mav.sys_status_encode(
        SENSORS,
        SENSORS,
        SENSORS | personality.healthy_extra,
        u16(round(load * 1000)),
        UINT16_MAX,
        -1,
        -1,
        u16(drop_rate),
        u16(dropped),
        *(u16(n) for n in error_counts),
    )


def statustext(mav: mavlink2.MAVLink, severity: int, text: str) -> mavlink2.MAVLink_message:
    """A STATUSTEXT; texts are written to fit its 50 characters (longer ones are cut)."""
    return mav.statustext_encode(severity, text.encode("ascii", "replace")[:50])


def named_value_int(mav: mavlink2.MAVLink, time_s: float, name: str, value: int) -> mavlink2.MAVLink_message:
    return mav.named_value_int_encode(msec(time_s), name.encode("ascii")[:10], int(value))
