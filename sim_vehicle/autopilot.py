"""The simulated autopilot: arming, PX4's modes, the offboard rate setpoint and its failsafe.

No sockets here: the server feeds it decoded commands and setpoints (wire frames, FRD) and asks,
once per camera period, for the paper's input u = [w* (FLU rad/s), phi* (N)] given the vehicle's
own estimate (:mod:`sim_vehicle.estimator`).

Modes carry PX4's custom-mode encoding (main mode in bits 16-23, sub-mode in bits 24-31):
MANUAL (main 1) is the boot mode, idle on the floor (the sim has no RC); OFFBOARD (main 6) flies
the companion's SET_ATTITUDE_TARGET; AUTO.TAKEOFF (4/2) climbs to the takeoff altitude and then
holds; AUTO.LOITER (4/3, "Hold") holds the position and heading it was entered at; AUTO.LAND
(4/6) brakes, levels, descends at ``descent_rate_mps`` and disarms on touchdown. The AUTO modes
fly on the vehicle's estimate (:class:`AutoController`). OFFBOARD is entered only while a setpoint
stream is live; losing it for ``loss_timeout_s`` (PX4 COM_OF_LOSS_T) while armed switches to the
offboard-loss action (PX4 COM_OBL_RC_ACT: land, or hold).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.mavlink.ids import (
    PX4_AUTO_SUB_MODE_LAND,
    PX4_AUTO_SUB_MODE_LOITER,
    PX4_AUTO_SUB_MODE_TAKEOFF,
    PX4_FORCE_DISARM_MAGIC,
    PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_MANUAL,
    PX4_MAIN_MODE_OFFBOARD,
    px4_custom_mode,
    px4_mode_name,
)
from companion.models import quadrotor as quad
from companion.models.quadrotor import QuadrotorParams

Array = np.ndarray


class FlightMode(enum.Enum):
    """PX4 custom modes as (main mode, sub-mode)."""

    MANUAL = (PX4_MAIN_MODE_MANUAL, 0)
    OFFBOARD = (PX4_MAIN_MODE_OFFBOARD, 0)
    AUTO_TAKEOFF = (PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_TAKEOFF)
    AUTO_LOITER = (PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_LOITER)
    AUTO_LAND = (PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_LAND)

    @property
    def automatic(self) -> bool:
        """An AUTO mode: the autopilot flies on its own estimate."""
        return self.value[0] == PX4_MAIN_MODE_AUTO

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode: main mode in bits 16-23, sub-mode in bits 24-31."""
        return px4_custom_mode(*self.value)

    @property
    def label(self) -> str:
        """PX4's name of the mode, as ground stations show it (e.g. "AUTO.LAND")."""
        return px4_mode_name(self.custom_mode)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> "FlightMode | None":
        """The mode of MAV_CMD_DO_SET_MODE param2 (main) and param3 (sub), None if unsupported."""
        return next((mode for mode in cls if mode.value == (main, sub)), None)


class Severity(enum.IntEnum):
    """MAV_SEVERITY values used in STATUSTEXT."""

    CRITICAL = 2
    WARNING = 4
    NOTICE = 5
    INFO = 6


@dataclass(frozen=True)
class Notice:
    """A STATUSTEXT the vehicle announces."""

    severity: Severity
    text: str


@dataclass(frozen=True)
class Outcome:
    """The honest result of a command: accepted, or refused with the reason."""

    accepted: bool
    reason: str = ""


ACCEPTED = Outcome(True)


@dataclass(frozen=True)
class RateSetpoint:
    """A validated SET_ATTITUDE_TARGET: body rates (FRD, rad/s), thrust 0..1, when it arrived."""

    rates_frd_radps: Array
    thrust_norm: float
    received_s: float


class OffboardLossAction(enum.IntEnum):
    """PX4's COM_OBL_RC_ACT values the simulator implements: what an armed vehicle does when the
    offboard setpoints stop (PX4's default is 0, Position; the simulator's is LAND)."""

    POSITION = 0  # PX4: position control; here, as the vehicle has no RC: hold
    LAND = 4
    HOLD = 5

    @property
    def mode(self) -> FlightMode:
        return FlightMode.AUTO_LAND if self is OffboardLossAction.LAND else FlightMode.AUTO_LOITER


