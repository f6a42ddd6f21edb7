"""`lqgo batch MISSION --runs N`: Monte-Carlo over seeds, in-process, on every core; with
``--firmware``, end to end through the real firmware (`lqgo fly --firmware`), one flight at a time."""

from __future__ import annotations

import argparse
import multiprocessing
from typing import Any

from companion.cli import add_estimate_wind_argument, add_input_limits_argument, controller_config_from
from companion.control.controller import ControllerConfig
from companion.jsonsafe import dumps
from companion.lqg import CONSTRAINTS
from companion.models.airframe import DEFAULT_AIRFRAME
from mission.fleets import is_fleet
from sim_vehicle.airframe_scales import add_airframe_scale_arguments, airframe_scales_from
from sim_vehicle.config import PhysicsConfig, add_physics_arguments, start_yaw_rad, wind_config

# a firmware flight's give-up (wall s): a loaded machine ran the firmware lock-step at 0.13x real time
FIRMWARE_TIMEOUT_S = 900.0


def run_batch(args: argparse.Namespace) -> int:
    from companion.models.airframe import AirframeError
    from companion.tools.batch import FlightRow, fly_batch, paper_selector
    from companion.tools.inprocess import InProcessConfig
    from mission.examples import resolve_mission
    from mission.schema import MissionError

    if args.firmware is not None:
        return _run_firmware_batch(args)
    args = argparse.Namespace(**{**vars(args), "airframe": args.airframe or DEFAULT_AIRFRAME})
    if is_fleet(args.mission) and args.camera_lost_after is not None:
        print("lqgo batch: --camera-lost-after flies one vehicle's failsafe; a fleet's is not measured")
        return 2
    if is_fleet(args.mission):
        return _run_fleet_batch(args)
    if args.delay_ms or args.loss:
        print(
            "lqgo batch: --delay-ms and --loss shape the predictions a fleet's vehicles share; "
            f"{args.mission!r} is one vehicle"
        )
        return 2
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
        config = InProcessConfig(camera_lost_after_s=args.camera_lost_after)
        results, stats = fly_batch(
            data, args.runs, args.noise_scale, args.seed, _workers(args), controller_config, config, physics
        )
    except AirframeError as exc:
        print(f"lqgo batch: {exc}")
        return 2
    if args.json:
        print(dumps(stats))
        return 0
    for r in results:
        print(_seed_line(FlightRow.of_result(r)))
    _print_statistics(stats)
    return 0


def _run_firmware_batch(args: argparse.Namespace) -> int:
    """``lqgo batch MISSION --firmware``: `lqgo fly --firmware`'s flight for each seed, one after
    another (companion.tools.batch.fly_firmware_batch); each seed's line as its flight ends."""
    from companion.cli.flights import FIRMWARE_AIRFRAME, harness_config
    from companion.models.airframe import AirframeError
    from companion.tools.batch import FlightRow, fly_firmware_batch
    from companion.tools.harness import HarnessError
    from mission.schema import MissionError
    from sim_vehicle.firmware.arducopter import FirmwareNotFound

    refused = _not_with_firmware(args)
    if refused:
        print(f"lqgo batch: --firmware flies one vehicle at a time with the shipped selector: not {refused}")
        return 2
    args = argparse.Namespace(**{**vars(args), "airframe": args.airframe or FIRMWARE_AIRFRAME})
    flight = argparse.Namespace(**vars(args), autopilot=None, estimate=None, estimate_bias=(0.0, 0.0, 0.0))
    config = harness_config(
        flight, noise_scale=args.noise_scale, timeout_s=FIRMWARE_TIMEOUT_S, quiet=True, record=False
    )

    def show(summary: dict[str, Any]) -> None:
        if not args.json:
            print(
                f"{_seed_line(FlightRow.of_summary(summary))}  wall {summary['wall_time_s']:.0f} s",
                flush=True,
            )

    try:
        controller_config = controller_config_from(
            args, constraint=args.constraint, input_limits=args.input_limits
        )
        _, stats = fly_firmware_batch(args.mission, args.runs, args.seed, config, controller_config, show)
    except (MissionError, AirframeError, FirmwareNotFound, HarnessError) as exc:
        print(f"lqgo batch: {exc}")
        return 2
    if args.json:
        print(dumps(stats))
        return 0
    print(f"firmware: {stats['firmware']}")
    _print_statistics(stats)
    return 0


def _not_with_firmware(args: argparse.Namespace) -> str:
    """The flags a firmware batch cannot fly, as the user wrote them ('' for none): a fleet, more
    workers, the paper's selector, a vehicle off its airframe (the harness flies the file's)."""
    scaled = [
        f"--{name.split('_')[0]}-scale" for name, v in vars(airframe_scales_from(args)).items() if v != 1.0
    ]
    wrong = [
        *([args.mission] if is_fleet(args.mission) else []),
        *(["--workers"] if args.workers not in (None, 1) else []),
        *(["--paper"] if args.paper else []),
        *(["--camera-lost-after"] if args.camera_lost_after is not None else []),
        *scaled,
    ]
    return ", ".join(wrong)


