"""The simulated autopilot's modes: PX4's custom modes (:class:`FlightMode`, main and sub-mode)
and ArduCopter's by number (:class:`ArduCopterMode`), each with its name as the autopilot says it,
and the behaviour it flies (:class:`Behaviour`), which is what :mod:`sim_vehicle.autopilot` acts on."""

from __future__ import annotations

import enum
from typing import Union

from companion.mavlink.autopilots import arducopter_mode_name
from companion.mavlink.ids import (
    ARDUCOPTER_GUIDED,
    ARDUCOPTER_GUIDED_NOGPS,
    ARDUCOPTER_LAND,
    ARDUCOPTER_LOITER,
    ARDUCOPTER_STABILIZE,
    PX4_AUTO_SUB_MODE_LAND,
    PX4_AUTO_SUB_MODE_LOITER,
    PX4_AUTO_SUB_MODE_TAKEOFF,
    PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_MANUAL,
    PX4_MAIN_MODE_OFFBOARD,
    px4_custom_mode,
    px4_mode_name,
)


class Behaviour(enum.Enum):
    """What a mode flies; each personality's modes map onto these."""

    IDLE = "idle"  # on the floor, motors idle (the sim has no RC: no flying by hand)
    RATES = "rates"  # the companion's SET_ATTITUDE_TARGET body rates + thrust
    HOLD = "hold"  # hold a position and heading on the vehicle's estimate (and take off)
    LAND = "land"  # brake, descend, disarm on touchdown


class FlightMode(enum.Enum):
    """PX4 custom modes as (main mode, sub-mode)."""

    MANUAL = (PX4_MAIN_MODE_MANUAL, 0)
    OFFBOARD = (PX4_MAIN_MODE_OFFBOARD, 0)
    AUTO_TAKEOFF = (PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_TAKEOFF)
    AUTO_LOITER = (PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_LOITER)
    AUTO_LAND = (PX4_MAIN_MODE_AUTO, PX4_AUTO_SUB_MODE_LAND)

    @property
    def behaviour(self) -> Behaviour:
        return _PX4_BEHAVIOURS[self]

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


_PX4_BEHAVIOURS = {
    FlightMode.MANUAL: Behaviour.IDLE,
    FlightMode.OFFBOARD: Behaviour.RATES,
    FlightMode.AUTO_TAKEOFF: Behaviour.HOLD,
    FlightMode.AUTO_LOITER: Behaviour.HOLD,
    FlightMode.AUTO_LAND: Behaviour.LAND,
}


class ArduCopterMode(enum.IntEnum):
    """The ArduCopter modes the simulator flies, by their custom_mode number."""

    STABILIZE = ARDUCOPTER_STABILIZE
    GUIDED = ARDUCOPTER_GUIDED
    LOITER = ARDUCOPTER_LOITER
    LAND = ARDUCOPTER_LAND
    GUIDED_NOGPS = ARDUCOPTER_GUIDED_NOGPS

    @property
    def behaviour(self) -> Behaviour:
        return _ARDUCOPTER_BEHAVIOURS[self]

    @property
    def automatic(self) -> bool:
        """The autopilot flies on its own estimate (GUIDED, LOITER, LAND)."""
        return self.behaviour in (Behaviour.HOLD, Behaviour.LAND)

    @property
    def custom_mode(self) -> int:
        return int(self)

    @property
    def label(self) -> str:
        return arducopter_mode_name(int(self))


_ARDUCOPTER_BEHAVIOURS = {
    ArduCopterMode.STABILIZE: Behaviour.IDLE,
    ArduCopterMode.GUIDED: Behaviour.HOLD,
    ArduCopterMode.LOITER: Behaviour.HOLD,
    ArduCopterMode.LAND: Behaviour.LAND,
    ArduCopterMode.GUIDED_NOGPS: Behaviour.RATES,
}
Mode = Union[FlightMode, ArduCopterMode]