@dataclass(frozen=True)
class AutoController:
    """The AUTO modes' flight control on the vehicle's estimate: a velocity loop under a position
    loop, and the heading held.

    The wanted velocity v* comes from the mode: toward a held position (HOLD, TAKEOFF: k_p times
    the error, at most ``max_speed_mps`` across and ``climb_rate_mps`` / ``descent_rate_mps`` up and
    down), or braking to a stop while descending at ``descent_rate_mps`` (LAND, as PX4's land mode:
    it stops the horizontal motion rather than coast). The commanded acceleration
    a* = (k_vh (v*_xy - v_xy), k_vz (v*_z - v_z)), its horizontal part limited to ``max_brake_mps2``,
    sets the wanted thrust direction n* = (a*_xy, g) / |(a*_xy, g)|. Rates w* = k_level (e3 x n*_b),
    n*_b = exp([r])^T n* (n* seen in the body), turn the body z axis onto n*, and k_yaw times the
    heading error turns the nose; thrust phi* solves the vertical row of the paper's v' for a*_z.
    """

    descent_rate_mps: float = 0.5
    climb_rate_mps: float = 0.7
    max_speed_mps: float = 1.0
    k_p_per_s: float = 1.0
    k_level_per_s: float = 4.0
    k_vz_per_s: float = 2.0
    k_vh_per_s: float = 1.5
    k_yaw_per_s: float = 1.5
    max_brake_mps2: float = 3.0

    def hold(self, x: Array, params: QuadrotorParams, position_m: Array, yaw_rad: float) -> Array:
        """u flying the estimate ``x`` to ``position_m`` (world ENU) and heading ``yaw_rad``."""
        error = np.asarray(position_m, dtype=float) - x[quad.P]
        across = self.k_p_per_s * error[:2]
        across *= min(1.0, self.max_speed_mps / max(float(np.linalg.norm(across)), 1e-9))
        up = float(np.clip(self.k_p_per_s * error[2], -self.descent_rate_mps, self.climb_rate_mps))
        return self._track(x, params, np.array([*across, up]), yaw_rad)

    def land(self, x: Array, params: QuadrotorParams, yaw_rad: float) -> Array:
        """u braking the estimate ``x`` to a stop and descending, at heading ``yaw_rad``."""
        return self._track(x, params, np.array([0.0, 0.0, -self.descent_rate_mps]), yaw_rad)

    def _track(self, x: Array, params: QuadrotorParams, v_wanted: Array, yaw_rad: float) -> Array:
        Rm = quad.rotation(x[quad.R])
        accel = self.k_vh_per_s * (v_wanted[:2] - x[3:5])
        accel *= min(1.0, self.max_brake_mps2 / max(float(np.linalg.norm(accel)), 1e-9))
        wanted = np.array([accel[0], accel[1], params.gravity_mps2])
        up_b = Rm.T @ (wanted / np.linalg.norm(wanted))
        yaw_error = math.remainder(yaw_rad - quad.yaw_of(x[quad.R]), 2.0 * math.pi)
        rates = np.array(
            [-self.k_level_per_s * up_b[1], self.k_level_per_s * up_b[0], self.k_yaw_per_s * yaw_error]
        )
        rates = np.clip(rates, -params.max_rate_radps, params.max_rate_radps)
        v_z = x[5]
        accel_z = self.k_vz_per_s * (v_wanted[2] - v_z)
        tilt_cos = max(Rm[2, 2], 0.5)
        phi = (params.mass_kg * (params.gravity_mps2 + accel_z) + params.k_v * v_z) / tilt_cos
        return np.array([*rates, float(np.clip(phi, 0.0, params.max_thrust_n))])


