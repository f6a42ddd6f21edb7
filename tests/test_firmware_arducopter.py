"""The real firmware in the loop: ArduCopter SITL flying rotorpy's multirotor through its motors.

Without the firmware: the motor order against ArduPilot's quad-X mixer and rotorpy's own torques,
the PWM mapping against ArduPilot's thrust linearization, the JSON line the firmware's strict
parser takes, the bridge answering servo frames over real UDP, the armed idle (the vehicle rests,
its accelerometer reading the floor's reaction), finding the binary.

With it (``LQGO_ARDUCOPTER``: an ArduCopter SITL binary; its copter.parm from
``LQGO_ARDUCOPTER_PARAMS`` or beside it), one boot of ``lqgo sim --firmware`` for the module,
flown by pymavlink on the firmware's own port: it sets its EKF origin, arms in GUIDED_NOGPS
(refused for ~25 s of physics after boot: that wait is most of the ~50 s the module costs), climbs,
holds and lands on SET_ATTITUDE_TARGET with GUID_OPTIONS bit 3 while staying level (a wrong motor
order flips it on take-off), it leaves the floor only after its ~2.6 s armed idle, its own
accelerometer reading +g up until then, and the overhead camera's LANDING_TARGET reaches the client.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.geometry import Box
from companion.models import quadrotor as quad
from companion.models.airframe import load_airframe
from mission.world import World
from sim_vehicle.config import PhysicsConfig
from sim_vehicle.firmware.arducopter import (
    ENV_BINARY,
    ENV_PARAMS,
    ArduCopterProcess,
    FirmwareConfig,
    FirmwareFiles,
    FirmwareNotFound,
    firmware_physics,
    free_instance,
    locate_firmware,
)
from sim_vehicle.firmware.bridge import BridgeConfig, FirmwareBridge
from sim_vehicle.firmware.jsonlink import PhysicsState, ServoFrame
from sim_vehicle.firmware.motors import QUAD_PLUS, QUAD_X, MotorOutput, rotor_channels
from sim_vehicle.physics.rotorpy_backend import default_vehicle

FIRMWARE = os.environ.get(ENV_BINARY)
needs_firmware = pytest.mark.skipif(
    not FIRMWARE,
    reason=f"needs ArduCopter SITL: set {ENV_BINARY} to its binary (./waf configure --board sitl && ./waf "
    f"copter) and {ENV_PARAMS} to its copter.parm unless one lies beside it; .ci/run does when it is there",
)
GUIDED_NOGPS = 20
LIFTOFF_M = 0.05  # the truth this far above the floor: off it
GUID_OPTIONS_THRUST = 8  # bit 3: SET_ATTITUDE_TARGET's thrust is a thrust, not a climb rate


def paper_sim(world: World | None = None, **config):
    params = load_airframe("paper").params
    return firmware_physics(params, world or World(), PhysicsConfig(**config))


# ---------------------------------------------------------------------- the motors, no firmware
def ardupilot_factors(bearing_deg: float, clockwise: bool) -> np.ndarray:
    """AP_MotorsMatrix::add_motor: roll cos(bearing + 90), pitch cos(bearing), yaw +1 for a CCW
    propeller; a motor raised alone pushes the body by these signs (FRD: roll right, nose up, yaw right)."""
    b = math.radians(bearing_deg)
    return np.array([math.cos(b + math.pi / 2), math.cos(b), -1.0 if clockwise else 1.0])


def test_the_hummingbird_is_a_quad_x_and_each_motor_pushes_as_arducopters_mixer_says():
    vehicle = default_vehicle(load_airframe("paper").params)
    motor_map = rotor_channels(vehicle)
    assert motor_map.frame is QUAD_X and motor_map.channels == (2, 0, 3, 1)  # r1..r4 <- motors 3, 1, 4, 2
    sim = paper_sim()
    mr, hover = sim.multirotor, math.sqrt(sim.hover_thrust_n / (4 * float(sim.multirotor.k_eta)))
    for motor in QUAD_X.motors:
        speeds = np.full(4, hover)
        speeds[motor_map.channels.index(motor.number - 1)] += 50.0  # this ArduPilot motor up
        _, torque_flu = mr.compute_body_wrench(np.zeros(3), speeds, np.zeros(3))
        torque_frd = frames.flu_to_frd(np.ravel(torque_flu))
        expected = ardupilot_factors(motor.bearing_deg, motor.clockwise)
        assert np.all(np.sign(torque_frd) == np.sign(np.round(expected, 6))), (motor, torque_frd)


def test_rotors_on_the_axes_are_a_plus_frame_and_a_wrong_spin_is_refused():
    d = 0.17
    plus = {
        "rotor_pos": {"r1": d * np.array([1.0, 0, 0]), "r2": d * np.array([0, -1.0, 0]),
                      "r3": d * np.array([-1.0, 0, 0]), "r4": d * np.array([0, 1.0, 0])},
        "rotor_directions": np.array([1, -1, 1, -1]),
    }  # fmt: skip
    motor_map = rotor_channels(plus)
    assert motor_map.frame is QUAD_PLUS and motor_map.parameters()["FRAME_TYPE"] == 0
    assert motor_map.channels == (2, 0, 3, 1)  # front, right, back, left <- motors 3, 1, 4, 2
    flipped = dict(default_vehicle(load_airframe("paper").params), rotor_directions=np.array([-1, 1, -1, 1]))
    with pytest.raises(ValueError, match="rotor_directions must be flipped"):
        rotor_channels(flipped)


def ardupilot_actuator(thrust: float, out: MotorOutput) -> float:
    """AP_MotorsMulticopter::thrust_to_actuator with no battery or density compensation."""
    e = out.thrust_expo
    ratio = ((e - 1.0) + math.sqrt((1.0 - e) ** 2 + 4.0 * e * thrust)) / (2.0 * e)
    return out.spin_min + (out.spin_max - out.spin_min) * ratio


def test_the_pwm_mapping_makes_the_firmwares_normalized_thrust_linear():
    out, low, high = MotorOutput(), 0.0, 663.0
    k_eta = 5.57e-6
    for thrust in np.linspace(0.0, 1.0, 11):
        pwm = out.pwm_min_us + (out.pwm_max_us - out.pwm_min_us) * ardupilot_actuator(thrust, out)
        omega = out.rotor_speeds_radps(np.array([pwm]), low, high)[0]
        assert k_eta * omega**2 == pytest.approx(thrust * k_eta * high**2, abs=1e-9)
    assert out.rotor_speeds_radps(np.array([1000.0, 1100.0, 1150.0]), 10.0, high) == pytest.approx([10.0] * 3)
    assert out.rotor_speeds_radps(np.array([2000.0]), 10.0, high) == pytest.approx([high])


def test_the_firmware_is_told_the_frame_the_motor_model_and_the_hover_thrust():
    bridge = FirmwareBridge(paper_sim(), BridgeConfig(json_port=0, serial1_port=1))
    try:
        params = bridge.firmware_parameters()
    finally:
        bridge.close()
    assert params["FRAME_CLASS"] == 1 and params["FRAME_TYPE"] == 1
    assert (
        params["MOT_SPIN_MIN"] == 0.15 and params["MOT_THST_EXPO"] == 0.65 and params["SIM_RATE_HZ"] == 1200
    )
    # motors sized for the airframe's max_thrust_n (9.8 N): hover 4.905 N / 9.8 N
    assert params["MOT_THST_HOVER"] == pytest.approx(0.5005, abs=1e-4)
    assert bridge.sim.multirotor.rotor_speed_max == pytest.approx(math.sqrt(9.8 / (4 * 5.57e-6)))


# ---------------------------------------------------------------------- the JSON interface
def test_the_json_line_is_what_the_firmwares_parser_takes():
    state = PhysicsState.of_enu_flu(
        2.5, np.array([0.1, 0.0, 0.0]), np.array([0.0, 0.0, 9.81]), np.array([9.2, 2.5, 1e-12]),
        np.array([1.0, 0.0, -0.5]), np.array([0.0, 0.0, 0.0, 1.0]),
    )  # fmt: skip
    line = state.line()
    assert line.startswith(b"\n{") and line.endswith(b"}\n") and line.count(b"\n") == 2
    text = line.decode()
    assert " " not in text
    numbers = re.findall(r'(?<=[:\[,])(?!")[^\[\]{},:]+', text)
    assert len(numbers) == 17 and all(re.fullmatch(r"-?\d+\.\d{9}", n) for n in numbers), numbers
    parsed = json.loads(text)
    assert parsed["position"] == pytest.approx([2.5, 9.2, 0.0])  # NED: north, east, down
    assert parsed["velocity"] == pytest.approx([0.0, 1.0, 0.5])
    assert parsed["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -9.81])  # FRD: at rest, -g
    assert parsed["imu"]["gyro"] == pytest.approx([0.1, 0.0, 0.0])
    # facing east in the paper's frame: yaw 90 deg in NED
    roll, pitch, yaw = frames.euler_from_matrix(frames.matrix_from_quaternion(np.array(parsed["quaternion"])))
    assert (roll, pitch, yaw) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-9)


def test_the_quaternion_is_the_attitude_in_ned_and_frd():
    from scipy.spatial.transform import Rotation

    from sim_vehicle.firmware.jsonlink import ned_frd_quaternion

    for r in Rotation.random(50, random_state=3):
        q = np.array(ned_frd_quaternion(r.as_quat()))
        expected = frames.attitude_enu_flu_to_ned_frd(r.as_matrix())
        assert frames.matrix_from_quaternion(q) == pytest.approx(expected, abs=1e-9)


def test_servo_frames_parse_and_others_do_not():
    frame = ServoFrame(1200, 7, tuple(range(1000, 1016)))
    assert ServoFrame.parse(frame.pack()) == frame and len(frame.pack()) == 40
    assert ServoFrame.parse(b"\x00" * 40) is None and ServoFrame.parse(frame.pack()[:39]) is None


def test_the_bridge_answers_each_frame_over_udp_and_a_repeated_one_unstepped():
    sim = paper_sim(start_enu_m=(2.0, 3.0))
    bridge = FirmwareBridge(sim, BridgeConfig(json_port=0, serial1_port=1))
    firmware = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    firmware.settimeout(2.0)
    try:
        lines = []
        for count in (0, 1, 1, 2):
            firmware.sendto(ServoFrame(1200, count, (1000,) * 16).pack(), bridge.json_address)
            bridge.answer_pending()
            lines.append(firmware.recv(4096))
    finally:
        firmware.close()
        bridge.close()
    assert lines[1] == lines[2] and bridge.physics_frames == 3 and bridge.repeated_frames == 1
    first, last = json.loads(lines[0].decode()), json.loads(lines[3].decode())
    assert first["timestamp"] == pytest.approx(1 / 1200) and last["timestamp"] == pytest.approx(3 / 1200)
    assert last["position"] == pytest.approx([3.0, 2.0, 0.0])  # landed where it started, NED
    assert last["imu"]["accel_body"] == pytest.approx([0.0, 0.0, -9.81])  # on the floor: -g in FRD


ARMED_IDLE_S, SPOOL_S = 2.6, 0.5  # ArduCopter after the arm: 2 s arming delay + spool-up (MOT_SPOOL_TIME)
MOT_SPIN_ARM = 0.10  # the command the armed motors idle at (ArduCopter's default)


@pytest.mark.slow
def test_the_armed_idle_leaves_the_vehicle_resting_and_its_accelerometer_reads_the_floor():
    """ArduCopter holds its armed motors at MOT_SPIN_ARM (below MOT_SPIN_MIN) for ~2.6 s after the
    arm, then spools up to MOT_SPIN_MIN over MOT_SPOOL_TIME, whatever the companion asks: through all
    of it the Hummingbird `lqgo fly --firmware` flies stays where it rests, level and still, and
    the accelerometer reads the floor's reaction (+g up: FRD z -g); above the hover thrust it lifts
    off and reads the rotors' thrust over the mass."""
    params = load_airframe("hummingbird").params
    sim = firmware_physics(params, World(), PhysicsConfig(airframe="hummingbird", start_enu_m=(2.0, 3.0)))
    bridge = FirmwareBridge(sim, BridgeConfig(json_port=0, serial1_port=1))
    out, rate_hz, g = bridge.motor_output, 1200, sim.gravity_mps2
    span_us = out.pwm_max_us - out.pwm_min_us

    def pwm_us(command: float) -> int:
        return round(out.pwm_min_us + span_us * command)

    idle = [pwm_us(MOT_SPIN_ARM)] * round(ARMED_IDLE_S * rate_hz)
    spool = [pwm_us(c) for c in np.linspace(MOT_SPIN_ARM, out.spin_min, round(SPOOL_S * rate_hz))]
    try:
        resting = [
            bridge.step_frame(ServoFrame(rate_hz, k, (p,) * 4 + (0,) * 12))
            for k, p in enumerate(idle + spool)
        ]
        climb_pwm = pwm_us(ardupilot_actuator(0.7, out))
        count = len(resting)
        climbing = [
            bridge.step_frame(ServoFrame(rate_hz, count + k, (climb_pwm,) * 4 + (0,) * 12))
            for k in range(120)
        ]
    finally:
        bridge.close()
    assert resting[-1].timestamp_s == pytest.approx(ARMED_IDLE_S + SPOOL_S, abs=1e-3)
    for state in resting:
        assert state.position_ned_m == pytest.approx((3.0, 2.0, 0.0), abs=1e-9)  # north, east: where it rests
        assert state.velocity_ned_mps == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
        assert state.accel_frd_mps2 == pytest.approx((0.0, 0.0, -g), abs=1e-9)  # the floor's reaction, +g up
        roll, pitch, _ = frames.euler_from_matrix(
            frames.matrix_from_quaternion(np.array(state.quaternion_ned_frd))
        )
        assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-9)
    last = climbing[-1]
    assert last.position_ned_m[2] < -0.01 and last.velocity_ned_mps[2] < -0.2  # 0.1 s later: up (NED z falls)
    # 0.7 of full thrust (the airframe's max_thrust_n) over the mass, less the drag of the climb (2.5 %)
    assert -last.accel_frd_mps2[2] == pytest.approx(0.7 * params.max_thrust_n / params.mass_kg, rel=0.05)


