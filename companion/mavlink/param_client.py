"""The autopilot's parameters as the companion reads and sets them before it flies.

At start (never in the control cycle) the daemon reads the autopilot's hover thrust and failsafe
parameters (``read_params``: one PARAM_REQUEST_READ each, all at once) and sets the bits it needs
(``ensure_bits``: ArduPilot's GUID_OPTIONS thrust bit). These wait for their PARAM_VALUE; every
other item received meanwhile is kept for the link's next ``poll``. Integers are decoded by the
autopilot's dialect (PX4 bytewise, ArduPilot C cast: companion.mavlink.autopilots).
"""

from __future__ import annotations

from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.autopilots import AutopilotDialect
from companion.mavlink.connection import LinkTimeout
from companion.mavlink.ids import AUTOPILOT_COMPONENT_ID
from companion.mavlink.measurements import Item, ParamValue


class ParamRejected(RuntimeError):
    """The vehicle would not take a parameter the companion needs (the message says which, and why)."""


class AutopilotParams:
    """Reads and sets the parameters of the autopilot (system ``system_id``, component 1) through
    ``mav`` (the link's encoder); ``receive(timeout_s)`` gives the link's decoded items, ``keep``
    queues one for its next poll. Each request is resent every ``timeout_s``, ``retries`` times."""

    def __init__(
        self,
        mav: mavlink2.MAVLink,
        receive: Callable[[float], list[Item]],
        keep: Callable[[Item], None],
        clock_ns: Callable[[], int],
        system_id: int,
        timeout_s: float,
        retries: int,
        where: str,
    ) -> None:
        self._mav, self._receive, self._keep, self._clock_ns = mav, receive, keep, clock_ns
        self._target = (system_id, AUTOPILOT_COMPONENT_ID)
        self.timeout_s, self.retries, self.where = timeout_s, retries, where

    def read_many(
        self, names: tuple[str, ...], dialect: AutopilotDialect, timeout_s: float
    ) -> dict[str, float]:
        """The values of the parameters ``names`` the vehicle answers within ``timeout_s`` (all asked
        at once); those it does not know are left out."""
        for name in names:
            self._mav.param_request_read_send(*self._target, name.encode("ascii"), -1)
        values: dict[str, float] = {}
        deadline_ns = self._clock_ns() + int(timeout_s * 1e9)
        while len(values) < len(names) and (remaining_s := (deadline_ns - self._clock_ns()) * 1e-9) > 0:
            for item in self._receive(remaining_s):
                if isinstance(item, ParamValue) and item.name in names:
                    real = item.param_type == mavlink2.MAV_PARAM_TYPE_REAL32
                    values[item.name] = item.wire_value if real else dialect.param_from_wire(item.wire_value)
                else:
                    self._keep(item)
        return values

    def read(self, name: str) -> ParamValue:
        """PARAM_REQUEST_READ ``name``; its PARAM_VALUE (LinkTimeout if none)."""
        return self._answer(
            name, lambda: self._mav.param_request_read_send(*self._target, name.encode("ascii"), -1)
        )

    def set(self, name: str, wire_value: float, param_type: int) -> ParamValue:
        """PARAM_SET ``name``; the PARAM_VALUE that answers it: the value now in force."""
        encoded = name.encode("ascii")
        return self._answer(
            name, lambda: self._mav.param_set_send(*self._target, encoded, wire_value, param_type)
        )

    def ensure_bits(self, dialect: AutopilotDialect) -> list[str]:
        """Set the bits the autopilot needs before flying (``AutopilotDialect.required_bits``),
        keeping its other bits; what was changed, as "NAME old -> new". ParamRejected if the vehicle
        keeps a value without them, LinkTimeout if it does not answer."""
        changed = []
        for required in dialect.required_bits:
            param = self.read(required.name)
            old = dialect.param_from_wire(param.wire_value)
            if old & required.bits == required.bits:
                continue
            new = old | required.bits
            kept_wire = self.set(required.name, dialect.param_to_wire(new), param.param_type).wire_value
            kept = dialect.param_from_wire(kept_wire)
            if kept & required.bits != required.bits:
                raise ParamRejected(
                    f"{required.name} stays {kept} without bits {required.bits}: {required.why}"
                )
            changed.append(f"{required.name} {old} -> {kept}")
        return changed

    def _answer(self, name: str, send: Callable[[], None]) -> ParamValue:
        """``send()`` until the PARAM_VALUE of ``name`` comes, waiting ``timeout_s`` an attempt."""
        attempts = self.retries + 1
        for _ in range(attempts):
            send()
            deadline_ns = self._clock_ns() + int(self.timeout_s * 1e9)
            while (remaining_s := (deadline_ns - self._clock_ns()) * 1e-9) > 0:
                for item in self._receive(remaining_s):
                    if isinstance(item, ParamValue) and item.name == name:
                        return item
                    self._keep(item)
        raise LinkTimeout(
            f"no PARAM_VALUE for {name} from the vehicle at {self.where} after {attempts} attempts of "
            f"{self.timeout_s:g} s"
        )
