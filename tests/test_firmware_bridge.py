"""ArduCopter SITL's side of the loop without the firmware (sim_vehicle.firmware): the motor order
against ArduPilot's quad-X mixer and rotorpy's own torques, the PWM mapping against ArduPilot's
thrust linearization, the JSON line the firmware's strict parser takes, the bridge answering servo
frames over real UDP, the armed idle (the vehicle rests, its accelerometer reading the floor's
reaction), the bridge's collisions and truth stream, finding the binary and its defaults.

The real firmware flying through this bridge: tests/test_firmware_arducopter.py. Both files are
named ``test_firmware_*``, so tests/conftest.py puts them in the firmware's xdist group (one worker).
"""

from __future__ import annotations

import json
import math
import re
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.geometry import Box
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
    locate_firmware,
)
from sim_vehicle.firmware.bridge import BridgeConfig, FirmwareBridge
from sim_vehicle.firmware.jsonlink import PhysicsState, ServoFrame
from sim_vehicle.firmware.motors import QUAD_PLUS, QUAD_X, MotorOutput, rotor_channels
from sim_vehicle.physics.rotorpy_backend import default_vehicle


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
