"""PX4 in the loop: PX4 v1.17 SITL flying rotorpy's multirotor through simulator_mavlink, lock-step.

Without the firmware: PX4's rotor geometry of rotorpy's vehicle against rotorpy's own torques, the
controls' mapping against the hover thrust, the sensors PX4 reads from a resting vehicle over a real
TCP connection (and that the bridge waits for PX4's answer before it steps again), finding the
folder, the harness's argv for a PX4 flight.

With it (``LQGO_PX4``: a PX4 SITL folder, ``bin/px4`` and ``etc/``; skipped, saying so, without),
one boot for the module: pymavlink on PX4's offboard link sees PX4 and its version, EKF2's
estimate at rest where the vehicle is, the camera's LANDING_TARGET forwarded by PX4; it arms in
OFFBOARD on thrust setpoints and climbs level (PX4's rate loop on the bridge's motors: a wrong
geometry or spin flips it); and `lqgo fly s-maze --firmware $LQGO_PX4` and 3-Window reach the goal
with no contact, the summary naming "PX4 v1.17.0". The setpoint loops run on PX4's clock (time_boot_ms),
not the wall's.
"""

from __future__ import annotations

import json
import math
import os
import select
import socket
import stat
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.ids import CAMERA_COMPONENT_ID
from companion.models.airframe import load_airframe
from companion.tools.harness import FlightHarness, HarnessConfig, fly_end_to_end
from mission.examples import resolve_mission
from mission.world import World
from sim_vehicle.config import PhysicsConfig
from sim_vehicle.firmware.arducopter import FirmwareNotFound
from sim_vehicle.firmware.hil import (
    DEFAULT_HOME,
    HOME_FIELD_NED_GAUSS,
    HilBridge,
    HilConfig,
    isa_pressure_hpa,
    rotor_parameters,
)
from sim_vehicle.firmware.px4 import (
    ENV_FOLDER,
    Px4Config,
    Px4Loop,
    free_px4_instance,
    locate_px4,
    px4_physics,
)

PX4 = os.environ.get(ENV_FOLDER)
needs_px4 = pytest.mark.skipif(
    not PX4,
    reason=f"needs PX4 SITL: set {ENV_FOLDER} to a PX4 v1.17 SITL folder (bin/px4 and etc/, from make "
    "px4_sitl_default); .ci/run does when it is there",
)
OFFBOARD, AUTO, AUTO_RTL = 6, 4, 5  # PX4's main modes and AUTO's RTL sub-mode


def hummingbird_sim(**config):
    return px4_physics(load_airframe("hummingbird").params, World(), PhysicsConfig(**config))


# ---------------------------------------------------------------------- without the firmware
def test_px4_is_told_the_rotors_where_they_are_and_which_way_they_push_the_yaw():
    """CA_ROTORi is rotorpy's rotor i+1 (body FRD), and CA_ROTORi_KM's sign is the yaw torque (FRD,
    positive right) rotorpy's physics gives when that rotor alone speeds up (PX4's allocation:
    moment_z = ct km for thrust up)."""
    sim = hummingbird_sim()
    vehicle = sim.vehicle
    params = rotor_parameters(vehicle)
    assert params["CA_ROTOR_COUNT"] == 4
    mr = sim.multirotor
    base = np.full(4, 400.0)
    _, moment_flu0 = mr.compute_body_wrench(np.zeros(3), base, np.zeros(3))
    for i, pos in enumerate(vehicle["rotor_pos"].values()):
        assert params[f"CA_ROTOR{i}_PX"] == pytest.approx(pos[0], abs=1e-5)
        assert params[f"CA_ROTOR{i}_PY"] == pytest.approx(-pos[1], abs=1e-5)  # FLU y left -> FRD y right
        faster = base.copy()
        faster[i] += 50.0
        _, moment_flu = mr.compute_body_wrench(np.zeros(3), faster, np.zeros(3))
        yaw_frd = -(moment_flu[2] - moment_flu0[2])
        assert math.copysign(1.0, yaw_frd) == math.copysign(1.0, params[f"CA_ROTOR{i}_KM"])
        assert abs(params[f"CA_ROTOR{i}_KM"]) == pytest.approx(vehicle["k_m"] / vehicle["k_eta"], rel=1e-4)
    with pytest.raises(ValueError, match="4 rotors"):
        rotor_parameters({**vehicle, "rotor_pos": dict(list(vehicle["rotor_pos"].items())[:3])})


