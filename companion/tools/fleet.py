"""A fleet flown in process: N simulated vehicles in one world, each flown by the daemon's flight
core (:class:`companion.tools.inprocess.InProcessVehicle`), in lock-step, sharing their predictions
as the companions do over Zenoh (the same bytes, no sockets).

Each camera period every vehicle's core steps with the others' predictions of the period before
(one cycle old, as a lock-step fleet over Zenoh sees them), then shares its own; every vehicle
steps; the predictions go through the fleet's radio, which may delay and lose them
(:mod:`companion.tools.fleet_link`, ``lqgo batch FLEET --delay-ms D --loss P``); the vehicles' true
positions are checked against each other at every truth sample (``VehicleContacts``, python-fcl).
Vehicle k (1-based) flies the seed ``seed + FLEET_SEED_STRIDE * (k - 1)``: per-vehicle noise, one
number for the fleet. ``lqgo fly FLEET`` and ``lqgo batch FLEET`` fly fleets this way; the fleet of
processes (``lqgo sim --vehicles N`` and one ``lqgo companion`` each) is in docs/sim_vehicle.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from companion.control.controller import ControllerConfig
from companion.models import quadrotor as quad
from companion.tools.fleet_link import LinkShaping, PredictionLink
from companion.tools.inprocess import (
    FlightResult,
    InProcessConfig,
    InProcessVehicle,
    flight_physics,
    mission_physics,
)
from mission.schema import Mission
from sim_vehicle.config import FLEET_SEED_STRIDE
from sim_vehicle.physics import PhysicsConfig
from sim_vehicle.physics.collision import VehicleContacts


@dataclass(frozen=True)
class FleetResult:
    """A fleet flight's score: ``goal_reached`` when every vehicle reached its goal, ``collisions``
    every true collision (walls and other vehicles), ``inter_vehicle_collisions`` those between
    vehicles, ``min_separation_m`` the smallest surface-to-surface distance between two vehicles'
    spheres (m, negative in contact), and each vehicle's own score in ``vehicles``."""

    name: str
    seed: int
    goal_reached: bool
    collisions: int
    inter_vehicle_collisions: int
    min_separation_m: float
    vehicles: tuple[FlightResult, ...]
    inter_vehicle_events: tuple[dict[str, Any], ...]
    separation: tuple[tuple[float, ...], tuple[float, ...]]  # (times_s, min separation then), 10 Hz
    traces: tuple[tuple[tuple[float, float, float], ...], ...]  # each vehicle's true positions, 10 Hz
    cycle_ms_median: float  # one vehicle's cycle (its controller step and EKF update), wall clock
    cycle_ms_p99: float
    link: LinkShaping  # how the predictions between the vehicles were delayed and lost
    predictions: dict[str, int]  # the link's sent, lost and delivered (PredictionLink.counts)

    def to_dict(self) -> dict[str, Any]:
        """As the ``--json`` of ``lqgo fly FLEET``: the summary fields and ``vehicles``."""
        return {
            "mission": self.name,
            "seed": self.seed,
            "goal_reached": self.goal_reached,
            "collisions": self.collisions,
            "inter_vehicle_collisions": self.inter_vehicle_collisions,
            "min_separation_m": self.min_separation_m,
            "inter_vehicle_events": list(self.inter_vehicle_events),
            "cycle_ms_median": self.cycle_ms_median,
            "cycle_ms_p99": self.cycle_ms_p99,
            **self.link.to_dict(),
            "predictions": self.predictions,
            "vehicles": [{"vehicle": k, **v.to_dict()} for k, v in enumerate(self.vehicles, start=1)],
        }


def vehicle_physics(
    mission: Mission, k: int, seed: int, noise_scale: float | None, physics: PhysicsConfig = PhysicsConfig()
) -> PhysicsConfig:
    """Vehicle k's physics: ``physics``' backend, airframe and wind from its mission's start with its
    noise, seed ``seed + FLEET_SEED_STRIDE * (k - 1)``."""
    return flight_physics(
        mission, mission_physics(mission, physics), seed + FLEET_SEED_STRIDE * (k - 1), noise_scale
    )


