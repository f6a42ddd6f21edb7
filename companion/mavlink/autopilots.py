"""The two autopilot dialects the companion speaks: PX4 and ArduPilot (ArduCopter).

Both fly the companion's SET_ATTITUDE_TARGET (body rates + thrust) in one mode of their own and
say so in HEARTBEAT's custom_mode; they differ in the mode's number and name, how a mode is
asked for (MAV_CMD_DO_SET_MODE param2/param3), how an integer parameter travels in PARAM_VALUE,
and what must be set before flying:

==============  =====================================  =====================================
                PX4                                    ArduPilot (ArduCopter)
==============  =====================================  =====================================
HEARTBEAT       autopilot MAV_AUTOPILOT_PX4 (12)       MAV_AUTOPILOT_ARDUPILOTMEGA (3)
custom_mode     main mode << 16 | sub mode << 24       the mode number
rate mode       OFFBOARD (main 6)                      GUIDED_NOGPS (20)
DO_SET_MODE     param2 main, param3 sub                param2 the mode number
integer params  bytewise in the float                  cast to float (C cast)
before flying   nothing                                GUID_OPTIONS bit 3 (thrust is thrust,
                                                       not a climb rate)
==============  =====================================  =====================================

The companion picks the dialect from the autopilot's HEARTBEAT (``dialect_for``); the wire
contract is in docs/wire-protocol.md.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.ids import (
    ARDUCOPTER_GUID_OPTIONS_THRUST,
    ARDUCOPTER_GUIDED_NOGPS,
    PX4_MAIN_MODE_OFFBOARD,
    px4_mode_name,
)


def arducopter_mode_name(custom_mode: int) -> str:
    """ArduCopter's name of a HEARTBEAT custom_mode (pymavlink's table), e.g. "GUIDED_NOGPS"."""
    from pymavlink import mavutil  # 0.2 s to import: only once an ArduPilot mode is named

    return mavutil.mode_mapping_acm.get(custom_mode, f"MODE{custom_mode}")


def int_to_float_bytewise(value: int) -> float:
    """PX4's encoding of an integer parameter: the float whose four bytes are the int32."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def float_to_int_bytewise(value: float) -> int:
    """The int32 in the four bytes of a PX4 PARAM_VALUE's float."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


@dataclass(frozen=True)
class RequiredBits:
    """An integer parameter whose ``bits`` must be set before flying (and why)."""

    name: str
    bits: int
    why: str


# the commands the companion sends either autopilot: COMMAND_LONG's command id and parameters (the
# mode commands are each autopilot's: AutopilotDialect.rate_mode_command)
ARM_COMMAND = (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
DISARM_COMMAND = (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)


@dataclass(frozen=True)
class AutopilotDialect:
    """How one autopilot family names and switches modes and encodes integer parameters."""

    name: str  # "px4" or "ardupilot": lqgo's --autopilot values
    mav_autopilot: int  # HEARTBEAT.autopilot
    rate_mode: str  # the mode that flies SET_ATTITUDE_TARGET body rates + thrust
    rate_mode_command: tuple[float, ...]  # COMMAND_LONG (command, param1, ...) entering rate_mode
    mode_name: Callable[[int], str]  # HEARTBEAT custom_mode -> name
    bytewise_params: bool  # integer parameters travel bytewise (PX4) or cast (ArduPilot)
    required_bits: tuple[RequiredBits, ...] = ()
    hover_thrust_param: str = ""  # the autopilot's hover thrust, 0..1 (the companion's thrust scale)
    # what the autopilot does when the companion's setpoints stop: the parameters that decide it,
    # and the sentence that says it from their values (:func:`on_companion_loss`)
    failsafe_params: tuple[str, ...] = ()
    describe_loss: Callable[[dict[str, float]], tuple[str, bool]] | None = None

    def param_to_wire(self, value: int) -> float:
        """An integer parameter's value as PARAM_SET / PARAM_VALUE carry it."""
        return int_to_float_bytewise(value) if self.bytewise_params else float(value)

    def param_from_wire(self, value: float) -> int:
        """An integer parameter's value from PARAM_VALUE."""
        return float_to_int_bytewise(value) if self.bytewise_params else int(round(value))