def test_the_controls_thrust_is_linear_and_px4_is_told_the_hover():
    sim = hummingbird_sim()
    bridge = HilBridge(sim, HilConfig(simulator_port=0, payload_port=9, payload_local_port=0))
    try:
        k_eta = float(sim.multirotor.k_eta)
        hover = bridge.hover_thrust
        for u in (0.0, hover, 1.0):
            thrust_n = k_eta * float(np.sum(bridge.rotor_speeds_radps(np.full(4, u)) ** 2))
            low, high = (
                4 * k_eta * w**2 for w in (sim.multirotor.rotor_speed_min, sim.multirotor.rotor_speed_max)
            )
            assert thrust_n == pytest.approx(low + (high - low) * u, rel=1e-9)
        assert k_eta * float(np.sum(bridge.rotor_speeds_radps(np.full(4, hover)) ** 2)) == pytest.approx(
            sim.hover_thrust_n, rel=1e-9
        )
        assert bridge.firmware_parameters()["MPC_THR_HOVER"] == pytest.approx(hover, abs=1e-4)
    finally:
        bridge.close()


def test_px4_reads_a_resting_vehicle_and_the_bridge_waits_for_its_answer():
    """A stand-in for simulator_mavlink over real TCP: the first HIL_SENSOR shows the vehicle at
    rest (FRD: -g on z, the site's field, sea-level pressure), HIL_GPS comes at 10 Hz; once
    controls have come back, the bridge sends the next step only after each answer."""
    sim = hummingbird_sim(noise_scale=0.0)
    bridge = HilBridge(sim, HilConfig(simulator_port=0, payload_port=9, payload_local_port=0))
    stop = threading.Event()
    thread = threading.Thread(target=bridge.run, args=(stop,), daemon=True)
    thread.start()
    px4 = socket.create_connection(bridge.simulator_address)
    mav = mavlink2.MAVLink(None, 1, 1)
    got: list = []
    try:

        def read(seconds: float, until=lambda: False) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end and not until():
                if select.select([px4], [], [], 0.05)[0]:
                    got.extend(mav.parse_buffer(px4.recv(65536)) or [])

        started = time.monotonic()
        read(10.0, lambda: any(m.get_type() == "HIL_GPS" for m in got))  # 30 steps in
        sensors = [m for m in got if m.get_type() == "HIL_SENSOR"]
        gps = [m for m in got if m.get_type() == "HIL_GPS"]
        # before any controls the steps are paced at real time (300 Hz), never faster
        assert len(gps) == 1 and 30 <= len(sensors) <= 300 * (time.monotonic() - started) + 2
        first = sensors[0]
        assert (first.xacc, first.yacc) == pytest.approx((0.0, 0.0), abs=1e-9)
        assert first.zacc == pytest.approx(-sim.gravity_mps2, rel=1e-6)  # float32 on the wire
        north, east, down = HOME_FIELD_NED_GAUSS  # facing east: body x east, y south, z down
        assert (first.xmag, first.ymag, first.zmag) == pytest.approx((east, -north, down), abs=1e-6)
        assert first.abs_pressure == pytest.approx(isa_pressure_hpa(0.0), abs=1e-3)
        assert [s.time_usec for s in sensors[:3]] == [round(k * sim.substep_s * 1e6) for k in (1, 2, 3)]
        north_m = sim.config.start_enu_m[1]  # the world's origin is the home
        lat_deg = DEFAULT_HOME[0] + math.degrees(north_m / 6371000.0)
        assert gps[0].fix_type == 3 and gps[0].lat == round(lat_deg * 1e7)
        controls = mav.hil_actuator_controls_encode(0, [0.0] * 16, 129, 1)
        px4.sendall(controls.pack(mav))
        read(0.1)
        stepped = sim.substep_index
        read(0.4)  # no answer: the bridge waits (until its 1 s timeout)
        assert sim.substep_index == stepped
        for _ in range(5):
            px4.sendall(controls.pack(mav))
            read(0.05)
        assert sim.substep_index == stepped + 5 and bridge.armed
    finally:
        px4.close()
        stop.set()
        thread.join(5)
        bridge.close()


def fake_px4(tmp_path: Path) -> Path:
    """A folder shaped as a PX4 SITL build (argv only: never run)."""
    folder = tmp_path / "px4"
    (folder / "bin").mkdir(parents=True)
    (folder / "etc" / "init.d-posix").mkdir(parents=True)
    binary = folder / "bin" / "px4"
    binary.write_text("#!/bin/sh\nexit 1\n")
    binary.chmod(binary.stat().st_mode | stat.S_IXUSR)
    (folder / "bin" / "px4-alias.sh").write_text("alias param='px4-param'\n")
    (folder / "etc" / "init.d-posix" / "rcS").write_text("param set MAV_SYS_ID $((px4_instance+1))\n")
    return folder


