"""Every MAVLink number the product relies on, in one place (wire contract: docs/wire-protocol.md).

System and component ids of the vehicle (autopilot, overhead camera, ground truth) and of the
companion, the SET_ATTITUDE_TARGET type-mask bits, PX4's and ArduCopter's custom-mode numbers
(and PX4's names; ArduCopter's are pymavlink's), and the force-arm and force-disarm magic. The
simulator, the companion's link and the tools all read them here.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2

# ----- who is who ---------------------------------------------------------------------------
VEHICLE_SYSTEM_ID = 1
AUTOPILOT_COMPONENT_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1  # 1
CAMERA_COMPONENT_ID = mavlink2.MAV_COMP_ID_CAMERA  # 100: the overhead camera's LANDING_TARGET
TRUTH_COMPONENT_ID = mavlink2.MAV_COMP_ID_USER1  # 25: the simulator's ground truth; the companion ignores it
COMPANION_SYSTEM_ID = 1
COMPANION_COMPONENT_ID = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
GCS_SYSTEM_ID = 255  # a ground station or monitoring tool
GCS_COMPONENT_ID = mavlink2.MAV_COMP_ID_MISSIONPLANNER  # 190

# ----- SET_ATTITUDE_TARGET type_mask ----------------------------------------------------------
TYPE_MASK_BODY_RATES_IGNORED = 0b0000_0111  # roll, pitch, yaw rate ignore bits
TYPE_MASK_THRUST_IGNORED = 0b0100_0000
TYPE_MASK_ATTITUDE_IGNORED = 0b1000_0000  # 128: body rates + thrust only (what the companion sends)

# ----- PX4 custom modes (HEARTBEAT custom_mode: main mode bits 16-23, sub mode bits 24-31) ----
PX4_MAIN_MODE_MANUAL = 1
PX4_MAIN_MODE_AUTO = 4
PX4_MAIN_MODE_OFFBOARD = 6
PX4_AUTO_SUB_MODE_TAKEOFF = 2
PX4_AUTO_SUB_MODE_LOITER = 3  # "Hold" in QGroundControl and MAVSDK
PX4_AUTO_SUB_MODE_LAND = 6
PX4_MAIN_MODES = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
PX4_AUTO_SUB_MODES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}
PX4_FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in the air

# ----- ArduCopter custom modes (HEARTBEAT custom_mode: the mode number itself) ----------------
ARDUCOPTER_STABILIZE = 0
ARDUCOPTER_GUIDED = 4
ARDUCOPTER_LOITER = 5
ARDUCOPTER_LAND = 9
ARDUCOPTER_GUIDED_NOGPS = 20
ARDUPILOT_FORCE_ARM_MAGIC = 2989  # ARM_DISARM param2 that skips ArduPilot's arming checks
ARDUPILOT_FORCE_DISARM_MAGIC = PX4_FORCE_DISARM_MAGIC  # ArduPilot uses PX4's number to force a disarm
ARDUCOPTER_GUID_OPTIONS_THRUST = 1 << 3  # GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT custom_mode of PX4 main mode ``main`` and sub mode ``sub``."""
    return (main << 16) | (sub << 24)


def px4_mode_name(custom_mode: int) -> str:
    """PX4's name of a HEARTBEAT custom_mode, e.g. "OFFBOARD" or "AUTO.LAND"."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = PX4_MAIN_MODES.get(main, f"MODE{main}")
    if main == PX4_MAIN_MODE_AUTO and sub:
        return f"{name}.{PX4_AUTO_SUB_MODES.get(sub, sub)}"
    return name
