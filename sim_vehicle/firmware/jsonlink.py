"""ArduPilot's JSON physics interface (``--model JSON``), both directions, as its SITL parses it.

The firmware sends one binary servo frame per physics step to UDP 9002 + 10 * instance
(``libraries/SITL/SIM_JSON.cpp``): ``uint16 magic (18458), uint16 frame_rate (Hz), uint32
frame_count, uint16 pwm[16] (us)``, little-endian, 40 bytes. It then blocks until a line of JSON
comes back to the address the frame came from, and resends the same frame (same count) every
second until one does. The line carries the physics' state after the step:

    timestamp            s, the physics time (absolute; the firmware advances its clock by its steps)
    imu.gyro             rad/s, body FRD
    imu.accel_body       m/s^2, body FRD, the specific force (at rest: [0, 0, -g])
    position             m, NED from the firmware's home
    velocity             m/s, NED
    quaternion           [w, x, y, z], body FRD -> NED

Its parser is strict (no JSON library: ``strstr`` for each key, ``sscanf("[%f, %f, %f]")``), so
the line is compact (no spaces), every number is written with a decimal point and no exponent,
and the line is framed by ``\\n`` on both sides (it parses the text between the last two).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from companion import frames

SERVO_MAGIC = 18458  # 16 channels (29569 would be SERVO_32_ENABLE's 32)
SERVO_FRAME_BYTES = 40
SERVO_CHANNELS = 16
_HEADER = struct.Struct("<HHI")
_PWM = struct.Struct(f"<{SERVO_CHANNELS}H")
DIGITS = 9  # decimals written: 1 ns, 1 nm, 1e-9 rad/s... (float32 on the firmware's side anyway)
# The body FLU -> world ENU quaternion turned into body FRD -> world NED (both [w, x, y, z]):
# q_ned_frd = Q_ENU_TO_NED * q_enu_flu * Q_FLU_TO_FRD, two half-turns (frames.ENU_TO_NED about
# (1, 1, 0) / sqrt(2), frames.FLU_TO_FRD about x).
_H = math.sqrt(0.5)
Q_ENU_TO_NED = (0.0, _H, _H, 0.0)
Q_FLU_TO_FRD = (0.0, 1.0, 0.0, 0.0)


@dataclass(frozen=True)
class ServoFrame:
    """One frame from the firmware: its physics rate, its count and the 16 servo PWMs (us)."""

    frame_rate_hz: int
    frame_count: int
    pwm_us: tuple[int, ...]

    @classmethod
    def parse(cls, data: bytes) -> ServoFrame | None:
        """The frame in a datagram, or None if it is not one (wrong size or magic)."""
        if len(data) != SERVO_FRAME_BYTES:
            return None
        magic, rate_hz, count = _HEADER.unpack_from(data)
        if magic != SERVO_MAGIC:
            return None
        return cls(rate_hz, count, _PWM.unpack_from(data, _HEADER.size))

    def pack(self) -> bytes:
        """The frame's 40 bytes (what the firmware sends)."""
        return _HEADER.pack(SERVO_MAGIC, self.frame_rate_hz, self.frame_count) + _PWM.pack(*self.pwm_us)


def quaternion_multiply(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    """The Hamilton product a * b of two [w, x, y, z] quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def ned_frd_quaternion(q_enu_flu_xyzw: np.ndarray) -> tuple[float, float, float, float]:
    """Body FRD -> NED as [w, x, y, z] (w >= 0) of rotorpy's body FLU -> ENU quaternion [x, y, z, w]."""
    x, y, z, w = (float(c) for c in q_enu_flu_xyzw)
    q = quaternion_multiply(quaternion_multiply(Q_ENU_TO_NED, (w, x, y, z)), Q_FLU_TO_FRD)
    norm = math.sqrt(sum(c * c for c in q))
    sign = 1.0 if q[0] >= 0.0 else -1.0
    return (sign * q[0] / norm, sign * q[1] / norm, sign * q[2] / norm, sign * q[3] / norm)


@dataclass(frozen=True)
class PhysicsState:
    """What the firmware reads back for one frame (units and frames in the field names)."""

    timestamp_s: float
    gyro_frd_radps: tuple[float, float, float]
    accel_frd_mps2: tuple[float, float, float]
    position_ned_m: tuple[float, float, float]
    velocity_ned_mps: tuple[float, float, float]
    quaternion_ned_frd: tuple[float, float, float, float]  # [w, x, y, z]

    @classmethod
    def of_enu_flu(
        cls,
        timestamp_s: float,
        gyro_flu_radps: np.ndarray,
        accel_flu_mps2: np.ndarray,
        position_enu_m: np.ndarray,
        velocity_enu_mps: np.ndarray,
        q_enu_flu_xyzw: np.ndarray,
    ) -> PhysicsState:
        """The state from the paper's frames (world ENU, body FLU) and rotorpy's quaternion."""

        def triple(v: np.ndarray) -> tuple[float, float, float]:
            a, b, c = (float(x) for x in v)
            return a, b, c

        return cls(
            float(timestamp_s),
            triple(frames.flu_to_frd(gyro_flu_radps)),
            triple(frames.flu_to_frd(accel_flu_mps2)),
            triple(frames.enu_to_ned(position_enu_m)),
            triple(frames.enu_to_ned(velocity_enu_mps)),
            ned_frd_quaternion(q_enu_flu_xyzw),
        )

    def line(self) -> bytes:
        """The JSON line as the firmware's parser takes it, framed by newlines."""
        return (
            f'\n{{"timestamp":{_number(self.timestamp_s)},'
            f'"imu":{{"gyro":{_vector(self.gyro_frd_radps)},"accel_body":{_vector(self.accel_frd_mps2)}}},'
            f'"position":{_vector(self.position_ned_m)},"velocity":{_vector(self.velocity_ned_mps)},'
            f'"quaternion":{_vector(self.quaternion_ned_frd)}}}\n'
        ).encode("ascii")


def _number(value: float) -> str:
    """A finite float with a decimal point and no exponent (the firmware's parser needs both)."""
    if not math.isfinite(value):
        raise ValueError(f"the firmware's JSON parser takes finite numbers only, got {value}")
    return f"{value:.{DIGITS}f}"


def _vector(values: tuple[float, ...]) -> str:
    return "[" + ",".join(_number(v) for v in values) + "]"
