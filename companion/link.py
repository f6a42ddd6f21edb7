"""The companion's MAVLink 2 link to the vehicle (wire contract: docs/wire-protocol.md).

The companion is system 1, component 191 (MAV_COMP_ID_ONBOARD_COMPUTER); it sends first and keeps
sending (HEARTBEAT at 1 Hz, TIMESYNC requests), because the vehicle streams only to addresses
heard from in the last 5 s. Accepted: the autopilot (system 1, component 1: HEARTBEAT, ATTITUDE,
the IMU, COMMAND_ACK, STATUSTEXT, SYS_STATUS, TIMESYNC, PARAM_VALUE, the autopilot's estimate when
flown on) and the overhead camera (system 1, component 100: LANDING_TARGET), and from anyone the
requests for the companion's own parameters. Everything else (other systems and components such as
a ground-truth monitor, malformed bytes, bad CRCs, NaN/inf fields) is dropped and counted.

The link routes; each job has its module in :mod:`companion.mavlink`: its configuration
(link_config), the connection and its tlog (connection), the decoding into the paper's frames
(measurements; world ENU, body FLU, SI), the vehicle's clock (stamps, timesync), the streams asked
for (streams, imu_source), the autopilot's estimate (autopilot_estimate), the one command channel
(commands), what the companion sends of its own accord (presence), the autopilot's parameters
(param_client) and the companion's own (params).

MAVLink 2 signing (``LinkConfig.signing_key``, :mod:`companion.mavlink.signing`): all outgoing frames
are packed by the one encoder ``VehicleLink._mav`` and all incoming bytes go through the parser
from ``VehicleLink._new_parser``; both share one ``SigningState``. With a key the companion signs
everything it sends and accepts only frames from the vehicle signed with that key, with
timestamps increasing per stream: unsigned, badly signed and replayed frames are dropped and
counted, so a forged HEARTBEAT or camera frame cannot steer the companion either.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from typing import Callable

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink import streams
from companion.mavlink.autopilot_estimate import AutopilotEstimate
from companion.mavlink.autopilots import (  # noqa: F401 (re-exported: the commands the core sends)
    ARM_COMMAND,
    DISARM_COMMAND,
    PX4,
    AutopilotDialect,
)
from companion.mavlink.commands import CommandChannel, padded
from companion.mavlink.connection import (  # noqa: F401 (re-exported)
    Connection,
    LinkCounters,
    LinkTimeout,
    Tlog,
)
from companion.mavlink.ids import (
    AUTOPILOT_COMPONENT_ID,
    CAMERA_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    COMPANION_SYSTEM_ID,
)
from companion.mavlink.imu_source import ImuSource
from companion.mavlink.link_config import LinkConfig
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
    imu_of,
    scaled_imu_of,
    status_of,
)
from companion.mavlink.odometry import OdometryEstimate
from companion.mavlink.param_client import AutopilotParams, ParamRejected  # noqa: F401 (re-exported)
from companion.mavlink.params import CompanionParams
from companion.mavlink.presence import Presence
from companion.mavlink.setpoint import set_attitude_target, wire_setpoint
from companion.mavlink.signing import SigningMAVLink, SigningState, count_rejection
from companion.mavlink.stamps import StampFilter
from companion.mavlink.timesync import ClockSync

Array = NDArray[np.float64]
_log = logging.getLogger(__name__)


class _Quaternion:
    """A key for the ATTITUDE_QUATERNION stream, which the link keeps for itself (no item)."""


# ----- the link -----------------------------------------------------------------------------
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
        self._transport = Connection(config.endpoint, self.counters, config.tlog_path, config.tlog_max_bytes)
        self._signing = SigningState(config.signing_key) if config.signing_key is not None else None
        self._mav = SigningMAVLink(
            self._transport,
            srcSystem=COMPANION_SYSTEM_ID,
            srcComponent=COMPANION_COMPONENT_ID,
            signing=self._signing,
        )
        self._parser = self._new_parser()
        self._pending: deque[Item] = deque()
        self.commands = CommandChannel(
            self._send_command, clock_ns, config.command_timeout_s, config.command_retries
        )
        self._params = AutopilotParams(
            self._mav,
            self._receive,
            self._pending.append,
            clock_ns,
            config.vehicle_system_id,
            config.command_timeout_s,
            config.command_retries,
            str(config.endpoint),
        )
        # the companion's own parameters, for a ground station (companion.mavlink.params)
        self.own_params = CompanionParams(
            airframe=config.airframe,
            estimate=config.estimate,
            vehicle_id=config.vehicle_system_id,
            signing=config.signing_key is not None,
        )
        self._imu = ImuSource(config.imu_rate_hz)
        self._stamps = StampFilter(
            config.max_time_jump_s, config.reboot_backstep_s, config.clock_confirm_frames
        )
        self._clock = ClockSync(config.timesync_gain, config.timesync_max_rtt_s)
        self._estimate = AutopilotEstimate(config.estimate, config.origin_enu_m)
        self._streams_asked = False
        self._peer_heard_ns = 0  # when the adopted vehicle last sent (udpin's re-adoption)
        self.presence = Presence(
            self._mav, clock_ns, config.heartbeat_period_s, config.timesync_period_s, config.statustext_per_s
        )

    @property
    def state(self) -> int:
        """The companion's state in its HEARTBEAT (MAV_STATE): what a ground station shows for it."""
        return self.presence.state

    @state.setter
    def state(self, value: int) -> None:
        self.presence.state = value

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
        """Wait for the vehicle's HEARTBEAT and its ATTITUDE, IMU and LANDING_TARGET streams (flying
        on the autopilot's estimate, ``LinkConfig.estimate``: that instead of LANDING_TARGET),
        asking for those it does not send unasked; the IMU from HIGHRES_IMU, or where the autopilot
        refuses it, the next message that carries one (companion.mavlink.imu_source).

        Raises LinkTimeout naming the endpoint and the missing streams. Messages seen while
        waiting are not returned by later ``poll`` calls; the newest of each is in the result.
        """
        deadline_ns = self._clock_ns() + int(timeout_s * 1e9)
        latest: dict[type, Item] = {}
        wanted = self._wanted()
        asker: streams.StreamAsker | None = None
        while not all(kind in latest for kind in wanted):
            if asker is None and VehicleStatus in latest:
                asker = streams.StreamAsker(self._clock_ns() * 1e-9)
            if asker is not None:
                self._ask_for(*asker.due(self._clock_ns() * 1e-9, self._missing(latest, wanted)))
                if ImuMeasurement not in latest:
                    now_s, ardupilot = self._clock_ns() * 1e-9, self.dialect.name == "ardupilot"
                    self._imu_switched(self._imu.waited(now_s, ardupilot))
            remaining_s = (deadline_ns - self._clock_ns()) * 1e-9
            if remaining_s <= 0:
                raise self._no_streams(
                    timeout_s, [name for kind, name in wanted.items() if kind not in latest]
                )
            for item in self._receive(min(remaining_s, 0.25)):
                if type(item) in wanted or isinstance(item, LandedState):
                    latest[type(item)] = item
                elif isinstance(item, CommandAck) and item.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self._imu_switched(self._imu.answered(item.result, self.dialect.name == "ardupilot"))
            wanted[ImuMeasurement] = self._autopilot_names(self._imu.name)
        self._imu.done()
        return Streams(
            latest[VehicleStatus],
            latest[AttitudeReport],
            latest[ImuMeasurement],
            latest.get(CameraMeasurement),
            latest.get(OdometryEstimate),
        )

    def _autopilot_names(self, message: str) -> str:
        return f"{message} (sys {self.config.vehicle_system_id} comp {AUTOPILOT_COMPONENT_ID})"

    def _wanted(self) -> dict[type, str]:
        """The items ``connect`` waits for, each with the message that carries it."""
        wanted = {
            VehicleStatus: self._autopilot_names("HEARTBEAT"),
            AttitudeReport: self._autopilot_names("ATTITUDE"),
            ImuMeasurement: self._autopilot_names(self._imu.name),
        }
        if self.config.estimate != "camera":
            wanted[OdometryEstimate] = self._autopilot_names(
                "the autopilot's estimate (ODOMETRY or LOCAL_POSITION_NED)"
            )
        else:
            wanted[CameraMeasurement] = (
                f"LANDING_TARGET (sys {self.config.vehicle_system_id} comp {CAMERA_COMPONENT_ID})"
            )
        return wanted

    def _missing(self, latest: dict[type, Item], wanted: dict[type, str]) -> list[streams.StreamRequest]:
        """The stream requests of what has not come yet."""
        requests: dict[type, streams.StreamRequest] = {
            LandedState: streams.EXTENDED_SYS_STATE,
            AttitudeReport: streams.ATTITUDE,
            ImuMeasurement: self._imu.request,
            OdometryEstimate: streams.ODOMETRY,
        }
        if self._estimate.from_local_position(self.dialect):
            requests[OdometryEstimate] = streams.LOCAL_POSITION_NED
            if self._estimate.attitude_q is None:
                requests[_Quaternion] = streams.ATTITUDE_QUATERNION
        return [
            r
            for kind, r in requests.items()
            if kind in (*wanted, _Quaternion, LandedState) and kind not in latest
        ]

    def _no_streams(self, timeout_s: float, missing: list[str]) -> LinkTimeout:
        heard = (
            "nothing at all"
            if self.counters.datagrams_received == 0
            else (f"{self.counters.datagrams_received} datagrams but not all streams")
        )
        return LinkTimeout(
            f"no {', '.join(missing)} from the vehicle at {self.endpoint} within {timeout_s:g} s "
            f"(received {heard}; the missing streams were asked for; is the vehicle on that port?)"
        )

    def _imu_switched(self, sentence: str | None) -> None:
        if sentence is not None:
            _log.warning("link: %s", sentence)

    def _ask_for(self, intervals: list[streams.StreamRequest], groups: list[int]) -> None:
        """Ask the autopilot for streams it does not send unasked (companion.mavlink.streams): each
        message by SET_MESSAGE_INTERVAL (its ACK is not waited for: the stream coming is the
        answer, a refusal of the IMU's moves it to the next message), and the data-stream groups
        by REQUEST_DATA_STREAM."""
        target = (self.config.vehicle_system_id, AUTOPILOT_COMPONENT_ID)
        for request in intervals:
            self._mav.command_long_send(
                *target, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, *padded(request.set_message_interval()[1:])
            )
            self._imu.asked(request.name, self._clock_ns() * 1e-9)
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
        a CommandResult without a result (companion.mavlink.commands)."""
        items = list(self._pending)
        self._pending.clear()
        items += self._receive(0.0 if items else timeout_s)
        if not self.commands:
            return items
        return self.commands.results(items) + self.commands.timeouts()

    def start_command(self, command: int, *params: float) -> None:
        """Send COMMAND_LONG to the autopilot and return at once: ``poll`` delivers its
        CommandResult, resending it every ``command_timeout_s`` up to ``command_retries`` times
        (the control cycle never waits for an ACK). A command of the same id still outstanding is
        replaced."""
        self.commands.start(command, *params)

    def _send_command(self, command: int, confirmation: int, params: list[float]) -> None:
        self._mav.command_long_send(
            self.config.vehicle_system_id, AUTOPILOT_COMPONENT_ID, command, confirmation, *params
        )

    def _receive(self, timeout_s: float) -> list[Item]:
        """Wait up to ``timeout_s`` for datagrams (sending periodic messages when due); decode them."""
        deadline_ns = self._clock_ns() + int(max(timeout_s, 0.0) * 1e9)
        while True:
            if self.presence.send_due():
                self._transport.flush()
            now_ns = self._clock_ns()
            wait_ns = max(min(deadline_ns, self.presence.next_due_ns) - now_ns, 0)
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
        if self._answered_as_own_param(msg):
            return None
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

    def _answered_as_own_param(self, msg: mavlink2.MAVLink_message) -> bool:
        """A parameter request for the companion's own parameters (from a ground station, through
        the autopilot, whatever its system): answered here (companion.mavlink.params)."""
        answer = self.own_params.answer(msg)
        if answer is None:
            return False
        replies, refused = answer
        self.counters.param_requests += 1
        self.counters.param_refused += refused or not replies
        for reply in replies:
            self._mav.param_value_send(*reply.fields)
        if refused and replies:  # the ground station's user is told why the value did not change
            self.send_statustext(mavlink2.MAV_SEVERITY_WARNING, f"lqgo: {replies[0].name} is read-only")
        return True

    def _imu(self, msg: mavlink2.MAVLink_highres_imu_message) -> ImuMeasurement | None:
        return imu_of(msg) if self._imu.name == "HIGHRES_IMU" else self._unread()

    def _scaled_imu(self, msg: mavlink2.MAVLink_scaled_imu_message) -> ImuMeasurement | None:
        """SCALED_IMU, or ArduPilot's RAW_IMU, where the IMU comes from it (companion.mavlink.imu_source)."""
        return scaled_imu_of(msg) if self._imu.name == msg.get_type() else self._unread()

    def _unread(self) -> None:
        self.counters.ignored += 1
        return None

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

    def _odometry(self, msg: mavlink2.MAVLink_odometry_message) -> OdometryEstimate | None:
        estimate = self._estimate.odometry(msg, self.dialect)
        return estimate if estimate is not None else self._unread()

    def _attitude_quaternion(self, msg: mavlink2.MAVLink_attitude_quaternion_message) -> None:
        self._estimate.attitude_quaternion(msg, self.dialect)

    def _local_position(self, msg: mavlink2.MAVLink_local_position_ned_message) -> OdometryEstimate | None:
        estimate = self._estimate.local_position(msg, self.dialect)
        return estimate if estimate is not None else self._unread()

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
        "SCALED_IMU": _scaled_imu,
        "RAW_IMU": _scaled_imu,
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
    def send_statustext(self, severity: int, text: str) -> bool:
        """A STATUSTEXT from the companion (component 191), for the ground station the autopilot
        routes it to (companion.mavlink.presence); False if dropped for the rate (counted)."""
        sent = self.presence.statustext(severity, text)
        self.counters.statustext_dropped += not sent
        return sent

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

    @property
    def dialect(self) -> AutopilotDialect:
        """The autopilot's dialect, from its newest HEARTBEAT (PX4's until one has come)."""
        return self.status.dialect if self.status is not None else PX4

    def ensure_bits(self) -> list[str]:
        """Set the bits the autopilot needs before flying (companion.mavlink.param_client): what
        was changed, as "NAME old -> new"; ParamRejected or LinkTimeout."""
        return self._params.ensure_bits(self.dialect)

    def read_params(self, names: tuple[str, ...], timeout_s: float = 1.0) -> dict[str, float]:
        """The values of the autopilot's parameters ``names`` it answers within ``timeout_s``
        (integers decoded by its dialect); those it does not know are left out. Other messages
        received meanwhile are kept for the next ``poll``."""
        return self._params.read_many(names, self.dialect, timeout_s)
