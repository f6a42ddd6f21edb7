"""The vehicle's connection as the link uses it: the transport, its counters and the tlog.

Every datagram sent and received (on a byte stream: every parsed frame) is appended to an
optional tlog (MAVProxy's format: 8-byte big-endian microseconds since the epoch, then the raw
bytes), which mavlogdump.py reads. A tlog that cannot be written (a full disk) is counted, never
raised: the flight goes on without it.
"""

from __future__ import annotations

import logging
import select
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from companion.mavlink.transport import Endpoint, open_transport

_log = logging.getLogger("companion.link")


class LinkTimeout(TimeoutError):
    """The vehicle did not answer in time; the message names the endpoint and what was missing."""


@dataclass
class LinkCounters:
    datagrams_received: int = 0
    datagrams_sent: int = 0
    messages_accepted: int = 0
    malformed: int = 0  # bad prefix, bad CRC, unknown id, truncated frame
    non_finite: int = 0  # NaN or inf in a field the companion uses
    ignored: int = 0  # other system or component, or a message type not used
    stale: int = 0  # a measurement not newer than the last of its stream (repeated or replayed)
    time_jump: int = 0  # a measurement too far ahead of its stream's last (LinkConfig.max_time_jump_s)
    reboots: int = 0  # vehicle time went back for good: the stamps restarted (VehicleReboot delivered)
    other_address: int = 0  # a datagram from another address than the vehicle's
    unsigned: int = 0  # signing on: a frame without a signature
    bad_signature: int = 0  # signing on: a signature that does not verify (wrong key, altered frame)
    replayed: int = 0  # signing on: a verified frame whose signing timestamp is not after its stream's last
    future: int = 0  # signing on: a verified frame over a minute ahead of this side's clock (never adopted)
    tlog_errors: int = 0  # tlog writes that failed (a full disk): the flight goes on without them
    statustext_dropped: int = 0  # the companion's STATUSTEXTs over the rate limit
    param_requests: int = 0  # PARAM_REQUEST_LIST / _READ / PARAM_SET for the companion's own parameters
    param_refused: int = 0  # of them: a PARAM_SET of a read-only one, or a name the companion has not


class Tlog:
    """A MAVLink telemetry log (MAVProxy's format: each frame after its 8-byte big-endian UNIX time
    in microseconds) of at most ``max_bytes``: a full file becomes ``PATH.1`` (replacing the one
    before) and a new one starts, so a companion that runs for weeks never fills its disk."""

    def __init__(self, path: Path, max_bytes: int) -> None:
        self.path, self.max_bytes = Path(path), max_bytes
        self._file: BinaryIO = open(self.path, "wb")
        self._size = 0

    def write(self, frame: bytes) -> None:
        record = struct.pack(">Q", time.time_ns() // 1000) + frame
        if self._size + len(record) > self.max_bytes and self._size > 0:
            self._file.close()
            self.path.replace(self.path.with_name(self.path.name + ".1"))
            self._file, self._size = open(self.path, "wb"), 0
        self._file.write(record)
        self._size += len(record)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        self._file.close()


class Connection:
    """The vehicle's connection (:mod:`companion.mavlink.transport`), its counters and the tlog of
    every datagram (or, on a byte stream, every parsed frame) both ways."""

    def __init__(
        self, endpoint: Endpoint, counters: LinkCounters, tlog_path: Path | None, tlog_max_bytes: int
    ) -> None:
        self.endpoint = endpoint
        self._transport = open_transport(endpoint)
        self.stream = self._transport.stream
        self._counters = counters
        self._tlog = Tlog(tlog_path, tlog_max_bytes) if tlog_path else None

    @property
    def local_address(self) -> tuple[str, int]:
        """The local (host, port) of a UDP connection."""
        return self._transport.local_address  # type: ignore[attr-defined]

    def write(self, frame: bytes) -> None:
        """Send one frame (pymavlink's encoder calls this as its file)."""
        self._transport.send(frame)
        self._counters.datagrams_sent += 1
        self.record(frame)

    def receive(self, timeout_s: float) -> list[bytes]:
        """Wait up to ``timeout_s`` for data from the vehicle, then return all that is queued
        (datagrams, or chunks of a byte stream)."""
        if not select.select([self._transport], [], [], max(timeout_s, 0.0))[0]:
            return []
        foreign = self._transport.foreign
        chunks = self._transport.receive()
        self._counters.other_address += self._transport.foreign - foreign
        self._counters.datagrams_received += len(chunks)
        return chunks

    @property
    def peer(self) -> tuple[str, int] | None:
        """The vehicle's address as the connection knows it (udpin: None until one is adopted)."""
        return getattr(self._transport, "peer", ())

    def strangers(self) -> list[tuple[bytes, tuple[str, int]]]:
        """udpin: the datagrams of senders not adopted (kept unread), with their senders."""
        take = getattr(self._transport, "take_strangers", None)
        return take() if take is not None else []

    def adopt(self, sender: tuple[str, int]) -> None:
        self._transport.adopt(sender)  # type: ignore[attr-defined]

    def record(self, frame: bytes) -> None:
        if self._tlog is not None:
            try:
                self._tlog.write(frame)
            except OSError as exc:  # a full disk costs the log, never the flight
                self._counters.tlog_errors += 1
                if self._counters.tlog_errors == 1:
                    _log.warning("link: the tlog cannot be written (%s); the flight goes on", exc)

    def flush(self) -> None:
        if self._tlog is not None:
            try:
                self._tlog.flush()
            except OSError:
                self._counters.tlog_errors += 1

    def close(self) -> None:
        self._transport.close()
        if self._tlog is not None:
            try:
                self._tlog.close()
            except OSError:  # what could not be flushed is lost with the log, not the close
                self._counters.tlog_errors += 1
            self._tlog = None
