"""The vehicle's parameter protocol on the wire (PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET:
each answered with PARAM_VALUE in the personality's encoding, a refusal's reason as a STATUSTEXT),
and MAVFTP's NAK: the simulator has no MAVFTP, so a client's parameter download over it (MAVProxy's
first try) is refused at once and falls back to the parameter protocol."""

from __future__ import annotations

from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.autopilots import AutopilotDialect
from sim_vehicle.autopilot import Notice, Severity
from sim_vehicle.link import PacketCounters, Source
from sim_vehicle.params import Param, ParamTable

FTP_OPCODE_NAK = 129  # MAVFTP's NAK; its first data byte is the error
FTP_ERROR_UNKNOWN_COMMAND = 7

Send = Callable[[Source, mavlink2.MAVLink_message], None]


class ParameterService:
    """Answers the parameter messages and MAVFTP's requests from ``source`` (the autopilot), through
    ``send``, in the encoding of ``dialect()`` (the vehicle's personality's, as it is now);
    ``announce`` says why a request was refused."""

    def __init__(
        self,
        params: ParamTable,
        dialect: Callable[[], AutopilotDialect],
        source: Source,
        send: Send,
        announce: Callable[[Notice], None],
        counters: PacketCounters,
    ) -> None:
        self.params, self.dialect, self.source = params, dialect, source
        self._send, self._announce, self._counters = send, announce, counters

    def on_request_list(self, msg: mavlink2.MAVLink_message) -> None:
        for index, param in enumerate(self.params.params):
            self._send_param(index, param)

    def on_request_read(self, msg: mavlink2.MAVLink_message) -> None:
        found = self.params.lookup(msg.param_id, msg.param_index)
        if found is None:
            self._announce(
                Notice(Severity.WARNING, f"no parameter {msg.param_id!r} / index {msg.param_index}")
            )
            return
        self._send_param(*found)

    def on_set(self, msg: mavlink2.MAVLink_message) -> None:
        found = self.params.lookup(msg.param_id, -1)
        if found is None:
            self._announce(Notice(Severity.WARNING, f"PARAM_SET: no parameter {msg.param_id!r}"))
            return
        outcome = found[1].set_from_wire(msg.param_value, msg.param_type, self.dialect())
        if not outcome.accepted:
            self._counters.invalid_field += 1
            self._announce(Notice(Severity.WARNING, outcome.reason))
        self._send_param(*found)  # the value now in force, as the parameter protocol acknowledges

    def on_file_transfer(self, msg: mavlink2.MAVLink_message) -> None:
        """FILE_TRANSFER_PROTOCOL: every request gets a NAK with UnknownCommand."""
        self._counters.unhandled += 1
        payload = bytes(msg.payload)
        if len(payload) < 12 or msg.target_network != 0:
            return
        seq, session, opcode = int.from_bytes(payload[0:2], "little"), payload[2], payload[3]
        nak = (
            ((seq + 1) & 0xFFFF).to_bytes(2, "little")
            + bytes([session, FTP_OPCODE_NAK, 1, opcode, 0, 0])
            + bytes(4)
            + bytes([FTP_ERROR_UNKNOWN_COMMAND])
        )
        mav = self.source.mav
        reply = mav.file_transfer_protocol_encode(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(nak.ljust(251, b"\0"))
        )
        self._send(self.source, reply)

    def _send_param(self, index: int, param: Param) -> None:
        name, value = param.name.encode("ascii"), param.wire_value(self.dialect())
        reply = self.source.mav.param_value_encode(name, value, param.param_type, len(self.params), index)
        self._send(self.source, reply)