class Autopilot:
    """Arming, modes, setpoint freshness and the offboard-loss failsafe (sim time, seconds)."""

    def __init__(
        self,
        params: QuadrotorParams,
        loss_timeout_s: float = 0.5,
        auto: AutoController | None = None,
        loss_action: OffboardLossAction = OffboardLossAction.LAND,
        takeoff_altitude_m: float = 1.0,
    ) -> None:
        self.params = params
        self.loss_timeout_s = loss_timeout_s
        self.loss_action = loss_action  # PX4 COM_OBL_RC_ACT
        self.takeoff_altitude_m = takeoff_altitude_m  # PX4 MIS_TAKEOFF_ALT (m above the floor)
        self.auto = auto or AutoController()
        self.armed = False
        self.mode = FlightMode.MANUAL
        self.failsafe = False  # the mode was entered by the offboard-loss failsafe
        self.failsafe_count = 0
        self.setpoint: RateSetpoint | None = None
        self._target: tuple[Array, float] | None = None  # an AUTO mode's (position, heading)
        self._takeoff_to_m: float | None = None  # AUTO.TAKEOFF's altitude

    @property
    def in_failsafe(self) -> bool:
        return self.armed and self.failsafe

    def stream_live(self, now_s: float) -> bool:
        """A setpoint arrived within the loss timeout."""
        return self.setpoint is not None and now_s - self.setpoint.received_s <= self.loss_timeout_s

    def on_setpoint(self, rates_frd_radps: Array, thrust_norm: float, now_s: float) -> None:
        """Record a validated rate setpoint (finite, thrust in 0..1)."""
        self.setpoint = RateSetpoint(np.asarray(rates_frd_radps, dtype=float), float(thrust_norm), now_s)

    def arm(self, now_s: float) -> Outcome:
        if self.armed:
            return ACCEPTED
        if self.mode is FlightMode.OFFBOARD and not self.stream_live(now_s):
            return Outcome(False, "arm denied: OFFBOARD without setpoint stream")
        self.armed = True
        return ACCEPTED

    def disarm(self, landed: bool, force: bool) -> Outcome:
        if landed or force:
            self.armed = False
            return ACCEPTED
        return Outcome(False, f"disarm denied: in air (force: param2={PX4_FORCE_DISARM_MAGIC})")

    def set_mode(self, mode: FlightMode, now_s: float, landed: bool) -> Outcome:
        if mode is FlightMode.OFFBOARD and not self.stream_live(now_s):
            return Outcome(False, "OFFBOARD denied: no setpoint stream")
        if mode is FlightMode.MANUAL and not landed:
            return Outcome(False, "MANUAL denied: in air (the sim has no RC)")
        if mode is FlightMode.AUTO_TAKEOFF:
            return self.takeoff(math.nan)
        self._enter(mode)
        return ACCEPTED

    def takeoff(self, altitude_m: float) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF: climb to ``altitude_m`` above the floor (NaN: the takeoff altitude),
        then hold; already higher, hold there. Only armed, as PX4."""
        if not self.armed:
            return Outcome(False, "takeoff denied: disarmed")
        if math.isfinite(altitude_m) and not 0.0 < altitude_m <= 100.0:
            return Outcome(False, f"takeoff denied: altitude {altitude_m:g} m not in (0, 100]")
        self._enter(FlightMode.AUTO_TAKEOFF)
        self._takeoff_to_m = altitude_m if math.isfinite(altitude_m) else self.takeoff_altitude_m
        return ACCEPTED

    def _enter(self, mode: FlightMode) -> None:
        """Switch to ``mode`` by command; an AUTO mode takes its target at the next estimate."""
        self.mode, self.failsafe, self._target = mode, False, None

    def landed_state(self, landed: bool) -> int:
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE): on the ground, taking off, landing
        or in the air, one at a time."""
        if landed:  # until the land detector says it left the floor, as PX4's
            return mavlink2.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self.mode is FlightMode.AUTO_TAKEOFF:
            return mavlink2.MAV_LANDED_STATE_TAKEOFF
        if self.armed and self.mode is FlightMode.AUTO_LAND:
            return mavlink2.MAV_LANDED_STATE_LANDING
        return mavlink2.MAV_LANDED_STATE_IN_AIR

    def update(self, x: Array, now_s: float, landed: bool) -> tuple[Array, list[Notice]]:
        """The input u for the coming frame, flown on the vehicle's estimate ``x``, after the
        failsafe, takeoff and land-detector checks."""
        notices: list[Notice] = []
        if self.armed and self.mode is FlightMode.OFFBOARD and not self.stream_live(now_s):
            age = math.inf if self.setpoint is None else now_s - self.setpoint.received_s
            action = self.loss_action.mode
            self._enter(action)
            self.failsafe = True
            self.failsafe_count += 1
            notices.append(
                Notice(Severity.CRITICAL, f"Failsafe: no setpoint for {age:.2f} s, {action.label}")
            )
        if self.mode.automatic and self._target is None:
            self._target = self._entry_target(x)
        if self.armed and self.mode is FlightMode.AUTO_TAKEOFF and self._taken_off(x):
            self._enter(FlightMode.AUTO_LOITER)
            self._target = (x[quad.P].copy(), quad.yaw_of(x[quad.R]))
            notices.append(Notice(Severity.INFO, "Takeoff complete: AUTO.LOITER"))
        if self.armed and self.mode is FlightMode.AUTO_LAND and landed:
            self.armed = False
            notices.append(Notice(Severity.INFO, "AUTO.LAND: landed, disarmed"))
        return self._input(x, landed), notices

    def _entry_target(self, x: Array) -> tuple[Array, float]:
        """Where an AUTO mode entered at the estimate ``x`` flies: here (HOLD, LAND), or above here
        at the takeoff altitude (TAKEOFF), at the present heading."""
        position = x[quad.P].copy()
        if self.mode is FlightMode.AUTO_TAKEOFF:
            altitude_m = self._takeoff_to_m if self._takeoff_to_m is not None else self.takeoff_altitude_m
            position[2] = max(altitude_m, float(position[2]))  # PX4: already higher, it stays
        return position, quad.yaw_of(x[quad.R])

    def _taken_off(self, x: Array) -> bool:
        assert self._target is not None
        return abs(float(x[2] - self._target[0][2])) < 0.1 and float(np.linalg.norm(x[quad.V])) < 0.2

    def _input(self, x: Array, landed: bool) -> Array:
        params = self.params
        if not self.armed or self.mode is FlightMode.MANUAL:
            return np.zeros(quad.N_INPUT)
        if self.mode.automatic:
            assert self._target is not None
            position, yaw = self._target
            if self.mode is FlightMode.AUTO_LAND:
                return self.auto.land(x, params, yaw)
            if self.mode is FlightMode.AUTO_LOITER and landed:
                return np.zeros(quad.N_INPUT)  # held on the floor: idle until a takeoff
            return self.auto.hold(x, params, position, yaw)
        assert self.setpoint is not None  # OFFBOARD is entered only with a live stream
        rates_flu = frames.frd_to_flu(self.setpoint.rates_frd_radps)
        rates_flu = np.clip(rates_flu, -params.max_rate_radps, params.max_rate_radps)
        thrust_n = frames.normalized_to_thrust(self.setpoint.thrust_norm, params.max_thrust_n)
        return np.array([*rates_flu, thrust_n])
