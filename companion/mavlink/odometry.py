"""ODOMETRY (message 331) in the paper's frames: what an autopilot's estimator (PX4's EKF2 with
motion capture or GPS) publishes, as the companion's x-hat and its covariance.

The wire is what PX4 v1.17 sends (and the MAVLink spec defines): ``frame_id`` MAV_FRAME_LOCAL_NED
(the pose: position NED, attitude as the quaternion of the FRD body in NED) and ``child_frame_id``
MAV_FRAME_LOCAL_NED (PX4: the velocity in NED) or MAV_FRAME_BODY_FRD (the velocity in the body);
the body rates are always about the body axes. The covariances are the upper-right triangles, row
by row, of the 6x6 pose covariance (x, y, z, roll, pitch, yaw) and of the 6x6 velocity covariance
(vx, vy, vz, roll rate, pitch rate, yaw rate). NaN means unknown: PX4 gives only the diagonal (its
off-diagonal entries NaN: taken as 0) and no variance of the body rates (NaN: taken as
:data:`UNKNOWN_RATE_STD_RADPS`, stated); NaN in the first entry, by the spec the whole matrix
unknown, is refused, as is a variance that is negative or infinite. ``reset_counter`` counts the
estimator's resets (the position may jump: the flight core takes it as a reset of the estimate);
``quality`` -1 means the odometry has failed (refused), 0 unknown, 1-100 worst to best.

In the paper's frames (world ENU, body FLU) the twelve kinematic states are x = [p, v, r, w]
(``companion.models.quadrotor``: position, world velocity, axis-angle attitude, body rates); the
frame change of a covariance is J Sigma J^T with J the change's Jacobian. The attitude's
covariance maps roll, pitch and yaw (small errors about the body axes) onto the axis-angle's
through the body-to-world rotation: exact for small errors, which is what an estimator's
attitude covariance describes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.mavlink.setpoint import AnsweredFrame
from companion.models.quadrotor import axis_angle, rotation

Array = NDArray[np.float64]
N_KINEMATIC = 12  # p, v, r, w
_UPPER = np.triu_indices(6)
# ENU <-> NED and FLU <-> FRD are their own inverses
_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_FLU = np.diag([1.0, -1.0, -1.0])
VELOCITY_FRAMES = (mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_LOCAL_NED)
# the body rates' standard deviation when the autopilot gives none (PX4 does not): a rate gyro's,
# after the autopilot's filtering (rad/s)
UNKNOWN_RATE_STD_RADPS = 0.05
QUALITY_FAILED = -1  # ODOMETRY.quality: the odometry has failed
_RATES = slice(3, 6)  # in the velocity covariance's diagonal


class OdometryError(ValueError):
    """An ODOMETRY this codec cannot read: its frames, or a non-finite value or variance."""


def upper_triangle(M: Array) -> list[float]:
    """The 21 entries of a 6x6 covariance's upper-right triangle, row by row (MAVLink's order)."""
    return [float(v) for v in np.asarray(M)[_UPPER]]


def from_upper_triangle(values: list[float] | Array) -> Array:
    """The symmetric 6x6 covariance of MAVLink's 21 upper-triangle entries."""
    M = np.zeros((6, 6))
    M[_UPPER] = values
    return M + np.triu(M, 1).T


def _blocks(a: Array, b: Array) -> Array:
    J = np.zeros((6, 6))
    J[:3, :3], J[3:, 3:] = a, b
    return J


@dataclass(frozen=True)
class OdometryEstimate(AnsweredFrame):
    """x-hat's twelve kinematic states (paper frames) and their 12x12 covariance at ``time_usec``."""

    time_usec: int
    x: Array  # (12,) p (ENU, m), v (ENU, m/s), r (axis-angle, body FLU -> world ENU), w (FLU, rad/s)
    P: Array  # (12, 12); position-velocity cross terms are not on the wire: zero
    reset_counter: int = 0  # the estimator's resets so far (a change: the estimate may have jumped)


