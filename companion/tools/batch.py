"""Monte-Carlo over seeds (``lqgo batch``): many in-process flights of one mission, on every core.

Each run is one :func:`companion.tools.inprocess.fly_in_process` (the same physics and companion
code as a real flight, no sockets) with its own seed; the statistics summarize success (the goal
reached, truth within tolerance, with no collision), collisions, clearance, cycle times, EKF resets
and the estimator's consistency: its position-velocity NEES against the truth, tested as Bar-Shalom's
Monte-Carlo chi-square test (:func:`nees_consistency`).
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.stats import chi2

from companion.control.controller import ControllerConfig
from companion.flight.verdict import (
    Verdict,
    depth_from_clearance,
    fleet_verdict_of,
    in_process_verdict,
    in_process_why,
    verdict_counts,
)
from companion.models.airframe import load_airframe
from companion.tools.inprocess import (
    NEES_DOF,
    FlightResult,
    FlightStatus,
    InProcessConfig,
    fly_in_process,
    mission_physics,
)
from mission.schema import parse_mission
from sim_vehicle.config import AirframeScales, PhysicsConfig, WindConfig, run_conditions

if TYPE_CHECKING:
    from companion.tools.fleet import FleetResult

# The paper's selector as published: no safety margin, the whole path, hold as soon as no
# target is safe. ``lqgo batch --paper`` flies it for comparison (docs/results.md).
PAPER_SELECTOR: dict[str, Any] = dict(safety_margin_m=0.0, lookahead_m=None, last_target_s=0.0)

# One run for a worker process: mission data, seed, noise scale (None: the mission's), the configs
# (the physics' start and noise scale are the mission's).
Job = tuple[dict[str, Any], int, float | None, ControllerConfig, InProcessConfig, PhysicsConfig]


def flight_verdict(result: FlightResult) -> Verdict:
    """An in-process flight's verdict (:func:`~companion.flight.verdict.in_process_verdict`)."""
    return in_process_verdict(
        result.goal_reached,
        result.collisions,
        result.min_clearance_m,
        result.status.value,
        result.true_distance_at_goal_m,
    )


def fleet_verdict(result: FleetResult) -> Verdict:
    """An in-process fleet flight's verdict: every contact (walls and between vehicles), the deepest
    of the vehicles' clearances and their separation, and why the first vehicle not at its goal is not."""
    vehicles = result.vehicles
    return fleet_verdict_of(
        [v.goal_reached for v in vehicles],
        [in_process_why(v.status.value, v.true_distance_at_goal_m) for v in vehicles],
        result.collisions,
        depth_from_clearance(*(v.min_clearance_m for v in vehicles), result.min_separation_m),
    )


def paper_selector(config: ControllerConfig) -> ControllerConfig:
    """``config`` with the selector as the paper published it."""
    return replace(config, **PAPER_SELECTOR)


def selector_name(config: ControllerConfig) -> str:
    """ "paper" for the selector as published, else "product" (the shipped controller)."""
    return "paper" if all(getattr(config, k) == v for k, v in PAPER_SELECTOR.items()) else "product"


@dataclass(frozen=True)
class NeesConsistency:
    """The Monte-Carlo NEES test of :func:`nees_consistency`; None where there is no sample."""

    dof: int  # of one NEES sample
    samples: int  # over all runs and times
    mean: float | None  # ANEES: the mean over all runs and times (a consistent filter: dof)
    band_95: tuple[float, float] | None  # for ``mean``, all samples taken as independent
    in_band: bool | None  # band_95[0] <= mean <= band_95[1]
    time_fraction_in_band: float | None  # of the sample times whose run-average is in its band

    def to_dict(self) -> dict[str, Any]:
        """As JSON, the band as a list."""
        band = list(self.band_95) if self.band_95 is not None else None
        return {
            "dof": self.dof,
            "samples": self.samples,
            "mean": self.mean,
            "band_95": band,
            "in_band": self.in_band,
            "time_fraction_in_band": self.time_fraction_in_band,
        }


