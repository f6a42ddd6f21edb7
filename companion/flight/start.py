"""The estimate's start (:meth:`FlightCore.start <companion.flight.core.FlightCore.start>`): the EKF
at the first frame, at the autopilot's estimate or at the camera's fix; at the fix, the earth's
field calibrated where the magnetometer measures one the model cannot explain, and the altimeter's
zero read (:mod:`companion.flight.altimeter`). Each is announced by an event."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from companion.estimation.ekf import EKF, EkfConfig, noise_scale_for
from companion.flight.actions import Event
from companion.flight.altimeter import altimeter_offset_m
from companion.flight.config import FlightConfig
from companion.mavlink.measurements import Streams
from companion.models import quadrotor as quad

# The model's earth field stands unless the first fix measures one further from it than this many
# of the magnetometer's sigmas, and than this fraction of the field (calibrated_field)
FIELD_TOLERANCE_SIGMA = 4.0
# at least this fraction of the model's field: a single sample at the missions' highest noise (10x: a
# sigma near 10 % of the field per axis) never comes near it, a field of another place or in other
# units does
FIELD_TOLERANCE = 0.35


@dataclass(frozen=True)
class EstimateStart:
    """The filter a flight starts with, the params it flies with, the altimeter's offset (None:
    flying on the autopilot's estimate, none read) and the events that say what was found."""

    ekf: EKF
    params: quad.QuadrotorParams
    altimeter_offset_m: float | None = None
    events: tuple[Event, ...] = ()


def start_estimate(streams: Streams, config: FlightConfig, params: quad.QuadrotorParams) -> EstimateStart:
    """The filter at the first frame: at the camera's fix, or the autopilot's estimate."""
    noise_scale = noise_scale_for(config.ekf_noise_scale)
    lqg = config.controller.lqg
    ekf_config = EkfConfig(wind=lqg.wind, disturbance=lqg.states.disturbance)  # the controller model's
    if streams.odometry is not None:
        ekf = EKF.from_odometry(streams.odometry, params, noise_scale, config=ekf_config)
        return EstimateStart(ekf, params)
    params, field = calibrated_field(streams, params, config.ekf_noise_scale)
    offset, zeroed = altimeter_zero(streams, params)
    cam, altitude_m = streams.camera, streams.imu.altitude_m
    ekf = EKF.from_camera(
        cam.b,
        cam.rho_rad,
        streams.attitude.yaw_rad,
        params,
        noise_scale,
        time_s=cam.time_s,
        altitude_m=None if altitude_m is None else altitude_m - offset,
        config=ekf_config,
    )
    return EstimateStart(ekf, params, offset, tuple(e for e in (field, zeroed) if e is not None))


def altimeter_zero(streams: Streams, params: quad.QuadrotorParams) -> tuple[float, Event | None]:
    """The altimeter's offset for the flight (:mod:`companion.flight.altimeter`), with an
    ``altimeter_zeroed`` event when it reads from another zero than the floor."""
    offset = altimeter_offset_m(streams, params)
    if not offset:
        return offset, None
    altitude_m = round(streams.imu.altitude_m, 3)
    return offset, Event("altimeter_zeroed", {"offset_m": round(offset, 3), "altitude_m": altitude_m})


def calibrated_field(
    streams: Streams, params: quad.QuadrotorParams, ekf_noise_scale: float
) -> tuple[quad.QuadrotorParams, Event | None]:
    """The params the camera EKF flies with: the model's, or with the earth's field calibrated
    at the first fix when the magnetometer measures one the model's cannot explain.

    The first fix's field (body), turned into the world by the autopilot's attitude
    (ATTITUDE), is the field the vehicle sits in. If it is further from the model's
    (``k_d_gauss``) than the magnetometer's noise explains (``FIELD_TOLERANCE_SIGMA`` of its
    sigma at the planned noise, at least ``FIELD_TOLERANCE`` of the model's field), it becomes
    the world's field, and the magnetometer's sigma scales with its magnitude (the model's
    relative noise, so also a field in other units: ArduPilot's HIGHRES_IMU sends micro-gauss).
    A ``field_calibrated`` event says so. The heading is then the autopilot's, as the EKF's
    start heading is (the overhead camera sees no heading)."""
    model = params.k_d
    measured = streams.attitude.R_enu_flu @ np.asarray(streams.imu.mag_flu_gauss, dtype=float)
    noise = max(ekf_noise_scale, 1.0)
    sigma_norm = float(np.linalg.norm(params.sensor_std[quad.Z_D])) * noise
    model_norm = float(np.linalg.norm(model))
    tolerance = max(FIELD_TOLERANCE_SIGMA * sigma_norm, FIELD_TOLERANCE * model_norm)
    off = float(np.linalg.norm(measured - model))
    scale = float(np.linalg.norm(measured)) / model_norm
    if not (np.all(np.isfinite(measured)) and scale > 0.0) or off <= tolerance:
        return params, None
    sensor_std = params.sensor_std.copy()
    sensor_std[quad.Z_D] *= scale
    east, north, up = measured / np.linalg.norm(measured)
    event = Event(
        "field_calibrated",
        {
            "field_enu": np.round(measured, 6),
            "model_field_enu": model,
            "magnitude_vs_model": round(scale, 6),
            "declination_deg": round(math.degrees(math.atan2(east, north)), 2),
            "inclination_deg": round(math.degrees(math.atan2(-up, math.hypot(east, north))), 2),
            "attitude_yaw_deg": round(math.degrees(streams.attitude.yaw_rad), 2),
            "vehicle_time_s": round(streams.imu.time_s, 3),
        },
    )
    return replace(params, k_d_gauss=tuple(float(c) for c in measured), sensor_std=sensor_std), event
