"""ODOMETRY (message 331) in the paper's frames: what an autopilot's estimator (PX4's EKF2 with
motion capture or GPS) publishes, as the companion's x-hat and its covariance.

The wire follows PX4: ``frame_id`` MAV_FRAME_LOCAL_NED (the pose: position NED, attitude as the
quaternion of the FRD body in NED) and ``child_frame_id`` MAV_FRAME_BODY_FRD (the velocity and the
body rates, in the body; MAV_FRAME_LOCAL_NED velocities are read too). The covariances are the
upper-right triangles, row by row, of the 6x6 pose covariance (x, y, z, roll, pitch, yaw) and of
the 6x6 velocity covariance (vx, vy, vz, roll rate, pitch rate, yaw rate); NaN in the first entry
means unknown, which this codec refuses.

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


def encode(
    mav: mavlink2.MAVLink, estimate: OdometryEstimate, reset_counter: int = 0
) -> mavlink2.MAVLink_message:
    """ODOMETRY of ``estimate`` (frame LOCAL_NED, child BODY_FRD), as PX4 sends it."""
    x, P = estimate.x, estimate.P
    R = rotation(x[6:9])  # body FLU -> world ENU
    pose_J = _blocks(_NED_ENU, (R @ _FRD_FLU).T)  # (p, r) -> (p_ned, rpy): the inverse of decode's
    twist_J = _blocks((R @ _FRD_FLU).T, _FRD_FLU)
    pose_cov = pose_J @ P[np.r_[0:3, 6:9]][:, np.r_[0:3, 6:9]] @ pose_J.T
    twist_cov = twist_J @ P[np.r_[3:6, 9:12]][:, np.r_[3:6, 9:12]] @ twist_J.T
    q = frames.quaternion_from_matrix(frames.attitude_enu_flu_to_ned_frd(R))
    v_frd = _FRD_FLU @ R.T @ x[3:6]
    return mav.odometry_encode(
        estimate.time_usec,
        mavlink2.MAV_FRAME_LOCAL_NED,
        mavlink2.MAV_FRAME_BODY_FRD,
        *frames.enu_to_ned(x[0:3]),
        q.tolist(),
        *v_frd,
        *frames.flu_to_frd(x[9:12]),
        upper_triangle(pose_cov),
        upper_triangle(twist_cov),
        reset_counter,
        mavlink2.MAV_ESTIMATOR_TYPE_MOCAP,
        100,
    )


def readable_frames(msg: mavlink2.MAVLink_odometry_message) -> bool:
    """The pose in LOCAL_NED and the velocity in BODY_FRD or LOCAL_NED: what ``decode`` reads."""
    return msg.frame_id == mavlink2.MAV_FRAME_LOCAL_NED and msg.child_frame_id in VELOCITY_FRAMES


def decode(msg: mavlink2.MAVLink_odometry_message) -> OdometryEstimate:
    """The paper-frame estimate of an ODOMETRY; OdometryError if its frames are not LOCAL_NED
    (pose) and BODY_FRD or LOCAL_NED (velocity), or a value or a variance is not finite."""
    if not readable_frames(msg):
        raise OdometryError(
            f"ODOMETRY frames {msg.frame_id}/{msg.child_frame_id}: LOCAL_NED/BODY_FRD expected"
        )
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
    pose_cov, twist_cov = (
        from_upper_triangle(msg.pose_covariance),
        from_upper_triangle(msg.velocity_covariance),
    )
    variances = np.r_[np.diag(pose_cov), np.diag(twist_cov)]
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(variances)) and np.all(variances >= 0)):
        raise OdometryError("ODOMETRY with a non-finite value or an unknown (NaN) or negative variance")
    R_ned_frd = frames.matrix_from_quaternion(msg.q)
    R = frames.attitude_ned_frd_to_enu_flu(R_ned_frd)
    v = np.array([msg.vx, msg.vy, msg.vz])
    body = msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD
    v_J = R @ _FRD_FLU if body else _NED_ENU  # the velocity's frame -> world ENU
    pose_J, twist_J = _blocks(_NED_ENU, R @ _FRD_FLU), _blocks(v_J, _FRD_FLU)
    pose_cov, twist_cov = np.nan_to_num(pose_cov), np.nan_to_num(twist_cov)  # an unknown cross term: 0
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
    return OdometryEstimate(msg.time_usec, x, 0.5 * (P + P.T))
