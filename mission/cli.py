"""``lqgo mission example|validate|upload|show``, ``lqgo monitor`` and ``lqgo router``.

Exit codes: 0 success; 1 an invalid or rejected mission, or no telemetry; 2 a usage error;
3 no answer from the companion (timeout) or a Zenoh session that would not open.
Zenoh is imported only by the commands that talk to the companion (upload, show, monitor).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from companion.jsonsafe import dumps
from mission.examples import EXAMPLES, example_names, example_text
from mission.monitor import TELEMETRY_TIMEOUT_S, run_monitor
from mission.schema import Mission, MissionError, load_mission
from mission.zenoh_config import DEFAULT_TIMEOUT_S, ZenohSetupError, add_zenoh_arguments, settings_from_args

if TYPE_CHECKING:
    import zenoh

EXIT_OK, EXIT_INVALID, EXIT_NO_ANSWER = 0, 1, 3


def register(subparsers: Any) -> None:
    """Add `lqgo mission ...` and `lqgo monitor` to the lqgo dispatcher."""
    _register_mission(subparsers)
    _register_monitor(subparsers)
    _register_router(subparsers)


def _register_router(subparsers: Any) -> None:
    router = subparsers.add_parser(
        "router",
        help="a Zenoh router for a fleet on several machines (mission/zenoh/fleet-router.json5)",
        description="Run a Zenoh router until Ctrl-C or SIGTERM: the companions of a fleet flying on "
        "several machines connect to it (mission/zenoh/fleet-vehicle.json5) to share their predictions. "
        "docs/zenoh.md, 'Fleets'.",
    )
    add_zenoh_arguments(router, "server")
    router.set_defaults(func=cmd_router)


def cmd_router(args: argparse.Namespace) -> int:
    """Open a session in router mode (the file's mode, else router) and wait."""
    from mission.zenoh_io import open_session

    settings = replace(settings_from_args(args), mode="router")
    try:
        session = open_session(settings)
    except ZenohSetupError as exc:
        print(f"lqgo router: {exc}", file=sys.stderr)
        return EXIT_NO_ANSWER
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(f"lqgo router: Zenoh {settings.describe()}; Ctrl-C stops", flush=True)
    try:
        stop.wait()
    finally:
        session.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return EXIT_OK


def _register_mission(subparsers: Any) -> None:
    mission = subparsers.add_parser(
        "mission",
        help="mission files: shipped examples, validate, upload to the companion, show",
        description="Missions: a world (obstacles, lab bounds, robot radius) and a guiding path. "
        "Format: docs/missions.md.",
    )
    actions = mission.add_subparsers(dest="mission_action", metavar="ACTION", required=True)

    example = actions.add_parser(
        "example",
        help="print a shipped mission as JSON",
        description="Print a shipped mission: " + "; ".join(f"{k}: {v}" for k, v in EXAMPLES.items()),
    )
    example.add_argument("name", choices=example_names(), metavar="NAME", help=", ".join(example_names()))
    example.set_defaults(func=cmd_example)

    validate = actions.add_parser("validate", help="check mission files, listing every problem")
    validate.add_argument("files", nargs="+", metavar="FILE")
    validate.set_defaults(func=cmd_validate)

    upload = actions.add_parser("upload", help="check a mission file and send it to the companion")
    upload.add_argument("file", metavar="FILE")
    upload.add_argument(
        "--vehicle",
        type=int,
        metavar="ID",
        help='vehicle id of the companion to send it to (default: the mission\'s "vehicle")',
    )
    _timeout_argument(upload)
    add_zenoh_arguments(upload, "client")
    upload.set_defaults(func=cmd_upload)

    show = actions.add_parser("show", help="print the mission the companion is flying (JSON on stdout)")
    _vehicle_argument(show)
    _timeout_argument(show)
    add_zenoh_arguments(show, "client")
    show.set_defaults(func=cmd_show)


def _register_monitor(subparsers: Any) -> None:
    monitor = subparsers.add_parser("monitor", help="live terminal view of the companion's telemetry")
    _vehicle_argument(monitor)
    monitor.add_argument("--once", action="store_true", help="print one frame and exit")
    monitor.add_argument(
        "--timeout",
        type=float,
        default=TELEMETRY_TIMEOUT_S,
        metavar="S",
        help="give up if no telemetry arrives within S seconds "
        f"(0: wait forever; default {TELEMETRY_TIMEOUT_S:g})",
    )
    monitor.add_argument(
        "--rerun", action="store_true", help="show the telemetry in a Rerun 3-D viewer as well (spawned)"
    )
    monitor.add_argument("--record", metavar="FILE.rrd", help="record the 3-D view to FILE.rrd")
    add_zenoh_arguments(monitor, "client")
    monitor.set_defaults(func=cmd_monitor)


def _vehicle_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--vehicle", type=int, default=1, metavar="ID", help="vehicle id (default %(default)s)"
    )


def _timeout_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        metavar="S",
        help=f"seconds to wait for the companion's answer (default {DEFAULT_TIMEOUT_S:g})",
    )


# ---------------------------------------------------------------------------------------------
# Commands


def cmd_example(args: argparse.Namespace) -> int:
    sys.stdout.write(example_text(args.name))
    return EXIT_OK