@pytest.mark.slow
def test_the_bridge_counts_collisions_with_the_world_and_streams_the_truth():
    """Full throttle from the floor into a box 1 m up: one contact, in the summary and on the truth
    link (LOCAL_POSITION_NED and COLLIDE from component 25, as sim_vehicle.server sends them)."""
    world = World(obstacles=(Box([0.0, 0.0, 1.0], [2.0, 2.0, 2.0]),))
    sim = paper_sim(world, start_enu_m=(1.0, 1.0), noise_scale=0.0)
    bridge = FirmwareBridge(sim, BridgeConfig(json_port=0, serial1_port=1, truth_port=0))
    monitor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    monitor.bind(("127.0.0.1", 0))
    monitor.settimeout(0.5)
    mav = mavlink2.MAVLink(None, 255, 190)
    try:
        beat = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        monitor.sendto(beat.pack(mav), bridge.truth_address)
        time.sleep(0.05)
        bridge.service_links(time.monotonic())  # the monitor's HEARTBEAT makes it a peer
        for count in range(1200):  # 1 s
            bridge.step_frame(ServoFrame(1200, count, (2000,) * 4 + (0,) * 12))
        heard = []
        while True:
            try:
                heard += mav.parse_buffer(monitor.recv(65536)) or []
            except socket.timeout:
                break
        summary = bridge.summary()
    finally:
        monitor.close()
        bridge.close()
    assert summary.collisions == 1 and summary.collision_events[0]["position_enu_m"][2] > 0.5
    kinds = {(m.get_type(), m.get_srcComponent()) for m in heard}
    assert {("LOCAL_POSITION_NED", 25), ("WIND_COV", 25), ("NAMED_VALUE_INT", 25)} <= kinds
    assert len(bridge.truth.times_s) == 60  # every IMU period (60 Hz)