def _set_mode(*params: float) -> tuple[float, ...]:
    return (mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *params)


def _px4_loss(values: dict[str, float]) -> tuple[str, bool]:
    """PX4 (measured on v1.17 SITL): COM_OF_LOSS_T after the last setpoint it leaves OFFBOARD for
    COM_OBL_RC_ACT's mode if an RC link is there, else NAV_RCL_ACT's (with no RC: Return)."""
    after = values.get("COM_OF_LOSS_T")
    rc = _PX4_OBL_RC_ACT.get(int(values["COM_OBL_RC_ACT"])) if "COM_OBL_RC_ACT" in values else None
    no_rc = _PX4_NAV_RCL_ACT.get(int(values["NAV_RCL_ACT"])) if "NAV_RCL_ACT" in values else None
    when = f"{after:g} s after the last setpoint" if after is not None else "after COM_OF_LOSS_T"
    text = (
        f"if the companion stops, PX4 leaves OFFBOARD {when} for {rc or 'COM_OBL_RC_ACT (unknown)'} "
        f"with an RC link, else for {no_rc or 'NAV_RCL_ACT (unknown)'}"
    )
    risky = no_rc == "disabled" or after is None or after > 2.0
    return text, risky


_PX4_OBL_RC_ACT = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold"}
_PX4_NAV_RCL_ACT = {0: "disabled", 1: "Hold", 2: "Return", 3: "Land", 5: "Terminate", 6: "Disarm"}


def _ardupilot_loss(values: dict[str, float]) -> tuple[str, bool]:
    """ArduCopter: GUID_TIMEOUT after the last setpoint it levels and holds its altitude; the
    ground-station failsafe (FS_GCS_ENABLE, on the companion's HEARTBEAT as SYSID_MYGCS) lands or
    returns it once the companion's HEARTBEATs stop, if enabled."""
    timeout = values.get("GUID_TIMEOUT")
    gcs = int(values["FS_GCS_ENABLE"]) if "FS_GCS_ENABLE" in values else None
    when = f"{timeout:g} s after the last setpoint" if timeout is not None else "after GUID_TIMEOUT"
    then = {None: "FS_GCS_ENABLE unknown", 0: "no ground-station failsafe (FS_GCS_ENABLE 0): it hovers on"}
    action = then.get(gcs, f"its ground-station failsafe (FS_GCS_ENABLE {gcs}) once the HEARTBEATs stop")
    text = f"if the companion stops, ArduCopter levels and holds its altitude {when}; then {action}"
    return text, gcs in (None, 0)


PX4 = AutopilotDialect(
    name="px4",
    mav_autopilot=mavlink2.MAV_AUTOPILOT_PX4,
    rate_mode="OFFBOARD",
    rate_mode_command=_set_mode(PX4_MAIN_MODE_OFFBOARD),
    mode_name=px4_mode_name,
    bytewise_params=True,
    hover_thrust_param="MPC_THR_HOVER",
    failsafe_params=("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "NAV_RCL_ACT"),
    describe_loss=_px4_loss,
)
ARDUPILOT = AutopilotDialect(
    name="ardupilot",
    mav_autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
    rate_mode="GUIDED_NOGPS",
    rate_mode_command=_set_mode(ARDUCOPTER_GUIDED_NOGPS),
    mode_name=arducopter_mode_name,
    bytewise_params=False,
    required_bits=(
        RequiredBits(
            "GUID_OPTIONS",
            ARDUCOPTER_GUID_OPTIONS_THRUST,
            "SET_ATTITUDE_TARGET's thrust is a thrust, not a climb rate",
        ),
    ),
    hover_thrust_param="MOT_THST_HOVER",
    failsafe_params=("GUID_TIMEOUT", "FS_GCS_ENABLE"),
    describe_loss=_ardupilot_loss,
)
DIALECTS = {d.name: d for d in (PX4, ARDUPILOT)}


def dialect_for(mav_autopilot: int) -> AutopilotDialect:
    """The dialect of a HEARTBEAT's autopilot field: ArduPilot's, else PX4's (the default: the
    generic MAVLink modes the companion needs are PX4's)."""
    return ARDUPILOT if mav_autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA else PX4
