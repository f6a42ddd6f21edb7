"""The simulated autopilot: arming, modes, the companion's rate setpoint and the failsafes, as
PX4 (:class:`Px4Autopilot`, the default) or ArduCopter (:class:`ArduCopterAutopilot`) behave.

No sockets here: the server feeds it decoded commands and setpoints (wire frames, FRD) and asks,
once per camera period, for the paper's input u = [w* (FLU rad/s), phi* (N)] given the vehicle's
own estimate (:mod:`sim_vehicle.estimator`).

Each personality's modes map onto four behaviours (:class:`Behaviour`): idle on the floor (PX4
MANUAL, ArduCopter STABILIZE: the sim has no RC), the companion's body rates + thrust (PX4
OFFBOARD, ArduCopter GUIDED_NOGPS), hold a position and heading on the vehicle's estimate, taking
off first when told to (PX4 AUTO.TAKEOFF and AUTO.LOITER, "Hold"; ArduCopter GUIDED and LOITER),
and land: brake, level, descend at ``descent_rate_mps``, disarm on touchdown (PX4 AUTO.LAND,
ArduCopter LAND; the modes: :mod:`sim_vehicle.modes`). The automatic modes fly
:class:`~sim_vehicle.auto_control.AutoController`. What a lost setpoint stream
does differs: PX4 switches to its no-RC action (NAV_RCL_ACT) after COM_OF_LOSS_T (0.5 s); ArduCopter
levels and holds its altitude after GUID_TIMEOUT (3 s), and lands once its ground station's
HEARTBEATs have been missing for FS_GCS_TIMEOUT.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.mavlink.ids import ARDUCOPTER_GUID_OPTIONS_THRUST, PX4_FORCE_DISARM_MAGIC
from companion.models import quadrotor as quad
from companion.models.quadrotor import QuadrotorParams
from sim_vehicle.auto_control import AutoController
from sim_vehicle.modes import ArduCopterMode, Behaviour, FlightMode, Mode

__all__ = [  # the modes and the AUTO modes' control live beside it; they are imported from here too
    "ACCEPTED",
    "ArduCopterAutopilot",
    "ArduCopterMode",
    "AutoController",
    "Autopilot",
    "Behaviour",
    "FlightMode",
    "GcsFailsafe",
    "Mode",
    "Notice",
    "OffboardLossAction",
    "Outcome",
    "Px4Autopilot",
    "RateSetpoint",
    "RcLossAction",
    "Severity",
]

Array = np.ndarray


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
    """PX4's COM_OBL_RC_ACT values the simulator takes: what an armed vehicle does when the
    offboard setpoints stop while an RC link is there (PX4's default is 0, Position; the
    simulator's is LAND). The simulated vehicle has no RC link, so it keeps and reports the value
    and flies :class:`RcLossAction` instead, as PX4 does."""

    POSITION = 0
    LAND = 4
    HOLD = 5


class RcLossAction(enum.IntEnum):
    """PX4's NAV_RCL_ACT values the simulator implements: what an armed vehicle with no RC link
    (the simulated one's case) does when the offboard setpoints stop (PX4 v1.17, measured: its
    offboard loss ends in NAV_RCL_ACT's action). PX4's default is RETURN. Return needs a home
    position, which the simulated vehicle (no GPS, no home) has not, and PX4 then falls back to
    Land: so does the simulator."""

    HOLD = 1
    RETURN = 2
    LAND = 3

    @property
    def mode(self) -> FlightMode:
        return FlightMode.AUTO_LOITER if self is RcLossAction.HOLD else FlightMode.AUTO_LAND


class Autopilot:
    """Arming, modes, setpoint freshness and the failsafes (sim time, seconds): what PX4 and
    ArduCopter share. A personality (:class:`Px4Autopilot`, :class:`ArduCopterAutopilot`) names the
    modes and says when arming, a mode or a takeoff is refused and what a lost setpoint stream does."""

    boot_mode: Mode
    rate_mode: Mode  # the mode that flies the companion's rates + thrust
    land_mode: Mode
    hold_mode: Mode  # where a takeoff ends

    def __init__(self, params: QuadrotorParams, loss_timeout_s: float, auto: AutoController | None) -> None:
        self.params = params
        self.loss_timeout_s = loss_timeout_s
        self.auto = auto or AutoController()
        self.armed = False
        self.mode: Mode = self.boot_mode
        self.failsafe = False  # the vehicle took over from the companion (its failsafe)
        self.failsafe_count = 0
        self.setpoint: RateSetpoint | None = None
        self._target: tuple[Array, float] | None = None  # an automatic mode's (position, heading)
        self._takeoff_to_m: float | None = None  # the altitude of a takeoff under way

    @property
    def in_failsafe(self) -> bool:
        return self.armed and self.failsafe

    def stream_live(self, now_s: float) -> bool:
        """A setpoint arrived within the loss timeout."""
        return self.setpoint is not None and now_s - self.setpoint.received_s <= self.loss_timeout_s

    def on_setpoint(self, rates_frd_radps: Array, thrust_norm: float, now_s: float) -> None:
        """Record a validated rate setpoint (finite, thrust in 0..1)."""
        self.setpoint = RateSetpoint(np.asarray(rates_frd_radps, dtype=float), float(thrust_norm), now_s)

    def arm(self, now_s: float, force: bool = False) -> Outcome:
        """Arm, unless the personality refuses (``force`` skips its checks)."""
        if self.armed:
            return ACCEPTED
        refusal = None if force else self._arming_refusal(now_s)
        if refusal is not None:
            return Outcome(False, refusal)
        self.armed = True
        return ACCEPTED

    def disarm(self, landed: bool, force: bool) -> Outcome:
        if landed or force:
            self.armed = False
            return ACCEPTED
        return Outcome(False, f"disarm denied: in air (force: param2={PX4_FORCE_DISARM_MAGIC})")

    def set_mode(self, mode: Mode, now_s: float, landed: bool) -> Outcome:
        refusal = self._mode_refusal(mode, now_s, landed)
        if refusal is not None:
            return Outcome(False, refusal)
        self._enter(mode)
        return ACCEPTED

    def takeoff(self, altitude_m: float, landed: bool) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF: climb to ``altitude_m`` above the floor (NaN: the personality's
        default), then hold; only armed, and as the personality allows."""
        if not self.armed:
            return Outcome(False, "takeoff denied: disarmed")
        if math.isfinite(altitude_m) and not 0.0 < altitude_m <= 100.0:
            return Outcome(False, f"takeoff denied: altitude {altitude_m:g} m not in (0, 100]")
        refusal = self._takeoff_refusal(altitude_m, landed)
        if refusal is not None:
            return Outcome(False, refusal)
        self._enter(self._takeoff_mode())
        self._takeoff_to_m = altitude_m if math.isfinite(altitude_m) else self._default_takeoff_m()
        return ACCEPTED

    def _enter(self, mode: Mode) -> None:
        """Switch to ``mode`` by command; an automatic mode takes its target at the next estimate."""
        self.mode, self.failsafe, self._target, self._takeoff_to_m = mode, False, None, None

    def landed_state(self, landed: bool) -> int:
        """EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE): on the ground, taking off, landing
        or in the air, one at a time."""
        if landed:  # until the land detector says it left the floor, as PX4's
            return mavlink2.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self._takeoff_to_m is not None:
            return mavlink2.MAV_LANDED_STATE_TAKEOFF
        if self.armed and self.mode.behaviour is Behaviour.LAND:
            return mavlink2.MAV_LANDED_STATE_LANDING
        return mavlink2.MAV_LANDED_STATE_IN_AIR

    def update(
        self, x: Array, now_s: float, landed: bool, gcs_silent_s: float | None = None
    ) -> tuple[Array, list[Notice]]:
        """The input u for the coming frame, flown on the vehicle's estimate ``x``, after the
        failsafe, takeoff and land-detector checks. ``gcs_silent_s``: wall seconds since the
        ground station's last HEARTBEAT (None: never heard), for a personality that watches it."""
        notices = self._failsafes(now_s, landed, gcs_silent_s)
        if self.mode.automatic and self._target is None:
            self._target = self._entry_target(x)
        if self.armed and self._takeoff_to_m is not None and self._taken_off(x):
            self._enter(self.hold_mode)
            self._target = (x[quad.P].copy(), quad.yaw_of(x[quad.R]))
            notices.append(Notice(Severity.INFO, f"Takeoff complete: {self.mode.label}"))
        if self.armed and self.mode.behaviour is Behaviour.LAND and landed:
            self.armed = False
            notices.append(Notice(Severity.INFO, f"{self.mode.label}: landed, disarmed"))
        u = self._input(x, now_s, landed)
        return u, notices + self._after_input(u, now_s, landed)

    def _take_over(self, mode: Mode, text: str) -> Notice:
        """The vehicle's failsafe: ``mode``, announced, and counted once per loss (a failsafe that
        escalates is the same one)."""
        first = not self.failsafe
        self._enter(mode)
        self.failsafe = True
        self.failsafe_count += first
        return Notice(Severity.CRITICAL, text)

    def _entry_target(self, x: Array) -> tuple[Array, float]:
        """Where an automatic mode entered at the estimate ``x`` flies: here, or above here at the
        takeoff altitude (a takeoff: already higher, it stays), at the present heading."""
        position = x[quad.P].copy()
        if self._takeoff_to_m is not None:
            position[2] = max(self._takeoff_to_m, float(position[2]))
        return position, quad.yaw_of(x[quad.R])

    def _taken_off(self, x: Array) -> bool:
        assert self._target is not None
        return abs(float(x[2] - self._target[0][2])) < 0.1 and float(np.linalg.norm(x[quad.V])) < 0.2

    def _input(self, x: Array, now_s: float, landed: bool) -> Array:
        behaviour = self.mode.behaviour
        if not self.armed or behaviour is Behaviour.IDLE:
            return np.zeros(quad.N_INPUT)
        if behaviour is Behaviour.RATES:
            return self._rate_input(x, now_s, landed)
        assert self._target is not None
        position, yaw = self._target
        if behaviour is Behaviour.LAND:
            return self.auto.land(x, self.params, yaw)
        if landed and self._takeoff_to_m is None:
            return np.zeros(quad.N_INPUT)  # held on the floor: idle until a takeoff
        return self.auto.hold(x, self.params, position, yaw)

    def _setpoint_input(self, thrust_n: float) -> Array:
        """The live setpoint's rates (FRD to FLU, clamped) with the thrust ``thrust_n``."""
        assert self.setpoint is not None
        rates_flu = frames.frd_to_flu(self.setpoint.rates_frd_radps)
        rates_flu = np.clip(rates_flu, -self.params.max_rate_radps, self.params.max_rate_radps)
        return np.array([*rates_flu, thrust_n])

    # ----- what a personality decides --------------------------------------------------------
    def _arming_refusal(self, now_s: float) -> str | None:
        return None

    def _mode_refusal(self, mode: Mode, now_s: float, landed: bool) -> str | None:
        return None

    def _takeoff_refusal(self, altitude_m: float, landed: bool) -> str | None:
        return None

    def _takeoff_mode(self) -> Mode:
        return self.mode

    def _default_takeoff_m(self) -> float:
        return math.nan

    def _failsafes(self, now_s: float, landed: bool, gcs_silent_s: float | None) -> list[Notice]:
        return []

    def _rate_input(self, x: Array, now_s: float, landed: bool) -> Array:
        """The rate mode's input: the live setpoint's rates and its thrust as a thrust (MAVLink's
        meaning, PX4's), 0..1 of the maximum."""
        assert self.setpoint is not None  # the rate mode flies a setpoint (a personality says when)
        return self._setpoint_input(
            frames.normalized_to_thrust(self.setpoint.thrust_norm, self.params.max_thrust_n)
        )

    def _after_input(self, u: Array, now_s: float, landed: bool) -> list[Notice]:
        return []


class Px4Autopilot(Autopilot):
    """PX4's behaviour. MANUAL (the boot mode) idles on the floor; OFFBOARD is entered only while
    a setpoint stream is live, and losing it for ``loss_timeout_s`` (COM_OF_LOSS_T) while armed
    switches, as the vehicle has no RC link, to NAV_RCL_ACT's action (``rc_loss_action``: Return,
    which falls back to land without a home, land, or hold; COM_OBL_RC_ACT, ``loss_action``, is
    the action with an RC link: kept, not flown); AUTO.TAKEOFF climbs to the takeoff altitude
    (MIS_TAKEOFF_ALT) and then holds in AUTO.LOITER."""

    boot_mode = FlightMode.MANUAL
    rate_mode = FlightMode.OFFBOARD
    land_mode = FlightMode.AUTO_LAND
    hold_mode = FlightMode.AUTO_LOITER

    def __init__(
        self,
        params: QuadrotorParams,
        loss_timeout_s: float = 0.5,
        auto: AutoController | None = None,
        loss_action: OffboardLossAction = OffboardLossAction.LAND,
        takeoff_altitude_m: float = 1.0,
        rc_loss_action: RcLossAction = RcLossAction.RETURN,
    ) -> None:
        super().__init__(params, loss_timeout_s, auto)
        self.loss_action = loss_action  # PX4 COM_OBL_RC_ACT (with an RC link: not flown here)
        self.rc_loss_action = rc_loss_action  # PX4 NAV_RCL_ACT (no RC link: what an offboard loss flies)
        self.takeoff_altitude_m = takeoff_altitude_m  # PX4 MIS_TAKEOFF_ALT (m above the floor)

    def set_mode(self, mode: Mode, now_s: float, landed: bool) -> Outcome:
        if mode is FlightMode.AUTO_TAKEOFF:  # as NAV_TAKEOFF to MIS_TAKEOFF_ALT
            return self.takeoff(math.nan, landed)
        return super().set_mode(mode, now_s, landed)

    def _arming_refusal(self, now_s: float) -> str | None:
        if self.mode is FlightMode.OFFBOARD and not self.stream_live(now_s):
            return "arm denied: OFFBOARD without setpoint stream"
        return None

    def _mode_refusal(self, mode: Mode, now_s: float, landed: bool) -> str | None:
        if mode is FlightMode.OFFBOARD and not self.stream_live(now_s):
            return "OFFBOARD denied: no setpoint stream"
        if mode is FlightMode.MANUAL and not landed:
            return "MANUAL denied: in air (the sim has no RC)"
        return None

    def _takeoff_mode(self) -> Mode:
        return FlightMode.AUTO_TAKEOFF

    def _default_takeoff_m(self) -> float:
        return self.takeoff_altitude_m

    def _failsafes(self, now_s: float, landed: bool, gcs_silent_s: float | None) -> list[Notice]:
        if not (self.armed and self.mode is FlightMode.OFFBOARD and not self.stream_live(now_s)):
            return []
        age = math.inf if self.setpoint is None else now_s - self.setpoint.received_s
        action = self.rc_loss_action.mode
        return [self._take_over(action, f"Failsafe: no setpoint for {age:.2f} s, {action.label}")]


class GcsFailsafe(enum.IntEnum):
    """ArduCopter's FS_GCS_ENABLE values the simulator implements."""

    DISABLED = 0
    LAND = 5


class ArduCopterAutopilot(Autopilot):
    """ArduCopter's behaviour. STABILIZE (the boot mode) idles on the floor, and arming there is
    refused (it needs RC, which the sim has not); GUIDED and LOITER hold position on the estimate
    (GUIDED takes MAV_CMD_NAV_TAKEOFF, and stays GUIDED); GUIDED_NOGPS flies SET_ATTITUDE_TARGET
    body rates and thrust, which is a thrust only with GUID_OPTIONS bit 3 (else a climb rate:
    0.5 holds the altitude, 0 and 1 descend and climb at ``pilot_speed_mps``). With no setpoint
    for ``loss_timeout_s`` (GUID_TIMEOUT) it levels and holds its altitude; with no HEARTBEAT from
    the ground station (system SYSID_MYGCS) for ``gcs_timeout_s`` (FS_GCS_TIMEOUT) it flies the
    FS_GCS_ENABLE action (land). Landed and not lifting off for ``disarm_delay_s`` (DISARM_DELAY)
    it disarms itself. ARMING_CHECK 0 skips the arming checks, as the force-arm magic does."""

    boot_mode = ArduCopterMode.STABILIZE
    rate_mode = ArduCopterMode.GUIDED_NOGPS
    land_mode = ArduCopterMode.LAND
    hold_mode = ArduCopterMode.GUIDED

    def __init__(
        self,
        params: QuadrotorParams,
        loss_timeout_s: float = 3.0,
        auto: AutoController | None = None,
        guided_options: int = 0,
        gcs_failsafe: GcsFailsafe = GcsFailsafe.LAND,
        gcs_timeout_s: float = 5.0,
        gcs_system_id: int = 1,
        disarm_delay_s: float = 10.0,
        pilot_speed_mps: float = 2.5,
        arming_checks: int = 1,
    ) -> None:
        super().__init__(params, loss_timeout_s, auto)
        self.guided_options = guided_options  # GUID_OPTIONS
        self.gcs_failsafe = gcs_failsafe  # FS_GCS_ENABLE
        self.gcs_timeout_s = gcs_timeout_s  # FS_GCS_TIMEOUT (wall seconds: HEARTBEATs are wall-clocked)
        self.gcs_system_id = gcs_system_id  # SYSID_MYGCS (ArduPilot's default 255; here the companion's, 1)
        self.disarm_delay_s = disarm_delay_s  # DISARM_DELAY (0: never)
        self.pilot_speed_mps = pilot_speed_mps  # PILOT_SPEED_UP
        self.arming_checks = arming_checks  # ARMING_CHECK (0: none)
        self._levelled = False  # GUID_TIMEOUT passed: level, holding altitude
        self._idle_since_s: float | None = None  # landed and armed without lifting, since

    def _arming_refusal(self, now_s: float) -> str | None:
        if not self.arming_checks:
            return None
        if self.mode is ArduCopterMode.STABILIZE:
            return "PreArm: no RC in the sim: arm in GUIDED, GUIDED_NOGPS or LOITER"
        if self.mode is ArduCopterMode.LAND:
            return "Arm: Mode not armable"
        return None

    def _mode_refusal(self, mode: Mode, now_s: float, landed: bool) -> str | None:
        if mode is ArduCopterMode.STABILIZE and self.armed and not landed:
            return "STABILIZE denied: in air (the sim has no RC)"
        return None

    def _takeoff_refusal(self, altitude_m: float, landed: bool) -> str | None:
        if self.mode is not ArduCopterMode.GUIDED:
            return f"takeoff denied: {self.mode.label} (takeoff flies in GUIDED)"
        if not math.isfinite(altitude_m):
            return "takeoff denied: no altitude (param7)"
        if not landed:
            return "takeoff denied: already flying"
        return None

    def _enter(self, mode: Mode) -> None:
        super()._enter(mode)
        self._levelled = False

    def _failsafes(self, now_s: float, landed: bool, gcs_silent_s: float | None) -> list[Notice]:
        notices = []
        rates = self.armed and self.mode is ArduCopterMode.GUIDED_NOGPS
        if rates and not self._levelled and self.setpoint is not None and not self.stream_live(now_s):
            age = now_s - self.setpoint.received_s
            notices.append(
                self._take_over(self.mode, f"Guided: no setpoint for {age:.2f} s, level, holding altitude")
            )
            self._levelled = True
        gcs_lost = gcs_silent_s is not None and gcs_silent_s > self.gcs_timeout_s
        watching = self.gcs_failsafe is GcsFailsafe.LAND and self.armed and not landed
        if watching and gcs_lost and self.mode is not ArduCopterMode.LAND:
            text = f"GCS Failsafe: no HEARTBEAT for {gcs_silent_s:.1f} s, LAND"
            notices.append(self._take_over(ArduCopterMode.LAND, text))
        return notices

    def on_setpoint(self, rates_frd_radps: Array, thrust_norm: float, now_s: float) -> None:
        super().on_setpoint(rates_frd_radps, thrust_norm, now_s)
        if self._levelled:  # a fresh setpoint: the companion flies again
            self._levelled, self.failsafe = False, False

    def _rate_input(self, x: Array, now_s: float, landed: bool) -> Array:
        yaw = quad.yaw_of(x[quad.R])
        if self.setpoint is None or self._levelled:
            return np.zeros(quad.N_INPUT) if landed else self.auto.level(x, self.params, yaw)
        if self.guided_options & ARDUCOPTER_GUID_OPTIONS_THRUST:
            return super()._rate_input(x, now_s, landed)
        climb_mps = (self.setpoint.thrust_norm - 0.5) * 2.0 * self.pilot_speed_mps
        return self._setpoint_input(self.auto.thrust_for_climb(x, self.params, climb_mps))

    def _after_input(self, u: Array, now_s: float, landed: bool) -> list[Notice]:
        """DISARM_DELAY: armed on the floor, not lifting off, for that long: disarmed."""
        idle = (
            self.armed
            and landed
            and self._takeoff_to_m is None
            and u[3] < self.params.mass_kg * self.params.gravity_mps2
        )
        if not idle or self.disarm_delay_s <= 0:
            self._idle_since_s = None
            return []
        self._idle_since_s = now_s if self._idle_since_s is None else self._idle_since_s
        if now_s - self._idle_since_s < self.disarm_delay_s:
            return []
        self.armed, self._idle_since_s = False, None
        return [Notice(Severity.INFO, "Disarming motors: auto-disarm (landed)")]