# ---------------------------------------------------------------------- finding the firmware
def test_the_firmware_is_found_through_the_environment_or_said_missing(tmp_path):
    with pytest.raises(FirmwareNotFound, match=ENV_BINARY):
        locate_firmware(environ={})
    binary = tmp_path / "arducopter"
    binary.write_text("#!/bin/sh\n")
    binary.chmod(0o755)
    with pytest.raises(FirmwareNotFound, match=ENV_PARAMS):
        locate_firmware(environ={ENV_BINARY: str(binary)})
    (tmp_path / "copter-9.9.parm").write_text("FRAME_CLASS 1\n")
    found = locate_firmware(environ={ENV_BINARY: str(binary)})
    assert found.binary == binary.resolve() and found.defaults.name == "copter-9.9.parm"
    other = tmp_path / "mine.parm"
    other.write_text("")
    assert locate_firmware(environ={ENV_BINARY: str(binary), ENV_PARAMS: str(other)}).defaults == other


def test_the_firmware_finds_its_defaults_in_a_folder_whose_name_has_commas(tmp_path):
    """ArduCopter splits --defaults at commas: a run folder named for its wind (``wind1,0,0``) made it
    look for half a path and panic. Both files are in its working directory, named relative to it."""
    binary = tmp_path / "arducopter"
    binary.write_text('#!/bin/sh\nfor a in "$@"; do echo "$a"; done > argv.txt\n')
    binary.chmod(0o755)
    stock = tmp_path / "copter, stock.parm"
    stock.write_text("FRAME_CLASS 1\nMOT_SPIN_ARM 0.1\n")
    work = tmp_path / "3-window-seed0-wind1,0,0-light"
    process = ArduCopterProcess(FirmwareConfig(FirmwareFiles(binary, stock), work_dir=work))
    process.start({"MOT_THST_HOVER": 0.5})
    assert process.proc is not None and process.proc.wait(30) == 0  # the stand-in exits by itself
    process.stop()
    argv = (work / "argv.txt").read_text().splitlines()
    names = argv[argv.index("--defaults") + 1].split(",")
    assert [(work / name).is_file() for name in names] == [True, True]
    assert (work / names[0]).read_text() == stock.read_text()
    assert "MOT_THST_HOVER 0.5" in (work / names[1]).read_text()  # the bridge's, last: it has the last word


