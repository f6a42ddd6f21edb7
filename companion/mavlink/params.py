"""The companion's own parameters on the MAVLink parameter protocol (wire contract:
docs/wire-protocol.md, "The companion's parameters").

A ground station lists them from the companion's component (system 1, component 191) as it lists
an autopilot's: PARAM_REQUEST_LIST (to component 191, or to every component: 0) is answered with
one PARAM_VALUE each, PARAM_REQUEST_READ (by name, or by index) with that one, PARAM_SET with the
value in force. They say how the companion is set up and are all read-only (it is configured when
it starts; a mission sets its p_bar): a PARAM_SET is answered with the unchanged value and counted
as refused. A name the companion does not have is not answered (the protocol's way).

Every value travels as MAV_PARAM_TYPE_REAL32, the enumerations and ids as floats of exact integers:
how an integer type rides in PARAM_VALUE's float (bytewise as PX4, C cast as ArduPilot) is a
capability ground stations take from the autopilot, and the companion sits beside either. The
airframe, a name, is an index into ``AIRFRAMES`` (-1: an airframe file of the operator's own).

No sockets here: ``CompanionParams.answer`` turns a request into the PARAM_VALUEs to send.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.ids import COMPANION_COMPONENT_ID, COMPANION_SYSTEM_ID
from companion.mavlink.measurements import ESTIMATES

# LQGO_AIRFRAME's values, in this order for good (a new airframe is appended): the shipped airframes
AIRFRAMES = ("paper", "hummingbird")
NO_MISSION_P_BAR = -1.0  # LQGO_P_BAR before a mission is accepted
REQUESTS = ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET")
REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamReply:
    """One PARAM_VALUE to send: name, value, and its place in the list."""

    name: str
    value: float
    count: int
    index: int

    @property
    def fields(self) -> tuple[bytes, float, int, int, int]:
        """PARAM_VALUE's fields (param_id, param_value, param_type, param_count, param_index)."""
        return self.name.encode("ascii"), self.value, REAL32, self.count, self.index


def airframe_index(name_or_path: str) -> int:
    """LQGO_AIRFRAME of ``--airframe``: the shipped airframe's index in AIRFRAMES, else -1."""
    return AIRFRAMES.index(name_or_path) if name_or_path in AIRFRAMES else -1


class CompanionParams:
    """The companion's parameter table, sorted by name (the indices of PARAM_VALUE)."""

    def __init__(self, *, airframe: str, estimate: str, vehicle_id: int, signing: bool) -> None:
        self._values = {
            "LQGO_AIRFRAME": float(airframe_index(airframe)),
            "LQGO_ESTIMATE": float(ESTIMATES.index(estimate)),
            "LQGO_P_BAR": NO_MISSION_P_BAR,
            "LQGO_SIGNING": float(signing),
            "LQGO_VEHICLE_ID": float(vehicle_id),
        }
        self._names = sorted(self._values)

    @property
    def values(self) -> dict[str, float]:
        return dict(self._values)

    def show_p_bar(self, p_bar: float | None) -> None:
        """LQGO_P_BAR is the flying (or newest started) mission's collision-probability bound;
        None keeps the last one."""
        if p_bar is not None and math.isfinite(p_bar):
            self._values["LQGO_P_BAR"] = float(p_bar)

    def answer(self, msg: mavlink2.MAVLink_message) -> tuple[list[ParamReply], bool] | None:
        """The PARAM_VALUEs that answer ``msg`` and whether it was refused (a PARAM_SET: every one
        is read-only); None if ``msg`` is not a parameter request for the companion."""
        kind = msg.get_type()
        if kind not in REQUESTS or msg.target_system not in (0, COMPANION_SYSTEM_ID):
            return None
        broadcast_ok = kind != "PARAM_SET"
        if msg.target_component != COMPANION_COMPONENT_ID and not (
            broadcast_ok and msg.target_component == 0
        ):
            return None
        if kind == "PARAM_REQUEST_LIST":
            return [self._reply(i) for i in range(len(self._names))], False
        index = self._index_of(msg)
        if index is None:
            return [], kind == "PARAM_SET"
        return [self._reply(index)], kind == "PARAM_SET"

    def _index_of(self, msg: mavlink2.MAVLink_message) -> int | None:
        """The parameter a READ or SET names (READ: by index when param_index is not -1)."""
        if msg.get_type() == "PARAM_REQUEST_READ" and msg.param_index != -1:
            return msg.param_index if 0 <= msg.param_index < len(self._names) else None
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else ""
        return self._names.index(name) if name in self._values else None

    def _reply(self, index: int) -> ParamReply:
        name = self._names[index]
        return ParamReply(name, self._values[name], len(self._names), index)