def fly_fleet_in_process(
    missions: Sequence[Mission],
    seed: int = 0,
    controller_config: ControllerConfig | None = None,
    *,
    noise_scale: float | None = None,
    config: InProcessConfig = InProcessConfig(),
    silences: dict[int, float] | None = None,
    physics: PhysicsConfig = PhysicsConfig(),
    link: LinkShaping = LinkShaping(),
) -> FleetResult:
    """Fly the fleet ``missions`` (vehicle k flies ``missions[k - 1]``) once (module docstring), on
    ``physics``' backend, airframe and wind, the predictions shaped by ``link``.
    ``silences`` {k: t}: vehicle k stops sharing its prediction at vehicle time t s (its radio
    dies; it flies on, hearing the others), so the others keep the last one it sent."""
    silences = silences or {}
    radio = PredictionLink(link, range(1, len(missions) + 1), seed)
    fleet = [
        InProcessVehicle(
            m, vehicle_physics(m, k, seed, noise_scale, physics), controller_config, vehicle_id=k
        )
        for k, m in enumerate(missions, start=1)
    ]
    contacts = VehicleContacts([v.sim.params.robot_radius_m for v in fleet])
    separation: tuple[list[float], list[float]] = ([], [])
    traces: list[list[tuple[float, ...]]] = [[] for _ in fleet]
    sample_every = max(1, round(0.1 / fleet[0].sim.camera_period_s))
    frame = 0
    while not all(v.done(config) for v in fleet):
        periods = [v.cycle()[0] for v in fleet]
        _exchange(fleet, radio, silences)
        for samples in zip(*(p.truth for p in periods)):
            contacts.check(samples[0].time_s, np.array([s.state[quad.P] for s in samples]))
        if frame % sample_every == 0:
            separation[0].append(fleet[0].sim.time_s)
            separation[1].append(contacts.separation_m(np.array([v.sim.state[quad.P] for v in fleet])))
            for trace, v in zip(traces, fleet):
                trace.append(tuple(v.sim.state[quad.P].tolist()))
        frame += 1
    return _fleet_result(missions[0].name, seed, fleet, contacts, separation, traces, radio)


def _exchange(fleet: list[InProcessVehicle], radio: PredictionLink, silences: dict[int, float]) -> None:
    """Every prediction shared this period goes on the radio, as the bytes each publishes, and each
    vehicle takes what has reached it by now: unshaped, all of this period's, for the next (as in a
    lock-step fleet over Zenoh: the next frame comes once every setpoint is in); a vehicle whose
    radio has died (``silences``) shares nothing more."""
    for v in fleet:
        shares, v.shares = v.shares, []
        sender = v.core.config.vehicle_id
        if v.sim.time_s > silences.get(sender, float("inf")):
            continue
        for share in shares:
            radio.send(sender, share.to_json(), v.sim.time_s)
    for v in fleet:
        for delivery in radio.receive(v.core.config.vehicle_id, v.sim.time_s):
            v.core.neighbours.offer(delivery.payload, delivery.sender)


def _fleet_result(
    name: str,
    seed: int,
    fleet: list[InProcessVehicle],
    contacts: VehicleContacts,
    separation: tuple[list[float], list[float]],
    traces: list[list[tuple[float, ...]]],
    radio: PredictionLink,
) -> FleetResult:
    vehicles = tuple(v.result([]) for v in fleet)
    cycle_ms = np.concatenate([v.cycle_ms for v in fleet])
    return FleetResult(
        name=name,
        seed=seed,
        goal_reached=all(v.goal_reached for v in vehicles),
        collisions=sum(v.collisions for v in vehicles) + contacts.collisions,
        inter_vehicle_collisions=contacts.collisions,
        min_separation_m=contacts.min_separation_m,
        vehicles=vehicles,
        inter_vehicle_events=tuple(contacts.events),
        separation=(tuple(separation[0]), tuple(separation[1])),
        traces=tuple(tuple(t) for t in traces),
        cycle_ms_median=float(np.median(cycle_ms)),
        cycle_ms_p99=float(np.percentile(cycle_ms, 99)),
        link=radio.shaping,
        predictions=radio.counts(),
    )


