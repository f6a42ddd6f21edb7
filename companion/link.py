"""The companion's MAVLink 2 UDP link to the vehicle (wire contract: docs/wire-protocol.md).

The companion is system 1, component 191 (MAV_COMP_ID_ONBOARD_COMPUTER); it sends first and keeps
sending (HEARTBEAT at 1 Hz, TIMESYNC requests), because the vehicle streams only to addresses
heard from in the last 5 s. Accepted: the autopilot (system 1, component 1: HEARTBEAT, ATTITUDE,
HIGHRES_IMU, COMMAND_ACK, STATUSTEXT, SYS_STATUS, TIMESYNC, PARAM_VALUE, and ODOMETRY when asked
for) and the overhead camera (system 1, component 100: LANDING_TARGET). Everything else (other
systems, other components such as a ground-truth monitor stream, malformed bytes, bad CRCs,
NaN/inf fields) is dropped and counted.

Measurements are delivered in the paper's frames (world ENU, body FLU, SI units, field in gauss),
converted only by ``companion.frames``; each has ``observation()`` -> (z values, component
indices) for ``EKF.update``. Every datagram sent and received is appended to an optional tlog
(8-byte big-endian microseconds since the epoch, then the raw bytes), which mavlogdump.py reads.

MAVLink 2 signing (``LinkConfig.signing_key``, :mod:`companion.mavlink.signing`): all outgoing frames
are packed by the one encoder ``VehicleLink._mav`` and all incoming bytes go through the parser
from ``VehicleLink._new_parser``; both share one ``SigningState``. With a key the companion signs
everything it sends and accepts only frames from the vehicle signed with that key, with
timestamps increasing per stream: unsigned, badly signed and replayed frames are dropped and
counted (``LinkCounters.unsigned`` / ``bad_signature`` / ``replayed``), so a forged HEARTBEAT or
camera frame cannot steer the companion either.
"""

from __future__ import annotations

import logging
import math
import select
import struct
import time
from collections import deque
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any, BinaryIO, Callable

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink import odometry, streams
from companion.mavlink.autopilots import ARM_COMMAND, DISARM_COMMAND, PX4, AutopilotDialect
from companion.mavlink.ids import (
    AUTOPILOT_COMPONENT_ID,
    CAMERA_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    COMPANION_SYSTEM_ID,
    VEHICLE_SYSTEM_ID,
)
from companion.mavlink.measurements import (  # noqa: F401 (re-exported: what the link delivers)
    AttitudeReport,
    CameraMeasurement,
    CommandAck,
    CommandResult,
    ImuMeasurement,
    Item,
    LandedState,
    NonFiniteField,
    ParamValue,
    StatusText,
    Streams,
    VehicleReboot,
    VehicleStatus,
    attitude_of,
    camera_of,
    enum_name,
    imu_of,
    status_of,
)
from companion.mavlink.odometry import OdometryError, OdometryEstimate
from companion.mavlink.setpoint import set_attitude_target, wire_setpoint
from companion.mavlink.signing import SigningMAVLink, SigningState, count_rejection
from companion.mavlink.stamps import StampFilter
from companion.mavlink.transport import Endpoint, open_transport, parse_endpoint

Array = NDArray[np.float64]
_log = logging.getLogger(__name__)


class _Quaternion:
    """A key for the ATTITUDE_QUATERNION stream, which the link keeps for itself (no item)."""


class LinkTimeout(TimeoutError):
    """The vehicle did not answer in time; the message names the endpoint and what was missing."""


class ParamRejected(RuntimeError):
    """The vehicle would not take a parameter the companion needs (the message says which, and why)."""


class CommandRejected(RuntimeError):
    """The vehicle answered a command with a MAV_RESULT other than ACCEPTED (as MAVSDK's
    plugins raise on a denied action); ``command`` is the MAV_CMD, ``result`` the MAV_RESULT."""

    def __init__(self, command: int, result: int) -> None:
        super().__init__(command, result)
        self.command = command
        self.result = result

    def __str__(self) -> str:
        command, result = enum_name("MAV_CMD", self.command), enum_name("MAV_RESULT", self.result)
        return f"the vehicle refused {command}: {result}"


