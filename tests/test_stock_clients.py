"""Stock third-party clients against the simulated vehicle, as users would run them: MAVSDK (the
``mavsdk`` package from PyPI, MAVSDK's C++ core through its native binding) flies the ``px4``
personality over real UDP in real time. docs/wire-protocol.md lists what each relies on."""

from __future__ import annotations

import time

import pytest
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import AttitudeRate, Offboard
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry
from serving import served
from waiting import wait_until

from companion.models import quadrotor as quad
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
