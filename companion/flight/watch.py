"""The flight core's watches on its estimate: inside an obstacle grown by the vehicle's radius
(``estimate_contact``: it touched what it could not see, or its model is wrong) and the airframe
file against the disturbance estimate (``model_mismatch``, :mod:`companion.estimation.mismatch`)."""

from __future__ import annotations

import logging

from companion.control.controller import LqgObstacleController
from companion.estimation.ekf import EKF
from companion.estimation.mismatch import MismatchMonitor
from companion.flight.actions import Event
from companion.flight.config import CONTACT_CHECK_S
from companion.flight.records import FlightLog
from companion.models import quadrotor as quad


class EstimateWatch:
    """What the estimate says of the flight: contacts (every ``CONTACT_CHECK_S`` of vehicle time)
    and the model's mismatch (``mismatch``, reported once)."""

    def __init__(self) -> None:
        self.mismatch = MismatchMonitor()  # the file against the disturbance estimate (model_mismatch)
        self._contact_checked_s = -float("inf")
        self._in_contact = False

    def contact(self, controller: LqgObstacleController, ekf: EKF, log: FlightLog) -> Event | None:
        """Every CONTACT_CHECK_S: is the estimate inside an obstacle grown by the vehicle's radius?
        Each such episode is an ``estimate_contact`` event and counts in ``log`` (the summary's
        ``estimate_contacts``, and the least clearance)."""
        if ekf.time_s - self._contact_checked_s < CONTACT_CHECK_S:
            return None
        self._contact_checked_s = ekf.time_s
        clearance_m = controller.clearance_m(ekf.x[quad.P], ekf.time_s)
        log.estimate_min_clearance_m = min(log.estimate_min_clearance_m, clearance_m)
        inside, was_inside = clearance_m < 0.0, self._in_contact
        self._in_contact = inside
        if not inside or was_inside:
            return None
        log.estimate_contacts += 1
        fields = {
            "depth_m": round(-clearance_m, 3),
            "position_m": ekf.x[quad.P],
            "count": log.estimate_contacts,
            "mission_id": log.mission_id,
            "vehicle_time_s": round(ekf.time_s, 3),
        }
        return Event("estimate_contact", fields, None, logging.WARNING)

    def model(self, ekf: EKF, mission_id: str | None) -> Event | None:
        """The first time the disturbance estimate and the camera's innovations say the airframe
        file is wrong: a ``model_mismatch`` event with the estimated vehicle beside the file's."""
        reasons = self.mismatch.observe(ekf)
        if not reasons:
            return None
        fields = {
            "reasons": reasons,
            **self.mismatch.estimates(ekf),
            "mission_id": mission_id,
            "vehicle_time_s": round(ekf.time_s, 3),
        }
        line = f"companion: the airframe file is off: {'; '.join(reasons)}"
        return Event("model_mismatch", fields, line, logging.WARNING)
