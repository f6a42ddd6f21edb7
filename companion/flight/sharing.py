"""What one vehicle shares with the others (``lqgo/<id>/prediction``), before each setpoint: its
prediction toward its target, or, parked where the camera-loss failsafe set it down, where it
touched down (:class:`companion.control.neighbours.SharedPrediction`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import LqgObstacleController
from companion.control.neighbours import SharedPrediction
from companion.estimation.ekf import EKF
from companion.models import quadrotor as quad

Array = NDArray[np.float64]
Touchdown = tuple[Array, Array]  # where the failsafe touched down: position (m), its covariance (m^2)


def prediction_to_share(
    controller: LqgObstacleController,
    vehicle_id: int,
    ekf: EKF,
    target: Array | None,
    waiting: bool,
    touchdown: Touchdown | None,
) -> SharedPrediction | None:
    """This cycle's prediction for the other vehicles (in lock-step the fleet's next frame comes as
    soon as every setpoint is in, and each vehicle must plan it with the others' predictions of
    this one).

    Toward ``target``: the one the mission's selection chose, or the camera failsafe's (its
    covariance grows as the EKF coasts). With none: on the floor after the failsafe landed it
    the vehicle stays where it touched down, so it shares that (its estimate and covariance
    then, held: a parked vehicle for the others to go by; refined with the camera back),
    stamped now; nothing (None) once it has been armed out of the companion's hands, or if it
    left its failsafe before touching down (the others keep out of a growing sphere)."""
    if target is not None:
        return controller.shared_prediction(vehicle_id, ekf.x, ekf.P, target, ekf.time_s, waiting)
    if touchdown is not None:
        return SharedPrediction.parked(vehicle_id, ekf.time_s, controller.robot_radius_m, *touchdown)
    return None


def position_estimate(ekf: EKF) -> Touchdown:
    """The estimate's position (m, world) and its covariance (m^2), copied."""
    return ekf.x[quad.P].copy(), ekf.P[quad.P, quad.P].copy()


def refined_touchdown(touchdown: Touchdown, ekf: EKF) -> Touchdown:
    """Landed where the failsafe put it, the camera back: the touchdown becomes the estimate now
    whenever that is surer (a smaller trace of the position covariance) than the IMU-coasted one
    the vehicle touched down with. Disarmed on the floor, it has not moved."""
    now = position_estimate(ekf)
    return now if np.trace(now[1]) < np.trace(touchdown[1]) else touchdown