@dataclass(frozen=True)
class LinkConfig:
    vehicle_host: str = "127.0.0.1"
    vehicle_port: int = 14560
    # the connection (companion.mavlink.transport): udpout, udpin, tcp or serial; None: udpout to
    # vehicle_host:vehicle_port (the default and --vehicle-host/--vehicle-port)
    vehicle: str | None = None
    heartbeat_period_s: float = 1.0
    timesync_period_s: float = 1.0
    timesync_gain: float = 0.1  # exponential filter gain of the clock offset
    timesync_max_rtt_s: float = 0.05  # round trips slower than this are not used
    command_timeout_s: float = 0.5  # per attempt
    command_retries: int = 3  # attempts after the first
    # The vehicle's clock. A measurement more than max_time_jump_s ahead of the newest stamp of any
    # stream is dropped (``time_jump``): one frame with a huge timestamp must not make every later one stale.
    # Vehicle time more than reboot_backstep_s behind its stream's last is a reboot once
    # clock_confirm_frames measurements in a row say so (one replayed old frame is only stale); a
    # forward jump that many frames in a row confirm is the vehicle's new time. Both restart the stamps.
    max_time_jump_s: float = 2.0
    reboot_backstep_s: float = 1.0
    clock_confirm_frames: int = 3
    tlog_path: Path | None = None
    tlog_max_bytes: int = 256 * 2**20  # then the tlog rotates: the full one becomes FILE.1 (one kept)
    signing_key: bytes | None = field(default=None, repr=False)  # 32 bytes: sign and verify everything
    # what the companion flies on (companion.mavlink.measurements.ESTIMATES): "camera" (the
    # autopilot's estimate is ignored, and costs nothing), "odometry" (ODOMETRY), "autopilot" (PX4's
    # ODOMETRY; ArduPilot's LOCAL_POSITION_NED with its ATTITUDE_QUATERNION)
    estimate: str = "camera"
    vehicle_system_id: int = VEHICLE_SYSTEM_ID  # the vehicle's MAVLink system (a fleet's vehicle k: k)
    # where the autopilot's local origin (its home: ODOMETRY's x = y = z = 0) is in the mission's world
    # (m, ENU; the axes are the same, east north up): the frame change from the autopilot's frame to
    # the lab's (``--origin``)
    origin_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # udpin: a vehicle silent this long (wall s) may be found at a new address (its source port changed)
    readopt_after_s: float = 1.0
    statustext_per_s: float = 2.0  # the companion's STATUSTEXTs to the ground station, at most
    imu_rate_hz: float = 60.0  # HIGHRES_IMU's rate to ask for, where it is not sent unasked (the model's)

    @property
    def endpoint(self) -> Endpoint:
        """The vehicle's connection; EndpointError for a ``vehicle`` string that names none."""
        if self.vehicle is not None:
            return parse_endpoint(self.vehicle)
        return Endpoint("udpout", self.vehicle_host, self.vehicle_port)


@dataclass
class _Outstanding:
    """A command sent with ``start_command`` whose final ACK has not come yet."""

    params: list[float]
    confirmation: int  # the attempt now under way (COMMAND_LONG's confirmation field)
    deadline_ns: int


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


# ----- transport ----------------------------------------------------------------------------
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


class _Connection:
    """The vehicle's connection (:mod:`companion.mavlink.transport`), its counters and the tlog of
    every datagram (or, on a byte stream, every parsed frame) both ways."""

    def __init__(self, config: LinkConfig, counters: LinkCounters) -> None:
        self.endpoint = config.endpoint
        self._transport = open_transport(self.endpoint)
        self.stream = self._transport.stream
        self._counters = counters
        self._tlog = Tlog(config.tlog_path, config.tlog_max_bytes) if config.tlog_path else None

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


# ----- the link -----------------------------------------------------------------------------
@dataclass
class _ClockSync:
    """TIMESYNC (111): offset = vehicle clock - local monotonic clock, exponentially filtered."""

    gain: float
    max_rtt_s: float
    offset_s: float | None = None
    rtt_s: float | None = None

    def add(self, local_sent_ns: int, vehicle_ns: int, local_received_ns: int) -> None:
        rtt_s = (local_received_ns - local_sent_ns) * 1e-9
        if not 0.0 <= rtt_s <= self.max_rtt_s:
            return
        sample_s = (vehicle_ns - (local_sent_ns + local_received_ns) / 2) * 1e-9
        self.rtt_s = rtt_s
        if self.offset_s is None:
            self.offset_s = sample_s
        else:
            self.offset_s += self.gain * (sample_s - self.offset_s)


def _is_param(name: str, item: Item) -> bool:
    """``item`` is the PARAM_VALUE of parameter ``name``."""
    return isinstance(item, ParamValue) and item.name == name


