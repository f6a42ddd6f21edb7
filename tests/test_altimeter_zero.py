"""A real autopilot's altimeter reads above sea level (PX4's HIGHRES_IMU pressure_alt: 488 m at its
default home); the paper's reads above the floor. The flight core zeroes it at the start's camera
fix, says so, and takes every later altitude less that offset; an altimeter that agrees with the
camera is left as it is."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.flight.actions import Event
from companion.flight.altimeter import ALTIMETER_TOLERANCE_M
from companion.flight.config import FlightConfig
from companion.flight.core import FlightCore
from companion.mavlink.autopilots import dialect_for
from companion.mavlink.measurements import (
    AttitudeReport,
    CameraMeasurement,
    ImuMeasurement,
    Streams,
    VehicleStatus,
)
from companion.models import quadrotor as quad

PARAMS = quad.QuadrotorParams()


def _imu(altitude_m: float, time_us: int = 10_000_000) -> ImuMeasurement:
    return ImuMeasurement(time_us, np.array([0.0, 0.0, 9.81]), PARAMS.k_d.copy(), np.zeros(3), altitude_m)


def _streams(altitude_m: float, armed: bool = True, camera_height_m: float = 0.0) -> Streams:
    """A vehicle resting level on the floor at (9.2, 2.5), its altimeter reading ``altitude_m``,
    the camera's fix placing it ``camera_height_m`` up (its apparent size's error)."""
    status = VehicleStatus(armed, "POSCTL", dialect_for(mavlink2.MAV_AUTOPILOT_PX4), 0, 0, 3, 0.0)
    seen = np.array([9.2, 2.5, camera_height_m])
    b = (seen[:2] - PARAMS.camera[:2]) / (PARAMS.camera[2] - camera_height_m)
    rho = math.asin(PARAMS.ball_radius_m / np.linalg.norm(seen - PARAMS.camera))
    return Streams(
        status,
        AttitudeReport(10_000, np.eye(3), np.zeros(3)),
        _imu(altitude_m),
        CameraMeasurement(10_000_000, b, rho),
    )


def _zeroed(core: FlightCore) -> list[Event]:
    return [a for a in core.take_actions() if isinstance(a, Event) and a.name == "altimeter_zeroed"]


@pytest.mark.parametrize("site_m", [488.0, -30.0, 2.5])
def test_an_altimeter_from_another_zero_is_zeroed_at_the_first_fix(site_m):
    core = FlightCore(FlightConfig(), PARAMS)
    core.start(_streams(site_m))
    assert core.ekf.x[quad.P][2] == pytest.approx(0.0, abs=0.05)  # on the floor, not site_m up
    (event,) = _zeroed(core)
    assert event.fields["offset_m"] == pytest.approx(site_m, abs=0.05)
    z, components = core._observation(_imu(site_m + 1.0, 10_010_000))
    assert z[components == quad.Z_ETA] == pytest.approx(1.0, abs=0.05)  # a metre up is a metre up


def test_an_altimeter_that_agrees_with_the_camera_is_left_alone():
    core = FlightCore(FlightConfig(), PARAMS)
    core.start(_streams(0.5 * ALTIMETER_TOLERANCE_M))
    assert core.altimeter_offset_m == 0.0 and not _zeroed(core)
    z, components = core._observation(_imu(0.7, 10_010_000))
    assert z[components == quad.Z_ETA] == pytest.approx(0.7)


@pytest.mark.parametrize("site_m", [488.0, 0.02])
def test_a_disarmed_vehicle_is_zeroed_against_the_floor_not_the_cameras_rough_height(site_m):
    """Disarmed, the vehicle is on the floor: its altimeter is judged against z = 0, not against a
    camera fix whose apparent size put it 1.2 m up (at 2x noise the fix's height is that rough: a
    vehicle zeroed from such a fix flew 3-Window into its walls, 2 of 50 seeds)."""
    core = FlightCore(FlightConfig(), PARAMS)
    core.start(_streams(site_m, armed=False, camera_height_m=1.2))
    assert core.altimeter_offset_m == (site_m if site_m > ALTIMETER_TOLERANCE_M else 0.0)
    assert bool(_zeroed(core)) == (site_m > ALTIMETER_TOLERANCE_M)
    height_m = 0.0 if site_m > ALTIMETER_TOLERANCE_M else site_m  # the altimeter's, less any offset
    assert core.ekf.x[quad.P][2] == pytest.approx(height_m, abs=1e-9)
