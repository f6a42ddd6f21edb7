"""The MAVLink 2 face of the simulated vehicle: one loop of receive, step, stream.

The server owns a :class:`~sim_vehicle.physics.Physics` backend, an
:class:`~sim_vehicle.autopilot.Autopilot` (arming, modes, failsafe) and a
:class:`~sim_vehicle.link.UdpLink` (socket, peers, parsing). Its loop

1. waits (select) until a datagram arrives or the frame clock / a wall-time stream is due,
2. handles every received message (invalid ones are counted and dropped, never acted on),
3. when the frame clock is ready: asks the autopilot for u, steps one frame of physics and sends
   that frame's messages in order: HIGHRES_IMU and ATTITUDE per IMU sample, the truth source's
   LOCAL_POSITION_NED + WIND_COV / collision reports / COLLIDE, the vehicle's own estimate as
   ODOMETRY, and last LANDING_TARGET (camera component), which closes the frame (the companion runs
   one control cycle per camera frame, or per ODOMETRY when it flies on the autopilot's estimate),
4. sends HEARTBEAT and SYS_STATUS when their wall-time interval has passed.

The wire contract is in docs/wire-protocol.md.
"""

from __future__ import annotations

import math
import select
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion.jsonsafe import dumps
from companion.mavlink import odometry
from companion.mavlink.ids import (
    AUTOPILOT_COMPONENT_ID,
    CAMERA_COMPONENT_ID,
    TRUTH_COMPONENT_ID,
    TYPE_MASK_ATTITUDE_IGNORED,
    TYPE_MASK_BODY_RATES_IGNORED,
    TYPE_MASK_THRUST_IGNORED,
)
from companion.mavlink.signing import SigningState
from companion.mavlink.transport import parse_endpoint
from sim_vehicle import telemetry
from sim_vehicle.autopilot import ACCEPTED, Autopilot, Notice, Outcome, Severity
from sim_vehicle.clock import FrameClock, LockstepGate, RealTimePacer
from sim_vehicle.config import ServerConfig
from sim_vehicle.estimator import EstimatorConfig
from sim_vehicle.link import Address, Source, TransportLink, UdpLink
from sim_vehicle.parameter_service import ParameterService
from sim_vehicle.params import Param, ParamTable
from sim_vehicle.physics import PeriodResult, Physics
from sim_vehicle.stream_requests import StreamRequests
from sim_vehicle.streams import Stream, StreamClock, default_streams, quiet_until_asked
from sim_vehicle.vehicle import SimulatedVehicle

COLLISION_VALUE_NAME = "COLLIDE"
MAX_SELECT_S = 0.1  # wake at least this often to notice a stop request
# With a signing key, the one message accepted unsigned: a ground station without the key may
# announce itself (the vehicle streams to it, signed) but cannot command anything.
UNSIGNED_ALLOWED = frozenset({mavlink2.MAVLINK_MSG_ID_HEARTBEAT})


@dataclass(frozen=True)
class RunSummary:
    """The outcome of a run, written by ``--summary-json`` (schema_version 1)."""

    sim_time_s: float
    wall_time_s: float
    frames: int
    collisions: int
    collision_events: list[dict[str, object]]
    min_clearance_m: float | None  # robot surface to nearest obstacle surface; None: no obstacles
    failsafes: int
    packets: dict[str, int]
    clock: dict[str, object]
    noise_scale: float
    seed: int
    schema_version: int = 1

    def write(self, path: str | Path) -> None:
        Path(path).write_text(dumps(asdict(self), indent=2) + "\n")


@dataclass(frozen=True)
class _Sources:
    """The three MAVLink sources of the vehicle's system."""

    vehicle: Source
    camera: Source
    truth: Source

    @classmethod
    def of_vehicle(cls, system_id: int, signing: SigningState | None) -> "_Sources":
        return cls(
            *(
                Source(system_id, c, signing)
                for c in (AUTOPILOT_COMPONENT_ID, CAMERA_COMPONENT_ID, TRUTH_COMPONENT_ID)
            )
        )