def _diagonal_only(M: Array, unknown: slice | None = None) -> list[float]:
    """MAVLink's upper triangle of ``M`` as PX4 fills it: the diagonal, NaN elsewhere (and on the
    diagonal's ``unknown`` entries)."""
    diag = np.diag(M).astype(float)
    if unknown is not None:
        diag[unknown] = np.nan
    return upper_triangle(np.where(np.eye(6, dtype=bool), np.diag(diag), np.nan))


def encode(mav: mavlink2.MAVLink, estimate: OdometryEstimate) -> mavlink2.MAVLink_message:
    """ODOMETRY of ``estimate`` as PX4 v1.17 sends it: frame and child frame LOCAL_NED (the velocity
    in NED), the covariances' diagonals only (off-diagonal NaN), no variance of the body rates (NaN),
    quality 0 (unknown), estimator type AUTOPILOT."""
    x, P = estimate.x, estimate.P
    R = rotation(x[6:9])  # body FLU -> world ENU
    pose_J = _blocks(_NED_ENU, (R @ _FRD_FLU).T)  # (p, r) -> (p_ned, rpy): the inverse of decode's
    twist_J = _blocks(_NED_ENU, _FRD_FLU)
    pose_cov = pose_J @ P[np.r_[0:3, 6:9]][:, np.r_[0:3, 6:9]] @ pose_J.T
    twist_cov = twist_J @ P[np.r_[3:6, 9:12]][:, np.r_[3:6, 9:12]] @ twist_J.T
    q = frames.quaternion_from_matrix(frames.attitude_enu_flu_to_ned_frd(R))
    return mav.odometry_encode(
        estimate.time_usec,
        mavlink2.MAV_FRAME_LOCAL_NED,
        mavlink2.MAV_FRAME_LOCAL_NED,
        *frames.enu_to_ned(x[0:3]),
        q.tolist(),
        *frames.enu_to_ned(x[3:6]),
        *frames.flu_to_frd(x[9:12]),
        _diagonal_only(pose_cov),
        _diagonal_only(twist_cov, _RATES),
        estimate.reset_counter,
        mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT,
        0,
    )


def readable_frames(msg: mavlink2.MAVLink_odometry_message) -> bool:
    """The pose in LOCAL_NED and the velocity in BODY_FRD or LOCAL_NED: what ``decode`` reads."""
    return msg.frame_id == mavlink2.MAV_FRAME_LOCAL_NED and msg.child_frame_id in VELOCITY_FRAMES


def _covariance(values: list[float], what: str, unknown_rates: bool = False) -> Array:
    """A 6x6 covariance from MAVLink's upper triangle: unknown (NaN) off-diagonal entries 0, the body
    rates' unknown variances stated (``unknown_rates``); OdometryError if the whole matrix is unknown
    (NaN first) or a variance is negative or not finite."""
    if np.isnan(values[0]):
        raise OdometryError(f"ODOMETRY {what} covariance unknown (NaN in its first entry)")
    M = from_upper_triangle(values)
    variances = np.diag(M).copy()
    if unknown_rates:
        rates = variances[_RATES]
        variances[_RATES] = np.where(np.isnan(rates), UNKNOWN_RATE_STD_RADPS**2, rates)
    if not (np.all(np.isfinite(variances)) and np.all(variances >= 0)):
        raise OdometryError(f"ODOMETRY {what} variances unknown, negative or infinite: {variances}")
    off = np.nan_to_num(M, nan=0.0, posinf=np.inf, neginf=-np.inf)
    np.fill_diagonal(off, variances)
    if not np.all(np.isfinite(off)):
        raise OdometryError(f"ODOMETRY {what} covariance with an infinite entry")
    return off