@pytest.mark.slow
def test_lqgo_sim_says_when_the_firmware_is_not_there(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "companion.cli", "sim", "--firmware", str(tmp_path / "nothing")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2 and "not an executable file" in result.stderr


# ---------------------------------------------------------------------- with the real firmware
@dataclass
class Seen:
    """What the client saw, by physics time (the firmware's time_boot_ms)."""

    statustexts: list[str] = field(default_factory=list)
    landing_targets: list[mavlink2.MAVLink_landing_target_message] = field(default_factory=list)
    origin_boot_s: float | None = None
    armed_boot_s: float | None = None
    boot_s: float = 0.0  # the newest ATTITUDE's
    attitudes: int = 0
    flying_attitudes: int = 0
    max_tilt_deg: float = 0.0
    altitudes_m: list[float] = field(default_factory=list)  # the truth's, while flying
    hover_thrusts: list[float] = field(default_factory=list)
    arming_boot_s: float | None = None  # the firmware's "Arming motors"
    liftoff_boot_s: float | None = None  # the truth above the floor, once flying
    floor_accels_frd_mps2: list[tuple[float, float, float]] = field(default_factory=list)  # HIGHRES_IMU


class Client:
    """pymavlink on the firmware's SERIAL0, plus a listener of the bridge's ground truth."""

    def __init__(self, mavlink_port: int, truth_port: int) -> None:
        self.m = mavutil.mavlink_connection(
            f"tcp:127.0.0.1:{mavlink_port}", source_system=255, source_component=190, retries=30
        )
        self.truth = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.truth.bind(("127.0.0.1", 0))
        self.truth.setblocking(False)
        self.truth_port = truth_port
        self.truth_mav = mavlink2.MAVLink(None, 255, 190)
        self.seen = Seen()
        self.z_m, self.vz_mps = 0.0, 0.0
        self.heartbeat: mavlink2.MAVLink_heartbeat_message | None = None
        self.params: dict[str, float] = {}
        self._next_beat = 0.0
        self.flying = False

    def pump(self, seconds: float, until=lambda: False) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if until():
                return True
            self._beat()
            self._read_truth()
            msg = self.m.recv_match(blocking=True, timeout=0.01)
            if msg is not None:
                self._on(msg)
        return until()

    def _beat(self) -> None:
        if time.monotonic() >= self._next_beat:  # the firmware routes to channels it has heard from
            self.m.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            beat = self.truth_mav.heartbeat_encode(
                mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0
            )
            self.truth.sendto(beat.pack(self.truth_mav), ("127.0.0.1", self.truth_port))
            self._next_beat = time.monotonic() + 1.0

    def _read_truth(self) -> None:
        while True:
            try:
                data = self.truth.recv(65536)
            except BlockingIOError:
                return
            for msg in self.truth_mav.parse_buffer(data) or []:
                if msg.get_type() == "LOCAL_POSITION_NED":
                    self.z_m, self.vz_mps = -msg.z, -msg.vz
                    if self.flying:
                        self.seen.altitudes_m.append(self.z_m)
                    if self.flying and self.seen.liftoff_boot_s is None and self.z_m > LIFTOFF_M:
                        self.seen.liftoff_boot_s = self.seen.boot_s

    def _on(self, msg) -> None:
        kind, seen = msg.get_type(), self.seen
        if kind == "ATTITUDE":
            seen.boot_s = msg.time_boot_ms * 1e-3
            seen.attitudes += 1
            if self.flying:
                seen.flying_attitudes += 1
                seen.max_tilt_deg = max(seen.max_tilt_deg, math.degrees(max(abs(msg.roll), abs(msg.pitch))))
        elif kind == "STATUSTEXT":
            seen.statustexts.append(msg.text)
            if msg.text.startswith("Arming motors") and seen.arming_boot_s is None:
                seen.arming_boot_s = seen.boot_s
        elif kind == "LANDING_TARGET":
            seen.landing_targets.append(msg)
        elif kind == "HIGHRES_IMU" and seen.liftoff_boot_s is None and self.z_m == 0.0:
            seen.floor_accels_frd_mps2.append((msg.xacc, msg.yacc, msg.zacc))
        elif kind == "GPS_GLOBAL_ORIGIN" and seen.origin_boot_s is None:
            seen.origin_boot_s = seen.boot_s
        elif kind == "PARAM_VALUE":
            self.params[msg.param_id] = msg.param_value
        elif kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            self.heartbeat = msg

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat and self.heartbeat.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)

    def command(self, command: int, *params: float) -> None:
        padded = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.m.mav.command_long_send(1, 1, command, 0, *padded)

    def setpoint(self, thrust: float) -> None:
        """Level body rates (zero) and a normalized thrust; the attitude ignored (type_mask 128)."""
        self.m.mav.set_attitude_target_send(0, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, thrust)

    def close(self) -> None:
        self.m.close()
        self.truth.close()


