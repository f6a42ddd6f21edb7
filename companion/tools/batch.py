"""Monte-Carlo over seeds (``lqgo batch``): many in-process flights of one mission, on every core.

Each run is one :func:`companion.tools.inprocess.fly_in_process` (the same physics and companion
code as a real flight, no sockets) with its own seed; the statistics summarize success (the goal
reached, truth within tolerance, with no collision), collisions, clearance, cycle times, EKF resets
and the estimator's consistency: its position-velocity NEES against the truth, tested as Bar-Shalom's
Monte-Carlo chi-square test (:func:`nees_consistency`).

Through the real firmware (``lqgo batch --firmware``, :func:`fly_firmware_batch`) each run is
`lqgo fly --firmware`'s end-to-end flight (:func:`companion.tools.harness.fly_end_to_end`), one
after another: the same statistics from the flights' summaries, which measure neither saturated
setpoints nor the NEES (None there).
"""

from __future__ import annotations

import math
import multiprocessing
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.stats import chi2

from companion.control.controller import ControllerConfig
from companion.flight.verdict import (
    Outcome,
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
    InProcessConfig,
    fly_in_process,
    mission_physics,
)
from mission.schema import parse_mission
from sim_vehicle.config import AirframeScales, PhysicsConfig, WindConfig, run_conditions

if TYPE_CHECKING:
    from companion.tools.fleet import FleetResult
    from companion.tools.harness import HarnessConfig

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
        result.failsafes,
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
    rows = [FlightRow.of_result(r) for r in results]
    stats = _statistics(rows, first_seed, controller_config, workers, wall_time_s)
    if config.camera_lost_after_s is not None:
        landing = failsafe_landing(rows)
        stats |= {"camera_lost_after_s": config.camera_lost_after_s, "failsafe_landing": landing}
    return results, {**stats, **conditions, "estimate_wind": controller_config.lqg.wind is not None}


def failsafe_landing(rows: list[FlightRow]) -> dict[str, Any]:
    """The camera-loss failsafe's landings (``--camera-lost-after``): how many of the flights it
    landed and disarmed, and over those the true touchdown's distance from where it held and the
    estimate's error there (m, horizontal: min, median, p95, max; None: none landed)."""
    landed = [r for r in rows if r.landed_from_hold_m is not None]

    def spread(values: list[float]) -> dict[str, float] | None:
        if not values:
            return None
        q = np.percentile(values, [0, 50, 95, 100])
        return dict(zip(("min", "median", "p95", "max"), map(float, q)))

    return {
        "landed": len(landed),
        "landed_from_hold_m": spread([r.landed_from_hold_m for r in landed]),
        "touchdown_error_m": spread([r.touchdown_error_m for r in landed]),
    }


