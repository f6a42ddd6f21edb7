"""The vehicle's MAVLink parameters (PARAM_REQUEST_LIST / _READ, PARAM_SET), in the encoding of
its personality (the parameters themselves: :mod:`sim_vehicle.personality`).

PX4 sends an integer parameter in PARAM_VALUE's and PARAM_SET's float field byte for byte (its
"bytewise" encoding, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, which MAVSDK, QGroundControl
and pymavlink decode for a PX4 autopilot); ArduPilot casts it to float (PARAM_ENCODE_C_CAST).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.autopilots import AutopilotDialect
from sim_vehicle.autopilot import ACCEPTED, Outcome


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

    @property
    def integer(self) -> bool:
        return self.param_type != mavlink2.MAV_PARAM_TYPE_REAL32

    def wire_value(self, dialect: AutopilotDialect) -> float:
        """PARAM_VALUE's param_value: the value, an integer in the dialect's encoding."""
        value = self.get()
        return dialect.param_to_wire(int(value)) if self.integer else float(value)

    def set_from_wire(self, param_value: float, param_type: int, dialect: AutopilotDialect) -> Outcome:
        """PARAM_SET: decode ``param_value``, then :meth:`set`. PX4 (bytewise) takes only the
        parameter's own type; ArduPilot casts whatever float it gets to the parameter's type."""
        if dialect.bytewise_params and param_type != self.param_type:
            return Outcome(False, f"{self.name} is {_TYPE_NAMES.get(self.param_type)}, got type {param_type}")
        if not self.integer:
            return self.set(param_value)
        if dialect.bytewise_params:
            return self.set(float(dialect.param_from_wire(param_value)))
        return self.set(float(round(param_value)) if math.isfinite(param_value) else param_value)


_TYPE_NAMES = {
    mavlink2.MAV_PARAM_TYPE_REAL32: "REAL32",
    mavlink2.MAV_PARAM_TYPE_INT32: "INT32",
    mavlink2.MAV_PARAM_TYPE_INT16: "INT16",
    mavlink2.MAV_PARAM_TYPE_INT8: "INT8",
}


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