def decode(msg: mavlink2.MAVLink_odometry_message) -> OdometryEstimate:
    """The paper-frame estimate of an ODOMETRY; OdometryError if its frames are not LOCAL_NED
    (pose) and BODY_FRD or LOCAL_NED (velocity), a value is not finite, a covariance is unknown or
    not a covariance (module docstring), or its quality says it has failed."""
    if not readable_frames(msg):
        raise OdometryError(
            f"ODOMETRY frames {msg.frame_id}/{msg.child_frame_id}: LOCAL_NED/BODY_FRD expected"
        )
    if msg.quality == QUALITY_FAILED:
        raise OdometryError("ODOMETRY quality -1: the autopilot's odometry has failed")
    values = [
        msg.x,
        msg.y,
        msg.z,
        *msg.q,
        msg.vx,
        msg.vy,
        msg.vz,
        msg.rollspeed,
        msg.pitchspeed,
        msg.yawspeed,
    ]
    if not np.all(np.isfinite(values)):
        raise OdometryError("ODOMETRY with a non-finite value")
    pose_cov = _covariance(msg.pose_covariance, "pose")
    twist_cov = _covariance(msg.velocity_covariance, "velocity", unknown_rates=True)
    R_ned_frd = frames.matrix_from_quaternion(msg.q)
    R = frames.attitude_ned_frd_to_enu_flu(R_ned_frd)
    v = np.array([msg.vx, msg.vy, msg.vz])
    body = msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD
    v_J = R @ _FRD_FLU if body else _NED_ENU  # the velocity's frame -> world ENU
    pose_J, twist_J = _blocks(_NED_ENU, R @ _FRD_FLU), _blocks(v_J, _FRD_FLU)
    pose, twist = pose_J @ pose_cov @ pose_J.T, twist_J @ twist_cov @ twist_J.T
    P = np.zeros((N_KINEMATIC, N_KINEMATIC))
    P[np.ix_(np.r_[0:3, 6:9], np.r_[0:3, 6:9])] = pose
    P[np.ix_(np.r_[3:6, 9:12], np.r_[3:6, 9:12])] = twist
    x = np.r_[
        frames.ned_to_enu(np.array([msg.x, msg.y, msg.z])),
        v_J @ v,
        axis_angle(R),
        frames.frd_to_flu(np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed])),
    ]
    P = 0.5 * (P + P.T)
    if np.linalg.eigvalsh(P).min() < -1e-9 * max(1.0, float(np.abs(P).max())):
        raise OdometryError("ODOMETRY covariance not positive semi-definite")
    return OdometryEstimate(msg.time_usec, x, P, int(msg.reset_counter))


def moved(estimate: OdometryEstimate, origin_enu_m: Array) -> OdometryEstimate:
    """``estimate`` in a world whose axes are the autopilot's (ENU) and in which the autopilot's
    local origin is at ``origin_enu_m`` (m): the position shifted, nothing else changes."""
    if not np.any(origin_enu_m):
        return estimate
    x = estimate.x.copy()
    x[0:3] += origin_enu_m
    return OdometryEstimate(estimate.time_usec, x, estimate.P, estimate.reset_counter)


# The covariance stated for an estimate the autopilot sends without one (ArduPilot's LOCAL_POSITION_NED
# and ATTITUDE_QUATERNION: its EKF_STATUS_REPORT carries innovation test ratios, not variances):
# standard deviations of EKF3 with GPS in SITL's quiet conditions, stated, not measured per flight
STATED_POSITION_STD_M = 0.2
STATED_VELOCITY_STD_MPS = 0.1
STATED_ATTITUDE_STD_RAD = 0.02


def from_local_position(
    time_boot_ms: int,
    position_ned_m: Array,
    velocity_ned_mps: Array,
    q_ned_frd: Array,
    rates_frd_radps: Array,
) -> OdometryEstimate:
    """An autopilot's estimate from LOCAL_POSITION_NED (position, velocity) and the newest
    ATTITUDE_QUATERNION (attitude, body rates), in the paper's frames, with the stated covariance."""
    R = frames.attitude_ned_frd_to_enu_flu(frames.matrix_from_quaternion(q_ned_frd))
    x = np.r_[
        frames.ned_to_enu(np.asarray(position_ned_m, dtype=float)),
        frames.ned_to_enu(np.asarray(velocity_ned_mps, dtype=float)),
        axis_angle(R),
        frames.frd_to_flu(np.asarray(rates_frd_radps, dtype=float)),
    ]
    std = np.r_[
        [STATED_POSITION_STD_M] * 3,
        [STATED_VELOCITY_STD_MPS] * 3,
        [STATED_ATTITUDE_STD_RAD] * 3,
        [UNKNOWN_RATE_STD_RADPS] * 3,
    ]
    return OdometryEstimate(int(time_boot_ms) * 1000, x, np.diag(std**2))