def fly_firmware_batch(
    mission: str,
    runs: int,
    first_seed: int,
    harness: HarnessConfig,
    controller_config: ControllerConfig,
    on_flight: Callable[[dict[str, Any]], None] = lambda summary: None,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """``runs`` end-to-end flights of ``mission`` through the firmware ``harness.firmware`` (`lqgo
    fly --firmware`), seeds ``first_seed``, ``first_seed + 1``, ..., one after another (the firmware
    runs lock-step on its own ports); ``on_flight`` is given each summary as its flight ends.
    ``controller_config`` is what the companion flies (its constraint, selector, input limits, wind
    state: the statistics' keys, as :func:`fly_batch` writes them). The summaries and the
    statistics, with ``firmware``: the version the firmware reported (None if no flight heard it)."""
    from companion.tools.harness import FIRMWARE_PHYSICS, fly_end_to_end

    start = time.perf_counter()
    summaries = []
    for k in range(runs):
        summaries.append(fly_end_to_end(mission, replace(harness, seed=first_seed + k)))
        on_flight(summaries[-1])
    wall_time_s = time.perf_counter() - start
    physics = PhysicsConfig(
        backend=FIRMWARE_PHYSICS,  # what a firmware flight flies (companion.tools.harness.flown_config)
        airframe=harness.airframe,
        wind=harness.wind,
        start_yaw_rad=math.radians(harness.yaw_deg),
    )
    rows = [FlightRow.of_summary(s) for s in summaries]
    stats = _statistics(rows, first_seed, controller_config, 1, wall_time_s)
    firmware = next((s["firmware"] for s in summaries if s.get("firmware")), None)
    return summaries, {
        **stats,
        **batch_conditions(physics),
        "estimate_wind": controller_config.lqg.wind is not None,
        "firmware": firmware,
    }


def batch_conditions(physics: PhysicsConfig) -> dict[str, Any]:
    """What a batch on ``physics`` flies in (:func:`~sim_vehicle.config.run_conditions`) and how far
    the simulated vehicle is off its airframe (``airframe_scales``: mass, drag, rate), its
    airframe loaded first: a bad airframe fails here, before any worker starts."""
    conditions = run_conditions(
        physics.backend, load_airframe(physics.airframe).name, physics.wind, physics.start_yaw_rad
    )
    return {**conditions, "airframe_scales": asdict(physics.airframe_scales)}


@dataclass(frozen=True)
class FlightRow:
    """What the statistics read of one flight: an in-process one (:meth:`of_result`) or one flown
    end to end (:meth:`of_summary`: `lqgo fly`'s summary, where None is what it did not measure, or
    a process that ended before measuring it)."""

    mission: str
    noise_scale: float
    seed: int
    verdict: Verdict
    goal_reached: bool
    collisions: int
    min_clearance_m: float | None
    time_to_goal_s: float | None
    ekf_resets: int | None
    cycle_ms_median: float | None
    cycle_ms_p99: float | None
    cycles: int | None  # control cycles, and of them the saturated: in-process only
    saturated_cycles: int | None
    nees_samples: tuple[float, ...] | None  # in-process only
    # landed by the camera-loss failsafe (in-process, --camera-lost-after): the true touchdown's
    # distance from where it held, and the estimate's error there (m, horizontal)
    landed_from_hold_m: float | None = None
    touchdown_error_m: float | None = None

    @property
    def success(self) -> bool:
        """The goal reached with no collision (FlightStatus.GOAL_REACHED)."""
        return self.goal_reached and self.collisions == 0

    @property
    def nees_mean(self) -> float | None:
        return float(np.mean(self.nees_samples)) if self.nees_samples else None

    @classmethod
    def of_result(cls, r: FlightResult) -> FlightRow:
        return cls(
            r.mission,
            r.noise_scale,
            r.seed,
            flight_verdict(r),
            r.goal_reached,
            r.collisions,
            r.min_clearance_m,
            r.time_to_goal_s,
            r.ekf_resets,
            r.cycle_ms_median,
            r.cycle_ms_p99,
            r.cycles,
            r.saturated_cycles,
            r.nees_samples,
            r.landed_from_hold_m,
            r.touchdown_error_m,
        )

    @classmethod
    def of_summary(cls, s: dict[str, Any]) -> FlightRow:
        """From the summary of :func:`companion.tools.harness.fly_end_to_end`."""
        return cls(
            s["mission"],
            s["noise_scale"],
            s["seed"],
            Verdict(Outcome(s["verdict"]), s["verdict_detail"]),
            s["goal_reached"],
            s["collisions"],
            s["min_clearance_m"],
            s["time_to_goal_s"],
            s["ekf_resets"],
            s["cycle_ms_median"],
            s["cycle_ms_p99"],
            None,
            None,
            None,
        )


def _statistics(
    rows: list[FlightRow],
    first_seed: int,
    controller_config: ControllerConfig,
    workers: int,
    wall_time_s: float,
) -> dict[str, Any]:
    times = [r.time_to_goal_s for r in rows if r.goal_reached]
    resets = [r.ekf_resets for r in rows if r.ekf_resets is not None]
    in_process = all(r.nees_samples is not None for r in rows)
    return {
        "mission": rows[0].mission,
        "runs": len(rows),
        "noise_scale": rows[0].noise_scale,
        "first_seed": first_seed,
        "constraint": controller_config.constraint,
        "selector": selector_name(controller_config),
        "success_rate": float(np.mean([r.success for r in rows])),
        "verdicts": verdict_counts(r.verdict for r in rows),
        "goal_rate": float(np.mean([r.goal_reached for r in rows])),
        "collision_rate": float(np.mean([r.collisions > 0 for r in rows])),
        "collisions_total": int(sum(r.collisions for r in rows)),
        "min_clearance_m": _clearance_spread([r.min_clearance_m for r in rows]),
        "time_to_goal_s_median": float(np.median(times)) if times else None,
        # the setpoints whose u-bar - L dx + E c was clamped to the rate or thrust limits
        "saturated_fraction": sum(r.saturated_cycles or 0 for r in rows)
        / max(1, sum(r.cycles or 0 for r in rows))
        if in_process
        else None,
        "input_limits": controller_config.input_limits,
        "cycle_ms_median": _median([r.cycle_ms_median for r in rows]),
        "cycle_ms_p99_max": max((r.cycle_ms_p99 for r in rows if r.cycle_ms_p99 is not None), default=None),
        "ekf_resets_per_flight": {"mean": float(np.mean(resets)), "max": int(max(resets))}
        if resets
        else None,
        "nees": nees_consistency([r.nees_samples or () for r in rows], NEES_DOF).to_dict()
        if in_process
        else None,
        "wall_time_s": round(wall_time_s, 2),
        "workers": workers,
    }


def _median(values: list[float | None]) -> float | None:
    """The median of the values measured (None: none was)."""
    known = [v for v in values if v is not None]
    return float(np.median(known)) if known else None


def _clearance_spread(values: list[float | None]) -> dict[str, float] | None:
    """min, p5, median, max of the clearances measured (None: none was)."""
    clearance = np.array([v for v in values if v is not None])
    if clearance.size == 0:
        return None
    return {
        "min": float(clearance.min()),
        # an empty world's clearance is infinite: no interpolation between infinities there
        "p5": float(
            np.percentile(clearance, 5, method="linear" if np.isfinite(clearance).all() else "lower")
        ),
        "median": float(np.median(clearance)),
        "max": float(clearance.max()),
    }
