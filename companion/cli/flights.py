"""`lqgo fly` (the end-to-end demo) and `lqgo sweep` (the same at several noise levels, Fig. 8b).

Both start `lqgo sim` and `lqgo companion` as processes (:mod:`companion.tools.harness`, which
imports Zenoh: it is imported when a flight starts); the sweep is :mod:`companion.tools.sweep`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.argtypes import given, non_negative
from companion.cli import ShownDefaults, add_estimate_wind_argument, add_input_limits_argument, shows_default
from companion.flight.verdict import Outcome
from companion.jsonsafe import dumps
from companion.lqg import CONSTRAINTS
from companion.mavlink.measurements import ESTIMATES
from companion.mavlink.signing import SigningKeyError, add_signing_argument
from companion.models.airframe import DEFAULT_AIRFRAME, AirframeError
from mission.fleets import is_fleet
from mission.schema import MissionError
from sim_vehicle.config import (
    add_autopilot_argument,
    add_estimate_bias_argument,
    add_physics_arguments,
    wind_config,
)

if TYPE_CHECKING:
    from companion.tools.harness import HarnessConfig

_UNSET = "Flags left unset keep HarnessConfig's defaults (companion/tools/harness.py)."
FLY_DESCRIPTION = f"""Start `lqgo sim` and `lqgo companion` on free loopback ports, upload the mission,
fly it to the goal and summarize (logs, summary.json and figures in a run folder). The summary starts
with the flight's verdict: SUCCESS (the goal reached with no contact), COLLIDED, FAILSAFE or
GOAL_NOT_REACHED, with what happened (`verdict` and `verdict_detail` in the JSON). Exit code 0 for
SUCCESS, 1 otherwise, 2 for a mission, key or airframe that cannot be used.
{_UNSET}"""
SWEEP_DESCRIPTION = f"""Fly one mission end to end at each noise level (one JSON summary line per
flight) and draw their true xy traces in one figure (Fig. 8b). Exit code 0 when no flight collided.
{_UNSET}"""
NOISE_SCALES = (0.0, 1.0, 2.0, 5.0)  # the sweep's default levels, as in Fig. 8b
EXIT_USAGE = 2
HARNESS_CONFIG = "companion.tools.harness:HarnessConfig"  # where the unset flags' defaults live
# the airframe a --firmware flight flies unless --airframe says otherwise: with any airframe without a
# [rotorpy] section (the paper's too) the firmware flies rotorpy's Hummingbird (firmware_vehicle), and
# this is the companion's fit of it (measured on 3-Window: 14-15 cm of clearance over 3 seeds; with the
# paper's model one contact in 5 flights, 1.5-8 cm in the others; docs/results.md, "The real firmware
# in the loop")
FIRMWARE_AIRFRAME = "hummingbird"


def run_fly(args: argparse.Namespace) -> int:
    from companion.tools.harness import fly_end_to_end

    signing_key = Path(args.signing_key) if args.signing_key else None
    config = harness_config(
        args,
        noise_scale=args.noise_scale,
        lockstep=not args.realtime,
        timeout_s=args.timeout,
        quiet=args.json,
        signing_key=signing_key,
        record=not args.no_record,
        live_view=args.rerun,
    )
    fleet = is_fleet(args.mission)
    if fleet and args.firmware is not None:
        print(
            "lqgo fly: --firmware flies one vehicle, not a fleet (one firmware per vehicle)", file=sys.stderr
        )
        return EXIT_USAGE
    try:
        if fleet:
            from companion.tools.fleet_harness import fly_fleet_end_to_end

            summary = fly_fleet_end_to_end(args.mission, config)
        else:
            summary = fly_end_to_end(args.mission, config)
    except (MissionError, SigningKeyError, AirframeError, *_firmware_errors(args)) as exc:
        print(f"lqgo fly: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # a process that did not start (the simulator said no port), a run folder
        print(f"lqgo fly: cannot fly: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.json:
        print(dumps(summary))
    elif fleet:
        _print_fleet_summary(summary)
    else:
        _print_summary(summary)
    return 0 if summary["verdict"] == Outcome.SUCCESS.value else 1


def run_sweep(args: argparse.Namespace) -> int:
    from companion.tools.sweep import sweep_noise

    def show(summary: dict[str, Any]) -> None:
        print(dumps(summary), flush=True)

    try:
        result = sweep_noise(args.mission, args.noise_scales, harness_config(args), on_run=show)
    except (MissionError, AirframeError, *_firmware_errors(args)) as exc:
        print(f"lqgo sweep: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"figure: {result.figure}", file=sys.stderr)
    return 0 if result.collision_free else 1


def _firmware_errors(args: argparse.Namespace) -> tuple[type[Exception], ...]:
    """What a flight with ``--firmware`` cannot be set up for (exit 2): no firmware where it points
    (FirmwareNotFound), or a flag it cannot fly with (HarnessError). Imported only with --firmware
    (the firmware's module loads rotorpy)."""
    if args.firmware is None:
        return ()
    from companion.tools.harness import HarnessError
    from sim_vehicle.firmware.arducopter import FirmwareNotFound

    return (FirmwareNotFound, HarnessError)


def harness_config(args: argparse.Namespace, **fields: Any) -> HarnessConfig:
    """The flight's configuration from the shared flags and ``fields``; None keeps the harness's default."""
    from companion.tools.harness import HarnessConfig

    out_dir = Path(args.out) if args.out else None
    conditions = dict(
        physics=args.physics,
        airframe=args.airframe,
        wind=wind_config(args),
        yaw_deg=args.yaw,
        autopilot=args.autopilot,
        estimate=args.estimate,
        estimate_bias_enu_m=tuple(args.estimate_bias),
    )
    if args.firmware is not None:
        conditions["firmware"] = args.firmware
        if args.airframe is None:  # the vehicle the firmware flies, as the companion's model of it
            conditions["airframe"] = FIRMWARE_AIRFRAME
    flag = {True: ("--estimate-wind",), False: ("--no-estimate-wind",), None: ()}
    # unset: the companion's airframe decides the wind state; the selector's input limits off
    companion_args = flag[args.estimate_wind] + (("--input-limits",) if args.input_limits else ())
    return HarnessConfig(
        **given(
            seed=args.seed,
            constraint=args.constraint,
            out_dir=out_dir,
            companion_args=companion_args or None,
            **conditions,
            **fields,
        )
    )


def _print_summary(s: dict[str, Any]) -> None:
    print(f"\n{s['mission']}: {s['verdict_detail']}")
    east, north, up = s["wind_enu_mps"]
    rows = [
        ("goal reached", "yes" if s["goal_reached"] else "no"),
        *_why_not_row(s),
        ("physics / airframe / autopilot", f"{s['physics']} / {s['airframe']} / {s['autopilot']}"),
        *([("firmware", s["firmware"])] if s.get("firmware") else []),
        (
            "estimate / its bias",
            f"{s['estimate']} / {' '.join(f'{c:g}' for c in s['estimate_bias_enu_m'])} m E N U",
        ),
        ("wind / turbulence", f"{east:g} {north:g} {up:g} m/s E N U / {s['turbulence']}"),
        ("start heading", f"{s['yaw_deg']:g} deg from east"),
        ("time to goal", _fmt(s["time_to_goal_s"], " s")),
        ("true collisions", _fmt(s["collisions"])),
        ("minimum clearance", _fmt(s["min_clearance_m"], " m")),
        (
            "cycle time median / p99",
            f"{_fmt(s['cycle_ms_median'], ' ms')} / {_fmt(s['cycle_ms_p99'], ' ms')}",
        ),
        ("overruns / skipped frames", f"{_fmt(s['overruns'])} / {_fmt(s['skipped_frames'])}"),
        ("failsafes (companion / vehicle)", f"{_fmt(s['failsafes'])} / {_fmt(s['vehicle_failsafes'])}"),
        ("EKF resets", _fmt(s.get("ekf_resets"))),
        ("simulated / wall time", f"{_fmt(s['sim_time_s'], ' s')} / {_fmt(s['wall_time_s'], ' s')}"),
    ]
    for name, value in rows:
        print(f"  {name:<32}{value}")
    for fig in s.get("figures", []):
        print(f"  figure: {fig}")
    if s.get("recording"):
        print(f"  3-D recording: {s['recording']} (open it with: rerun {s['recording']})")


def _print_fleet_summary(s: dict[str, Any]) -> None:
    arrived = sum(v["goal_reached"] for v in s["vehicles"])
    print(f"\n{s['mission']}: {s['verdict_detail']}")
    rows = [
        ("at their goals", f"{arrived} of {len(s['vehicles'])} vehicles"),
        ("true collisions", _fmt(s["collisions"])),
        ("  of them between vehicles", _fmt(s["inter_vehicle_collisions"])),
        ("minimum separation", _fmt(s["min_separation_m"], " m")),
        ("simulated / wall time", f"{_fmt(s['sim_time_s'], ' s')} / {_fmt(s['wall_time_s'], ' s')}"),
    ]
    for v in s["vehicles"]:
        rows.append((f"vehicle {v['vehicle']}", _vehicle_line(v)))
        rows += [("  " + name, value) for name, value in _why_not_row(v)]
    for name, value in rows:
        print(f"  {name:<32}{value}")
    for fig in s.get("figures", []):
        print(f"  figure: {fig}")


def _vehicle_line(v: dict[str, Any]) -> str:
    """A fleet vehicle's verdict, where it ended when it collided (a collision says nothing of the
    goal), its time to goal and its cycle."""
    collided = v["verdict"] == Outcome.COLLIDED.value
    where = ("at its goal, " if v["goal_reached"] else "NOT at its goal, ") if collided else ""
    times = f"time to goal {_fmt(v['time_to_goal_s'], ' s')}, cycle {_fmt(v['cycle_ms_median'], ' ms')}"
    return f"{v['verdict_detail']}, {where}{times}"


def _why_not_row(s: dict[str, Any]) -> list[tuple[str, str]]:
    """Why the goal was not reached, where the verdict's line does not say it (a collision said
    first): a row, or none."""
    collided = s["verdict"] == Outcome.COLLIDED.value
    return [("why not at the goal", s["why_not_reached"])] if s["why_not_reached"] and collided else []


def _fmt(v: Any, unit: str = "") -> str:
    return "n/a" if v is None else (f"{v:.3f}{unit}" if isinstance(v, float) else f"{v}{unit}")


def _add_flight_arguments(p: argparse.ArgumentParser) -> None:
    """What `lqgo fly` and `lqgo sweep` share; unset flags keep HarnessConfig's defaults."""
    p.add_argument(
        "mission",
        help="a shipped mission (3-window, s-maze, crossing-traffic), a mission JSON file, or (lqgo fly) a "
        "fleet: head-on-2, swap-4, crossing-N, windows-4 (one simulator, one companion per vehicle)",
    )
    shows_default(p.add_argument("--seed", type=int, help="simulator noise seed"), HARNESS_CONFIG, "seed")
    shows_default(
        p.add_argument("--constraint", choices=CONSTRAINTS, help="chance constraint"),
        HARNESS_CONFIG,
        "constraint",
    )
    shows_default(
        p.add_argument("--out", metavar="DIR", help="folder for logs, summaries and figures"),
        HARNESS_CONFIG,
        "out_dir",
    )
    add_physics_arguments(p)
    _airframe_default_follows_firmware(p)
    add_autopilot_argument(p)
    p.add_argument(
        "--estimate",
        choices=ESTIMATES,
        default="camera",
        help="what the companion flies on: the camera (the paper's EKF), the autopilot's ODOMETRY, or "
        "the autopilot's estimate as its firmware publishes it (lqgo companion --help) (default %(default)s)",
    )
    add_estimate_bias_argument(p)
    add_estimate_wind_argument(p)
    add_input_limits_argument(p)
    p.add_argument(
        "--firmware",
        nargs="?",
        const="",
        metavar="FILE|FOLDER",
        help="fly the real firmware in front of rotorpy's physics, lock-step: ArduCopter SITL (FILE, "
        "default $LQGO_ARDUCOPTER; its parameters $LQGO_ARDUCOPTER_PARAMS or the copter*.parm beside "
        "it; it arms about 25 s after boot) or PX4 SITL (FOLDER with bin/px4 and etc/, from make "
        "px4_sitl_default), the companion on the firmware's own MAVLink port (--physics and --autopilot "
        "are then rotorpy and ardupilot or px4; docs/sim_vehicle.md, 'The real firmware in the loop')",
    )


def _airframe_default_follows_firmware(p: argparse.ArgumentParser) -> None:
    """--airframe unset is None here: HarnessConfig's default, or with --firmware FIRMWARE_AIRFRAME."""
    (action,) = [a for a in p._actions if "--airframe" in a.option_strings]
    action.default = None
    action.help = (
        f"{action.help.split(' (default')[0]} (default {DEFAULT_AIRFRAME}; with --firmware "
        f"{FIRMWARE_AIRFRAME}: the firmware flies rotorpy's Hummingbird, and {FIRMWARE_AIRFRAME} is the "
        "companion's fit of it)"
    )


def register(subparsers: Any) -> None:
    """Add `lqgo fly` and `lqgo sweep` to the lqgo dispatcher."""
    f = subparsers.add_parser(
        "fly",
        help="end to end: start the simulator and the companion, fly a mission, summarize",
        description=FLY_DESCRIPTION,
        formatter_class=ShownDefaults,
    )
    _add_flight_arguments(f)
    f.add_argument("--noise-scale", type=non_negative, help="noise level (default: the mission's)")
    clock = f.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", action="store_true", help="simulator in lock-step (the default)")
    clock.add_argument("--realtime", action="store_true", help="simulator in real time")
    shows_default(
        f.add_argument("--timeout", type=float, help="give up after this many wall seconds"),
        HARNESS_CONFIG,
        "timeout_s",
    )
    f.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    f.add_argument(
        "--rerun",
        action="store_true",
        help="show the flight live in a Rerun viewer (spawned; the rerun-sdk wheel ships it)",
    )
    f.add_argument(
        "--no-record",
        action="store_true",
        help="do not record the flight's Rerun view to RUN_DIR/flight.rrd (recorded by default)",
    )
    add_signing_argument(f)
    f.set_defaults(func=run_fly, extras=("sim",))

    s = subparsers.add_parser(
        "sweep",
        help="fly a mission at several noise levels; Fig. 8b",
        description=SWEEP_DESCRIPTION,
        formatter_class=ShownDefaults,
    )
    _add_flight_arguments(s)
    s.add_argument(
        "--noise-scales",
        type=non_negative,
        nargs="+",
        default=list(NOISE_SCALES),
        metavar="SCALE",
        help="noise levels, times the realistic level (default: %(default)s)",
    )
    s.set_defaults(func=run_sweep, extras=("sim",))