class SimVehicleServer:
    """A simulated quadrotor behind a MAVLink 2 UDP interface (see the module docstring)."""

    def __init__(
        self, sim: Physics, config: ServerConfig | None = None, autopilot: Autopilot | None = None
    ) -> None:
        self.sim = sim
        self.config = config or ServerConfig()
        estimator_config = EstimatorConfig(bias_enu_m=self.config.estimate_bias_enu_m)
        self.vehicle = SimulatedVehicle(sim, self.config.autopilot, estimator_config, autopilot)
        self.personality, self.autopilot = self.vehicle.personality, self.vehicle.autopilot
        self.estimator = self.vehicle.estimator
        key = self.config.signing_key
        signing = SigningState(key, allow_unsigned=UNSIGNED_ALLOWED) if key is not None else None
        self.link = UdpLink(
            self.config.host,
            self.config.port,
            self.config.system_id,
            AUTOPILOT_COMPONENT_ID,
            self.config.peer_timeout_s,
            signing,
        )
        self.extra_links = [  # ServerConfig.serve: udpout, tcp, serial, beside the UDP port
            TransportLink(
                parse_endpoint(url),
                self.link.counters,
                self.config.system_id,
                AUTOPILOT_COMPONENT_ID,
                signing,
            )
            for url in self.config.serve
        ]
        self.streams: dict[int, Stream] = default_streams(sim.params.imu_rate_hz, sim.params.camera_rate_hz)
        if not self.personality.streams_unasked:
            quiet_until_asked(self.streams)
        self.params = ParamTable(
            [
                *self.personality.parameters(self.autopilot),
                Param(
                    "SIM_NOISE_SCALE",
                    lambda: self.sim.noise_scale,
                    lambda v: setattr(self.sim, "noise_scale", v),
                    0.0,
                    100.0,
                ),
            ]
        )
        self.frames = 0
        self._src = _Sources.of_vehicle(self.config.system_id, signing)
        parameters = ParameterService(
            self.params,
            lambda: self.personality.dialect,
            self._src.vehicle,
            self._send,
            self._announce,
            self.link.counters,
        )
        self._stream_requests = StreamRequests(
            self.streams,
            lambda: self.personality.never_sends,
            self._stream_now,
            self._src.vehicle,
            self._send,
            self.link.counters,
            self._refresh_held_frame,
        )
        self._collision_events: list[dict[str, object]] = []
        self._last_frame: list[tuple[Source, mavlink2.MAVLink_message]] = []  # messages of the newest frame
        self._last_result: PeriodResult | None = None  # the newest frame's physics
        self._wall_start = time.monotonic()
        self._clock: FrameClock = self._new_clock(self._wall_start)
        self._cpu_mark = (time.monotonic(), time.process_time())
        self._load = 0.0
        self._after_ack: Callable[[], None] | None = None  # a requested message, sent after its ACK
        self.heartbeats_heard: dict[int, float] = {}  # system id -> wall time of its last HEARTBEAT
        self._handlers: dict[str, Callable[[mavlink2.MAVLink_message], None]] = {
            "SET_ATTITUDE_TARGET": self._on_setpoint,
            "COMMAND_LONG": self._on_command,
            "TIMESYNC": self._on_timesync,
            "PARAM_REQUEST_LIST": parameters.on_request_list,
            "PARAM_REQUEST_READ": parameters.on_request_read,
            "PARAM_SET": parameters.on_set,
            "SET_MODE": self._on_set_mode,
            "COMMAND_INT": self._on_command_int,
            "HEARTBEAT": self._on_heartbeat,
            "FILE_TRANSFER_PROTOCOL": parameters.on_file_transfer,
            "REQUEST_DATA_STREAM": self._stream_requests.on_request_data_stream,
        }

    def _new_clock(self, now: float) -> FrameClock:
        if self.config.lockstep:
            return LockstepGate(self.config.lockstep_wait_s, now)
        return RealTimePacer(self.sim.camera_period_s, now)

    @property
    def address(self) -> Address:
        """The bound (host, port): port 0 in the config picks a free one."""
        return self.link.address

    # ------------------------------------------------------------------ loop
    def run(self, stop: threading.Event | None = None) -> RunSummary:
        """Serve until ``stop`` is set or ``duration_s`` of simulated time has passed."""
        stop = stop or threading.Event()
        self.restart_clock(time.monotonic())
        duration = self.config.duration_s
        while not stop.is_set() and (duration is None or self.sim.time_s < duration - 1e-9):
            timeout = min(max(self.wake_at() - time.monotonic(), 0.0), MAX_SELECT_S)
            select.select(self.sockets, [], [], timeout)
            self.poll()
        return self.summary()

    def poll(self) -> None:
        """One pass: handle what arrived, step a frame if the clock is ready, send wall streams."""
        now = time.monotonic()
        self.receive(now)
        if self.frame_due(now):
            self.step_frame()
        else:
            self.resend_if_due(now)
        self._send_wall_streams(time.monotonic())

    def receive(self, now: float) -> None:
        """Handle every message that has arrived."""
        for link in (self.link, *self.extra_links):
            for msg, _addr in link.receive(now):
                self._handle(msg)

    def frame_due(self, now: float) -> bool:
        """Whether the clock wants the next frame (or the very first one, to be repeated)."""
        return self._clock.ready(now) or (self._clock.resend_due(now) and not self._last_frame)

    def step_frame(self, stamp: float | None = None) -> PeriodResult:
        """Simulate and send the next frame; the clock counts from wall time ``stamp`` (a fleet
        gives all its vehicles one), or from when it is sent."""
        result = self._step_period()
        self._clock.frame_stepped(time.monotonic() if stamp is None else stamp, self.sim.time_boot_ms)
        return result

    def resend_if_due(self, now: float) -> None:
        """Repeat the current frame while the clock waits for a first setpoint (the clock counts
        from ``now``)."""
        if self._clock.resend_due(now):
            for source, msg in self._last_frame:
                self._send(source, msg)
            self._clock.frame_resent(now)

    def restart_clock(self, now: float) -> None:
        """Start the frame clock afresh at wall time ``now`` (a fleet starts every vehicle's at one)."""
        self._wall_start = now
        self._clock = self._new_clock(now)

    @property
    def sockets(self) -> list:
        """What to wait on for incoming messages."""
        return [self.link.sock, *self.extra_links]

    def wake_at(self) -> float:
        """Wall time (time.monotonic) of the next frame or wall-clock stream due."""
        return min(self._clock.deadline(), self._next_wall_stream())

    def send_wall_streams(self) -> None:
        self._send_wall_streams(time.monotonic())

    def announce_truth(self, text: str) -> None:
        """A CRITICAL STATUSTEXT from the ground-truth component (e.g. a fleet's collision)."""
        self._announce(Notice(Severity.CRITICAL, text), self._src.truth)

    def _next_wall_stream(self) -> float:
        due = [s.next_due_s for s in self.streams.values() if s.clock is StreamClock.WALL and s.interval_s]
        return self._wall_start + min(due, default=math.inf)

    def close(self) -> None:
        for link in (self.link, *self.extra_links):
            link.close()

    # ------------------------------------------------------------------ sending
    def _send(self, source: Source, msg: mavlink2.MAVLink_message) -> None:
        data, now = source.pack(msg), time.monotonic()
        for link in (self.link, *self.extra_links):
            link.send(data, now)

    def _send_frame_message(self, source: Source, msg: mavlink2.MAVLink_message) -> None:
        """Send one message of the current frame and keep it, in case the frame is repeated."""
        self._last_frame.append((source, msg))
        self._send(source, msg)

    def _announce(self, notice: Notice, source: Source | None = None) -> None:
        """A STATUSTEXT, from the autopilot unless another source is given."""
        source = source or self._src.vehicle
        self._send(source, telemetry.statustext(source.mav, notice.severity, notice.text))

    def _stream_due(self, msg_id: int, time_s: float) -> bool:
        return self.streams[msg_id].due(time_s, tolerance_s=0.5 * self.sim.substep_s)

    def _step_period(self) -> PeriodResult:
        result, notices = self.vehicle.step_period(self._gcs_silent_s())
        self._last_result = result
        for notice in notices:
            self._announce(notice)
        self.frames += 1
        self._send_frame(result)
        return result

    def _send_frame(self, result: PeriodResult) -> None:
        vehicle, camera, truth = self._src.vehicle, self._src.camera, self._src.truth
        self._last_frame = []
        for imu, state in zip(result.imu, result.truth):
            if self._stream_due(mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, imu.time_s):
                self._send_frame_message(vehicle, telemetry.highres_imu(vehicle.mav, imu))
            if self._stream_due(mavlink2.MAVLINK_MSG_ID_SCALED_IMU, imu.time_s):
                self._send_frame_message(vehicle, telemetry.scaled_imu(vehicle.mav, imu))
            if self._stream_due(mavlink2.MAVLINK_MSG_ID_ATTITUDE, state.time_s):
                self._send_frame_message(vehicle, telemetry.attitude(vehicle.mav, state))
        for state in result.truth:
            if self._stream_due(mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, state.time_s):
                self._send_frame_message(truth, telemetry.local_position_ned(truth.mav, state))
                self._send_frame_message(truth, telemetry.wind_cov(truth.mav, state))
        for event in result.collisions:
            p = event.position_enu_m
            self._collision_events.append({"time_s": event.time_s, "position_enu_m": p.tolist()})
            self._announce(
                Notice(
                    Severity.CRITICAL,
                    f"COLLISION {event.number} t={event.time_s:.2f}s p=({p[0]:.2f},{p[1]:.2f},{p[2]:.2f})",
                ),
                truth,
            )
        now_s = self.sim.time_s
        if self._stream_due(mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_INT, now_s) or result.collisions:
            self._send_frame_message(
                truth,
                telemetry.named_value_int(truth.mav, now_s, COLLISION_VALUE_NAME, self.sim.collision_count),
            )
        if self._stream_due(mavlink2.MAVLINK_MSG_ID_ODOMETRY, result.camera.time_s):
            reported = self.estimator.reported(telemetry.usec(result.camera.time_s))
            self._send_frame_message(vehicle, odometry.encode(vehicle.mav, reported))
        if self._stream_due(mavlink2.MAVLINK_MSG_ID_LANDING_TARGET, result.camera.time_s):
            self._send_frame_message(camera, telemetry.landing_target(camera.mav, result.camera))

    def _send_wall_streams(self, now: float) -> None:
        wall_s = now - self._wall_start
        if self.streams[mavlink2.MAVLINK_MSG_ID_HEARTBEAT].due(wall_s):
            self._send_heartbeat()
        if self.streams[mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE].due(wall_s):
            self._send_extended_sys_state()
        if self.streams[mavlink2.MAVLINK_MSG_ID_SYS_STATUS].due(wall_s):
            self._update_load(now)
            c = self.link.counters
            self._send(
                self._src.vehicle,
                telemetry.sys_status(
                    self._src.vehicle.mav,
                    self.personality,
                    self._load,
                    c.received,
                    c.dropped,
                    (
                        c.bad_crc,
                        c.malformed,
                        c.unknown_msgid,
                        c.wrong_target + c.invalid_field + c.signing_rejected,
                    ),
                ),
            )

    def _update_load(self, now: float) -> None:
        """CPU use of this process since the last SYS_STATUS, as a fraction of one core."""
        cpu = time.process_time()
        wall0, cpu0 = self._cpu_mark
        if now > wall0:
            self._load = (cpu - cpu0) / (now - wall0)
        self._cpu_mark = (now, cpu)

    # ------------------------------------------------------------------ receiving
    def _handle(self, msg: mavlink2.MAVLink_message) -> None:
        counters = self.link.counters
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        ours = target_system in (0, self.config.system_id) and target_component in (0, AUTOPILOT_COMPONENT_ID)
        if not ours:
            counters.wrong_target += 1
            return
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            counters.unhandled += 1
            return
        handler(msg)

    def _on_setpoint(self, msg: mavlink2.MAVLink_message) -> None:
        rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        usable_mask = msg.type_mask & TYPE_MASK_ATTITUDE_IGNORED and not msg.type_mask & (
            TYPE_MASK_BODY_RATES_IGNORED | TYPE_MASK_THRUST_IGNORED
        )
        if not (usable_mask and self.vehicle.setpoint(np.array(rates), msg.thrust)):
            self.link.counters.invalid_field += 1
            return
        self._clock.on_setpoint(msg.time_boot_ms, time.monotonic())

    def _on_command(self, msg: mavlink2.MAVLink_message) -> None:
        commands: dict[int, Callable[[mavlink2.MAVLink_message], Outcome | None]] = {
            mavlink2.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink2.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL: self._stream_requests.set_message_interval,
            mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL: self._stream_requests.get_message_interval,
            mavlink2.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink2.MAV_CMD_NAV_LAND: self._cmd_land,
            mavlink2.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
        }
        command = commands.get(msg.command)
        outcome = None if command is None else command(msg)
        if outcome is None:  # ground stations probe many commands: answer UNSUPPORTED, quietly
            self.link.counters.unhandled += 1
        self._acknowledge(msg, msg.command, outcome)

    def _acknowledge(self, msg: mavlink2.MAVLink_message, command: int, outcome: Outcome | None) -> None:
        """COMMAND_ACK for ``command`` to whoever sent ``msg`` (UNSUPPORTED for no outcome); a refusal's
        reason follows it as a STATUSTEXT, and what an accepted request asked for (``_after_ack``)."""
        if outcome is None:
            result = mavlink2.MAV_RESULT_UNSUPPORTED
        else:
            result = mavlink2.MAV_RESULT_ACCEPTED if outcome.accepted else mavlink2.MAV_RESULT_DENIED
        ack = self._src.vehicle.mav.command_ack_encode(
            command, result, target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent()
        )
        self._send(self._src.vehicle, ack)
        if outcome is not None and not outcome.accepted:  # the reason follows its ACK
            self._announce(Notice(Severity.WARNING, outcome.reason))
        after, self._after_ack = self._after_ack, None
        if after is not None and outcome is not None and outcome.accepted:
            after()

    def _invalid(self, reason: str) -> Outcome:
        self.link.counters.invalid_field += 1
        return Outcome(False, reason)

    def _cmd_arm_disarm(self, msg: mavlink2.MAVLink_message) -> Outcome:
        outcome = self.vehicle.arm_disarm(msg.param1, msg.param2)
        return outcome if outcome is not None else self._invalid("ARM_DISARM: param1 must be 1 or 0")

    def _cmd_set_mode(self, msg: mavlink2.MAVLink_message) -> Outcome:
        """DO_SET_MODE: param1 the custom-mode flag, param2 (and PX4's param3) the mode."""
        outcome = self.vehicle.do_set_mode(msg.param1, msg.param2, msg.param3)
        return (
            outcome
            if outcome is not None
            else self._invalid("DO_SET_MODE: param1 needs the custom-mode flag (1)")
        )

    def _on_set_mode(self, msg: mavlink2.MAVLink_message) -> None:
        """SET_MODE (message 11, what MAVProxy's ``mode`` may send): as DO_SET_MODE, acknowledged as
        the autopilot does (PX4: a COMMAND_ACK for DO_SET_MODE; ArduPilot: for "command" 11)."""
        if not msg.base_mode & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            outcome = self._invalid("SET_MODE: base_mode needs the custom-mode flag (1)")
        else:
            outcome = self.vehicle.set_mode(
                self.personality.custom_mode(msg.custom_mode), str(msg.custom_mode)
            )
        self._acknowledge(msg, self.personality.set_mode_ack, outcome)

    def _cmd_takeoff(self, msg: mavlink2.MAVLink_message) -> Outcome:
        """MAV_CMD_NAV_TAKEOFF: param7 the altitude (m above the floor here; 0 or NaN: PX4 takes
        MIS_TAKEOFF_ALT, ArduPilot refuses)."""
        altitude_m = msg.param7 if math.isfinite(msg.param7) and msg.param7 else math.nan
        return self.autopilot.takeoff(altitude_m, self.sim.landed)

    def _cmd_land(self, msg: mavlink2.MAVLink_message) -> Outcome:
        """MAV_CMD_NAV_LAND: the land mode where the vehicle is (param5-7, a place to land at, ignored)."""
        return self.autopilot.set_mode(self.autopilot.land_mode, self.sim.time_s, self.sim.landed)

    def _cmd_request_message(self, msg: mavlink2.MAVLink_message) -> Outcome | None:
        """MAV_CMD_REQUEST_MESSAGE: param1 the message id; AUTOPILOT_VERSION, EXTENDED_SYS_STATE and
        HEARTBEAT are sent at once, after the ACK; any other is UNSUPPORTED, quietly (clients probe
        for many: home position, component metadata, ...)."""
        senders = {
            mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._send_autopilot_version,
            mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._send_extended_sys_state,
            mavlink2.MAVLINK_MSG_ID_HEARTBEAT: self._send_heartbeat,
        }
        send = senders.get(int(msg.param1)) if math.isfinite(msg.param1) else None
        if send is None:
            return None
        self._after_ack = send
        return ACCEPTED

    def _on_command_int(self, msg: mavlink2.MAVLink_message) -> None:
        """COMMAND_INT is not supported (no frames of reference to resolve): ACK UNSUPPORTED, so a
        client falls back to COMMAND_LONG instead of waiting out its retries."""
        self.link.counters.unhandled += 1
        self._acknowledge(msg, msg.command, None)

    def _cmd_request_capabilities(self, msg: mavlink2.MAVLink_message) -> Outcome:
        """MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (param1 = 1): AUTOPILOT_VERSION."""
        if msg.param1 != 1:
            return self._invalid("REQUEST_AUTOPILOT_CAPABILITIES: param1 must be 1")
        self._after_ack = self._send_autopilot_version
        return ACCEPTED

    def _send_autopilot_version(self) -> None:
        vehicle = self._src.vehicle
        self._send(vehicle, telemetry.autopilot_version(vehicle.mav, self.personality, self.sim.config.seed))

    def _send_heartbeat(self) -> None:
        vehicle = self._src.vehicle
        self._send(vehicle, telemetry.heartbeat(vehicle.mav, self.personality, self.autopilot))

    def _on_heartbeat(self, msg: mavlink2.MAVLink_message) -> None:
        """A peer's HEARTBEAT: when each system was last heard (ArduPilot's ground station failsafe)."""
        self.heartbeats_heard[msg.get_srcSystem()] = time.monotonic()

    def _gcs_silent_s(self) -> float | None:
        """Wall seconds since the ground station the autopilot watches (SYSID_MYGCS) sent a HEARTBEAT;
        None if it watches none or has never heard it."""
        system = getattr(self.autopilot, "gcs_system_id", None)
        heard = self.heartbeats_heard.get(system) if system is not None else None
        return None if heard is None else time.monotonic() - heard

    def _send_extended_sys_state(self) -> None:
        vehicle = self._src.vehicle
        state = self.vehicle.landed_state()
        self._send(vehicle, vehicle.mav.extended_sys_state_encode(mavlink2.MAV_VTOL_STATE_UNDEFINED, state))

    def _stream_now(self, stream: Stream) -> float:
        return self.sim.time_s if stream.clock is StreamClock.SIM else time.monotonic() - self._wall_start

    def _refresh_held_frame(self, enabled: set[int]) -> None:
        """Streams turned on while a lock-step clock holds the first frame (no setpoint yet, as a
        companion asking for its streams finds it): the held frame, sent again until then, gains
        their messages of that frame, before the camera's, which closes it."""
        result = self._last_result
        if result is None or not self._clock.holding:
            return
        vehicle = self._src.vehicle
        extra: list[tuple[Source, mavlink2.MAVLink_message]] = []
        if mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU in enabled:
            extra += [(vehicle, telemetry.highres_imu(vehicle.mav, s)) for s in result.imu]
        if mavlink2.MAVLINK_MSG_ID_SCALED_IMU in enabled:
            extra += [(vehicle, telemetry.scaled_imu(vehicle.mav, s)) for s in result.imu]
        if mavlink2.MAVLINK_MSG_ID_ATTITUDE in enabled:
            extra.append((vehicle, telemetry.attitude(vehicle.mav, result.truth[-1])))
        self._last_frame = extra + self._last_frame

    def _on_timesync(self, msg: mavlink2.MAVLink_message) -> None:
        if msg.tc1 != 0:  # someone else's answer
            self.link.counters.unhandled += 1
            return
        vehicle = self._src.vehicle
        self._send(vehicle, vehicle.mav.timesync_encode(int(round(self.sim.time_s * 1e9)), msg.ts1))

    # ------------------------------------------------------------------ summary
    def summary(self) -> RunSummary:
        clearance = self.sim.min_clearance_m
        return RunSummary(
            sim_time_s=self.sim.time_s,
            wall_time_s=time.monotonic() - self._wall_start,
            frames=self.frames,
            collisions=self.sim.collision_count,
            collision_events=list(self._collision_events),
            min_clearance_m=None if math.isinf(clearance) else clearance,
            failsafes=self.autopilot.failsafe_count,
            packets=self.link.counters.as_dict(),
            clock=self._clock.stats(),
            noise_scale=self.sim.noise_scale,
            seed=self.sim.config.seed,
        )