def _workers(args: argparse.Namespace) -> int:
    return args.workers or max(1, multiprocessing.cpu_count())


def _seed_line(r: Any) -> str:
    """One flight's line: its verdict, goal, collisions, clearance, time to goal, EKF resets, NEES
    (``r``: a companion.tools.batch.FlightRow; '-' where it was not measured)."""
    nees = "-" if r.nees_mean is None else f"{r.nees_mean:.2f}"
    clearance = "-" if r.min_clearance_m is None else f"{r.min_clearance_m:.3f}"
    return (
        f"seed {r.seed:4d}: {r.verdict.detail}  {'goal' if r.goal_reached else 'NO GOAL'}  "
        f"collisions {r.collisions}  clearance {clearance} m  t_goal {r.time_to_goal_s}  "
        f"EKF resets {r.ekf_resets}  NEES mean {nees}"
    )


def _print_statistics(stats: dict[str, Any]) -> None:
    print(_summary_line(stats))
    print(verdicts_line(stats["verdicts"]))
    if "failsafe_landing" in stats:
        print(_landing_line(stats["failsafe_landing"], stats["runs"], stats["camera_lost_after_s"]))
    print(_estimator_line(stats))


def _landing_line(landing: dict[str, Any], runs: int, after_s: float) -> str:
    """The camera-loss failsafe's landings (``companion.tools.batch.failsafe_landing``) in words."""
    line = f"camera lost {after_s:g} s after take-off: the failsafe landed {landing['landed']} of {runs}"
    if not landing["landed"]:
        return line

    def spread(d: dict[str, float]) -> str:
        return f"{d['min']:.2f}/{d['median']:.2f}/{d['p95']:.2f}/{d['max']:.2f} m"

    return (
        f"{line}; touchdown from where it held min/median/p95/max {spread(landing['landed_from_hold_m'])}, "
        f"the estimate off the truth there {spread(landing['touchdown_error_m'])}"
    )


def _run_fleet_batch(args: argparse.Namespace) -> int:
    """``lqgo batch FLEET``: the fleet flown in process (companion.tools.fleet) over seeds."""
    from companion.flight.verdict import verdict_counts
    from companion.models.airframe import AirframeError
    from companion.tools.batch import fleet_verdict
    from companion.tools.fleet import fly_fleet_batch
    from companion.tools.fleet_link import link_shaping_from

    try:
        link = link_shaping_from(args)
    except ValueError as exc:
        print(f"lqgo batch: {exc}")
        return 2
    controller_config = controller_config_from(
        args, constraint=args.constraint, input_limits=args.input_limits
    )
    physics = _physics(args)
    try:
        results, stats = fly_fleet_batch(
            args.mission,
            args.runs,
            args.noise_scale,
            args.seed,
            _workers(args),
            controller_config,
            physics,
            link,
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
        f"{stats['wall_time_s']} s on {stats['workers']} workers{_shaping_text(link)}"
    )
    print(verdicts_line(stats["verdicts"]))
    return 0


def _shaping_text(link: Any) -> str:
    """The fleet's link shaping for the summary line ('' unshaped)."""
    if not (link.delay_s or link.loss):
        return ""
    return f", predictions {1e3 * link.delay_s:g} ms late and {100 * link.loss:g}% lost"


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
    c, fraction = stats["min_clearance_m"], stats["saturated_fraction"]
    clearance = "n/a" if c is None else f"{c['min']:.3f}/{c['p5']:.3f}/{c['median']:.3f} m"
    saturated = "n/a" if fraction is None else f"{100 * fraction:.2f}%"
    east, north, up = stats["wind_enu_mps"]
    return (
        f"{stats['mission']} x{stats['noise_scale']:g} ({stats['physics']} physics, airframe "
        f"{stats['airframe']}, wind {east:g} {north:g} {up:g} m/s, turbulence {stats['turbulence']}, "
        f"yaw {stats['yaw_deg']:g} deg{_scales_text(stats['airframe_scales'])}): "
        f"success {100 * stats['success_rate']:.0f}% of "
        f"{stats['runs']} runs, collision rate {100 * stats['collision_rate']:.0f}%, "
        f"clearance min/p5/median {clearance}, setpoints saturated {saturated}, "
        f"{stats['wall_time_s']} s on {stats['workers']} workers"
    )


