"""What the flight core reports: the telemetry sample (``lqgo/<id>/telemetry/state``) and the
flight's part of the summary, from the core's state alone (the runner adds its own: link, cycle
timing, Zenoh)."""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import NUMERICAL_ERRORS
from companion.estimation.ekf import EKF
from companion.flight.core import FlightCore
from companion.flight.verdict import Verdict, verdict_of
from companion.lqg import merged_intervals
from companion.models import quadrotor as quad
from companion.models.wind import WIND

Array = NDArray[np.float64]
TELEMETRY_PREDICTION_DT_S = 0.25  # telemetry's prediction every this much (s): 16 points over 4 s


def wind_fields(ekf: EKF) -> dict[str, Array | None]:
    """Telemetry's wind: the EKF's estimate (world ENU, m/s) and the square roots of its variances
    (m/s); both None without a wind state."""
    wind_enu_mps = ekf.wind_enu_mps()
    sigma_mps = None if wind_enu_mps is None else np.sqrt(np.diag(ekf.P)[WIND])
    return {"wind_enu_mps": wind_enu_mps, "wind_sigma_mps": sigma_mps}


def prediction_fields(times_s: Array, mean_m: Array, cov_m2: Array) -> dict[str, Any]:
    """Telemetry's ``prediction``: the closed-loop prediction toward the chosen target every
    ``TELEMETRY_PREDICTION_DT_S`` of its grid (s after the sample's ``time``), with the mean
    configurations (m) and their covariances (m^2, 3x3 each), world frame."""
    stride = max(1, round(TELEMETRY_PREDICTION_DT_S / float(times_s[0])))
    pick = slice(stride - 1, None, stride)
    return {"times_s": times_s[pick], "mean_m": mean_m[pick], "cov_m2": cov_m2[pick]}


def state_sample(core: FlightCore) -> dict[str, Any]:
    """The flight's telemetry sample (the runner adds its cycle timing); the core must have started."""
    ekf, step, controller, status, log = core.ekf, core.last_step, core.controller, core.status, core.log
    x = ekf.x
    state: dict[str, Any] = {
        "schema_version": 1,
        "time": ekf.time_s,
        "phase": core.phase.value,
        "mode": status.mode if status else None,
        "armed": status.armed if status else None,
        "position_m": x[quad.P],
        "velocity_mps": x[quad.V],
        "yaw_rad": quad.yaw_of(x[quad.R]),
        "cov_trace": float(np.trace(ekf.position_cov())),
        "position_cov_m2": ekf.position_cov(),
        "failsafes": log.failsafes,
        "controller_faults": core.faults.count,
        "ekf_resets": ekf.counters.resets,
        "collisions": log.collisions_reported,
        "goal_reached": log.goal_time_s is not None,
        "mission_id": log.mission_id,
        **wind_fields(ekf),
        "model": core.mismatch.estimates(ekf),
    }
    if controller is not None:
        state["path_length_m"] = controller.path_length_m
        state["clearance_m"] = controller.clearance_m(x[quad.P], ekf.time_s)
    if step is not None:
        state.update(
            target_m=step.target,
            path_param_m=step.selection.path_param,
            target_safe=step.selection.safe,
            progress_m=step.progress_m,
            blocked_m=merged_intervals(step.selection.blocked),
        )
        if controller is not None:
            try:
                state["prediction"] = prediction_fields(*controller.predicted(x, ekf.P, step.target))
            except NUMERICAL_ERRORS:  # the cycle reports its own fault: the sample goes without it
                pass
    return state


def flight_verdict(core: FlightCore) -> Verdict:
    """The verdict as the companion knows it: its own estimate inside an obstacle (it touched
    something it could not see) is a contact, whatever followed; then the goal, or a failsafe."""
    log = core.log
    depth_m = -log.estimate_min_clearance_m if log.estimate_contacts else None
    why = None if log.goal_time_s is not None else f"the companion is {core.phase.value.replace('_', ' ')}"
    return verdict_of(log.goal_time_s is not None, log.estimate_contacts, depth_m, why, log.failsafes)


def flight_summary(core: FlightCore) -> dict[str, Any]:
    """The flight's part of the summary."""
    log, ekf = core.log, core.ekf
    return {
        **flight_verdict(core).to_dict(),
        "phase": core.phase.value,
        "mission_id": log.mission_id,
        "goal_reached": log.goal_time_s is not None,
        "time_to_goal_s": core.time_to_goal_s(),
        "failsafes": log.failsafes,
        "controller_faults": core.faults.count,
        "controller_fault_episodes": core.faults.episodes,
        "collisions_reported": log.collisions_reported,
        "estimate_contacts": log.estimate_contacts,
        "estimate_min_clearance_m": log.estimate_min_clearance_m,
        "mission_queued_at_s": log.queued_time_s,
        "ekf": asdict(ekf.counters) if ekf else None,
        "model_cache": core.controller.cache_stats() if core.controller else None,
        "estimate": core.config.estimate,
        "model": core.mismatch.estimates(ekf) if ekf else None,
        "model_mismatch": core.mismatch.reported,
        "neighbours": {
            "heard": [n.vehicle for n in core.neighbours.snapshot()],
            "predictions_received": core.neighbours.received,
            "predictions_rejected": core.neighbours.rejected,
            "last_rejection": core.neighbours.last_problem,
        },
    }
