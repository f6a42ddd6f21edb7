"""The real firmware in the loop: ArduCopter SITL flying rotorpy's multirotor through its motors.

With it (``LQGO_ARDUCOPTER``: an ArduCopter SITL binary; its copter.parm from
``LQGO_ARDUCOPTER_PARAMS`` or beside it), one boot of ``lqgo sim --firmware`` for the module,
flown by pymavlink on the firmware's own port: it sets its EKF origin, arms in GUIDED_NOGPS
(refused for ~25 s of physics after boot: that wait is most of the ~50 s the module costs), climbs,
holds and lands on SET_ATTITUDE_TARGET with GUID_OPTIONS bit 3 while staying level (a wrong motor
order flips it on take-off), it leaves the floor only after its ~2.6 s armed idle, its own
accelerometer reading +g up until then, and the overhead camera's LANDING_TARGET reaches the client.
Without it these skip, saying what to set.

The bridge, the motors and finding the firmware, without it: tests/test_firmware_bridge.py. Both
files are named ``test_firmware_*``, so tests/conftest.py puts them in the firmware's xdist group
(one worker: the firmware's fixed ports).
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from test_firmware_bridge import ARMED_IDLE_S, SPOOL_S

from companion.models import quadrotor as quad
from companion.models.airframe import load_airframe
from companion.tools.launch import SimArgs, SimFirmware
from companion.tools.processes import free_port
from sim_vehicle.firmware.arducopter import ENV_BINARY, ENV_PARAMS, free_instance

FIRMWARE = os.environ.get(ENV_BINARY)
needs_firmware = pytest.mark.skipif(
    not FIRMWARE,
    reason=f"needs ArduCopter SITL: set {ENV_BINARY} to its binary (./waf configure --board sitl && ./waf "
    f"copter) and {ENV_PARAMS} to its copter.parm unless one lies beside it; .ci/run does when it is there",
)
GUIDED_NOGPS = 20
LIFTOFF_M = 0.05  # the truth this far above the floor: off it
GUID_OPTIONS_THRUST = 8  # bit 3: SET_ATTITUDE_TARGET's thrust is a thrust, not a climb rate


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
    truth_port = free_port(socket.SOCK_DGRAM)  # lqgo sim --firmware does not say its port: picked here
    log, summary, truth_csv = tmp / "sim.log", tmp / "summary.json", tmp / "truth.csv"
    args = SimArgs(
        port=truth_port,
        starts=((1.0, 1.0),),
        seed=3,
        summary_json=summary,
        firmware=SimFirmware(Path(FIRMWARE), instance, None, truth_csv),  # its own temporary folder
    )
    with log.open("w") as out:
        proc = subprocess.Popen(
            args.to_argv(), stdout=out, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"}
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
