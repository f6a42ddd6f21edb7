"""The physics behind the firmware: one rotorpy sub-step per servo frame, in lock-step.

:class:`PhysicsBridge` is what every firmware's bridge shares: the vehicle, its truth, collisions,
camera and summary around the physics steps; :class:`FirmwareBridge` is ArduCopter's (its JSON
interface), :class:`~sim_vehicle.firmware.hil.HilBridge` PX4's (its simulator MAVLink interface).

For every 40-byte servo frame the firmware sends (:mod:`sim_vehicle.firmware.jsonlink`), the
bridge turns the four motor PWMs into rotor speeds (:mod:`sim_vehicle.firmware.motors`), steps
:class:`~sim_vehicle.physics.rotorpy_backend.RotorpySim` one sub-step in its motor-speed mode
(wind, motion noise, floor, fcl collisions as ever) and answers with the state as one JSON line;
the firmware waits for it, so the physics sets the pace and the firmware's clock is the physics
time. A frame sent again (same count: the answer was lost) is answered again, unstepped.

Around the steps, in physics time: every IMU period (60 Hz) a truth sample (recorded, and
streamed to monitors on an optional UDP port as LOCAL_POSITION_NED + WIND_COV from the truth
component 25, as :mod:`sim_vehicle.server` does); every camera period (30 Hz) the overhead
camera's LANDING_TARGET (system 1, component 100) into the firmware's SERIAL1
(:class:`~sim_vehicle.firmware.sidelink.SideLink`), which routes it to the companion's port.
"""

from __future__ import annotations

import errno
import math
import select
import socket
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from companion.jsonsafe import dumps
from companion.mavlink.ids import TRUTH_COMPONENT_ID, VEHICLE_SYSTEM_ID
from sim_vehicle import telemetry
from sim_vehicle.firmware.jsonlink import PhysicsState, ServoFrame
from sim_vehicle.firmware.motors import MotorMap, MotorOutput, rotor_channels
from sim_vehicle.firmware.sidelink import SideLink
from sim_vehicle.link import Source, UdpLink
from sim_vehicle.physics import CollisionEvent, TruthSample
from sim_vehicle.physics.rotorpy_backend import RotorpySim

SERVICE_S = 0.02  # wall time between services of the side and truth links
FIRST_FRAME_TIMEOUT_S = 15.0  # wall time for the firmware's first servo frame (it sends one within ~0.1 s)
MAX_SELECT_S = 0.1  # wake at least this often (stop requests, a firmware that exited)
COLLISION_VALUE_NAME = "COLLIDE"  # the truth stream's collision counter (as sim_vehicle.server's)
# ArduPilot keeps MOT_THST_HOVER within these (AP_MotorsMulticopter: THST_HOVER_MIN / _MAX)
THST_HOVER_RANGE = (0.125, 0.6875)
# The thrust the companion asks for (SET_ATTITUDE_TARGET with GUID_OPTIONS bit 3) is the thrust the
# rotors give, as MotorOutput makes it linear, only without two corrections ArduCopter applies on top:
# battery-voltage compensation (the stock copter.parm's MOT_BAT_VOLT_MAX 12.8 V against its simulated
# 12.6 V battery raised every thrust by ~3 %: the companion's EKF, which takes the thrust from the
# setpoint, then read 0.13 m/s^2 more lift at hover than it predicted and sat 2 cm low) and angle
# boost (throttle / cos(tilt): the companion's controller tilts its thrust vector itself)
THRUST_AS_ASKED = {"MOT_BAT_VOLT_MAX": 0.0, "ATC_ANGLE_BOOST": 0.0}


@dataclass(frozen=True)
class BridgeConfig:
    """Where the bridge listens and talks; ports are the firmware instance's."""

    host: str = "127.0.0.1"
    json_port: int = 9002  # the firmware's servo frames (9002 + 10 * instance)
    serial1_port: int = 5762  # the firmware's SERIAL1, where the camera speaks (5762 + 10 * instance)
    truth_port: int | None = None  # UDP: ground truth for monitors (0: a free port; None: none)
    duration_s: float | None = None  # stop after this much physics time (None: until stopped)
    motor_output: MotorOutput = field(default_factory=MotorOutput)


