"""Stock third-party clients against the simulated vehicle, as users would run them: MAVSDK (the
``mavsdk`` package from PyPI, MAVSDK's C++ core through its native binding) flies the ``px4``
personality over real UDP in real time. docs/wire-protocol.md lists what each relies on."""

from __future__ import annotations

import contextlib
import threading
import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import AttitudeRate, Offboard
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

from companion.models import quadrotor as quad
from sim_vehicle.config import ServerConfig
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.server import SimVehicleServer

pytestmark = pytest.mark.slow
PRM = quad.QuadrotorParams()
HOVER = PRM.hover_thrust_n / PRM.max_thrust_n


@contextlib.contextmanager
def real_time_vehicle():
    sim = QuadrotorSim(PRM, None, PhysicsConfig(noise_scale=0.0, seed=1))
    server = SimVehicleServer(sim, ServerConfig(port=0))
    stop = threading.Event()
    thread = threading.Thread(target=server.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield server
    finally:
        stop.set()
        thread.join(5.0)
        server.close()


def _until(what, timeout_s: float, every_s: float = 0.1):
    """Poll ``what()`` until it is truthy (its value) or ``timeout_s`` passes (AssertionError)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = what()
        if value:
            return value
        time.sleep(every_s)
    raise AssertionError(f"not within {timeout_s} s: {what}")


def test_mavsdk_discovers_arms_hovers_offboard_stops_to_hold_and_lands():
    with (
        real_time_vehicle() as server,
        Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as mavsdk,
    ):
        mavsdk.add_any_connection(f"udpout://127.0.0.1:{server.address[1]}")
        system = mavsdk.first_autopilot(10.0)
        assert system is not None and system.is_connected()
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        param = Param(system)
        assert _until(lambda: telemetry.flight_mode() is FlightMode.MANUAL, 5.0)
        assert _until(lambda: telemetry.landed_state() is LandedState.ON_GROUND, 5.0)
        assert not telemetry.in_air()
        assert param.get_param_int("COM_OBL_RC_ACT") == 4  # an INT32, bytewise as PX4's
        assert param.get_param_float("COM_OF_LOSS_T") == pytest.approx(0.5)

        action.arm()
        offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, HOVER + 0.06))  # streamed by MAVSDK
        offboard.start()
        assert _until(lambda: telemetry.flight_mode() is FlightMode.OFFBOARD, 3.0)
        assert _until(lambda: telemetry.in_air(), 5.0)
        assert _until(lambda: server.sim.state[2] > 0.8, 5.0)
        offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, HOVER))
        time.sleep(1.0)
        assert telemetry.landed_state() is LandedState.IN_AIR

        offboard.stop()  # PX4 switches to Hold
        assert _until(lambda: telemetry.flight_mode() is FlightMode.HOLD, 3.0)
        held_m = server.sim.state[:3].copy()
        time.sleep(2.0)
        assert abs(server.sim.state[2] - held_m[2]) < 0.3 and telemetry.in_air()

        action.land()
        assert _until(lambda: telemetry.flight_mode() is FlightMode.LAND, 3.0)
        assert _until(lambda: telemetry.landed_state() is LandedState.LANDING, 3.0)
        assert _until(lambda: telemetry.landed_state() is LandedState.ON_GROUND, 15.0)
        assert _until(lambda: not telemetry.armed(), 5.0)
    assert server.sim.collision_count == 0 and server.autopilot.failsafe_count == 0
