"""ArduCopter's motor outputs as rotorpy rotor speeds: the PWM mapping and the motor order.

**The PWM mapping** (:class:`MotorOutput`) is the motor-and-ESC model of ArduPilot's own SITL
(``libraries/SITL/SIM_Motor.cpp``), the one its thrust linearization (``AP_MotorsMulticopter``)
inverts exactly. A motor's PWM p (us) is first a command c between the spin limits,

    c = clip((p - p_lo) / (p_hi - p_lo), 0, 1)
    p_lo, p_hi = MOT_PWM_MIN + (MOT_PWM_MAX - MOT_PWM_MIN) * (MOT_SPIN_MIN, MOT_SPIN_MAX)

then a fraction of the rotor's thrust range through the thrust curve, f = (1 - e) c + e c^2 with
e = MOT_THST_EXPO, and last a rotor speed between the vehicle's limits (rotorpy's
``rotor_speed_min`` / ``rotor_speed_max``), thrust being k_eta omega^2:

    omega = sqrt(omega_min^2 + (omega_max^2 - omega_min^2) f)

So the thrust is linear in the firmware's normalized thrust: T = T_min + (T_max - T_min) t with
T = 4 k_eta omega^2 summed over the rotors, and SET_ATTITUDE_TARGET's thrust (GUID_OPTIONS bit 3)
means t * T_max on a vehicle whose ``rotor_speed_min`` is 0. Below MOT_SPIN_MIN (disarmed 1000 us,
armed idle MOT_SPIN_ARM) the rotors turn at ``rotor_speed_min``. The bridge writes these
MOT_* values into the firmware's parameters (:meth:`MotorOutput.parameters`), so the two agree.

**The motor order** (:func:`rotor_channels`): ArduPilot numbers a frame's motors by its own table
(``AP_MotorsMatrix::setup_quad_matrix``: bearing clockwise from the nose, and the propeller's spin
seen from above), and motor n is servo output n (SERVOn_FUNCTION = 32 + n, the default); rotorpy
places rotors r1..r4 by ``rotor_pos`` (body FLU) and spins them by ``rotor_directions`` (+1: the
body feels a yaw torque about +z up, i.e. the propeller turns clockwise seen from above). Each
rotor is matched to the ArduPilot motor at its bearing, and its spin must agree. For rotorpy's
Hummingbird in ArduPilot's quad X (FRAME_CLASS 1, FRAME_TYPE 1):

    rotorpy r1 front-left  (+1, CW)   <- motor 3 (-45 deg, CW),  PWM channel 3
    rotorpy r2 front-right (-1, CCW)  <- motor 1 (+45 deg, CCW), PWM channel 1
    rotorpy r3 back-right  (+1, CW)   <- motor 4 (+135 deg, CW), PWM channel 4
    rotorpy r4 back-left   (-1, CCW)  <- motor 2 (-135 deg, CCW), PWM channel 2

A vehicle with its rotors on the axes matches the plus frame (FRAME_TYPE 0) instead; the bridge
sets FRAME_TYPE to the frame that matched (the stock copter.parm says 0, plus).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

Array = np.ndarray

FRAME_CLASS_QUAD = 1


@dataclass(frozen=True)
class FrameMotor:
    """One motor of an ArduPilot frame: its number (= servo output), bearing and spin."""

    number: int  # motor n is servo output n (SERVOn_FUNCTION 32 + n)
    bearing_deg: float  # clockwise from the nose, seen from above
    clockwise: bool  # the propeller's spin seen from above


@dataclass(frozen=True)
class Frame:
    """An ArduPilot quad frame: FRAME_TYPE and its motor table (AP_MotorsMatrix)."""

    name: str
    frame_type: int
    motors: tuple[FrameMotor, ...]


QUAD_X = Frame(
    "quad X",
    1,
    (
        FrameMotor(1, 45.0, False),
        FrameMotor(2, -135.0, False),
        FrameMotor(3, -45.0, True),
        FrameMotor(4, 135.0, True),
    ),
)
QUAD_PLUS = Frame(
    "quad plus",
    0,
    (
        FrameMotor(1, 90.0, False),
        FrameMotor(2, -90.0, False),
        FrameMotor(3, 0.0, True),
        FrameMotor(4, 180.0, True),
    ),
)
QUAD_FRAMES = (QUAD_X, QUAD_PLUS)
BEARING_TOLERANCE_DEG = 10.0


@dataclass(frozen=True)
class MotorOutput:
    """The firmware's motor output stage (its MOT_* parameters) and the ESC model behind it."""

    pwm_min_us: float = 1000.0  # MOT_PWM_MIN
    pwm_max_us: float = 2000.0  # MOT_PWM_MAX
    spin_min: float = 0.15  # MOT_SPIN_MIN: the command at which thrust begins
    spin_max: float = 0.95  # MOT_SPIN_MAX: the command of full thrust
    thrust_expo: float = 0.65  # MOT_THST_EXPO: the thrust curve f = (1 - e) c + e c^2

    def __post_init__(self) -> None:
        if not (self.pwm_min_us < self.pwm_max_us and 0.0 <= self.spin_min < self.spin_max <= 1.0):
            raise ValueError(
                f"need MOT_PWM_MIN < MOT_PWM_MAX and 0 <= MOT_SPIN_MIN < MOT_SPIN_MAX <= 1: {self}"
            )
        if not 0.0 <= self.thrust_expo <= 1.0:
            raise ValueError(f"MOT_THST_EXPO must be in [0, 1], got {self.thrust_expo}")

    def thrust_fraction(self, pwm_us: Array) -> Array:
        """f in [0, 1] of each motor's PWM (us): the fraction of the rotor's thrust range."""
        span_us = self.pwm_max_us - self.pwm_min_us
        low_us = self.pwm_min_us + span_us * self.spin_min
        high_us = self.pwm_min_us + span_us * self.spin_max
        c = np.clip((np.asarray(pwm_us, dtype=float) - low_us) / (high_us - low_us), 0.0, 1.0)
        return (1.0 - self.thrust_expo) * c + self.thrust_expo * c * c

    def rotor_speeds_radps(self, pwm_us: Array, speed_min_radps: float, speed_max_radps: float) -> Array:
        """omega = sqrt(omega_min^2 + (omega_max^2 - omega_min^2) f): thrust linear in f."""
        low2, high2 = speed_min_radps**2, speed_max_radps**2
        return np.sqrt(low2 + (high2 - low2) * self.thrust_fraction(pwm_us))

    def parameters(self) -> dict[str, float]:
        """The firmware parameters that make its thrust linearization this model's inverse."""
        return {
            "MOT_PWM_MIN": self.pwm_min_us,
            "MOT_PWM_MAX": self.pwm_max_us,
            "MOT_SPIN_MIN": self.spin_min,
            "MOT_SPIN_MAX": self.spin_max,
            "MOT_THST_EXPO": self.thrust_expo,
        }