@dataclass
class Loop:
    proc: subprocess.Popen
    log: Path
    summary: Path
    truth_csv: Path
    work_dir: Path
    client: Client


def read_banner(log: Path, proc: subprocess.Popen, timeout_s: float = 60.0) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        text = log.read_text() if log.exists() else ""
        if "Ctrl-C stops" in text:
            return text
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    raise AssertionError(f"lqgo sim --firmware did not start:\n{log.read_text() if log.exists() else ''}")


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("firmware")
    instance = free_instance(20)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        truth_port = s.getsockname()[1]
    log, summary, truth_csv = tmp / "sim.log", tmp / "summary.json", tmp / "truth.csv"
    cmd = [sys.executable, "-m", "companion.cli", "sim", "--firmware", FIRMWARE, "--instance", str(instance),
           "--port", str(truth_port), "--start", "1.0", "1.0", "--seed", "3",
           "--summary-json", str(summary), "--truth-csv", str(truth_csv)]  # fmt: skip
    with log.open("w") as out:
        proc = subprocess.Popen(
            cmd, stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"}
        )
    client = None
    try:
        banner = read_banner(log, proc)
        work_dir = Path(re.search(r"working directory (\S+)", banner).group(1))
        client = Client(5760 + 10 * instance, truth_port)
        yield Loop(proc, log, summary, truth_csv, work_dir, client)
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture(scope="module")
def armed(loop):
    """EKF origin, GUID_OPTIONS bit 3, GUIDED_NOGPS, then arming until the pre-arm checks pass."""
    c = loop.client
    deadline = time.monotonic() + 30  # a request before the firmware is up is lost: ask until it streams
    while c.seen.attitudes == 0 and time.monotonic() < deadline:
        c.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 1e6 / 50)
        c.pump(1.0, lambda: c.seen.attitudes > 0)
    assert c.seen.attitudes > 0, "no ATTITUDE stream"
    c.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, 1e6 / 10)
    # wall-time limits here are give-ups: the origin comes ~18 s, the arm ~24 s of its clock after boot
    assert c.pump(400, lambda: c.seen.origin_boot_s is not None), "no EKF origin within 400 s"
    c.m.mav.param_set_send(1, 1, b"GUID_OPTIONS", GUID_OPTIONS_THRUST, mavlink2.MAV_PARAM_TYPE_INT32)
    assert c.pump(5, lambda: c.params.get("GUID_OPTIONS") == GUID_OPTIONS_THRUST), "GUID_OPTIONS not set"
    c.command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED_NOGPS)
    deadline = time.monotonic() + 400
    while not c.armed and time.monotonic() < deadline:
        c.command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED_NOGPS)
        c.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.pump(1.0, lambda: c.armed)
    assert c.armed, f"not armed within 400 s; the firmware said: {c.seen.statustexts[-8:]}"
    c.seen.armed_boot_s = c.seen.boot_s
    return c


