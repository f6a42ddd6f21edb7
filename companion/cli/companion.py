"""`lqgo companion`: the companion daemon (:class:`companion.daemon.Companion`) against a vehicle.

The daemon, Zenoh and the EKF are imported when the command runs. A flag left unset keeps its
field's default in CompanionConfig (companion.daemon), LinkConfig or ControllerConfig. The
harnesses start this command from typed arguments, ``companion.tools.launch.CompanionArgs`` and its
``to_argv()`` (the tools may not import the CLI); tests/test_launch.py parses that argv back here.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.argtypes import given
from companion.cli import (
    ShownDefaults,
    add_estimate_wind_argument,
    add_input_limits_argument,
    add_realtime_priority_argument,
    controller_config_from,
    shows_default,
)
from companion.control.controller import ControllerConfig
from companion.control.link_shaping import LinkShapingError
from companion.jsonsafe import dumps
from companion.link import LinkConfig
from companion.lqg import CONSTRAINTS
from companion.mavlink.autopilots import DIALECTS
from companion.mavlink.measurements import ESTIMATES
from companion.mavlink.signing import SigningKeyError, add_signing_argument, load_key_file
from companion.mavlink.transport import USAGE, EndpointError, parse_endpoint
from companion.models.airframe import Airframe, AirframeError, add_airframe_argument, load_airframe
from companion.tools.fleet_link import add_link_shaping_arguments, link_shaping_from
from mission.schema import MissionError, load_world_file
from mission.zenoh_config import ZenohSetupError, add_zenoh_arguments, mission_key, settings_from_args

if TYPE_CHECKING:
    from companion.daemon import CompanionConfig

DESCRIPTION = """The companion daemon: flies the vehicle at --vehicle (default udpout to
--vehicle-host:--vehicle-port) with LQG-Obstacles in the --world map, takes missions over Zenoh
(`lqgo mission upload`) and publishes telemetry (`lqgo monitor`). In a fleet it shares its
prediction on lqgo/<--vehicle-id>/prediction and keeps clear of every other vehicle's (docs/zenoh.md);
--vehicle-id is also the MAVLink system it flies. Runs until Ctrl-C or SIGTERM.
Exit codes: 0 stopped, 2 could not start (a bad argument, the vehicle's streams never came, a Zenoh
endpoint in use), each with one line naming the argument to fix. The vehicle's model (mass, drag,
rate and thrust constants, limits, camera, noise) is the --airframe file's. Flags left unset keep
CompanionConfig's defaults (companion/daemon.py)."""
SUMMARY_KEYS = (
    "phase",
    "goal_reached",
    "cycles",
    "cycle_ms_median",
    "cycle_ms_p99",
    "overruns",
    "failsafes",
    "controller_faults",
)
EXIT_CANNOT_START = 2
DAEMON_CONFIG = "companion.daemon:CompanionConfig"  # where the unset flags' defaults live


LOG_LEVELS = ("debug", "info", "warning", "error")


def run_companion(args: argparse.Namespace) -> int:
    from companion.daemon import AutopilotMismatch, Companion
    from companion.link import LinkTimeout, ParamRejected

    logging.basicConfig(
        level=args.log_level.upper(), stream=sys.stderr, format="%(asctime)s %(levelname)s %(message)s"
    )
    if args.world is None and not args.world_from_mission:
        print(
            "companion: cannot start: no obstacle map: give the vehicle's world with --world FILE "
            "(a world or mission JSON), or --world-from-mission to trust each mission's (demos only)",
            file=sys.stderr,
        )
        return EXIT_CANNOT_START
    try:
        config = companion_config(args)
        airframe = load_airframe(args.airframe)
        companion = Companion(config, airframe.params)
    except (
        SigningKeyError,
        AirframeError,
        MissionError,
        EndpointError,
        ZenohSetupError,
        LinkShapingError,
        OSError,
    ) as exc:
        print(f"companion: cannot start: {exc}", file=sys.stderr)
        return EXIT_CANNOT_START
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(_banner(config, airframe, companion.scheduling), flush=True)
    try:
        summary = companion.run(stop)
    except LinkTimeout as exc:
        print(
            f"companion: cannot start: {exc}; check --vehicle (or --vehicle-host, --vehicle-port)",
            file=sys.stderr,
        )
        return EXIT_CANNOT_START
    except (AutopilotMismatch, ParamRejected) as exc:
        print(f"companion: cannot fly this vehicle: {exc}", file=sys.stderr)
        return EXIT_CANNOT_START
    finally:
        companion.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(stopped_line(summary), flush=True)
    return 0