def chi2_band(count: int, dof: int, probability: float = 0.95) -> tuple[float, float]:
    """The two-sided ``probability`` region of the mean of ``count`` independent chi-square(``dof``)
    variables: [chi2.ppf(a/2, count dof), chi2.ppf(1 - a/2, count dof)] / count, a = 1 - probability
    (their sum is chi-square with count x dof degrees of freedom)."""
    tail = (1.0 - probability) / 2.0
    lo, hi = chi2.ppf([tail, 1.0 - tail], count * dof)
    return float(lo) / count, float(hi) / count


def nees_consistency(runs: Sequence[Sequence[float]], dof: int) -> NeesConsistency:
    """Bar-Shalom's Monte-Carlo NEES (chi-square) consistency test (Bar-Shalom, Li and Kirubarajan,
    *Estimation with Applications to Tracking and Navigation*, 2001, Sec. 5.4.2) of ``runs``, each
    run's NEES samples at the common times k = 0, 1, ... (a run may stop early).

    At each time k the N_k runs still flying are independent, so for a consistent filter N_k times
    their average NEES is chi-square with N_k x dof degrees of freedom: the average lies in
    :func:`chi2_band` (N_k, dof) with probability 0.95, and ``time_fraction_in_band`` (about 0.95
    for a consistent filter) is the fraction of times k where it does. ``band_95`` applies the same
    band to the mean over all samples and so ASSUMES every sample independent, across times within
    a run as well as across runs (count = all samples). The samples are a second apart, but the
    estimation error can stay correlated for longer; correlation widens the mean's true spread, so
    this band is the strict one and a mean just outside it alone is weak evidence.
    """
    total = sum(len(run) for run in runs)
    if total == 0:
        return NeesConsistency(dof, 0, None, None, None, None)
    by_time = [[run[k] for run in runs if len(run) > k] for k in range(max(len(run) for run in runs))]
    in_band = [_inside(float(np.mean(at_k)), chi2_band(len(at_k), dof)) for at_k in by_time]
    mean = sum(sum(run) for run in runs) / total
    band = chi2_band(total, dof)
    return NeesConsistency(dof, total, float(mean), band, _inside(mean, band), float(np.mean(in_band)))


def _inside(value: float, band: tuple[float, float]) -> bool:
    return band[0] <= value <= band[1]


def job_for(
    mission: str,
    seed: int,
    noise_scale: float,
    airframe: str,
    backend: str,
    wind: WindConfig,
    data: dict[str, Any] | None = None,
    *,
    scales: AirframeScales = AirframeScales(),
    yaw_rad: float = 0.0,
) -> Job:
    """The job of one flight of a shipped or file ``mission`` (its ``data`` if already read) on
    ``backend`` physics, ``airframe`` and ``wind``, the simulated vehicle ``scales`` off the
    airframe and starting at heading ``yaw_rad``, with the controller the airframe asks for (its
    ``estimate_wind``) and the default flight length (``lqgo campaign``'s flights)."""
    from companion.control.quadrotor_lqg import QuadrotorLqgConfig
    from companion.models.wind import WindModel
    from mission.examples import resolve_mission

    data = resolve_mission(mission)[1] if data is None else data
    lqg = QuadrotorLqgConfig(wind=WindModel() if load_airframe(airframe).estimate_wind else None)
    physics = PhysicsConfig(
        backend=backend, airframe=airframe, wind=wind, airframe_scales=scales, start_yaw_rad=yaw_rad
    )
    return data, seed, noise_scale, ControllerConfig(lqg=lqg), InProcessConfig(), physics


def fly_job(job: Job) -> FlightResult:
    """Fly one job in this process (a worker's task in ``lqgo batch`` and ``lqgo campaign``)."""
    data, seed, noise_scale, controller_config, config, physics = job
    mission, _ = parse_mission(data)
    physics = mission_physics(mission, physics)
    return fly_in_process(mission, physics, controller_config, seed, noise_scale=noise_scale, config=config)