def fly_to(c: Client, target_m: float, seconds: float, hover: float = 0.5) -> None:
    """Hold ``target_m`` (true altitude) with a PD loop on the thrust at 30 Hz, as a companion would,
    for ``seconds`` of the firmware's clock (its ATTITUDE time: the physics', whatever the load)."""
    end_s, deadline = c.seen.boot_s + seconds, time.monotonic() + 20 * seconds
    while c.seen.boot_s < end_s and time.monotonic() < deadline:
        thrust = float(np.clip(hover + 0.12 * (target_m - c.z_m) - 0.15 * c.vz_mps, 0.25, 0.8))
        c.setpoint(thrust)
        if target_m > 0 and abs(target_m - c.z_m) < 0.15 and abs(c.vz_mps) < 0.2:
            c.seen.hover_thrusts.append(thrust)
        c.pump(1 / 30)


@pytest.fixture(scope="module")
def flight(armed):
    """Up to 1.5 m, hold, and down to the floor again (10 s up: ArduCopter holds the motors idle for
    about 2.6 s after it accepts the arm, and the climb on a gentle PD loop takes most of the rest)."""
    c = armed
    c.flying = True
    fly_to(c, 1.5, 10.0)
    fly_to(c, 0.0, 5.0)
    for _ in range(30):
        c.setpoint(0.2)
        c.pump(1 / 30)
    c.flying = False
    c.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    c.pump(1.0)
    return c.seen


