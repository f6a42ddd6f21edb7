"""Stock third-party clients against the simulated vehicle, as users would run them, over real
UDP in real time: MAVSDK (the ``mavsdk`` package from PyPI, MAVSDK's C++ core through its native
binding) flies the ``px4`` personality; MAVProxy (``mavproxy`` from PyPI, its console driven line
by line on stdin) sets modes, arms and reads parameters of the ``ardupilot`` one.
docs/wire-protocol.md lists what each relies on."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import AttitudeRate, Offboard
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry
from serving import served
from waiting import wait_until

from companion.models import quadrotor as quad
from sim_vehicle.autopilot import ArduCopterMode
from sim_vehicle.config import ServerConfig
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.server import SimVehicleServer

pytestmark = pytest.mark.slow
PRM = quad.QuadrotorParams()
HOVER = PRM.hover_thrust_n / PRM.max_thrust_n


def test_mavsdk_discovers_arms_hovers_offboard_stops_to_hold_and_lands():
    sim = QuadrotorSim(PRM, None, PhysicsConfig(noise_scale=0.0, seed=1))
    with (
        served(SimVehicleServer(sim, ServerConfig(port=0))) as server,
        Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mavsdk,
    ):
        mavsdk.add_any_connection(f"udpout://127.0.0.1:{server.address[1]}")
        system = mavsdk.first_autopilot(10.0)
        assert system is not None and system.is_connected()
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        param = Param(system)
        assert wait_until(lambda: telemetry.flight_mode() is FlightMode.MANUAL, 5.0)
        assert wait_until(lambda: telemetry.landed_state() is LandedState.ON_GROUND, 5.0)
        assert not telemetry.in_air()
        assert param.get_param_int("COM_OBL_RC_ACT") == 4  # an INT32, bytewise as PX4's
        assert param.get_param_float("COM_OF_LOSS_T") == pytest.approx(0.5)

        action.arm()
        offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, HOVER + 0.06))  # streamed by MAVSDK
        offboard.start()
        assert wait_until(lambda: telemetry.flight_mode() is FlightMode.OFFBOARD, 3.0)
        assert wait_until(lambda: telemetry.in_air(), 5.0)
        assert wait_until(lambda: server.sim.state[2] > 0.8, 5.0)
        offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, HOVER))
        time.sleep(1.0)
        assert telemetry.landed_state() is LandedState.IN_AIR

        offboard.stop()  # PX4 switches to Hold
        assert wait_until(lambda: telemetry.flight_mode() is FlightMode.HOLD, 3.0)
        held_m = server.sim.state[:3].copy()
        time.sleep(2.0)
        assert abs(server.sim.state[2] - held_m[2]) < 0.3 and telemetry.in_air()

        action.land()
        assert wait_until(lambda: telemetry.flight_mode() is FlightMode.LAND, 3.0)
        assert wait_until(lambda: telemetry.landed_state() is LandedState.LANDING, 3.0)
        assert wait_until(lambda: telemetry.landed_state() is LandedState.ON_GROUND, 15.0)
        assert wait_until(lambda: not telemetry.armed(), 5.0)
    assert server.sim.collision_count == 0 and server.autopilot.failsafe_count == 0


class MavproxyConsole:
    """``mavproxy.py`` as a user runs it, its console on pipes: lines typed, lines read."""

    def __init__(self, port: int, cwd: Path, master: str | None = None) -> None:
        """MAVProxy on ``master`` (default: udpout to the simulator's ``port``)."""
        mavproxy = Path(sys.executable).with_name("mavproxy.py")
        self.proc = subprocess.Popen(
            [str(mavproxy), f"--master={master or f'udpout:127.0.0.1:{port}'}", "--nowait"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            cwd=cwd,  # its logs (mav.tlog, mav.parm) go there
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def type(self, command: str) -> int:
        """Type ``command``; the number of lines read before it (to wait for what follows)."""
        mark = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return mark

    def value(self, name: str, after: int) -> str | None:
        """The value ``param show`` printed for ``name`` after line ``after`` ("NAME  VALUE", maybe
        after prompts such as "STABILIZE> ")."""
        for line in self.lines[after:]:
            words = line.split()
            if name in words[:-1]:
                return words[words.index(name) + 1]
        return None

    def saw(self, text: str, after: int = 0, timeout_s: float = 10.0) -> bool:
        """``text`` appears in a line read after line ``after`` within ``timeout_s``."""
        return wait_until(lambda: any(text in line for line in self.lines[after:]), timeout_s)

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def test_mavproxy_sets_guided_nogps_arms_and_reads_parameters_of_the_ardupilot_personality(tmp_path):
    sim = QuadrotorSim(PRM, None, PhysicsConfig(noise_scale=0.0, seed=1))
    with served(SimVehicleServer(sim, ServerConfig(port=0, autopilot="ardupilot"))) as server:
        console = MavproxyConsole(server.address[1], tmp_path)
        try:
            # the prompt names ArduCopter's mode: MAVProxy decoded the HEARTBEAT as ArduCopter
            assert console.saw("STABILIZE>", timeout_s=20.0), console.lines
            # every parameter, by PARAM_REQUEST_LIST once its MAVFTP download was refused (a NAK)
            assert console.saw(f"Received {len(server.params)} parameters", timeout_s=20.0), console.lines
            mark = console.type("mode GUIDED_NOGPS")
            assert console.saw("GUIDED_NOGPS>", mark), console.lines
            assert server.autopilot.mode is ArduCopterMode.GUIDED_NOGPS
            mark = console.type("arm throttle")
            assert console.saw("ARMED", mark) and server.autopilot.armed, console.lines
            mark = console.type("param show GUID_TIMEOUT")
            assert console.saw("GUID_TIMEOUT     3.0", mark), console.lines
            mark = console.type("param set GUID_OPTIONS 8")
            assert wait_until(lambda: server.autopilot.guided_options == 8, 5.0), console.lines
            mark = console.type("disarm")
            assert console.saw("DISARMED", mark) and not server.autopilot.armed, console.lines
            assert not any("Arming checks disabled" in line or "breach" in line for line in console.lines)
        finally:
            console.close()
