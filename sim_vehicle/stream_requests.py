"""What a client asks of the vehicle's streams: SET_MESSAGE_INTERVAL and GET_MESSAGE_INTERVAL
(MAVLink's commands, a refusal said in the ACK's STATUSTEXT) and REQUEST_DATA_STREAM (ArduPilot's
older request by group, unacknowledged), within what the simulator streams
(:mod:`sim_vehicle.streams`) and what the personality never sends."""

from __future__ import annotations

import math
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.autopilot import ACCEPTED, Outcome
from sim_vehicle.link import PacketCounters, Source
from sim_vehicle.streams import DATA_STREAM_GROUPS, Stream


class StreamRequests:
    """The streams' rates as clients set and read them. ``never_sends()``: what the vehicle's
    personality (as it is now) never sends; ``now_of(stream)``: the stream's own clock now
    (vehicle or wall time); ``turned_on(ids)``: the streams a request turned on."""

    def __init__(
        self,
        streams: dict[int, Stream],
        never_sends: Callable[[], frozenset[int]],
        now_of: Callable[[Stream], float],
        source: Source,
        send: Callable[[Source, mavlink2.MAVLink_message], None],
        counters: PacketCounters,
        turned_on: Callable[[set[int]], None],
    ) -> None:
        self.streams, self.never_sends, self._now_of = streams, never_sends, now_of
        self.source, self._send, self._counters, self._turned_on = source, send, counters, turned_on

    def set_message_interval(self, msg: mavlink2.MAVLink_message) -> Outcome:
        stream = self._stream_of(msg.param1)
        if stream is None or stream.msg_id in self.never_sends():
            return Outcome(False, f"SET_MESSAGE_INTERVAL: {msg.param1:g} not streamed")
        if not math.isfinite(msg.param2):
            self._counters.invalid_field += 1
            return Outcome(False, "SET_MESSAGE_INTERVAL: bad interval")
        was_on = stream.interval_s is not None
        outcome = stream.set_interval(msg.param2, self._now_of(stream))
        if not was_on and stream.interval_s is not None:
            self._turned_on({stream.msg_id})
        return outcome

    def get_message_interval(self, msg: mavlink2.MAVLink_message) -> Outcome:
        stream = self._stream_of(msg.param1)
        if stream is None:
            return Outcome(False, f"GET_MESSAGE_INTERVAL: {msg.param1:g} not streamed")
        self._send(self.source, self.source.mav.message_interval_encode(stream.msg_id, stream.interval_us))
        return ACCEPTED

    def on_request_data_stream(self, msg: mavlink2.MAVLink_message) -> None:
        """REQUEST_DATA_STREAM (66; no ACK): a group's messages at ``req_message_rate`` Hz
        (start_stop 0: off), as far as the simulator streams them."""
        if msg.req_stream_id == mavlink2.MAV_DATA_STREAM_ALL:
            ids = [i for group in DATA_STREAM_GROUPS.values() for i in group]
        else:
            ids = list(DATA_STREAM_GROUPS.get(msg.req_stream_id, ()))
        on = msg.start_stop and msg.req_message_rate > 0
        enabled = {i for i in ids if self.streams[i].interval_s is None} if on else set()
        for msg_id in ids:
            stream = self.streams[msg_id]
            interval_us = max(1e6 / msg.req_message_rate, 1e6 * stream.min_interval_s) if on else -1
            stream.set_interval(interval_us, self._now_of(stream))
        self._turned_on(enabled)

    def _stream_of(self, msg_id: float) -> Stream | None:
        return self.streams.get(int(msg_id)) if math.isfinite(msg_id) else None
