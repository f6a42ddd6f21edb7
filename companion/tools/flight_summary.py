"""An end-to-end flight's summary (``lqgo fly``'s summary.json): the verdict, what the simulator,
the companion and the truth say, and why the goal was not reached, in a line (:func:`why_not_reached`,
which the fleet's summary uses too)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from companion.flight.verdict import depth_from_clearance, verdict_of
from companion.tools.processes import read_json
from sim_vehicle.config import run_conditions

if TYPE_CHECKING:
    from companion.tools.harness import FlightHarness


def summarize(h: FlightHarness, reply: dict[str, Any]) -> dict[str, Any]:
    mission, truth = h.mission, h.truth
    sim_s = read_json(h.run_dir / "sim-summary.json")
    comp_s = read_json(h.run_dir / "companion-summary.json")
    goal_truth_m = _truth_distance_at_goal(h)
    reached = (
        bool(comp_s.get("goal_reached"))
        and goal_truth_m is not None
        and goal_truth_m < mission.goal_tolerance_m
    )
    why = None if reached else _why_not_reached(h, reply, comp_s, goal_truth_m)
    collisions = sim_s.get("collisions", truth.collisions)
    depth_m = depth_from_clearance(sim_s.get("min_clearance_m"))
    verdict = verdict_of(reached, collisions, depth_m, why, h.progress.failsafes())
    return {
        **verdict.to_dict(),
        "mission": mission.name,
        "noise_scale": h.noise,
        "seed": h.config.seed,
        "lockstep": h.config.lockstep,
        "constraint": h.config.constraint,
        "mission_accepted": bool(reply.get("accepted")),
        "goal_reached": reached,
        "why_not_reached": why,
        "true_distance_at_goal_m": goal_truth_m,
        "time_to_goal_s": comp_s.get("time_to_goal_s"),
        "collisions": collisions,
        "min_clearance_m": sim_s.get("min_clearance_m"),
        "cycle_ms_median": comp_s.get("cycle_ms_median"),
        "cycle_ms_p99": comp_s.get("cycle_ms_p99"),
        "cycle_ms_max": comp_s.get("cycle_ms_max"),
        "overruns": comp_s.get("overruns"),
        "scheduling": comp_s.get("scheduling"),  # the companion's: SCHED_FIFO <priority> or normal
        "skipped_frames": comp_s.get("skipped_frames"),
        "bunched_frames": comp_s.get("bunched_frames"),
        "failsafes": comp_s.get("failsafes"),
        "vehicle_failsafes": sim_s.get("failsafes"),
        "ekf_resets": (comp_s.get("ekf") or {}).get("resets"),
        "sim_time_s": sim_s.get("sim_time_s"),
        "wall_time_s": sim_s.get("wall_time_s"),
        "companion_exit": h.companion_exit,
        "sim_exit": h.sim_exit,
        "events": [e.get("event") for e in h.progress.events],
        "wind_estimate_error_mps": _wind_estimate_error_mps(h),
        "run_dir": str(h.run_dir),
        **run_conditions(h.config.physics, h.airframe.name, h.config.wind, math.radians(h.config.yaw_deg)),
        "autopilot": h.config.autopilot,
        # the firmware's own words for what it is ("ArduCopter V4.6.2"; None: the project's simulator)
        "firmware": sim_s.get("firmware"),
        "estimate": h.config.estimate,
        "estimate_bias_enu_m": [float(c) for c in h.config.estimate_bias_enu_m],
    }


def _why_not_reached(
    h: FlightHarness, reply: dict[str, Any], comp_s: dict[str, Any], goal_truth_m: float | None
) -> str:
    """The summary's ``why_not_reached`` (:func:`why_not_reached`), the truth checked where the
    companion declared the goal."""
    tolerance_m = h.mission.goal_tolerance_m
    truth = (
        "no goal_reached event heard, or no ground truth from the simulator to check it by"
        if goal_truth_m is None
        else f"declared at the goal {goal_truth_m:g} m from it in truth (tolerance {tolerance_m:g} m)"
    )
    return why_not_reached(reply, h.early_exits, h.progress.events, h.timed_out_s, comp_s, truth)


def why_not_reached(
    reply: dict[str, Any],
    stopped_early: list[str],
    events: list[dict[str, Any]],
    timed_out_s: float | None,
    comp_s: dict[str, Any],
    truth_problem: str,
) -> str:
    """Why a vehicle did not reach its goal, in a line: the first of its mission's rejection (the
    upload's ``reply``), a process that ended on its own (:func:`early_exits`), the companion's
    first ``failsafe`` event, the harness's wait timing out, its companion's summary (missing, or
    not at the goal), else ``truth_problem``: what the ground truth says."""
    failsafes = [e for e in events if e.get("event") == "failsafe"]
    if not reply.get("accepted"):
        problems = reply.get("problems") or ["no reason given"]
        return "mission not accepted: " + "; ".join(str(p) for p in problems)
    if stopped_early:
        return "; ".join(stopped_early)
    if failsafes:
        first = failsafes[0]
        return f"failsafe: {first.get('reason')}" + (f", {first['action']}" if first.get("action") else "")
    if timed_out_s is not None:
        return f"no goal_reached within the {timed_out_s:g} s (wall) the harness waited (--timeout)"
    if not comp_s:
        return "the companion left no summary: it was killed, or never wrote one"
    if not comp_s.get("goal_reached"):
        return f"the companion did not reach the goal (it ended in phase {comp_s.get('phase')})"
    return truth_problem


def _truth_distance_at_goal(h: FlightHarness) -> float | None:
    """True distance to the goal when the companion declared it reached (m)."""
    event = next((e for e in h.progress.events if e.get("event") == "goal_reached"), None)
    if event is None or not h.truth.positions_m:
        return None
    t_goal = float(event.get("vehicle_time_s") or 0.0)
    k = int(np.argmin(np.abs(np.array(h.truth.times_s) - t_goal)))
    return round(float(np.linalg.norm(np.array(h.truth.positions_m[k]) - h.mission.goal)), 3)


def _wind_estimate_error_mps(h: FlightHarness) -> float | None:
    """RMS (m/s) of the estimated minus the true horizontal wind over the last half of the flight
    (the vehicle-time span of the estimates), the truth interpolated to each estimate's time;
    None when the companion did not estimate the wind."""
    times_s, winds, _ = h.wind_estimates.arrays()
    if times_s.size == 0 or not h.truth.winds_enu_mps:
        return None
    truth_t, truth_w = h.truth.wind_series()
    late = times_s >= 0.5 * (times_s[0] + times_s[-1])
    true_xy = np.column_stack([np.interp(times_s[late], truth_t, truth_w[:, k]) for k in (0, 1)])
    error = winds[late, :2] - true_xy
    return round(float(np.sqrt(np.mean(np.sum(error**2, axis=1)))), 3)