@dataclass(frozen=True)
class MotorMap:
    """Which PWM channel (0-based) drives each rotorpy rotor, in the frame that matched."""

    frame: Frame
    channels: tuple[int, ...]  # channels[i]: the PWM index of rotorpy rotor i (r{i+1})

    def rotor_pwm_us(self, pwm_us: Array) -> Array:
        """The PWMs of the firmware's frame in rotorpy's rotor order."""
        return np.asarray(pwm_us, dtype=float)[list(self.channels)]

    def parameters(self) -> dict[str, float]:
        return {"FRAME_CLASS": float(FRAME_CLASS_QUAD), "FRAME_TYPE": float(self.frame.frame_type)}


def rotor_bearing_deg(position_flu_m: Array) -> float:
    """A rotor's bearing clockwise from the nose (deg, -180..180] of its body FLU position."""
    x, y = float(position_flu_m[0]), float(position_flu_m[1])
    return math.degrees(math.atan2(-y, x))


def _angle_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _match(frame: Frame, rotors: list[tuple[str, float, bool]]) -> tuple[int, ...] | None:
    """The channel of each rotor in ``frame``, or None when the positions do not fit it."""
    channels = []
    for _name, bearing, _cw in rotors:
        motor = min(frame.motors, key=lambda m: _angle_deg(m.bearing_deg, bearing))
        if _angle_deg(motor.bearing_deg, bearing) > BEARING_TOLERANCE_DEG:
            return None
        channels.append(motor.number - 1)
    return tuple(channels) if len(set(channels)) == len(channels) else None


def rotor_channels(vehicle: Mapping[str, Any], frames: tuple[Frame, ...] = QUAD_FRAMES) -> MotorMap:
    """Match rotorpy's rotors (``rotor_pos``, ``rotor_directions``) to an ArduPilot quad frame.

    ValueError when no frame has a motor at every rotor's bearing, or when a rotor spins the other
    way from the motor at its place (ArduPilot's yaw would then push the wrong way)."""
    positions, directions = vehicle["rotor_pos"], np.asarray(vehicle["rotor_directions"])
    rotors = [
        (name, rotor_bearing_deg(np.asarray(pos)), bool(directions[i] > 0))
        for i, (name, pos) in enumerate(positions.items())
    ]
    for frame in frames:
        channels = _match(frame, rotors)
        if channels is None:
            continue
        for (name, bearing, cw), channel in zip(rotors, channels):
            motor = frame.motors[[m.number - 1 for m in frame.motors].index(channel)]
            if motor.clockwise != cw:
                raise ValueError(
                    f"rotorpy rotor {name} at {bearing:.0f} deg spins {'CW' if cw else 'CCW'} seen from "
                    f"above, ArduPilot's {frame.name} motor {motor.number} there spins "
                    f"{'CW' if motor.clockwise else 'CCW'}: the vehicle's rotor_directions must be flipped"
                )
        return MotorMap(frame, channels)
    bearings = ", ".join(f"{name} {bearing:.0f} deg" for name, bearing, _ in rotors)
    raise ValueError(f"rotorpy's rotors ({bearings} from the nose) fit no ArduPilot quad frame (X or plus)")
