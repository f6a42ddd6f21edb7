"""`lqgo batch MISSION --runs N`: Monte-Carlo over seeds, in-process, on every core."""

from __future__ import annotations

import argparse
import multiprocessing
from typing import Any

from companion.cli import add_estimate_wind_argument, add_input_limits_argument, controller_config_from
from companion.control.controller import ControllerConfig
from companion.jsonsafe import dumps
from companion.lqg import CONSTRAINTS
from mission.fleets import is_fleet
from sim_vehicle.airframe_scales import add_airframe_scale_arguments, airframe_scales_from
from sim_vehicle.config import PhysicsConfig, add_physics_arguments, start_yaw_rad, wind_config


def run_batch(args: argparse.Namespace) -> int:
    from companion.models.airframe import AirframeError
    from companion.tools.batch import flight_verdict, fly_batch, paper_selector
    from mission.examples import resolve_mission
    from mission.schema import MissionError

    if is_fleet(args.mission):
        return _run_fleet_batch(args)
    try:
        _, data = resolve_mission(args.mission)
    except MissionError as exc:
        print(f"lqgo batch: {exc}")
        return 2
    physics = _physics(args)
    try:
        controller_config = controller_config_from(
            args, constraint=args.constraint, input_limits=args.input_limits
        )
        if args.paper:
            controller_config = paper_selector(controller_config)
        results, stats = fly_batch(
            data, args.runs, args.noise_scale, args.seed, args.workers, controller_config, physics=physics
        )
    except AirframeError as exc:
        print(f"lqgo batch: {exc}")
        return 2
    if args.json:
        print(dumps(stats))
        return 0
    for r in results:
        nees = "-" if r.nees_mean is None else f"{r.nees_mean:.2f}"
        print(
            f"seed {r.seed:4d}: {flight_verdict(r).detail}  {'goal' if r.goal_reached else 'NO GOAL'}  "
            f"collisions {r.collisions}  clearance {r.min_clearance_m:.3f} m  t_goal {r.time_to_goal_s}  "
            f"EKF resets {r.ekf_resets}  NEES mean {nees}"
        )
    print(_summary_line(stats))
    print(verdicts_line(stats["verdicts"]))
    print(_estimator_line(stats))
    return 0


def _run_fleet_batch(args: argparse.Namespace) -> int:
    """``lqgo batch FLEET``: the fleet flown in process (companion.tools.fleet) over seeds."""
    from companion.flight.verdict import verdict_counts
    from companion.models.airframe import AirframeError
    from companion.tools.batch import fleet_verdict
    from companion.tools.fleet import fly_fleet_batch

    controller_config = controller_config_from(
        args, constraint=args.constraint, input_limits=args.input_limits
    )
    physics = _physics(args)
    try:
        results, stats = fly_fleet_batch(
            args.mission, args.runs, args.noise_scale, args.seed, args.workers, controller_config, physics
        )
    except AirframeError as exc:
        print(f"lqgo batch: {exc}")
        return 2
    verdicts = [fleet_verdict(r) for r in results]
    stats = {**stats, "verdicts": verdict_counts(verdicts)}
    if args.json:
        print(dumps(stats))
        return 0
    for r, verdict in zip(results, verdicts):
        arrived = sum(v.goal_reached for v in r.vehicles)
        print(
            f"seed {r.seed:4d}: {verdict.detail}  {arrived} of {len(r.vehicles)} at goal  "
            f"collisions {r.collisions} "
            f"({r.inter_vehicle_collisions} between vehicles)  min separation {r.min_separation_m:.3f} m"
        )
    s, pct = (
        stats["min_separation_m"],
        {k: 100 * v for k, v in stats.items() if k.endswith(("_rate", "_fraction"))},
    )
    print(
        f"{stats['mission']} ({stats['vehicles']} vehicles) x{stats['noise_scale']:g} "
        f"({stats['physics']} physics, airframe {stats['airframe']}): success "
        f"{pct['success_rate']:.0f}% of {stats['runs']} runs, collision rate {pct['collision_rate']:.0f}% "
        f"({pct['inter_vehicle_collision_rate']:.0f}% between vehicles), in contact "
        f"{pct['contact_time_fraction']:.3f}% of the time, separation min/p5/median "
        f"{s['min']:.3f}/{s['p5']:.3f}/{s['median']:.3f} m, "
        f"{stats['wall_time_s']} s on {stats['workers']} workers"
    )
    print(verdicts_line(stats["verdicts"]))
    return 0


