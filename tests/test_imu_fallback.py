"""The IMU where the autopilot refuses HIGHRES_IMU (ArduCopter 4.5.5 does): SCALED_IMU, and from
ArduPilot only RAW_IMU (companion.mavlink.imu_source), decided from the autopilot's own answer
(its COMMAND_ACK to SET_MESSAGE_INTERVAL) or a stated wait. Against the simulator with HIGHRES_IMU
withheld (its personality's ``never_sends``), over real UDP; then flown to the goal on it."""

from __future__ import annotations

import json
import logging
from dataclasses import replace

import numpy as np
import pytest
from daemon_flight import fly, sim_server
from pymavlink.dialects.v20 import common as mavlink2
from serving import served

from companion.link import LinkConfig, VehicleLink
from companion.mavlink.imu_source import WAIT_S, ImuSource
from companion.mavlink.measurements import imu_of, scaled_imu_of
from companion.models import quadrotor as quad
from mission.examples import resolve_mission
from sim_vehicle import telemetry
from sim_vehicle.config import ServerConfig
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.physics.samples import ImuSample
from sim_vehicle.server import SimVehicleServer

DENIED, ACCEPTED = mavlink2.MAV_RESULT_DENIED, mavlink2.MAV_RESULT_ACCEPTED
MAV = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)


def _without_highres_imu(server: SimVehicleServer) -> SimVehicleServer:
    """The server's autopilot lacks HIGHRES_IMU: not streamed, and refused when asked for, as
    ArduCopter 4.5.5 refuses it."""
    withheld = server.personality.never_sends | {mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU}
    server.personality = replace(server.personality, never_sends=withheld)
    server.streams[mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU].interval_s = None
    return server


def test_a_refusal_moves_the_imu_to_scaled_imu_and_an_unanswered_one_on_after_the_wait():
    source = ImuSource(rate_hz=60.0)
    source.asked("ATTITUDE", 0.0)
    source.asked("HIGHRES_IMU", 0.0)
    assert source.answered(ACCEPTED, ardupilot=True) is None  # ATTITUDE's answer, in order
    said = source.answered(DENIED, ardupilot=True)
    assert said == (
        "the autopilot refused HIGHRES_IMU (MAV_RESULT_DENIED): the IMU comes from SCALED_IMU (no altimeter)"
    )
    assert source.name == "SCALED_IMU" and source.request.rate_hz == 60.0
    source.asked("SCALED_IMU", 10.0)
    assert source.waited(10.0 + WAIT_S - 0.1, ardupilot=True) is None
    assert "sent no SCALED_IMU within" in source.waited(10.0 + WAIT_S, ardupilot=True)
    assert source.name == "RAW_IMU"  # ArduPilot's, in SCALED_IMU's units


def test_raw_imu_is_read_from_ardupilot_only_its_counts_have_no_stated_scale_elsewhere():
    source = ImuSource(rate_hz=50.0)
    source.asked("HIGHRES_IMU", 0.0)
    assert source.answered(DENIED, ardupilot=False) is not None and source.name == "SCALED_IMU"
    source.asked("SCALED_IMU", 1.0)
    assert source.answered(DENIED, ardupilot=False) is None and source.name == "SCALED_IMU"  # the last


def test_scaled_imu_carries_highres_imus_sample_in_mg_mrad_s_and_mgauss():
    sample = ImuSample(
        12.345678,
        np.array([0.3, -0.2, 9.81]),
        np.array([0.01, -0.5, 1.25]),
        np.array([0.21, -0.05, -0.43]),
        1.5,
    )
    highres = imu_of(mavlink2.MAVLink(None).parse_char(telemetry.highres_imu(MAV, sample).pack(MAV)))
    scaled = scaled_imu_of(mavlink2.MAVLink(None).parse_char(telemetry.scaled_imu(MAV, sample).pack(MAV)))
    np.testing.assert_allclose(scaled.accel_flu_mps2, highres.accel_flu_mps2, atol=0.5 * 9.80665e-3)
    np.testing.assert_allclose(scaled.gyro_flu_radps, highres.gyro_flu_radps, atol=0.5e-3)
    np.testing.assert_allclose(scaled.mag_flu_gauss, highres.mag_flu_gauss, atol=0.5e-3)
    assert scaled.time_usec == 12_345_000 and scaled.altitude_m is None  # time_boot_ms; no altimeter
    z, components = scaled.observation()
    assert list(components) == list(quad.IMU_COMPONENTS[:-1]) and len(z) == 9  # eta left out


@pytest.mark.slow
@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_the_link_reads_scaled_imu_once_the_autopilot_refuses_highres_imu(autopilot, caplog):
    caplog.set_level(logging.INFO, logger="companion.link")
    sim = QuadrotorSim(quad.QuadrotorParams(), None, PhysicsConfig(seed=1))
    config = ServerConfig(port=0, lockstep=True, lockstep_wait_s=0.2, autopilot=autopilot)
    with served(_without_highres_imu(SimVehicleServer(sim, config))) as server:
        with VehicleLink(LinkConfig(vehicle_port=server.address[1])) as link:
            streams = link.connect(4 * WAIT_S)  # the refusal decides, not the wait
            later = [i for i in link.poll(0.5) if type(i).__name__ == "ImuMeasurement"]
    assert streams.imu.altitude_m is None and streams.attitude is not None
    field_gauss = float(np.linalg.norm(quad.QuadrotorParams().k_d_gauss))
    assert np.linalg.norm(streams.imu.mag_flu_gauss) == pytest.approx(field_gauss, rel=0.2)  # mgauss read
    assert "refused HIGHRES_IMU (MAV_RESULT_DENIED): the IMU comes from SCALED_IMU" in caplog.text
    assert "sent no" not in caplog.text
    assert all(i.altitude_m is None for i in later)


MISSION, DATA = resolve_mission("3-window")


@pytest.mark.slow
def test_the_companion_flies_3_window_to_the_goal_on_scaled_imu(tmp_path):
    world = tmp_path / "mission.json"
    world.write_text(json.dumps(DATA))
    server = _without_highres_imu(sim_server(world, MISSION, "--autopilot", "ardupilot"))
    summary, events, collisions = fly(server, MISSION, DATA, tmp_path)
    assert summary["goal_reached"] and collisions == 0, [e.get("event") for e in events]
    assert summary["link"]["non_finite"] == 0