class VehicleLink:
    """MAVLink 2 over UDP to the vehicle. Use as a context manager, or call ``close``.

    ``connect`` once, then call ``poll`` in the loop (it also sends the heartbeat and TIMESYNC
    requests when due); answer each camera frame with ``send_setpoint`` / ``send_input``.
    """

    def __init__(
        self, config: LinkConfig = LinkConfig(), clock_ns: Callable[[], int] = time.monotonic_ns
    ) -> None:
        self.config = config
        self.counters = LinkCounters()
        self.status: VehicleStatus | None = None
        self._clock_ns = clock_ns
        self._transport = _Connection(config, self.counters)
        self._signing = SigningState(config.signing_key) if config.signing_key is not None else None
        self._mav = SigningMAVLink(
            self._transport,
            srcSystem=COMPANION_SYSTEM_ID,
            srcComponent=COMPANION_COMPONENT_ID,
            signing=self._signing,
        )
        self._parser = self._new_parser()
        self._pending: deque[Item] = deque()
        self._outstanding: dict[int, _Outstanding] = {}  # command id -> its attempt (start_command)
        self._stamps = StampFilter(
            config.max_time_jump_s, config.reboot_backstep_s, config.clock_confirm_frames
        )
        self._clock = _ClockSync(config.timesync_gain, config.timesync_max_rtt_s)
        self._next_heartbeat_ns = 0
        # the newest ATTITUDE_QUATERNION (q w, x, y, z NED/FRD; body rates FRD), for ArduPilot's estimate
        self._attitude_q: tuple[float, ...] | None = None
        self._streams_asked = False
        self._peer_heard_ns = 0  # when the adopted vehicle last sent (udpin's re-adoption)
        self._next_statustext_ns = 0
        # the companion's state in its HEARTBEAT (MAV_STATE): what a ground station shows for it
        self.state = mavlink2.MAV_STATE_STANDBY
        self._next_timesync_ns = 0

    @property
    def endpoint(self) -> str:
        return str(self._transport.endpoint)

    @property
    def local_address(self) -> tuple[str, int]:
        return self._transport.local_address

    @property
    def clock_offset_s(self) -> float | None:
        """Filtered vehicle time minus local monotonic time (s); None before the first TIMESYNC."""
        return self._clock.offset_s

    def close(self) -> None:
        self._transport.close()

    def __enter__(self) -> VehicleLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- receiving ------------------------------------------------------------------------
    def connect(self, timeout_s: float = 5.0) -> Streams:
        """Wait for the vehicle's HEARTBEAT and its ATTITUDE, HIGHRES_IMU and LANDING_TARGET streams
        (flying on the autopilot's estimate, ``LinkConfig.estimate``: that instead of LANDING_TARGET),
        asking for those it does not send unasked.

        Raises LinkTimeout naming the endpoint and the missing streams. Messages seen while
        waiting are not returned by later ``poll`` calls; the newest of each is in the result.
        """
        deadline_ns = self._clock_ns() + int(timeout_s * 1e9)
        latest: dict[type, Item] = {}
        autopilot = f"(sys {self.config.vehicle_system_id} comp {AUTOPILOT_COMPONENT_ID})"
        wanted = {
            VehicleStatus: f"HEARTBEAT {autopilot}",
            AttitudeReport: f"ATTITUDE {autopilot}",
            ImuMeasurement: f"HIGHRES_IMU {autopilot}",
        }
        if self.config.estimate != "camera":
            wanted[OdometryEstimate] = (
                f"the autopilot's estimate (ODOMETRY or LOCAL_POSITION_NED) {autopilot}"
            )
        else:
            wanted[CameraMeasurement] = (
                f"LANDING_TARGET (sys {self.config.vehicle_system_id} comp {CAMERA_COMPONENT_ID})"
            )
        requests: dict[type, streams.StreamRequest] = {
            LandedState: streams.EXTENDED_SYS_STATE,
            AttitudeReport: streams.ATTITUDE,
            ImuMeasurement: replace(streams.HIGHRES_IMU, rate_hz=self.config.imu_rate_hz),
            OdometryEstimate: streams.ODOMETRY,
        }
        asker: streams.StreamAsker | None = None
        while not all(kind in latest for kind in wanted):
            if asker is None and VehicleStatus in latest:
                asker = streams.StreamAsker(self._clock_ns() * 1e-9)
            if asker is not None:
                if self._local_position_wanted:
                    requests[OdometryEstimate] = streams.LOCAL_POSITION_NED
                    requests[_Quaternion] = streams.ATTITUDE_QUATERNION
                missing = [
                    r
                    for kind, r in requests.items()
                    if kind in (*wanted, _Quaternion, LandedState) and kind not in latest
                ]
                if self._attitude_q is not None:
                    missing = [r for r in missing if r is not streams.ATTITUDE_QUATERNION]
                self._ask_for(*asker.due(self._clock_ns() * 1e-9, missing))
            remaining_s = (deadline_ns - self._clock_ns()) * 1e-9
            if remaining_s <= 0:
                missing = ", ".join(name for kind, name in wanted.items() if kind not in latest)
                heard = (
                    "nothing at all"
                    if self.counters.datagrams_received == 0
                    else (f"{self.counters.datagrams_received} datagrams but not all streams")
                )
                raise LinkTimeout(
                    f"no {missing} from the vehicle at {self.endpoint} within {timeout_s:g} s "
                    f"(received {heard}; the missing streams were asked for; is the vehicle on that port?)"
                )
            for item in self._receive(min(remaining_s, 0.25)):
                if type(item) in wanted or isinstance(item, LandedState):
                    latest[type(item)] = item
        return Streams(
            latest[VehicleStatus],
            latest[AttitudeReport],
            latest[ImuMeasurement],
            latest.get(CameraMeasurement),
            latest.get(OdometryEstimate),
        )

    def _ask_for(self, intervals: list[streams.StreamRequest], groups: list[int]) -> None:
        """Ask the autopilot for streams it does not send unasked (companion.mavlink.streams): each
        message by SET_MESSAGE_INTERVAL (its ACK is not waited for: the stream coming is the
        answer), and the data-stream groups by REQUEST_DATA_STREAM."""
        target = (self.config.vehicle_system_id, AUTOPILOT_COMPONENT_ID)
        for request in intervals:
            command, *params = request.set_message_interval()
            self._mav.command_long_send(*target, int(command), 0, *params, 0.0, 0.0, 0.0, 0.0, 0.0)
        for group in groups:
            self._mav.request_data_stream_send(*target, group, int(streams.ATTITUDE.rate_hz), 1)
        if intervals or groups:
            asked = ", ".join(r.name for r in intervals) or "its data streams"
            also = f" (data streams {groups})" if groups else ""
            level = logging.DEBUG if self._streams_asked else logging.INFO  # its repeats: DEBUG
            self._streams_asked = True
            _log.log(level, "link: asked the vehicle for %s%s", asked, also)

    def poll(self, timeout_s: float = 0.0) -> list[Item]:
        """Everything received, in arrival order; waits up to ``timeout_s`` if nothing is queued.
        A final COMMAND_ACK of a command sent with ``start_command`` is followed by its
        CommandResult; a command whose attempt timed out is resent, or after the last one ends in
        a CommandResult without a result."""
        items = list(self._pending)
        self._pending.clear()
        items += self._receive(0.0 if items else timeout_s)
        if not self._outstanding:
            return items
        out: list[Item] = []
        for item in items:
            out.append(item)
            final = isinstance(item, CommandAck) and item.result != mavlink2.MAV_RESULT_IN_PROGRESS
            if final and self._outstanding.pop(item.command, None) is not None:
                out.append(CommandResult(item.command, item.result))
        return out + self._command_timeouts()

    def start_command(self, command: int, *params: float) -> None:
        """Send COMMAND_LONG to the autopilot and return at once: ``poll`` delivers its
        CommandResult, resending it every ``command_timeout_s`` up to ``command_retries`` times
        (the control cycle never waits for an ACK). A command of the same id still outstanding is
        replaced."""
        padded = [float(v) for v in params] + [0.0] * (7 - len(params))
        self._outstanding[command] = self._send_attempt(command, padded, 0)

    def _send_attempt(self, command: int, params: list[float], confirmation: int) -> _Outstanding:
        self._mav.command_long_send(
            self.config.vehicle_system_id, AUTOPILOT_COMPONENT_ID, command, confirmation, *params
        )
        deadline_ns = self._clock_ns() + int(self.config.command_timeout_s * 1e9)
        return _Outstanding(params, confirmation, deadline_ns)

    def _command_timeouts(self) -> list[Item]:
        """Resend the commands whose attempt timed out; a CommandResult (no result) for those out
        of attempts."""
        now_ns, results = self._clock_ns(), []
        for command, attempt in list(self._outstanding.items()):
            if now_ns < attempt.deadline_ns:
                continue
            if attempt.confirmation < self.config.command_retries:
                self._outstanding[command] = self._send_attempt(
                    command, attempt.params, attempt.confirmation + 1
                )
            else:
                del self._outstanding[command]
                results.append(CommandResult(command, None))
        return results

    def _receive(self, timeout_s: float) -> list[Item]:
        """Wait up to ``timeout_s`` for datagrams (sending periodic messages when due); decode them."""
        deadline_ns = self._clock_ns() + int(max(timeout_s, 0.0) * 1e9)
        while True:
            self._send_periodic()
            now_ns = self._clock_ns()
            wait_ns = max(min(deadline_ns, self._next_heartbeat_ns, self._next_timesync_ns) - now_ns, 0)
            datagrams = self._transport.receive(wait_ns * 1e-9)
            strangers = self._transport.strangers()
            if datagrams or strangers or now_ns + wait_ns >= deadline_ns:
                break
        if datagrams:
            self._peer_heard_ns = self._clock_ns()
        items = [item for datagram in datagrams for item in self._decode(datagram)]
        return items + [
            item for datagram, sender in strangers for item in self._from_stranger(datagram, sender)
        ]

    def _new_parser(self) -> mavlink2.MAVLink:
        parser = SigningMAVLink(None, signing=self._signing)
        parser.robust_parsing = True  # bad bytes come back as MAVLink_bad_data, never raise
        return parser

    def _decode(self, chunk: bytes) -> list[Item]:
        """The items of a datagram, or of a chunk of a byte stream (whose parser keeps a frame
        split across chunks for the next one)."""
        return self._items(self._parser.parse_buffer(chunk) or [])

    def _from_stranger(self, datagram: bytes, sender: tuple[str, int]) -> list[Item]:
        """A datagram from a sender ``udpin`` has not adopted: if no vehicle is adopted yet, or the
        adopted one has been silent for ``readopt_after_s``, and the datagram holds a well-formed
        (with signing: verified) frame of the vehicle's autopilot, its sender is the vehicle from now
        on and the datagram is read; else it is dropped unread (``other_address``)."""
        silent_s = (self._clock_ns() - self._peer_heard_ns) * 1e-9
        may_adopt = self._transport.peer is None or silent_s > self.config.readopt_after_s
        # parsed by a parser of its own (a stranger's bytes never touch the vehicle's stream), which
        # verifies signatures with the link's signing state when signing is on
        msgs = (self._new_parser().parse_buffer(datagram) or []) if may_adopt else []
        vehicle = (self.config.vehicle_system_id, AUTOPILOT_COMPONENT_ID)
        good = [m for m in msgs if not isinstance(m, mavlink2.MAVLink_bad_data)]
        if not any((m.get_srcSystem(), m.get_srcComponent()) == vehicle for m in good):
            self.counters.other_address += 1
            return []
        self._transport.adopt(sender)
        self._peer_heard_ns = self._clock_ns()
        return self._items(msgs)

    def _items(self, msgs: list[mavlink2.MAVLink_message]) -> list[Item]:
        items, stream = [], self._transport.stream
        for msg in msgs:
            if isinstance(msg, mavlink2.MAVLink_bad_data):
                if not count_rejection(self.counters, msg):
                    self.counters.malformed += 1
                continue
            # the tlog holds one whole frame a record (a datagram may carry several, a stream splits them)
            self._transport.record(bytes(msg.get_msgbuf()))
            item = self._convert(msg)
            if item is not None:
                self.counters.messages_accepted += 1
                items.append(item)
            if isinstance(item, VehicleStatus):
                items += self._booted(item.system_status)
        if self._parser.buf_len() and not stream:  # a truncated frame: start the next datagram afresh
            self.counters.malformed += 1
            self._parser = self._new_parser()
        return items

    def _convert(self, msg: mavlink2.MAVLink_message) -> Item | None:
        """One accepted message to its paper-frame item; None if dropped (counted) or internal."""
        source, kind = (msg.get_srcSystem(), msg.get_srcComponent()), msg.get_type()
        if source == (self.config.vehicle_system_id, CAMERA_COMPONENT_ID):
            handler = self._CAMERA_HANDLERS.get(kind)
        elif source == (self.config.vehicle_system_id, AUTOPILOT_COMPONENT_ID):
            handler = self._AUTOPILOT_HANDLERS.get(kind)
        else:
            handler = None
        if handler is None:
            self.counters.ignored += 1
            return None
        try:
            item = handler(self, msg)
        except NonFiniteField:
            self.counters.non_finite += 1
            return None
        return self._fresh(item)

    def _booted(self, system_status: int) -> list[Item]:
        reboot = self._stamps.booted(system_status)
        return [] if reboot is None else [self._counted(reboot)]

    def _fresh(self, item: Item | None) -> Item | None:
        """``item`` as the vehicle's clock admits it (companion.mavlink.stamps)."""
        if item is None:
            return None
        return self._counted(self._stamps.admit(item))

    def _counted(self, item: Item | None) -> Item | None:
        """The stamp filter's counts into the link's."""
        counts, c = self._stamps.counts, self.counters
        c.stale, c.time_jump, c.reboots = counts.stale, counts.time_jump, counts.reboots
        return item

    def _camera(self, msg: mavlink2.MAVLink_landing_target_message) -> CameraMeasurement:
        return camera_of(msg)

    def _imu(self, msg: mavlink2.MAVLink_highres_imu_message) -> ImuMeasurement:
        return imu_of(msg)

    def _attitude(self, msg: mavlink2.MAVLink_attitude_message) -> AttitudeReport:
        return attitude_of(msg)

    def _heartbeat(self, msg: mavlink2.MAVLink_heartbeat_message) -> VehicleStatus:
        self.status = status_of(msg, self._clock_ns() * 1e-9)
        return self.status

    def _command_ack(self, msg: mavlink2.MAVLink_command_ack_message) -> CommandAck | None:
        to_us = msg.target_system in (0, COMPANION_SYSTEM_ID) and msg.target_component in (
            0,
            COMPANION_COMPONENT_ID,
        )
        if not to_us:
            return None  # an answer to someone else (a ground station)
        return CommandAck(msg.command, msg.result)

    def _statustext(self, msg: mavlink2.MAVLink_statustext_message) -> StatusText:
        return StatusText(msg.severity, msg.text)

    @property
    def _odometry_wanted(self) -> bool:
        """The autopilot's estimate is read from ODOMETRY: --estimate odometry, or autopilot on PX4."""
        estimate = self.config.estimate
        return estimate == "odometry" or (estimate == "autopilot" and not self._local_position_wanted)

    @property
    def _local_position_wanted(self) -> bool:
        """The autopilot's estimate is LOCAL_POSITION_NED with ATTITUDE_QUATERNION: --estimate
        autopilot on ArduPilot (it only receives ODOMETRY)."""
        return self.config.estimate == "autopilot" and self.dialect.name == "ardupilot"

    def _odometry(self, msg: mavlink2.MAVLink_odometry_message) -> OdometryEstimate | None:
        """The autopilot's estimate (when ``_odometry_wanted``); in frames it cannot read: ignored,
        not finite or no covariance: non_finite."""
        if not (self._odometry_wanted and odometry.readable_frames(msg)):
            self.counters.ignored += 1
            return None
        try:
            estimate = odometry.decode(msg)
        except OdometryError:
            raise NonFiniteField from None
        return self._in_world(estimate)

    def _in_world(self, estimate: OdometryEstimate) -> OdometryEstimate:
        """The autopilot's estimate in the mission's world (``LinkConfig.origin_enu_m``)."""
        return odometry.moved(estimate, np.asarray(self.config.origin_enu_m, dtype=float))

    def _attitude_quaternion(self, msg: mavlink2.MAVLink_attitude_quaternion_message) -> None:
        """Kept for the next LOCAL_POSITION_NED (flying on ArduPilot's estimate); not an item."""
        values = (msg.q1, msg.q2, msg.q3, msg.q4, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        if self._local_position_wanted and all(math.isfinite(v) for v in values):
            self._attitude_q = values

    def _local_position(self, msg: mavlink2.MAVLink_local_position_ned_message) -> OdometryEstimate | None:
        """ArduPilot's estimate: LOCAL_POSITION_NED with the newest ATTITUDE_QUATERNION, the stated
        covariance (companion.mavlink.odometry.from_local_position); else ignored."""
        if not self._local_position_wanted or self._attitude_q is None:
            self.counters.ignored += 1
            return None
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if not all(math.isfinite(v) for v in values):
            raise NonFiniteField(values)
        q, rates = self._attitude_q[:4], self._attitude_q[4:]
        estimate = odometry.from_local_position(msg.time_boot_ms, values[:3], values[3:], q, rates)
        return self._in_world(estimate)

    def _extended_sys_state(self, msg: mavlink2.MAVLink_extended_sys_state_message) -> LandedState:
        return LandedState(msg.landed_state)

    def _param_value(self, msg: mavlink2.MAVLink_param_value_message) -> ParamValue:
        return ParamValue(msg.param_id, msg.param_value, msg.param_type)

    def _timesync(self, msg: mavlink2.MAVLink_timesync_message) -> None:
        now_ns = self._clock_ns()
        if msg.tc1 == 0:  # the vehicle's request: answer with our clock
            self._mav.timesync_send(now_ns, msg.ts1)
        else:
            self._clock.add(msg.ts1, msg.tc1, now_ns)

    def _unused(self, msg: mavlink2.MAVLink_message) -> None:
        return None  # accepted from the vehicle, not used yet (SYS_STATUS)

    _CAMERA_HANDLERS: dict[str, Callable[..., Item | None]] = {"LANDING_TARGET": _camera}
    _AUTOPILOT_HANDLERS: dict[str, Callable[..., Item | None]] = {
        "HEARTBEAT": _heartbeat,
        "ATTITUDE": _attitude,
        "HIGHRES_IMU": _imu,
        "COMMAND_ACK": _command_ack,
        "STATUSTEXT": _statustext,
        "TIMESYNC": _timesync,
        "SYS_STATUS": _unused,
        "EXTENDED_SYS_STATE": _extended_sys_state,
        "PARAM_VALUE": _param_value,
        "ODOMETRY": _odometry,
        "ATTITUDE_QUATERNION": _attitude_quaternion,
        "LOCAL_POSITION_NED": _local_position,
    }

    # ----- sending --------------------------------------------------------------------------
    def _send_periodic(self) -> None:
        now_ns = self._clock_ns()
        if now_ns >= self._next_heartbeat_ns:
            self._mav.heartbeat_send(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                self.state,
            )
            self._next_heartbeat_ns = now_ns + int(self.config.heartbeat_period_s * 1e9)
            self._transport.flush()
        if now_ns >= self._next_timesync_ns:
            self._mav.timesync_send(0, now_ns)
            self._next_timesync_ns = now_ns + int(self.config.timesync_period_s * 1e9)

    def send_statustext(self, severity: int, text: str) -> bool:
        """A STATUSTEXT from the companion (component 191), for the ground station the autopilot
        routes it to: at most ``statustext_per_s`` a second (a radio link is narrow), the text cut
        to MAVLink's 50 characters; False if it was dropped for the rate (counted)."""
        now_ns = self._clock_ns()
        if now_ns < self._next_statustext_ns:
            self.counters.statustext_dropped += 1
            return False
        self._next_statustext_ns = now_ns + int(1e9 / self.config.statustext_per_s)
        self._mav.statustext_send(severity, text.encode("ascii", "replace")[:50])
        return True

    def send_setpoint(self, rates_frd_radps: Array, thrust_norm: float, time_boot_ms: int) -> None:
        """SET_ATTITUDE_TARGET, type_mask 128: body rates (FRD, rad/s) and thrust 0..1.

        ``time_boot_ms`` is the vehicle time of the camera frame this setpoint answers
        (``CameraMeasurement.time_boot_ms``); a lock-step simulator advances on it.
        """
        self._mav.send(
            set_attitude_target(
                self._mav, rates_frd_radps, thrust_norm, time_boot_ms, self.config.vehicle_system_id
            )
        )

    def send_input(self, u: Array, time_boot_ms: int, max_thrust_n: float) -> None:
        """The paper's u = [w* (FLU, rad/s), phi* (N)] as a setpoint (thrust clamped to 0..1)."""
        self.send_setpoint(*wire_setpoint(u, max_thrust_n), time_boot_ms)

    def arm(self) -> CommandAck:
        """Arm; the accepted ACK, else CommandRejected or LinkTimeout (see ``command_long``)."""
        return self.command_long(*ARM_COMMAND)

    def disarm(self) -> CommandAck:
        """Disarm; the accepted ACK, else CommandRejected or LinkTimeout (see ``command_long``)."""
        return self.command_long(*DISARM_COMMAND)

    @property
    def dialect(self) -> AutopilotDialect:
        """The autopilot's dialect, from its newest HEARTBEAT (PX4's until one has come)."""
        return self.status.dialect if self.status is not None else PX4

    def set_rate_mode(self) -> CommandAck:
        """The autopilot's rate mode (PX4 OFFBOARD: accepted only while a setpoint stream is live;
        ArduPilot GUIDED_NOGPS); the accepted ACK, else CommandRejected or LinkTimeout."""
        return self.command_long(*self.dialect.rate_mode_command)

    def ensure_bits(self) -> list[str]:
        """Set the bits the autopilot needs before flying (``AutopilotDialect.required_bits``:
        ArduPilot's GUID_OPTIONS thrust bit), keeping its other bits; what was changed, as
        "NAME old -> new". Raises ParamRejected if the vehicle keeps a value without them,
        LinkTimeout if it does not answer."""
        dialect, changed = self.dialect, []
        for required in dialect.required_bits:
            param = self.read_param(required.name)
            old = dialect.param_from_wire(param.wire_value)
            if old & required.bits == required.bits:
                continue
            new = old | required.bits
            kept = dialect.param_from_wire(
                self.set_param(required.name, dialect.param_to_wire(new), param.param_type).wire_value
            )
            if kept & required.bits != required.bits:
                raise ParamRejected(
                    f"{required.name} stays {kept} without bits {required.bits}: {required.why}"
                )
            changed.append(f"{required.name} {old} -> {kept}")
        return changed

    def read_params(self, names: tuple[str, ...], timeout_s: float = 1.0) -> dict[str, float]:
        """The values of the parameters ``names`` the vehicle answers within ``timeout_s`` (one
        PARAM_REQUEST_READ each, all at once; integers decoded by the dialect); those it does not
        know are left out. Other messages received meanwhile are kept for the next ``poll``."""
        for name in names:
            self._mav.param_request_read_send(
                self.config.vehicle_system_id, AUTOPILOT_COMPONENT_ID, name.encode("ascii"), -1
            )
        values: dict[str, float] = {}
        deadline_ns = self._clock_ns() + int(timeout_s * 1e9)
        while len(values) < len(names) and (remaining_s := (deadline_ns - self._clock_ns()) * 1e-9) > 0:
            for item in self._receive(remaining_s):
                if isinstance(item, ParamValue) and item.name in names:
                    real = item.param_type == mavlink2.MAV_PARAM_TYPE_REAL32
                    values[item.name] = (
                        item.wire_value if real else self.dialect.param_from_wire(item.wire_value)
                    )
                else:
                    self._pending.append(item)
        return values

    def read_param(self, name: str) -> ParamValue:
        """PARAM_REQUEST_READ ``name``; its PARAM_VALUE (resent like a command; LinkTimeout if none)."""

        def send(_attempt: int) -> None:
            self._mav.param_request_read_send(
                self.config.vehicle_system_id, AUTOPILOT_COMPONENT_ID, name.encode("ascii"), -1
            )

        return self._await_answer(send, partial(_is_param, name), f"PARAM_VALUE for {name}")

    def set_param(self, name: str, wire_value: float, param_type: int) -> ParamValue:
        """PARAM_SET ``name``; the PARAM_VALUE that answers it: the value now in force."""

        def send(_attempt: int) -> None:
            self._mav.param_set_send(
                self.config.vehicle_system_id,
                AUTOPILOT_COMPONENT_ID,
                name.encode("ascii"),
                wire_value,
                param_type,
            )

        return self._await_answer(send, partial(_is_param, name), f"PARAM_VALUE for {name}")

    def command_long(self, command: int, *params: float) -> CommandAck:
        """COMMAND_LONG to the autopilot; wait for its COMMAND_ACK, resending up to
        ``command_retries`` times.

        Returns the ACK if the result is ACCEPTED; raises CommandRejected for any other final
        result (IN_PROGRESS is not final: the wait goes on) and LinkTimeout if none comes. Other
        messages received while waiting are kept for the next ``poll``.
        """
        ack = self._await_ack(command, [float(v) for v in params] + [0.0] * (7 - len(params)))
        if ack.result != mavlink2.MAV_RESULT_ACCEPTED:
            raise CommandRejected(command, ack.result)
        return ack

    def _await_ack(self, command: int, params: list[float]) -> CommandAck:
        """Send the command until its final COMMAND_ACK comes; LinkTimeout after the last attempt."""

        def send(confirmation: int) -> None:
            self._mav.command_long_send(
                self.config.vehicle_system_id, AUTOPILOT_COMPONENT_ID, command, confirmation, *params
            )

        def final_ack(item: Item) -> bool:
            return (
                isinstance(item, CommandAck)
                and item.command == command
                and item.result != mavlink2.MAV_RESULT_IN_PROGRESS
            )

        return self._await_answer(send, final_ack, f"COMMAND_ACK for {enum_name('MAV_CMD', command)}")

    def _await_answer(self, send: Callable[[int], None], answers: Callable[[Item], bool], what: str) -> Any:
        """``send(attempt)`` until an item ``answers`` it, waiting ``command_timeout_s`` per attempt
        for up to ``command_retries`` more; the other items are kept for the next ``poll``.
        LinkTimeout naming ``what`` after the last attempt."""
        attempts = self.config.command_retries + 1
        for attempt in range(attempts):
            send(attempt)
            deadline_ns = self._clock_ns() + int(self.config.command_timeout_s * 1e9)
            while (remaining_s := (deadline_ns - self._clock_ns()) * 1e-9) > 0:
                for item in self._receive(remaining_s):
                    if answers(item):
                        return item
                    self._pending.append(item)
        raise LinkTimeout(
            f"no {what} from the vehicle at {self.endpoint} after {attempts} attempts of "
            f"{self.config.command_timeout_s:g} s"
        )
