"""The vehicle's MAVLink parameters (PARAM_REQUEST_LIST / _READ, PARAM_SET), as PX4 encodes them.

COM_OF_LOSS_T   offboard loss timeout (s), PX4's name, 0.05..60, default 0.5 (REAL32)
COM_OBL_RC_ACT  offboard loss action, PX4's name and values: 0 position (here: hold), 4 land
                (default here; PX4's is 0), 5 hold (INT32)
MIS_TAKEOFF_ALT MAV_CMD_NAV_TAKEOFF's altitude when the command gives none (m), 0.2..10, default 1 (REAL32)
SIM_NOISE_SCALE motion and sensor noise factor of the paper's "realistic" level, 0..100 (REAL32)

An INT32 parameter travels in PARAM_VALUE's and PARAM_SET's float field byte for byte (PX4's
"bytewise" encoding, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, which MAVSDK, QGroundControl
and pymavlink decode for a PX4 autopilot).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.autopilot import ACCEPTED, Outcome


def int32_as_float(value: int) -> float:
    """The float whose four bytes are the int32 ``value`` (bytewise encoding)."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def float_as_int32(value: float) -> int:
    """The int32 in the four bytes of the float ``value`` (bytewise decoding)."""
    return struct.unpack("<i", struct.pack("<f", value))[0]


@dataclass(frozen=True)
class Param:
    name: str
    get: Callable[[], float]
    apply: Callable[[float], None]
    lo: float
    hi: float
    param_type: int = mavlink2.MAV_PARAM_TYPE_REAL32
    allowed: tuple[int, ...] | None = None  # an INT32 parameter's values, if not every one in [lo, hi]

    def set(self, value: float) -> Outcome:
        if not (math.isfinite(value) and self.lo <= value <= self.hi):
            return Outcome(False, f"{self.name} must be in [{self.lo:g}, {self.hi:g}], got {value:g}")
        if self.allowed is not None and value not in self.allowed:
            values = ", ".join(str(v) for v in self.allowed)
            return Outcome(False, f"{self.name} must be one of {values}, got {value:g}")
        self.apply(value)
        return ACCEPTED

    def wire_value(self) -> float:
        """PARAM_VALUE's param_value: the value, or an INT32's bytes."""
        value = self.get()
        if self.param_type == mavlink2.MAV_PARAM_TYPE_INT32:
            return int32_as_float(int(value))
        return float(value)

    def set_from_wire(self, param_value: float, param_type: int) -> Outcome:
        """PARAM_SET: decode ``param_value`` as its sender typed it, then :meth:`set`."""
        if param_type != self.param_type:
            return Outcome(False, f"{self.name} is {_TYPE_NAMES.get(self.param_type)}, got type {param_type}")
        if param_type == mavlink2.MAV_PARAM_TYPE_INT32:
            return self.set(float(float_as_int32(param_value)))
        return self.set(param_value)


_TYPE_NAMES = {mavlink2.MAV_PARAM_TYPE_REAL32: "REAL32", mavlink2.MAV_PARAM_TYPE_INT32: "INT32"}


class ParamTable:
    """Parameters by name and by index, in a fixed order."""

    def __init__(self, params: list[Param]) -> None:
        self.params = params
        self._by_name = {p.name: p for p in params}

    def __len__(self) -> int:
        return len(self.params)

    def lookup(self, name: str, index: int) -> tuple[int, Param] | None:
        """A parameter by name, or by index when index >= 0 (PARAM_REQUEST_READ's rule)."""
        if index >= 0:
            return (index, self.params[index]) if index < len(self.params) else None
        param = self._by_name.get(name)
        return None if param is None else (self.params.index(param), param)