@needs_firmware
@pytest.mark.slow
def test_the_firmware_boots_sets_its_ekf_origin_and_arms_in_guided_nogps(armed):
    seen = armed.seen
    assert any(t.startswith("ArduPilot Ready") for t in seen.statustexts)
    assert 5.0 < seen.origin_boot_s < 60.0  # measured ~19.5 s of physics time
    assert seen.origin_boot_s < seen.armed_boot_s < 90.0  # measured ~24 s
    assert armed.heartbeat.custom_mode == GUIDED_NOGPS


@needs_firmware
@pytest.mark.slow
def test_it_climbs_holds_and_lands_level_on_thrust_setpoints(flight):
    assert max(flight.altitudes_m) > 1.2, "it never climbed: the motors or their mapping are wrong"
    assert flight.altitudes_m[-1] < 0.1
    assert flight.flying_attitudes > 200  # 50 Hz over the ~12 s flight
    assert flight.max_tilt_deg < 5.0, f"tilted {flight.max_tilt_deg:.1f} deg: a wrong motor order flips it"
    assert len(flight.hover_thrusts) > 10
    assert float(np.mean(flight.hover_thrusts)) == pytest.approx(0.5, abs=0.03)  # measured 0.494


@needs_firmware
@pytest.mark.slow
def test_the_motors_idle_after_the_arm_with_the_vehicle_on_the_floor_reading_its_reaction(flight):
    """From the arm the client asks for 0.5 of full thrust and more; ArduCopter holds its motors at
    idle for its arming delay and spool-up first (~2.6 s): the vehicle lifts off only after, and
    until then its accelerometer (the firmware's own HIGHRES_IMU) reads the floor's reaction, +g up."""
    assert flight.arming_boot_s is not None and flight.liftoff_boot_s is not None, (
        "never armed, or never left"
    )
    assert ARMED_IDLE_S - 0.3 < flight.liftoff_boot_s - flight.arming_boot_s < ARMED_IDLE_S + SPOOL_S + 1.0
    accels = np.array(flight.floor_accels_frd_mps2)
    assert len(accels) > 20  # 10 Hz from the arm's wait on
    np.testing.assert_allclose(np.median(accels, axis=0), [0.0, 0.0, -9.81], atol=0.05)


