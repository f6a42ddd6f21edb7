"""The one place where frames change: the paper's frames <-> MAVLink's NED / FRD.

Paper (inside all math): world x east, y north, z up (ENU); body x forward, y left, z up (FLU).
MAVLink wire: local NED (x north, y east, z down); body FRD (x forward, y right, z down).
Units are SI everywhere except the magnetometer (gauss, as HIGHRES_IMU carries it).
Thrust on the wire is normalized 0..1 of the vehicle's maximum collective thrust.
The overhead camera's image axes are the paper's world x (east) and y (north); LANDING_TARGET
carries atan of the normalized image position b and the apparent diameter 2 rho (rad).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

# v_ned = ENU_TO_NED @ v_enu (and back: the matrix is its own inverse).
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# v_frd = FLU_TO_FRD @ v_flu (its own inverse).
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])


def enu_to_ned(v: Array) -> Array:
    """World vector (or (..., 3) array) from the paper's ENU to MAVLink NED."""
    return np.asarray(v, dtype=float) @ ENU_TO_NED.T


def ned_to_enu(v: Array) -> Array:
    return np.asarray(v, dtype=float) @ ENU_TO_NED.T


def flu_to_frd(v: Array) -> Array:
    """Body vector (or (..., 3) array) from the paper's FLU to MAVLink FRD."""
    return np.asarray(v, dtype=float) @ FLU_TO_FRD.T


def frd_to_flu(v: Array) -> Array:
    return np.asarray(v, dtype=float) @ FLU_TO_FRD.T


def attitude_enu_flu_to_ned_frd(R_enu_flu: Array) -> Array:
    """Rotation body->world from (FLU -> ENU) to (FRD -> NED)."""
    return ENU_TO_NED @ R_enu_flu @ FLU_TO_FRD


def attitude_ned_frd_to_enu_flu(R_ned_frd: Array) -> Array:
    return ENU_TO_NED @ R_ned_frd @ FLU_TO_FRD


def euler_from_matrix(R: Array) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, aerospace ZYX convention, of a body->world rotation."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def matrix_from_euler(roll: float, pitch: float, yaw: float) -> Array:
    """Body->world rotation from ZYX Euler angles (rad): Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quaternion_from_matrix(R: Array) -> Array:
    """Unit quaternion [w, x, y, z] (MAVLink order, w >= 0) of a rotation matrix."""
    w = np.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    x = np.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2.0
    y = np.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2.0
    z = np.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2.0
    x = np.copysign(x, R[2, 1] - R[1, 2])
    y = np.copysign(y, R[0, 2] - R[2, 0])
    z = np.copysign(z, R[1, 0] - R[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def matrix_from_quaternion(q: Array) -> Array:
    """The rotation matrix of a quaternion [w, x, y, z] (MAVLink order; normalized here)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def thrust_to_normalized(thrust_n: float, max_thrust_n: float) -> float:
    """Collective thrust (N) to MAVLink's normalized thrust 0..1 (clamped)."""
    return float(np.clip(thrust_n / max_thrust_n, 0.0, 1.0))


def normalized_to_thrust(thrust_norm: float, max_thrust_n: float) -> float:
    return float(thrust_norm) * max_thrust_n
