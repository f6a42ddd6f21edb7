"""Autopilot personalities: the simulated vehicle speaks as PX4 (``px4``, the default) or as
ArduCopter (``ardupilot``): its HEARTBEAT, how it names and switches modes, its parameters and
how they are encoded, what AUTOPILOT_VERSION says, and the autopilot behaviour behind them
(:mod:`sim_vehicle.autopilot`). What each copies and what it simplifies: docs/wire-protocol.md.

Parameters, by personality (name, meaning, range, default here, MAVLink type):

px4        COM_OF_LOSS_T    offboard loss timeout (s), 0.05..60, 0.5 (REAL32)
           COM_OBL_RC_ACT   offboard loss action with an RC link (kept, not flown: the sim has no
                            RC): 0 position, 4 land (default here; PX4's is 0), 5 hold (INT32)
           NAV_RCL_ACT      offboard loss action with no RC link (flown): 1 hold, 2 return (PX4's
                            default; with no home, land), 3 land (INT32)
           MIS_TAKEOFF_ALT  NAV_TAKEOFF's altitude when the command gives none (m), 0.2..10, 1 (REAL32)
ardupilot  GUID_TIMEOUT     guided setpoint timeout: then level, hold altitude (s), 0.1..5, 3 (REAL32)
           GUID_OPTIONS     guided options bitmask; bit 3 (8): SET_ATTITUDE_TARGET thrust is thrust,
                            not a climb rate, 0..65535, 0 (INT32)
           FS_GCS_ENABLE    ground station failsafe: 0 off, 5 land (default here; ArduPilot's is 0) (INT8)
           FS_GCS_TIMEOUT   ground station HEARTBEAT timeout (s, wall clock), 2..120, 5 (REAL32)
           SYSID_MYGCS      the ground station's system id, 1..255, 1 here: the companion's
                            (ArduPilot's default 255 is a ground station's) (INT16)
           DISARM_DELAY     auto-disarm after this long landed (s, 0: never), 0..127, 10 (INT8)
           ARMING_CHECK     arming checks: 0 none (arm in any mode), else all (the sim has one:
                            an armable mode), 1 (INT32)
both       SIM_NOISE_SCALE  motion and sensor noise factor of the paper's "realistic" level, 0..100 (REAL32)

PX4 sends an integer parameter's bytes in PARAM_VALUE's float (bytewise); ArduPilot casts the
integer to float (companion.mavlink.autopilots).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.autopilots import ARDUPILOT, PX4, AutopilotDialect
from companion.mavlink.ids import (
    ARDUPILOT_FORCE_ARM_MAGIC,
    ARDUPILOT_FORCE_DISARM_MAGIC,
    PX4_FORCE_DISARM_MAGIC,
)
from companion.models.quadrotor import QuadrotorParams
from sim_vehicle.autopilot import (
    ArduCopterAutopilot,
    ArduCopterMode,
    Autopilot,
    FlightMode,
    GcsFailsafe,
    Mode,
    OffboardLossAction,
    Px4Autopilot,
    RcLossAction,
)
from sim_vehicle.params import Param

_INT32, _INT16, _INT8 = (
    mavlink2.MAV_PARAM_TYPE_INT32,
    mavlink2.MAV_PARAM_TYPE_INT16,
    mavlink2.MAV_PARAM_TYPE_INT8,
)


def _param(
    name: str, owner: object, attribute: str, lo: float, hi: float, cast: Callable = float, **kw
) -> Param:
    """Parameter ``name``: ``owner.attribute``, set through ``cast``, in [lo, hi]."""
    return Param(
        name, lambda: getattr(owner, attribute), lambda v: setattr(owner, attribute, cast(v)), lo, hi, **kw
    )


@dataclass(frozen=True)
class Personality:
    """One autopilot family as the simulated vehicle speaks it."""

    dialect: AutopilotDialect
    make_autopilot: Callable[..., Autopilot]  # (params, loss_timeout_s=...) -> Autopilot
    flight_sw_version: int  # AUTOPILOT_VERSION: major << 24 | minor << 16 | patch << 8 | 255 (release)
    capabilities: int  # AUTOPILOT_VERSION.capabilities: what the simulator does
    force_arm: int  # ARM_DISARM param2 forcing an arm ...
    force_disarm: int  # ... and a disarm in the air
    set_mode_ack: int  # COMMAND_ACK.command answering SET_MODE (message 11)
    parameters: Callable[[Autopilot], list[Param]]  # beside SIM_NOISE_SCALE
    base_mode_flags: Callable[[Mode], int]  # HEARTBEAT base_mode flags of a mode (not armed, custom)
    command_mode: Callable[[float, float], Mode | None]  # DO_SET_MODE (param2, param3) -> mode
    custom_mode: Callable[[int], Mode | None]  # SET_MODE / HEARTBEAT custom_mode -> mode
    known_modes: str  # for the refusal of an unknown mode
    healthy_extra: int = 0  # SYS_STATUS health bits beside the sensors'
    # the autopilot's streams as a new link finds them: sent unasked (PX4 on its onboard link), or only
    # once asked (ArduPilot: its SR*_ rates are 0), by SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM
    streams_unasked: bool = True
    # messages it will not send, however asked (SET_MESSAGE_INTERVAL is DENIED: ArduPilot's ODOMETRY,
    # which it only receives)
    never_sends: frozenset[int] = frozenset()

    @property
    def name(self) -> str:
        return self.dialect.name


# ----- PX4 --------------------------------------------------------------------------------
def _hover_thrust(name: str, ap: Autopilot) -> Param:
    """The vehicle's hover thrust, 0..1 of its maximum (PX4's MPC_THR_HOVER, ArduCopter's
    MOT_THST_HOVER: what the autopilot has learnt of it; here the simulated airframe's own). Setting
    it changes nothing the simulator flies."""
    hover = ap.params.hover_thrust_n / ap.params.max_thrust_n
    return Param(name, lambda: hover, lambda _value: None, 0.0, 1.0)


def _px4_parameters(ap: Autopilot) -> list[Param]:
    actions = tuple(int(a) for a in OffboardLossAction)
    no_rc = tuple(int(a) for a in RcLossAction)
    return [
        _param("COM_OF_LOSS_T", ap, "loss_timeout_s", 0.05, 60.0),
        _param(
            "COM_OBL_RC_ACT", ap, "loss_action", 0, 5, OffboardLossAction, param_type=_INT32, allowed=actions
        ),
        _param("MIS_TAKEOFF_ALT", ap, "takeoff_altitude_m", 0.2, 10.0),
        _hover_thrust("MPC_THR_HOVER", ap),
        _param("NAV_RCL_ACT", ap, "rc_loss_action", 0, 6, RcLossAction, param_type=_INT32, allowed=no_rc),
    ]


_PX4_AUTO_FLAGS = (
    mavlink2.MAV_MODE_FLAG_AUTO_ENABLED
    | mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
)


def _px4_flags(mode: Mode) -> int:
    """PX4 adds AUTO, GUIDED and STABILIZE in its AUTO modes and OFFBOARD."""
    return _PX4_AUTO_FLAGS if mode is not FlightMode.MANUAL else 0


def _px4_command_mode(main: float, sub: float) -> Mode | None:
    main_i = int(main) if math.isfinite(main) else -1
    return FlightMode.from_px4(main_i, int(sub) if math.isfinite(sub) else 0)


PX4_PERSONALITY = Personality(
    dialect=PX4,
    make_autopilot=Px4Autopilot,
    flight_sw_version=(1 << 24) | (15 << 16) | (0 << 8) | 255,  # PX4 v1.15.0, release
    capabilities=mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
    force_arm=PX4_FORCE_DISARM_MAGIC,
    force_disarm=PX4_FORCE_DISARM_MAGIC,
    set_mode_ack=mavlink2.MAV_CMD_DO_SET_MODE,  # PX4 answers SET_MODE as DO_SET_MODE
    parameters=_px4_parameters,
    base_mode_flags=_px4_flags,
    command_mode=_px4_command_mode,
    custom_mode=lambda c: FlightMode.from_px4((c >> 16) & 0xFF, (c >> 24) & 0xFF),
    known_modes=", ".join(f"{m.label} ({m.value[0]}/{m.value[1]})" for m in FlightMode),
)


# ----- ArduPilot (ArduCopter) ---------------------------------------------------------------
def _ardupilot_parameters(ap: Autopilot) -> list[Param]:
    failsafes = tuple(int(a) for a in GcsFailsafe)
    return [
        _param("GUID_TIMEOUT", ap, "loss_timeout_s", 0.1, 5.0),
        _param("GUID_OPTIONS", ap, "guided_options", 0, 65535, int, param_type=_INT32),
        _param("FS_GCS_ENABLE", ap, "gcs_failsafe", 0, 5, GcsFailsafe, param_type=_INT8, allowed=failsafes),
        _param("FS_GCS_TIMEOUT", ap, "gcs_timeout_s", 2.0, 120.0),
        _param("SYSID_MYGCS", ap, "gcs_system_id", 1, 255, int, param_type=_INT16),
        _param("DISARM_DELAY", ap, "disarm_delay_s", 0, 127, float, param_type=_INT8),
        _param("ARMING_CHECK", ap, "arming_checks", 0, 2**31 - 1, int, param_type=_INT32),
        _hover_thrust("MOT_THST_HOVER", ap),
    ]


def _ardupilot_flags(mode: Mode) -> int:
    """ArduCopter: STABILIZE always, GUIDED in the modes that fly to a target (GUIDED, LOITER)."""
    guided = mode in (ArduCopterMode.GUIDED, ArduCopterMode.LOITER)
    return mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED | (mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED if guided else 0)


def _arducopter_mode(number: float) -> Mode | None:
    if not math.isfinite(number) or int(number) not in ArduCopterMode._value2member_map_:
        return None
    return ArduCopterMode(int(number))


ARDUPILOT_PERSONALITY = Personality(
    dialect=ARDUPILOT,
    make_autopilot=ArduCopterAutopilot,
    flight_sw_version=(4 << 24) | (5 << 16) | (7 << 8) | 255,  # ArduCopter V4.5.7, official
    capabilities=mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
    force_arm=ARDUPILOT_FORCE_ARM_MAGIC,
    force_disarm=ARDUPILOT_FORCE_DISARM_MAGIC,
    set_mode_ack=mavlink2.MAVLINK_MSG_ID_SET_MODE,  # ArduPilot acknowledges SET_MODE as "command 11"
    parameters=_ardupilot_parameters,
    base_mode_flags=_ardupilot_flags,
    command_mode=lambda number, _sub: _arducopter_mode(number),
    custom_mode=_arducopter_mode,
    known_modes=", ".join(f"{m.label} ({int(m)})" for m in ArduCopterMode),
    healthy_extra=mavlink2.MAV_SYS_STATUS_GEOFENCE,  # ArduPilot: no fence breached (none present)
    streams_unasked=False,  # ArduCopter 4.6.2 (measured): HEARTBEAT, TIMESYNC and STATUSTEXT until asked
    never_sends=frozenset({mavlink2.MAVLINK_MSG_ID_ODOMETRY}),
)
PERSONALITIES = {p.name: p for p in (PX4_PERSONALITY, ARDUPILOT_PERSONALITY)}


def personality(name: str) -> Personality:
    """The personality called ``name`` ("px4" or "ardupilot"); KeyError names the choices."""
    try:
        return PERSONALITIES[name]
    except KeyError:
        raise KeyError(f"no autopilot personality {name!r}: choose {', '.join(PERSONALITIES)}") from None


def default_loss_timeout_s(name: str) -> float:
    """The personality's setpoint timeout: PX4 COM_OF_LOSS_T 0.5 s, ArduPilot GUID_TIMEOUT 3 s."""
    return personality(name).make_autopilot(QuadrotorParams()).loss_timeout_s