@needs_firmware
@pytest.mark.slow
def test_the_cameras_landing_target_reaches_a_client_on_the_firmwares_port(flight, loop):
    targets = flight.landing_targets
    assert targets and all(t.get_srcSystem() == 1 and t.get_srcComponent() == 100 for t in targets)
    times_s = np.array([t.time_usec * 1e-6 for t in targets])
    rate_hz = (len(times_s) - 1) / (times_s[-1] - times_s[0])
    assert rate_hz == pytest.approx(30.0, rel=0.1)  # every camera frame, in physics time
    params = load_airframe("paper").params
    x = np.zeros(quad.N_STATE)
    x[0:2] = (1.0, 1.0)  # landed at the start: the first frames see it there
    b = quad.observe(x, params)[quad.Z_B]
    assert (targets[0].angle_x, targets[0].angle_y) == pytest.approx(np.arctan(b), abs=0.01)


@needs_firmware
@pytest.mark.slow
def test_the_run_ends_with_its_summary_truth_and_no_firmware_left(flight, loop):
    loop.proc.send_signal(signal.SIGINT)
    assert loop.proc.wait(30) == 0, loop.log.read_text()
    summary = json.loads(loop.summary.read_text())
    assert summary["firmware"].startswith("ArduCopter V")  # "ArduCopter V4.6.2"
    assert summary["collisions"] == 0 and summary["frame"] == "quad X" and summary["failure"] is None
    assert any(t["text"] == "EKF3 IMU0 origin set" for t in summary["statustexts"])
    assert summary["camera_sent"] > 0.9 * summary["camera_frames"]
    rows = np.loadtxt(loop.truth_csv, delimiter=",", skiprows=1)
    assert rows[:, 3].max() > 1.2 and rows[0, 1:3] == pytest.approx([1.0, 1.0])
    assert not loop.work_dir.exists()