def map_jobs(fly: Callable[[Any], Any], jobs: list, workers: int) -> tuple[list, float]:
    """``fly`` over ``jobs`` in ``workers`` spawned processes (in this one for 1): the results in
    order, and the wall time it took (s)."""
    start = time.perf_counter()
    if workers > 1:
        with multiprocessing.get_context("spawn").Pool(workers) as pool:
            results = pool.map(fly, jobs)
    else:
        results = [fly(job) for job in jobs]
    return results, time.perf_counter() - start


def fly_batch(
    mission_data: dict[str, Any],
    runs: int,
    noise_scale: float | None,
    first_seed: int,
    workers: int,
    controller_config: ControllerConfig = ControllerConfig(),
    config: InProcessConfig = InProcessConfig(),
    physics: PhysicsConfig = PhysicsConfig(),
) -> tuple[list[FlightResult], dict[str, Any]]:
    """``runs`` flights with seeds ``first_seed``, ``first_seed + 1``, ... over ``workers`` processes
    (``noise_scale`` None: the mission's) on ``physics``' backend, airframe and wind (its start
    and noise scale are the mission's): the per-run results and the statistics."""
    conditions = batch_conditions(physics)
    jobs: list[Job] = [
        (mission_data, first_seed + k, noise_scale, controller_config, config, physics) for k in range(runs)
    ]
    results, wall_time_s = map_jobs(fly_job, jobs, workers)
    stats = _statistics(results, first_seed, controller_config, workers, wall_time_s)
    return results, {**stats, **conditions, "estimate_wind": controller_config.lqg.wind is not None}


def batch_conditions(physics: PhysicsConfig) -> dict[str, Any]:
    """What a batch on ``physics`` flies in (:func:`~sim_vehicle.config.run_conditions`) and how far
    the simulated vehicle is off its airframe (``airframe_scales``: mass, drag, rate), its
    airframe loaded first: a bad airframe fails here, before any worker starts."""
    conditions = run_conditions(
        physics.backend, load_airframe(physics.airframe).name, physics.wind, physics.start_yaw_rad
    )
    return {**conditions, "airframe_scales": asdict(physics.airframe_scales)}


def _statistics(
    results: list[FlightResult],
    first_seed: int,
    controller_config: ControllerConfig,
    workers: int,
    wall_time_s: float,
) -> dict[str, Any]:
    clearance = np.array([r.min_clearance_m for r in results])
    times = [r.time_to_goal_s for r in results if r.goal_reached]
    resets = [r.ekf_resets for r in results]
    return {
        "mission": results[0].mission,
        "runs": len(results),
        "noise_scale": results[0].noise_scale,
        "first_seed": first_seed,
        "constraint": controller_config.constraint,
        "selector": selector_name(controller_config),
        "success_rate": float(np.mean([r.status is FlightStatus.GOAL_REACHED for r in results])),
        "verdicts": verdict_counts(flight_verdict(r) for r in results),
        "goal_rate": float(np.mean([r.goal_reached for r in results])),
        "collision_rate": float(np.mean([r.collisions > 0 for r in results])),
        "collisions_total": int(sum(r.collisions for r in results)),
        "min_clearance_m": {
            "min": float(clearance.min()),
            # an empty world's clearance is infinite: no interpolation between infinities there
            "p5": float(
                np.percentile(clearance, 5, method="linear" if np.isfinite(clearance).all() else "lower")
            ),
            "median": float(np.median(clearance)),
            "max": float(clearance.max()),
        },
        "time_to_goal_s_median": float(np.median(times)) if times else None,
        # the setpoints whose u-bar - L dx + E c was clamped to the rate or thrust limits
        "saturated_fraction": sum(r.saturated_cycles for r in results)
        / max(1, sum(r.cycles for r in results)),
        "input_limits": controller_config.input_limits,
        "cycle_ms_median": float(np.median([r.cycle_ms_median for r in results])),
        "cycle_ms_p99_max": float(max(r.cycle_ms_p99 for r in results)),
        "ekf_resets_per_flight": {"mean": float(np.mean(resets)), "max": int(max(resets))},
        "nees": nees_consistency([r.nees_samples for r in results], NEES_DOF).to_dict(),
        "wall_time_s": round(wall_time_s, 2),
        "workers": workers,
    }