def _physics(args: argparse.Namespace) -> PhysicsConfig:
    """The simulated vehicle the physics flags ask for: backend, airframe, wind, start heading."""
    return PhysicsConfig(
        backend=args.physics,
        airframe=args.airframe,
        wind=wind_config(args),
        start_yaw_rad=start_yaw_rad(args),
        airframe_scales=airframe_scales_from(args),
    )


def verdicts_line(counts: dict[str, int]) -> str:
    """``verdicts: SUCCESS 48, COLLIDED 2, FAILSAFE 0, GOAL_NOT_REACHED 0`` (the statistics' ``verdicts``)."""
    return "verdicts: " + ", ".join(f"{name} {count}" for name, count in counts.items())


def _summary_line(stats: dict[str, Any]) -> str:
    c = stats["min_clearance_m"]
    east, north, up = stats["wind_enu_mps"]
    return (
        f"{stats['mission']} x{stats['noise_scale']:g} ({stats['physics']} physics, airframe "
        f"{stats['airframe']}, wind {east:g} {north:g} {up:g} m/s, turbulence {stats['turbulence']}, "
        f"yaw {stats['yaw_deg']:g} deg{_scales_text(stats['airframe_scales'])}): "
        f"success {100 * stats['success_rate']:.0f}% of "
        f"{stats['runs']} runs, collision rate {100 * stats['collision_rate']:.0f}%, "
        f"clearance min/p5/median {c['min']:.3f}/{c['p5']:.3f}/{c['median']:.3f} m, "
        f"setpoints saturated {100 * stats['saturated_fraction']:.2f}%, "
        f"{stats['wall_time_s']} s on {stats['workers']} workers"
    )


def _scales_text(scales: dict[str, float]) -> str:
    """``, vehicle mass x1.3 drag x2 of the file`` for a simulated vehicle off its file ('' if not)."""
    off = [f"{name.split('_')[0]} x{value:g}" for name, value in scales.items() if value != 1.0]
    return f", vehicle {' '.join(off)} of the file" if off else ""


def _estimator_line(stats: dict[str, Any]) -> str:
    """EKF resets and the Monte-Carlo NEES test (``companion.tools.batch.nees_consistency``)."""
    resets, n = stats["ekf_resets_per_flight"], stats["nees"]
    line = f"EKF resets per flight mean {resets['mean']:.2f}, max {resets['max']}; "
    if n["mean"] is None:
        return line + "NEES: no sample (every flight shorter than 1 s)"
    lo, hi = n["band_95"]
    return line + (
        f"NEES ({n['dof']} DOF, {n['samples']} samples) mean {n['mean']:.2f}, 95% band "
        f"[{lo:.2f}, {hi:.2f}] (samples taken as independent): in band {'yes' if n['in_band'] else 'NO'}; "
        f"{100 * n['time_fraction_in_band']:.0f}% of sample times in their band (consistent: about 95%)"
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("batch", help="Monte-Carlo over seeds: many in-process flights on every core")
    p.add_argument(
        "mission",
        help="a shipped mission (3-window, s-maze, crossing-traffic), a mission JSON file, or a fleet "
        "(head-on-2, swap-4, crossing-N, windows-4: every vehicle in one process, sharing predictions)",
    )
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--noise-scale", type=float, help="noise level (default: the mission's)")
    p.add_argument("--constraint", choices=CONSTRAINTS, default=ControllerConfig().constraint)
    p.add_argument("--workers", type=int, default=max(1, multiprocessing.cpu_count()))
    add_estimate_wind_argument(p)
    add_input_limits_argument(p)
    p.add_argument(
        "--paper",
        action="store_true",
        help="the paper's selector: no safety margin, whole path, hold at once (for comparison)",
    )
    add_physics_arguments(p)
    add_airframe_scale_arguments(p)
    p.add_argument("--json", action="store_true", help="print the statistics as one JSON object")
    p.set_defaults(func=run_batch, extras=("sim",))