@dataclass
class TruthLog:
    """The true position (world ENU, m) and wind (ENU, m/s) at every IMU period."""

    times_s: list[float] = field(default_factory=list)
    positions_enu_m: list[list[float]] = field(default_factory=list)
    winds_enu_mps: list[list[float]] = field(default_factory=list)

    def append(self, sample: TruthSample) -> None:
        self.times_s.append(sample.time_s)
        self.positions_enu_m.append([float(v) for v in sample.state[0:3]])
        self.winds_enu_mps.append([float(v) for v in sample.wind_enu_mps])

    def write_csv(self, path: str | Path) -> None:
        """As the flight harness writes truth.csv: time_s, x_m, y_m, z_m (world ENU: x east, y north)."""
        rows = [
            f"{t:.4f},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f}" for t, p in zip(self.times_s, self.positions_enu_m)
        ]
        Path(path).write_text("time_s,x_m,y_m,z_m\n" + "".join(row + "\n" for row in rows))


@dataclass(frozen=True)
class BridgeSummary:
    """The outcome of a run in the loop (``--summary-json``; schema_version 1)."""

    sim_time_s: float
    wall_time_s: float
    physics_frames: int
    repeated_frames: int  # frames the firmware sent again (answered again, not stepped)
    camera_frames: int
    camera_sent: int  # LANDING_TARGETs into the firmware (the rest: before SERIAL1 was up)
    collisions: int
    collision_events: list[dict[str, object]]
    min_clearance_m: float | None  # robot surface to nearest obstacle surface; None: no obstacles
    noise_scale: float
    seed: int
    firmware: str | None  # "ArduCopter V4.6.2": the banner, else AUTOPILOT_VERSION (None: not heard)
    firmware_version: dict[str, object] | None
    frame: str  # the ArduPilot frame the rotors matched, e.g. "quad X"
    statustexts: list[dict[str, object]]  # the firmware's STATUSTEXTs with the physics time heard
    failure: str | None = None  # why the run stopped early (the firmware exited or never answered)
    # PX4 (lock-step HIL): sensor frames it left unanswered for a second of wall time, flown on the
    # last controls (0 in a healthy run; ArduCopter resends instead: repeated_frames)
    unanswered_frames: int = 0
    schema_version: int = 1

    def write(self, path: str | Path) -> None:
        Path(path).write_text(dumps(asdict(self), indent=2) + "\n")


