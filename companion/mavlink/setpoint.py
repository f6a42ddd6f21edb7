"""The companion's one command to the vehicle: SET_ATTITUDE_TARGET with body rates and thrust.

The paper's input u = [w* (body FLU, rad/s), phi* (N)] goes on the wire as body rates in FRD
and thrust normalized to 0..1 of the vehicle's maximum (the frame change happens in
:mod:`companion.frames`). The daemon's link sends it; the benchmark times the same encoding.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.mavlink.ids import AUTOPILOT_COMPONENT_ID, TYPE_MASK_ATTITUDE_IGNORED, VEHICLE_SYSTEM_ID

IDENTITY_QUATERNION = (1.0, 0.0, 0.0, 0.0)  # ignored with TYPE_MASK_ATTITUDE_IGNORED


class AnsweredFrame:
    """What a control cycle answers (a camera frame, the autopilot's ODOMETRY), by its vehicle
    time ``time_usec`` (a field of the dataclass that takes this in)."""

    time_usec: int

    @property
    def time_s(self) -> float:
        return self.time_usec * 1e-6

    @property
    def time_boot_ms(self) -> int:
        """The frame's vehicle time for a setpoint answering it (:func:`answer_ms`)."""
        return answer_ms(self.time_usec)


def answer_ms(time_usec: int) -> int:
    """The vehicle time (SET_ATTITUDE_TARGET's time_boot_ms) of a setpoint answering a measurement
    stamped ``time_usec``: rounded up to whole ms, so it is never older than what it answers."""
    return -(-time_usec // 1000)


def wire_setpoint(u: NDArray[np.float64], max_thrust_n: float) -> tuple[NDArray[np.float64], float]:
    """u = [w* (FLU, rad/s), phi* (N)] as (body rates FRD in rad/s, thrust 0..1, clamped)."""
    return (
        frames.flu_to_frd(np.asarray(u[:3], dtype=float)),
        frames.thrust_to_normalized(float(u[3]), max_thrust_n),
    )


def set_attitude_target(
    mav: mavlink2.MAVLink,
    rates_frd_radps: NDArray[np.float64],
    thrust_norm: float,
    time_boot_ms: int,
    target_system: int = VEHICLE_SYSTEM_ID,
) -> mavlink2.MAVLink_set_attitude_target_message:
    """SET_ATTITUDE_TARGET, type_mask 128, to the autopilot of ``target_system``; raises ValueError
    on a non-finite rate or a thrust outside 0..1 (a setpoint that must never reach a vehicle)."""
    roll, pitch, yaw = (float(w) for w in rates_frd_radps)
    if not all(math.isfinite(v) for v in (roll, pitch, yaw)) or not 0.0 <= thrust_norm <= 1.0:
        raise ValueError(
            f"setpoint must be finite with thrust in 0..1: rates {rates_frd_radps}, thrust {thrust_norm}"
        )
    return mav.set_attitude_target_encode(
        int(time_boot_ms),
        int(target_system),
        AUTOPILOT_COMPONENT_ID,
        TYPE_MASK_ATTITUDE_IGNORED,
        list(IDENTITY_QUATERNION),
        roll,
        pitch,
        yaw,
        float(thrust_norm),
    )
