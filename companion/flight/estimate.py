"""The measurements into the flight core's EKF: each one's observation as the flight takes it (the
altimeter less its offset; flying on the autopilot's estimate, the IMU's accelerometer and gyro
only), a gap the IMU did not fill restarting the filter's clock, and an exception in the filter
resetting it (it stays finite: a bug in the filter must not cost the flight)."""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import describe_fault
from companion.estimation.ekf import EKF
from companion.flight.config import INERTIAL_COMPONENTS, MAX_PREDICTION_GAP_S
from companion.mavlink.measurements import CameraMeasurement, ImuMeasurement
from companion.mavlink.odometry import OdometryEstimate
from companion.models import quadrotor as quad

Array = NDArray[np.float64]
Observation = tuple[Array, NDArray[np.int_]]


def observation(
    item: ImuMeasurement | CameraMeasurement, altimeter_offset_m: float, on_autopilot: bool
) -> Observation:
    """z and its components; the altimeter less ``altimeter_offset_m``; flying on the autopilot's
    estimate, the IMU's accelerometer and gyro only (INERTIAL_COMPONENTS)."""
    z, components = item.observation()
    if isinstance(item, ImuMeasurement) and altimeter_offset_m:
        z = np.where(components == quad.Z_ETA, z - altimeter_offset_m, z)
    if isinstance(item, ImuMeasurement) and on_autopilot:
        keep = np.isin(components, INERTIAL_COMPONENTS)
        return z[keep], components[keep]
    return z, components


def feed(
    ekf: EKF,
    item: ImuMeasurement | CameraMeasurement | OdometryEstimate,
    u: Array,
    observe: Callable[[ImuMeasurement | CameraMeasurement], Observation],
    on_odometry: Callable[[OdometryEstimate], None],
) -> None:
    """Feed ``item`` to ``ekf`` under the input ``u``: ``observe(item)``, or the autopilot's
    estimate adopted after ``on_odometry(item)``; an exception in it resets the filter."""
    gap_s = item.time_s - ekf.time_s
    if gap_s > MAX_PREDICTION_GAP_S:
        # a gap the IMU did not fill (a clock restart whose new time came later, a spoofed BOOT
        # HEARTBEAT, a link down): restart there rather than integrate it (at 600 s, 36,000 steps)
        ekf.restart_clock(item.time_s, f"a gap of {gap_s:.3g} s in the measurements")
    try:
        if isinstance(item, OdometryEstimate):
            on_odometry(item)
            ekf.adopt(item, u)
        else:
            ekf.process(item.time_s, *observe(item), u)
    except Exception as exc:  # a bug in the filter must not cost the flight
        ekf.reset(f"exception in process: {describe_fault(exc)}")