class PhysicsBridge(ABC):
    """rotorpy's vehicle behind a firmware: what every bridge does around the physics steps (truth,
    camera, collisions, the side link's service, the loop, the summary), whatever the firmware's
    interface."""

    def __init__(
        self, sim: RotorpySim, side: SideLink, host: str, truth_port: int | None, duration_s: float | None
    ) -> None:
        self.sim = sim
        self.side = side
        self.duration_s = duration_s
        mr = sim.multirotor
        self._speed_range_radps = (float(mr.rotor_speed_min), float(mr.rotor_speed_max))
        self._truth_every = round(
            sim.params.camera_rate_hz * sim.config.substeps_per_period / sim.params.imu_rate_hz
        )
        self._camera_every = sim.config.substeps_per_period
        self.truth = TruthLog()
        self.truth_link = (
            None if truth_port is None else UdpLink(host, truth_port, VEHICLE_SYSTEM_ID, TRUTH_COMPONENT_ID)
        )
        self._truth_source = Source(VEHICLE_SYSTEM_ID, TRUTH_COMPONENT_ID)
        self.physics_frames = 0
        self.repeated_frames = 0
        self.camera_frames = 0
        self.camera_sent = 0
        self._collision_events: list[dict[str, object]] = []
        self._wall_start = time.monotonic()
        self._wall_end: float | None = None
        self.failure: str | None = None  # why the run stopped early, if it did
        self.stopping = False  # set by whoever stops the firmware on purpose: its exit is no failure

    @property
    @abstractmethod
    def frame(self) -> str:
        """The rotor layout the firmware was told (the summary's ``frame``)."""

    @property
    def hover_thrust(self) -> float:
        """The normalized thrust that holds this vehicle in still air (thrust linear between the
        rotors' limits, :class:`MotorOutput`)."""
        k_eta = float(self.sim.multirotor.k_eta)
        low, high = (4.0 * k_eta * w * w for w in self._speed_range_radps)
        return (self.sim.hover_thrust_n - low) / (high - low)

    @property
    def truth_address(self) -> tuple[str, int] | None:
        return None if self.truth_link is None else self.truth_link.address

    def _stepped(self, event: CollisionEvent | None) -> None:
        """After one physics sub-step: count it, and its collision, truth and camera frame if due."""
        self.physics_frames += 1
        if event is not None:
            self._on_collision(event)
        index = self.sim.substep_index
        if index % self._truth_every == 0:
            self._on_truth(TruthSample(self.sim.time_s, self.sim.state, self.sim.wind_enu_mps))
        if index % self._camera_every == 0:
            self._on_camera()

    def _serve(
        self, stop: threading.Event, alive: Callable[[], bool] | None, exchange: Callable[[], None]
    ) -> BridgeSummary:
        """Run ``exchange`` (one pass of the firmware's protocol, waiting at most ``MAX_SELECT_S``)
        until ``stop`` is set, ``duration_s`` of physics time has passed or the firmware has gone
        (:meth:`_ended`), the side link serviced every ``SERVICE_S`` of wall time; the summary."""
        self._wall_start = time.monotonic()
        next_service = 0.0
        duration = self.duration_s
        while not stop.is_set() and (duration is None or self.sim.time_s < duration - 1e-9):
            exchange()
            now = time.monotonic()
            if now >= next_service:
                self.service_links(now)
                next_service = now + SERVICE_S
                if self._ended(now, alive):
                    break
        self._wall_end = time.monotonic()
        return self.summary()

    def _ended(self, now: float, alive: Callable[[], bool] | None) -> bool:
        """Whether the firmware has gone: exited, or never sent a frame. ``failure`` says why,
        unless it was stopped on purpose (``stopping``)."""
        if alive is not None and not alive():
            self.failure = None if self.stopping else "the firmware exited"
            return True
        if self.physics_frames == 0 and now - self._wall_start > FIRST_FRAME_TIMEOUT_S:
            self.failure = f"no servo frame from the firmware within {FIRST_FRAME_TIMEOUT_S:g} s"
            return True
        return False

    # ------------------------------------------------------------------ around the steps
    def _on_truth(self, sample: TruthSample) -> None:
        self.truth.append(sample)
        if self.truth_link is None or not self.truth_link.peers:
            return
        mav, now = self._truth_source.mav, time.monotonic()
        for msg in (telemetry.local_position_ned(mav, sample), telemetry.wind_cov(mav, sample)):
            self.truth_link.send(self._truth_source.pack(msg), now)

    def _on_camera(self) -> None:
        self.camera_frames += 1
        sample = self.sim.camera_sample()
        if self.side.send(telemetry.landing_target(self.side.source.mav, sample)):
            self.camera_sent += 1

    def _on_collision(self, event: CollisionEvent) -> None:
        position = [float(v) for v in event.position_enu_m]
        self._collision_events.append(
            {"number": event.number, "time_s": event.time_s, "position_enu_m": position}
        )
        if self.truth_link is not None:
            msg = telemetry.named_value_int(
                self._truth_source.mav, event.time_s, COLLISION_VALUE_NAME, event.number
            )
            self.truth_link.send(self._truth_source.pack(msg), time.monotonic())

    def service_links(self, now: float) -> None:
        """Connect and read the side link; admit monitors to the truth link (wall time ``now``)."""
        self.side.service(now, self.sim.time_s)
        if self.truth_link is not None:
            self.truth_link.receive(now)  # monitors' HEARTBEATs make them peers

    # ------------------------------------------------------------------ the outcome
    def summary(self) -> BridgeSummary:
        sim, side = self.sim, self.side
        end = self._wall_end if self._wall_end is not None else time.monotonic()
        version = side.version
        return BridgeSummary(
            sim_time_s=sim.time_s,
            wall_time_s=end - self._wall_start,
            physics_frames=self.physics_frames,
            repeated_frames=self.repeated_frames,
            camera_frames=self.camera_frames,
            camera_sent=self.camera_sent,
            collisions=sim.collision_count,
            collision_events=list(self._collision_events),
            min_clearance_m=sim.min_clearance_m if math.isfinite(sim.min_clearance_m) else None,
            noise_scale=sim.noise_scale,
            seed=sim.config.seed,
            firmware=side.firmware,
            firmware_version=None if version is None else asdict(version),
            frame=self.frame,
            statustexts=[asdict(t) for t in side.statustexts],
            failure=self.failure,
        )

    def close(self) -> None:
        """Close the side and truth links (a subclass closes its own sockets too)."""
        self.side.close()
        if self.truth_link is not None:
            self.truth_link.close()