def stopped_line(summary: dict[str, Any]) -> str:
    """The last line of ``lqgo companion``: the summary's ``SUMMARY_KEYS`` as standard JSON (null
    for no value: the cycle times of a companion that never flew)."""
    return "companion: stopped; " + dumps({k: summary[k] for k in SUMMARY_KEYS})


def companion_config(args: argparse.Namespace) -> CompanionConfig:
    """The daemon's configuration from the flags; a flag not given keeps the config's default."""
    from companion.daemon import CompanionConfig

    signing_key = load_key_file(args.signing_key) if args.signing_key else None
    link = LinkConfig(
        vehicle=str(parse_endpoint(args.vehicle)) if args.vehicle else None,
        vehicle_host=args.vehicle_host,
        vehicle_port=args.vehicle_port,
        tlog_path=Path(args.tlog) if args.tlog else None,
        signing_key=signing_key,
        airframe=args.airframe,  # the companion's LQGO_AIRFRAME parameter
        # the MAVLink system of the vehicle it flies; the autopilot's origin in the world
        **given(vehicle_system_id=args.vehicle_id, origin_enu_m=tuple(args.origin) if args.origin else None),
    )
    controller = controller_config_from(
        args, constraint=args.constraint, horizon_s=args.horizon, input_limits=args.input_limits
    )
    return CompanionConfig(
        link=link,
        zenoh=settings_from_args(args),
        controller=controller,
        summary_path=Path(args.summary_json) if args.summary_json else None,
        world=load_world_file(args.world) if args.world else None,
        world_from_mission=args.world_from_mission,
        prediction_link=link_shaping_from(args),
        **given(
            vehicle_id=args.vehicle_id,
            connect_timeout_s=args.connect_timeout,
            autopilot=args.autopilot,
            estimate=args.estimate,
            camera_timeout_s=args.camera_timeout,
            camera_descend_s=args.camera_descend,
            realtime_priority=args.realtime_priority,
        ),
    )


def _banner(config: CompanionConfig, airframe: Airframe, scheduling: str) -> str:
    link = config.link
    return (
        f"companion: vehicle {config.vehicle_id} at {link.endpoint}, "
        f"airframe {airframe.name}; "
        f"world {config.world.describe() if config.world else 'from the first mission'}; "
        f"wind {'estimated' if config.controller.lqg.wind is not None else 'not estimated'}; "
        f"Zenoh {config.zenoh.describe()}; missions on {mission_key(config.vehicle_id)}; "
        f"MAVLink 2 signing {'on' if link.signing_key else 'off'}; scheduling {scheduling}"
    )