def test_the_folder_is_found_or_said_missing(tmp_path: Path):
    with pytest.raises(FirmwareNotFound, match=ENV_FOLDER):
        locate_px4(None, environ={})
    with pytest.raises(FirmwareNotFound, match="not a PX4 SITL folder"):
        locate_px4(str(tmp_path))
    folder = fake_px4(tmp_path)
    assert locate_px4(None, environ={ENV_FOLDER: str(folder)}).binary == folder / "bin" / "px4"


def test_the_harness_builds_a_px4_flight(tmp_path: Path):
    folder = fake_px4(tmp_path)
    mission, data = resolve_mission("s-maze")
    config = HarnessConfig(out_dir=tmp_path, firmware=str(folder), airframe="hummingbird")
    harness = FlightHarness(mission, {**data, "noise_scale": 1.0}, config)
    assert (harness.config.physics, harness.config.autopilot) == ("rotorpy", "px4")
    assert harness.run_dir.name == "s-maze-noise1-seed0-firmware-px4-hummingbird"
    harness._prepare_firmware()
    harness.endpoint = "tcp/127.0.0.1:7447"
    sim = harness.sim_command(tmp_path / "mission.json", 14600)
    assert sim[sim.index("--firmware") + 1] == str(folder.resolve()) and "--firmware-params" not in sim
    assert sim[sim.index("--instance") + 1] == str(harness.firmware_instance)
    companion = harness.companion_command(tmp_path / "mission.json", 14600)
    assert companion[companion.index("--vehicle") + 1] == f"udpin:0.0.0.0:{14540 + harness.firmware_instance}"
    assert companion[companion.index("--autopilot") + 1] == "px4"


# ---------------------------------------------------------------------- with the real firmware
class Client:
    """pymavlink on PX4's offboard link, speaking first as a companion does (PX4 forwards to it then)."""

    def __init__(self, url: str) -> None:
        self.m = mavutil.mavlink_connection(url, source_system=1, source_component=191)
        self.heartbeat = None
        self.boot_ms = 0
        self.odometry = None
        self.landing_targets = 0
        self.armed = False
        self.mode = None
        self._beat = 0.0

    def pump(self, seconds: float, until=lambda: False) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            if time.monotonic() > self._beat:
                self.m.mav.heartbeat_send(
                    mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0
                )
                self._beat = time.monotonic() + 0.5
            msg = self.m.recv_match(blocking=True, timeout=0.01)
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
                self.heartbeat = msg
                self.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = (msg.custom_mode >> 16) & 0xFF
            elif kind == "ATTITUDE":
                self.boot_ms = msg.time_boot_ms
            elif kind == "ODOMETRY":
                self.odometry = msg
            elif kind == "LANDING_TARGET" and msg.get_srcComponent() == CAMERA_COMPONENT_ID:
                self.landing_targets += 1
        return until()

    def setpoint(self, thrust: float) -> None:
        """Body rates zero, the thrust given (attitude ignored)."""
        self.m.mav.set_attitude_target_send(self.boot_ms, 1, 1, 0b10000000, [1, 0, 0, 0], 0, 0, 0, thrust)

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(1, 1, command, 0, *p)

    def fly(self, thrust: float, vehicle_s: float, loop: Px4Loop, tilts: list[float]) -> None:
        """Setpoints at 30 Hz of PX4's clock for ``vehicle_s``; the true tilt recorded."""
        end = loop.bridge.sim.time_s + vehicle_s
        next_s = 0.0
        while loop.bridge.sim.time_s < end and loop.running:
            if loop.bridge.sim.time_s >= next_s:
                self.setpoint(thrust)
                next_s = loop.bridge.sim.time_s + 1 / 30
                r = loop.bridge.sim.state[3:6]
                tilts.append(math.degrees(math.hypot(r[0], r[1])))
            self.pump(0.002)


@pytest.fixture(scope="module")
def px4_loop(tmp_path_factory):
    sim = hummingbird_sim(start_enu_m=(1.0, 2.0), seed=3)
    config = Px4Config(locate_px4(PX4), free_px4_instance(), work_dir=tmp_path_factory.mktemp("px4"))
    with Px4Loop(sim, config, duration_s=None) as loop:
        yield loop, Client(config.mavlink_url)