class FirmwareBridge(PhysicsBridge):
    """rotorpy's vehicle in its motor-speed mode behind the firmware's JSON interface."""

    def __init__(self, sim: RotorpySim, config: BridgeConfig | None = None) -> None:
        self.config = config or BridgeConfig()
        side = SideLink(self.config.host, self.config.serial1_port)
        super().__init__(sim, side, self.config.host, self.config.truth_port, self.config.duration_s)
        self.motor_map: MotorMap = rotor_channels(sim.vehicle)
        self.motor_output = self.config.motor_output
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((self.config.host, self.config.json_port))
        self.sock.setblocking(False)
        self._last_count: int | None = None
        self._reply: bytes | None = None

    @property
    def frame(self) -> str:
        return self.motor_map.frame.name

    # ------------------------------------------------------------------ what the firmware must say
    def firmware_parameters(self) -> dict[str, float]:
        """The parameters that make the firmware fly this vehicle: its frame (the rotor layout), the
        motor output model, the hover thrust (clamped to ArduPilot's range) and the physics rate."""
        hover = min(max(self.hover_thrust, THST_HOVER_RANGE[0]), THST_HOVER_RANGE[1])
        return {
            **self.motor_map.parameters(),
            **self.motor_output.parameters(),
            "MOT_THST_HOVER": round(hover, 4),
            **THRUST_AS_ASKED,
            "SIM_RATE_HZ": round(1.0 / self.sim.substep_s),
        }

    @property
    def json_address(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()
        return host, port

    # ------------------------------------------------------------------ the loop
    def run(self, stop: threading.Event, alive: Callable[[], bool] | None = None) -> BridgeSummary:
        """Answer the firmware until ``stop`` is set, ``duration_s`` of physics time has passed,
        ``alive()`` says the firmware has gone or it never sent a frame (``failure`` says which)."""
        return self._serve(stop, alive, self._answer_ready)

    def _answer_ready(self) -> None:
        """Answer the servo frames that arrive within ``MAX_SELECT_S``."""
        readable, _, _ = select.select([self.sock], [], [], MAX_SELECT_S)
        if readable:
            self.answer_pending()

    def answer_pending(self) -> None:
        """Answer every servo frame waiting on the socket."""
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except BlockingIOError:
                return
            except OSError as exc:  # ICMP from a firmware that went away
                if exc.errno in (errno.ECONNREFUSED, errno.EHOSTUNREACH):
                    continue
                raise
            self._answer(data, addr)

    def _answer(self, data: bytes, addr: tuple[str, int]) -> None:
        frame = ServoFrame.parse(data)
        if frame is None:
            return
        if frame.frame_count == self._last_count and self._reply is not None:
            self.repeated_frames += 1
        else:
            self._last_count = frame.frame_count
            self._reply = self.step_frame(frame).line()
        try:
            self.sock.sendto(self._reply, addr)
        except OSError:  # the firmware gone: it resends its frame when it is back
            pass

    def step_frame(self, frame: ServoFrame) -> PhysicsState:
        """One physics sub-step under the frame's motor PWMs; the state the firmware gets back."""
        rotor_pwm_us = self.motor_map.rotor_pwm_us(frame.pwm_us)
        speeds_radps = self.motor_output.rotor_speeds_radps(rotor_pwm_us, *self._speed_range_radps)
        self._stepped(self.sim.step_rotor_speeds(speeds_radps))
        return self.state()

    def state(self) -> PhysicsState:
        """The vehicle's state now, as the firmware reads it."""
        s = self.sim.rotorpy_state
        accel = self.sim.specific_force_flu_mps2()
        return PhysicsState.of_enu_flu(self.sim.time_s, s["w"], accel, s["x"], s["v"], s["q"])

    def close(self) -> None:
        super().close()
        self.sock.close()