FleetJob = tuple[str, int, float | None, ControllerConfig | None, PhysicsConfig, LinkShaping]


def fly_fleet_job(job: FleetJob) -> FleetResult:
    """One fleet flight in this process (a worker's task in ``lqgo batch FLEET``)."""
    from mission.fleets import fleet_missions

    name, seed, noise_scale, controller_config, physics, link = job
    missions = fleet_missions(name)
    return fly_fleet_in_process(
        missions, seed, controller_config, noise_scale=noise_scale, physics=physics, link=link
    )


def fly_fleet_batch(
    name: str,
    runs: int,
    noise_scale: float | None,
    first_seed: int,
    workers: int,
    controller_config: ControllerConfig | None = None,
    physics: PhysicsConfig = PhysicsConfig(),
    link: LinkShaping = LinkShaping(),
) -> tuple[list[FleetResult], dict[str, Any]]:
    """``runs`` flights of fleet ``name`` with seeds ``first_seed``, ``first_seed + 1``, ... over
    ``workers`` processes on ``physics``' backend, airframe and wind, the predictions shaped by
    ``link``: the results and the statistics (``lqgo batch FLEET``)."""
    from companion.tools.batch import batch_conditions, map_jobs

    conditions = batch_conditions(physics)
    jobs: list[FleetJob] = [
        (name, first_seed + k, noise_scale, controller_config, physics, link) for k in range(runs)
    ]
    results, wall_time_s = map_jobs(fly_fleet_job, jobs, workers)
    return results, {**fleet_statistics(results, first_seed, workers, wall_time_s), **conditions}


def fleet_statistics(
    results: list[FleetResult], first_seed: int, workers: int, wall_time_s: float
) -> dict[str, Any]:
    """Success (every vehicle at its goal, no collision of any kind), the collision rates, the
    separation's spread, and ``contact_time_fraction``: of every 10 Hz sample of every flight, the
    fraction with two vehicles in contact (the observed per-time collision frequency, to set
    beside p_bar)."""
    separation = np.array([r.min_separation_m for r in results])
    samples = np.concatenate([np.array(r.separation[1]) for r in results])
    times = [v.time_to_goal_s for r in results for v in r.vehicles if v.goal_reached]
    return {
        "mission": results[0].name,
        "vehicles": len(results[0].vehicles),
        "runs": len(results),
        "first_seed": first_seed,
        "noise_scale": results[0].vehicles[0].noise_scale,
        "success_rate": float(np.mean([r.goal_reached and r.collisions == 0 for r in results])),
        "goal_rate": float(np.mean([r.goal_reached for r in results])),
        "collision_rate": float(np.mean([r.collisions > 0 for r in results])),
        "inter_vehicle_collision_rate": float(np.mean([r.inter_vehicle_collisions > 0 for r in results])),
        "collisions_total": int(sum(r.collisions for r in results)),
        "inter_vehicle_collisions_total": int(sum(r.inter_vehicle_collisions for r in results)),
        "contact_time_fraction": float(np.mean(samples < 0.0)) if samples.size else 0.0,
        "min_separation_m": {
            "min": float(separation.min()),
            "p5": float(np.percentile(separation, 5)),
            "median": float(np.median(separation)),
        },
        "time_to_goal_s_median": float(np.median(times)) if times else None,
        "cycle_ms_median": float(np.median([r.cycle_ms_median for r in results])),
        "cycle_ms_p99_max": float(max(r.cycle_ms_p99 for r in results)),
        **results[0].link.to_dict(),
        "predictions": {
            key: sum(r.predictions[key] for r in results) for key in ("sent", "lost", "delivered")
        },
        "wall_time_s": round(wall_time_s, 2),
        "workers": workers,
    }