def register(subparsers: Any) -> None:
    """Add `lqgo companion` to the lqgo dispatcher."""
    link, controller = LinkConfig(), ControllerConfig()
    c = subparsers.add_parser(
        "companion",
        help="run the companion daemon against a vehicle",
        description=DESCRIPTION,
        formatter_class=ShownDefaults,
    )
    c.add_argument(
        "--vehicle",
        metavar="URL",
        help=f"the vehicle's MAVLink connection: {USAGE} (default: udpout to --vehicle-host:--vehicle-port)",
    )
    c.add_argument(
        "--vehicle-host",
        default=link.vehicle_host,
        help="the vehicle's MAVLink UDP address, for udpout (default %(default)s)",
    )
    c.add_argument(
        "--vehicle-port",
        type=int,
        default=link.vehicle_port,
        help="the vehicle's MAVLink UDP port (default %(default)s)",
    )
    c.add_argument(
        "--autopilot",
        choices=tuple(DIALECTS),
        help="the autopilot the vehicle must be: px4 (OFFBOARD) or ardupilot (GUIDED_NOGPS; GUID_OPTIONS "
        "bit 3 is set if clear); refused if its HEARTBEAT says otherwise (default: whichever it says)",
    )
    c.add_argument(
        "--origin",
        nargs=3,
        type=float,
        metavar=("E", "N", "U"),
        help="where the autopilot's local origin (its home) is in the mission's world, m east, north, up "
        "(with --estimate odometry; the axes are the autopilot's; default: 0 0 0, the world's origin at "
        "the vehicle's home)",
    )
    shows_default(
        c.add_argument(
            "--estimate",
            choices=ESTIMATES,
            help="what to fly on: camera (the paper's EKF of the overhead camera and the IMU), odometry "
            "(the autopilot's own estimate and covariance from ODOMETRY, as PX4's EKF2 publishes with "
            "motion capture or GPS) or autopilot (the autopilot's estimate as its firmware publishes it: "
            "PX4's ODOMETRY, ArduPilot's LOCAL_POSITION_NED and ATTITUDE_QUATERNION with a stated "
            "covariance); in the autopilot's frame, its home at --origin",
        ),
        DAEMON_CONFIG,
        "estimate",
    )
    shows_default(
        c.add_argument("--vehicle-id", type=int, help="MAVLink system id and Zenoh key prefix id"),
        DAEMON_CONFIG,
        "vehicle_id",
    )
    c.add_argument(
        "--constraint",
        choices=CONSTRAINTS,
        default=controller.constraint,
        help="chance constraint of the LQG-Obstacle (default %(default)s)",
    )
    add_estimate_wind_argument(c)
    add_input_limits_argument(c)
    world = c.add_mutually_exclusive_group()
    world.add_argument(
        "--world",
        metavar="FILE",
        help="the vehicle's obstacle map (a world or mission JSON): a mission whose world does not "
        "keep it (every known obstacle, the lab, the robot radius) is rejected; required unless "
        "--world-from-mission",
    )
    world.add_argument(
        "--world-from-mission",
        action="store_true",
        help="demos only: trust the first mission's world as the map (later missions must keep it)",
    )
    c.add_argument(
        "--horizon",
        type=float,
        default=controller.horizon_s,
        help="LQG-Obstacle prediction horizon (s; default %(default)s)",
    )
    for flag, field, what in (
        (
            "--camera-timeout",
            "camera_timeout_s",
            "hold after this long without a camera frame (s of vehicle time)",
        ),
        (
            "--camera-descend",
            "camera_descend_s",
            "then, still without the camera, descend and disarm after this much longer (s)",
        ),
        ("--connect-timeout", "connect_timeout_s", "wait this long for the vehicle's streams (s)"),
    ):
        shows_default(c.add_argument(flag, type=float, metavar="S", help=what), DAEMON_CONFIG, field)
    c.add_argument(
        "--tlog", metavar="FILE", help="record both directions of MAVLink here (mavlogdump.py reads it)"
    )
    c.add_argument("--summary-json", metavar="FILE", help="write the run summary here on exit")
    add_realtime_priority_argument(c, "the daemon")
    c.add_argument(
        "--log-level",
        choices=LOG_LEVELS,
        default="info",
        help="stderr log: one line per mission, event, failsafe, fault and EKF reset, with its "
        "reason (default %(default)s; warning: only trouble)",
    )
    add_airframe_argument(c)
    add_signing_argument(c)
    add_zenoh_arguments(c, "server")
    add_link_shaping_arguments(c, daemon=True)
    c.set_defaults(func=run_companion)