def _scales_text(scales: dict[str, float]) -> str:
    """``, vehicle mass x1.3 drag x2 of the file`` for a simulated vehicle off its file ('' if not)."""
    off = [f"{name.split('_')[0]} x{value:g}" for name, value in scales.items() if value != 1.0]
    return f", vehicle {' '.join(off)} of the file" if off else ""


def _estimator_line(stats: dict[str, Any]) -> str:
    """EKF resets and the Monte-Carlo NEES test (``companion.tools.batch.nees_consistency``)."""
    resets, n = stats["ekf_resets_per_flight"], stats["nees"]
    line = (
        "EKF resets per flight n/a; "
        if resets is None
        else (f"EKF resets per flight mean {resets['mean']:.2f}, max {resets['max']}; ")
    )
    return line + nees_line(n)


def nees_line(n: dict[str, Any] | None) -> str:
    """The Monte-Carlo NEES test (``NeesConsistency.to_dict()``; None: not measured) in words."""
    if n is None:
        return "NEES: not measured (flown end to end)"
    if n["mean"] is None:
        return "NEES: no sample (no flight of 1 s or more, or none recorded)"
    lo, hi = n["band_95"]
    return (
        f"NEES ({n['dof']} DOF, {n['samples']} samples) mean {n['mean']:.2f}, 95% band "
        f"[{lo:.2f}, {hi:.2f}] (samples taken as independent): in band {'yes' if n['in_band'] else 'NO'}; "
        f"{100 * n['time_fraction_in_band']:.0f}% of sample times in their band (consistent: about 95%)"
    )


DESCRIPTION = """Fly one mission over seeds --seed, --seed + 1, ... and print each flight's line and
the statistics: success (the goal reached with no contact), the flights by verdict, collisions,
clearance, time to goal, saturated setpoints, EKF resets and the estimator's NEES test (--json: one
object; docs/results.md, "Monte-Carlo over seeds"). The flights run in process (the companion's
flight core against the simulated vehicle, no sockets) on --workers cores. With --firmware each
flight is `lqgo fly MISSION --firmware`'s instead (the real firmware lock-step in front of rotorpy's
physics, the companion as its own process), one after another: each seed's line as its flight ends,
the same statistics plus `firmware` (the version the firmware reported); saturation and the NEES
are not measured there (null). What a firmware flight costs: docs/results.md, "lqgo batch
--firmware"."""


def register(sub: argparse._SubParsersAction) -> None:
    from companion.cli.flights import _airframe_default_follows_firmware
    from companion.tools.fleet_link import add_link_shaping_arguments

    p = sub.add_parser(
        "batch",
        help="Monte-Carlo over seeds: many in-process flights on every core, or through the firmware",
        description=DESCRIPTION,
    )
    p.add_argument(
        "mission",
        help="a shipped mission (3-window, s-maze, crossing-traffic), a mission JSON file, or a fleet "
        "(head-on-2, swap-4, crossing-N, windows-4: every vehicle in one process, sharing predictions)",
    )
    p.add_argument("--runs", type=int, default=50, help="how many flights (default %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default %(default)s)")
    p.add_argument("--noise-scale", type=float, help="noise level (default: the mission's)")
    p.add_argument(
        "--constraint",
        choices=CONSTRAINTS,
        default=ControllerConfig().constraint,
        help="chance constraint (default %(default)s)",
    )
    p.add_argument(
        "--workers",
        type=int,
        help="processes flying in parallel (default: one per core; --firmware flies one at a time)",
    )
    add_estimate_wind_argument(p)
    add_input_limits_argument(p)
    p.add_argument(
        "--paper",
        action="store_true",
        help="the paper's selector: no safety margin, whole path, hold at once (for comparison)",
    )
    add_physics_arguments(p)
    _airframe_default_follows_firmware(p)
    add_airframe_scale_arguments(p)
    add_link_shaping_arguments(p)
    p.add_argument(
        "--firmware",
        nargs="?",
        const="",
        metavar="FILE|FOLDER",
        help="fly each seed end to end through the real firmware, as `lqgo fly --firmware` does (see "
        "its help): ArduCopter SITL's binary (FILE, default $LQGO_ARDUCOPTER) or a PX4 SITL folder; "
        "rotorpy's physics, one flight at a time",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help="with --firmware: the folder of the flights' run folders (logs, summaries, figures; "
        "default runs)",
    )
    p.add_argument(
        "--camera-lost-after",
        type=float,
        metavar="S",
        help="the camera's frames stop for good this long (vehicle s) after take-off: the camera-loss "
        "failsafe's Monte-Carlo; each flight ends landed and disarmed (verdict FAILSAFE) or not, and "
        "the statistics gain failsafe_landing (one vehicle, in process)",
    )
    p.add_argument("--json", action="store_true", help="print the statistics as one JSON object")
    p.set_defaults(func=run_batch, extras=("sim",))