def cmd_validate(args: argparse.Namespace) -> int:
    status = EXIT_OK
    for path in args.files:
        try:
            mission = load_mission(path)
        except MissionError as exc:
            print(exc)
            status = EXIT_INVALID
        else:
            print(f"{path}: valid. {summary(mission)}")
    return status


def cmd_upload(args: argparse.Namespace) -> int:
    from mission.zenoh_io import upload_mission

    try:
        mission = load_mission(args.file)
    except MissionError as exc:
        print(f"{exc}\nnot uploaded.", file=sys.stderr)
        return EXIT_INVALID
    vehicle = mission.vehicle if args.vehicle is None else args.vehicle
    session = _open(args)
    if session is None:
        return EXIT_NO_ANSWER
    try:
        reply = upload_mission(session, vehicle, mission.to_dict(), args.timeout)
    except (TimeoutError, RuntimeError) as exc:
        print(f"not uploaded: {exc}", file=sys.stderr)
        return EXIT_NO_ANSWER
    finally:
        session.close()
    return _verdict(vehicle, mission, reply)


def _verdict(vehicle: int, mission: Mission, reply: dict[str, Any]) -> int:
    """Say what the companion made of an upload."""
    if reply.get("accepted") is True:
        print(f"accepted by vehicle {vehicle}: mission {mission.name!r}, id {reply.get('mission_id')}")
        return EXIT_OK
    problems = reply.get("problems") or ["(no reason given)"]
    print(f"rejected by vehicle {vehicle}:\n" + "\n".join(f"  - {p}" for p in problems), file=sys.stderr)
    return EXIT_INVALID


def cmd_show(args: argparse.Namespace) -> int:
    from mission.zenoh_io import current_mission

    session = _open(args)
    if session is None:
        return EXIT_NO_ANSWER
    try:
        reply = current_mission(session, args.vehicle, args.timeout)
    except (TimeoutError, RuntimeError) as exc:
        print(exc, file=sys.stderr)
        return EXIT_NO_ANSWER
    finally:
        session.close()
    mission = reply.get("mission")
    if mission is None:
        reason = f" ({reply['error']})" if reply.get("error") else ""
        print(f"vehicle {args.vehicle} has no mission{reason}", file=sys.stderr)
        print("null")
        return EXIT_OK
    print(
        f"vehicle {args.vehicle} is flying mission {mission.get('name')!r}, id {reply.get('mission_id')}",
        file=sys.stderr,
    )
    print(dumps_compact(mission))
    return EXIT_OK


def cmd_monitor(args: argparse.Namespace) -> int:
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)  # SIGTERM stops it as Ctrl-C does
    try:
        return _monitor(args)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _monitor(args: argparse.Namespace) -> int:
    flight_view = None
    if args.rerun or args.record:  # first: Rerun's import takes a while, and no session is open yet
        from mission.view import FlightView

        flight_view = FlightView.open(
            f"vehicle-{args.vehicle}", Path(args.record) if args.record else None, args.rerun
        )
    try:
        session = _open(args)
        if session is None:
            return EXIT_NO_ANSWER
        try:  # a session left open makes the interpreter's exit hang (docs/zenoh.md): closed on Ctrl-C too
            return run_monitor(
                session, args.vehicle, once=args.once, timeout_s=args.timeout, flight_view=flight_view
            )
        finally:
            session.close()
    finally:
        if flight_view is not None:
            flight_view.close()


# ---------------------------------------------------------------------------------------------
# Helpers


def _open(args: argparse.Namespace) -> zenoh.Session | None:
    """The session the flags describe, or None after saying why it would not open."""
    from mission.zenoh_io import open_session

    try:
        return open_session(settings_from_args(args))
    except ZenohSetupError as exc:
        print(exc, file=sys.stderr)
        return None


def summary(mission: Mission) -> str:
    """One line a pilot can check a mission by."""
    goal = ", ".join(f"{x:.2f}" for x in mission.goal)
    waypoints = len(mission.path)
    return (
        f"{mission.name!r} for vehicle {mission.vehicle}: {mission.dim}-D, {waypoints} waypoints, "
        f"path {mission.path_length_m:.2f} m to goal ({goal}) +- {mission.goal_tolerance_m:g} m, "
        f"{len(mission.world.obstacles)} obstacles, robot radius {mission.world.robot_radius_m:g} m, "
        f"p_bar {mission.p_bar:g}, noise scale {mission.noise_scale:g}, id {mission.mission_id}"
    )


def dumps_compact(value: Any, indent: int = 0, width: int = 100) -> str:
    """JSON with objects and long lists broken over lines, short values (points, boxes) on one line."""
    flat = dumps(value)
    if len(flat) + indent <= width or not isinstance(value, (dict, list)) or not value:
        return flat
    pad, inner = " " * indent, " " * (indent + 2)
    if isinstance(value, dict):
        items = [
            f"{inner}{dumps(k)}: {dumps_compact(v, indent + 2, width).lstrip()}" for k, v in value.items()
        ]
        return "{\n" + ",\n".join(items) + f"\n{pad}}}"
    items = [inner + dumps_compact(v, indent + 2, width).lstrip() for v in value]
    return "[\n" + ",\n".join(items) + f"\n{pad}]"