@needs_px4
@pytest.mark.slow
def test_px4_boots_on_the_bridge_and_its_ekf2_finds_the_vehicle_where_it_rests(px4_loop):
    loop, c = px4_loop
    assert c.pump(120, lambda: c.heartbeat is not None and c.odometry is not None and c.landing_targets > 0)
    assert c.heartbeat.autopilot == mavlink2.MAV_AUTOPILOT_PX4
    assert c.pump(300, lambda: loop.bridge.sim.time_s > 12.0)  # EKF2's GPS checks take 10 s
    c.pump(1.0)
    odo = c.odometry
    assert odo.frame_id == mavlink2.MAV_FRAME_LOCAL_NED
    assert math.hypot(odo.x, odo.y) < 0.3 and abs(odo.z) < 0.3  # its origin: where it booted
    assert loop.bridge.side.firmware == "PX4 v1.17.0"
    assert loop.bridge.unanswered_frames == 0


@needs_px4
@pytest.mark.slow
def test_px4_arms_in_offboard_and_climbs_level_on_thrust_setpoints(px4_loop):
    loop, c = px4_loop
    tilts: list[float] = []
    c.fly(0.3, 1.0, loop, tilts)  # OFFBOARD needs a setpoint stream first
    for _ in range(20):
        if c.armed and c.mode == OFFBOARD:
            break
        c.command(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD)
        c.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        c.fly(0.3, 0.5, loop, tilts)
    assert c.armed and c.mode == OFFBOARD
    start_z = loop.bridge.sim.state[2]
    c.fly(loop.bridge.hover_thrust + 0.08, 2.5, loop, tilts)
    climbed_m = loop.bridge.sim.state[2] - start_z
    c.fly(loop.bridge.hover_thrust - 0.03, 1.0, loop, tilts)  # slowing, still airborne
    assert climbed_m > 0.5, f"climbed {climbed_m:.2f} m"
    # rates held at zero, not the attitude: the tilt wanders with the noise; a wrong rotor geometry
    # or spin flips the vehicle on lift-off
    assert max(tilts) < 30.0, f"tilted {max(tilts):.1f} deg"
    assert loop.bridge.unanswered_frames == 0


@needs_px4
@pytest.mark.slow
def test_when_the_setpoints_stop_px4_leaves_offboard_for_return_as_the_companion_says(px4_loop):
    """What the companion's failsafe_settings event says of PX4 (COM_OF_LOSS_T 1 s, no RC:
    NAV_RCL_ACT Return), on PX4's clock: OFFBOARD held while the setpoints come, AUTO.RTL after
    they stop (the ~0.5 s beyond COM_OF_LOSS_T is commander's own hysteresis, as measured on SIH)."""
    loop, c = px4_loop
    tilts: list[float] = []
    c.fly(loop.bridge.hover_thrust, 1.0, loop, tilts)
    assert c.armed and c.mode == OFFBOARD
    last_setpoint_s = loop.bridge.sim.time_s
    modes: list[tuple[float, int, int]] = []

    def record() -> bool:
        hb = c.heartbeat
        modes.append((loop.bridge.sim.time_s, (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF))
        return modes[-1][1:] == (AUTO, AUTO_RTL)

    deadline = time.monotonic() + 300.0  # wall: only a give-up (a loaded machine runs PX4 at 0.25x)
    while not record() and loop.bridge.sim.time_s < last_setpoint_s + 5.0 and time.monotonic() < deadline:
        c.pump(0.01)
    left_s = next((t for t, main, _ in modes if main != OFFBOARD), None)
    assert left_s is not None and modes[-1][1:] == (AUTO, AUTO_RTL), modes[-5:]
    assert 1.0 <= left_s - last_setpoint_s <= 2.5


# 3-Window's margins in the loop are 7-16 cm, on PX4's lock-step clock but the companion's wall clock
# (a seed does not fix the flight); every 3-Window flight measured reached the goal without contact
# (docs/results.md, "PX4 in the loop")
@needs_px4
@pytest.mark.slow
@pytest.mark.parametrize("mission", ["s-maze", "3-window"])
def test_lqgo_fly_on_px4_reaches_the_goal_without_contact(tmp_path: Path, mission: str):
    config = HarnessConfig(
        out_dir=tmp_path, quiet=True, firmware=PX4, airframe="hummingbird", timeout_s=900.0
    )
    summary = fly_end_to_end(mission, config)
    run_dir = Path(summary["run_dir"])
    report = (
        json.dumps(summary, indent=1)
        + "\n--- companion.log:\n"
        + ((run_dir / "companion.log").read_text(errors="replace")[-3000:])
    )
    assert (summary["verdict"], summary["collisions"]) == ("SUCCESS", 0), report
    assert summary["firmware"] == "PX4 v1.17.0", report
    assert (summary["physics"], summary["autopilot"], summary["estimate"]) == ("rotorpy", "px4", "camera")
    assert json.loads((run_dir / "sim-summary.json").read_text())["unanswered_frames"] == 0
