"""`lqgo sim` / `sim-vehicle`: run the software-in-the-loop quadrotor until Ctrl-C.

The physics (python-fcl, rotorpy) and the MAVLink server are imported when the simulator
starts, not when the lqgo command line is built; the flags' defaults come from the light
configs of :mod:`sim_vehicle.config`.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from companion.argtypes import non_negative, positive
from companion.mavlink.ids import AUTOPILOT_COMPONENT_ID, CAMERA_COMPONENT_ID, TRUTH_COMPONENT_ID
from companion.mavlink.signing import add_signing_argument, load_key_file
from companion.mavlink.transport import USAGE, parse_endpoint
from companion.models.airframe import load_airframe
from mission.world import World, load_world
from sim_vehicle.clock import RESEND_S, SILENT_S
from sim_vehicle.config import (
    FLEET_SEED_STRIDE,
    PhysicsConfig,
    ServerConfig,
    WindConfig,
    add_autopilot_argument,
    add_estimate_bias_argument,
    add_physics_arguments,
    start_yaw_rad,
    wind_config,
    yaw_degrees,
)
from sim_vehicle.firmware.cli import add_firmware_arguments, run_firmware
from sim_vehicle.personality import default_loss_timeout_s, personality

if TYPE_CHECKING:
    from sim_vehicle.server import SimVehicleServer

DESCRIPTION = """Simulated quadrotor behind a MAVLink 2 UDP interface: fly the companion,
MAVProxy or a pymavlink script against it. It listens on --host:--port and streams to every
address that sent it a datagram in the last 5 s. Physics: the paper's model (Section V-B-2,
the companion's own) or rotorpy's multirotor with aerodynamics (an independent model), in
still air or in wind with Dryden gusts. With --firmware, the real ArduCopter SITL firmware flies
rotorpy's multirotor through its motors instead, and the companion connects to the firmware."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    server, physics = ServerConfig(), PhysicsConfig()
    parser.add_argument("--world", metavar="FILE", help="world or mission JSON (default: empty world)")
    parser.add_argument("--host", default=server.host, help="address to listen on (default %(default)s)")
    parser.add_argument(
        "--port", type=int, default=server.port, help="UDP port, 0 picks a free one (default %(default)s)"
    )
    parser.add_argument(
        "--port-fd",
        type=int,
        metavar="FD",
        help="once listening, write the UDP port (the one --port 0 picked) and a newline to file "
        "descriptor FD and close it: a parent that started it waits on that pipe for its port "
        "(one vehicle, without --firmware)",
    )
    parser.add_argument(
        "--serve",
        action="append",
        metavar="URL",
        default=[],
        help=f"also serve this MAVLink connection (repeatable): {USAGE}; tcp listens, udpout sends "
        "to a companion that listens (e.g. its --vehicle udpin:0.0.0.0:14540)",
    )
    add_physics_arguments(parser, yaw_aliases=("--start-yaw",))  # --start-yaw: its older name
    parser.add_argument(
        "--noise-scale",
        type=non_negative,
        default=physics.noise_scale,
        help="motion and sensor noise, times the realistic level: 0, 1, 2, 5... (default %(default)s)",
    )
    parser.add_argument(
        "--seed", type=int, default=physics.seed, help="noise seed; same seed, same run (default %(default)s)"
    )
    parser.add_argument(
        "--lockstep",
        action="store_true",
        help="advance one 1/30 s camera period per answering SET_ATTITUDE_TARGET instead of real time",
    )
    parser.add_argument(
        "--lockstep-wait",
        type=positive,
        default=server.lockstep_wait_s,
        metavar="S",
        help=f"lock-step: once no setpoint at all has come for {SILENT_S:g} s of wall time (a dead "
        "companion, not a slow one), advance a frame every S s until one comes, so the vehicle's own "
        "failsafe sees it (default: wait for the answer however long, repeating the frame every "
        f"{RESEND_S:g} s)",
    )
    add_autopilot_argument(parser)
    add_estimate_bias_argument(parser)
    parser.add_argument(
        "--loss-timeout",
        type=positive,
        metavar="S",
        help="setpoint loss timeout: PX4 COM_OF_LOSS_T (then the offboard-loss action; default "
        f"{default_loss_timeout_s('px4'):g} s), ArduPilot GUID_TIMEOUT (then level and hold altitude; "
        f"default {default_loss_timeout_s('ardupilot'):g} s)",
    )
    parser.add_argument(
        "--start",
        type=float,
        nargs=2,
        action="append",
        metavar=("X", "Y"),
        help="landed start position, paper frame x east / y north in m; once per vehicle of a fleet "
        f"(default {physics.start_enu_m}, a fleet's further vehicles 1.5 m apart eastward)",
    )
    parser.add_argument(
        "--vehicles",
        type=int,
        default=1,
        metavar="N",
        help="fly N vehicles in one world: vehicle k is MAVLink system k on UDP port --port + k - 1, "
        "seed --seed + 1000 (k - 1); all step together, and true collisions between them are "
        "counted (default %(default)s)",
    )
    parser.add_argument(
        "--duration", type=positive, metavar="S", help="stop after S seconds of simulated time"
    )
    parser.add_argument(
        "--summary-json", metavar="FILE", help="write the run summary (collisions, clearance...) here"
    )
    add_signing_argument(parser)
    add_firmware_arguments(parser)


def fleet_starts(args: argparse.Namespace) -> list[tuple[float, float]]:
    """Each vehicle's landed start (x, y, m): the --start flags', or the default start and then
    1.5 m apart eastward; ValueError for a count that does not match."""
    starts = [tuple(xy) for xy in args.start] if args.start else [PhysicsConfig().start_enu_m]
    if len(starts) == 1:
        x, y = starts[0]
        return [(x + 1.5 * k, y) for k in range(args.vehicles)]
    if len(starts) != args.vehicles:
        raise ValueError(
            f"--start given {len(starts)} times for --vehicles {args.vehicles} (give it once or per vehicle)"
        )
    return starts


def physics_config(args: argparse.Namespace, vehicle: int = 1) -> PhysicsConfig:
    """The physics the flags ask for (backend, airframe, noise, seed, start, wind) of a fleet's
    vehicle ``vehicle`` (1: the only one)."""
    return PhysicsConfig(
        backend=args.physics,
        noise_scale=args.noise_scale,
        seed=args.seed + FLEET_SEED_STRIDE * (vehicle - 1),
        start_enu_m=fleet_starts(args)[vehicle - 1],
        start_yaw_rad=start_yaw_rad(args),
        wind=wind_config(args),
        airframe=args.airframe,
    )


def build_server(args: argparse.Namespace, vehicle: int = 1) -> SimVehicleServer:
    """The server of vehicle ``vehicle`` (system ``vehicle``, port --port + vehicle - 1)."""
    from sim_vehicle.physics import make_physics
    from sim_vehicle.server import SimVehicleServer

    airframe = load_airframe(args.airframe)
    world = load_world(args.world) if args.world else World()
    world = replace(world, robot_radius_m=airframe.vehicle_radius_m(world.robot_radius_m))
    params = replace(airframe.params, robot_radius_m=world.robot_radius_m)
    config = ServerConfig(
        host=args.host,
        port=args.port + vehicle - 1 if args.port else 0,
        system_id=vehicle,
        lockstep=args.lockstep,
        lockstep_wait_s=args.lockstep_wait,
        duration_s=args.duration,
        signing_key=load_key_file(args.signing_key) if args.signing_key else None,
        serve=tuple(str(parse_endpoint(url)) for url in args.serve),
        autopilot=args.autopilot,
        estimate_bias_enu_m=tuple(args.estimate_bias),
    )
    sim = make_physics(params, world, physics_config(args, vehicle))
    make_autopilot = personality(args.autopilot).make_autopilot
    autopilot = (
        make_autopilot(params) if args.loss_timeout is None else make_autopilot(params, args.loss_timeout)
    )
    return SimVehicleServer(sim, config, autopilot)


def _banner(server: SimVehicleServer, args: argparse.Namespace) -> str:
    host, port = server.address
    sim = server.sim
    wait_s = server.config.lockstep_wait_s
    waiting = "wait for it" if wait_s is None else f"else after {wait_s:g} s"
    clock = f"lock-step (advance on setpoint, {waiting})" if server.config.lockstep else "real time"
    where = args.world
    moving = f", {len(sim.world.moving)} moving" if sim.world.moving else ""
    world = f"{where} ({len(sim.world.obstacles)} obstacles{moving})" if where else "empty"
    start_x, start_y = sim.config.start_enu_m
    return "\n".join(
        [
            f"sim_vehicle: MAVLink 2 on udp {host}:{port}  (system {server.config.system_id}: "
            f"{server.personality.name} autopilot "
            f"{AUTOPILOT_COMPONENT_ID}, "
            f"camera {CAMERA_COMPONENT_ID}, ground truth {TRUTH_COMPONENT_ID})",
            f"  clock {clock}; physics {sim.config.backend} at {1 / sim.substep_s:.0f} Hz, "
            f"{sim.config.substeps_per_period} sub-steps per {1 / sim.camera_period_s:.0f} Hz camera period; "
            f"airframe {sim.config.airframe}, robot radius {sim.world.robot_radius_m:g} m",
            f"  wind {_wind(sim.config.wind)}",
            f"  noise scale {sim.noise_scale:g}, seed {sim.config.seed}; world {world}; "
            f"landed at ({start_x:g}, {start_y:g}) m facing {yaw_degrees(sim.config.start_yaw_rad):g} deg",
            f"  MAVLink 2 signing: {'on, key ' + args.signing_key if args.signing_key else 'off'}",
            f"  connect: mavproxy.py --master=udpout:{host}:{port}    Ctrl-C stops",
        ]
    )


def _say_ports(fd: int, ports: list[int]) -> None:
    """``ports`` (one per vehicle, spaced) and a newline on file descriptor ``fd``, closed: the
    parent's wait ends."""
    with os.fdopen(fd, "w") as pipe:
        pipe.write(" ".join(map(str, ports)) + "\n")


def _wind(wind: WindConfig) -> str:
    if wind.calm:
        return "none (still air)"
    east, north, up = wind.mean_enu_mps
    return f"mean ({east:g}, {north:g}, {up:g}) m/s E N U, turbulence {wind.turbulence}"


def run(args: argparse.Namespace) -> int:
    if args.firmware is not None:
        fd = args.port_fd
        return run_firmware(args, None if fd is None else lambda port: _say_ports(fd, [port]))
    if args.vehicles > 1:
        return run_fleet(args)
    try:
        server = build_server(args)
    except (OSError, ValueError, KeyError) as exc:
        print(f"sim_vehicle: cannot start: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(_banner(server, args), flush=True)
    if args.port_fd is not None:
        _say_ports(args.port_fd, [server.address[1]])
    try:
        summary = server.run(stop)
    finally:
        server.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    clearance = "n/a" if summary.min_clearance_m is None else f"{summary.min_clearance_m:.3f} m"
    packets = summary.packets
    print(
        f"sim_vehicle: stopped at t={summary.sim_time_s:.2f} s sim ({summary.wall_time_s:.2f} s wall, "
        f"{summary.frames} camera periods): {summary.collisions} collisions, min clearance {clearance}, "
        f"{summary.failsafes} failsafes, {packets['dropped']} packets dropped "
        f"({packets['unsigned']} unsigned, {packets['bad_signature']} badly signed, "
        f"{packets['replayed']} replayed)",
        flush=True,
    )
    if args.summary_json:
        summary.write(args.summary_json)
        print(f"sim_vehicle: summary written to {args.summary_json}", flush=True)
    return 0


def run_fleet(args: argparse.Namespace) -> int:
    """``--vehicles N``: N servers stepped together (sim_vehicle.fleet)."""
    from sim_vehicle.fleet import FleetServer, write_summary

    try:
        if not 1 <= args.vehicles <= 255:
            raise ValueError(f"--vehicles must be 1-255 (MAVLink system ids), got {args.vehicles}")
        fleet = FleetServer([build_server(args, k) for k in range(1, args.vehicles + 1)])
    except (OSError, ValueError, KeyError) as exc:
        print(f"sim_vehicle: cannot start: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(_banner(fleet.servers[0], args), flush=True)
    if args.port_fd is not None:
        _say_ports(args.port_fd, [server.address[1] for server in fleet.servers])
    for server in fleet.servers[1:]:
        host, port = server.address
        x, y = server.sim.config.start_enu_m
        seed = server.sim.config.seed
        print(
            f"  vehicle {server.config.system_id}: udp {host}:{port}, seed {seed}, landed at ({x:g}, {y:g}) m"
        )
    try:
        summary = fleet.run(stop, args.duration)
    finally:
        fleet.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    separation = summary["min_separation_m"]
    print(
        f"sim_vehicle: fleet of {len(fleet.servers)} stopped at t={summary['sim_time_s']:.2f} s sim: "
        f"{summary['collisions']} collisions ({summary['inter_vehicle_collisions']} between vehicles), "
        f"min separation {'n/a' if separation is None else f'{separation:.3f} m'}",
        flush=True,
    )
    if args.summary_json:
        write_summary(summary, args.summary_json)
        print(f"sim_vehicle: summary written to {args.summary_json}", flush=True)
    return 0


def register(subparsers: Any) -> None:
    """Add `lqgo sim` to the lqgo dispatcher."""
    parser = subparsers.add_parser(
        "sim", help="run the simulated quadrotor (MAVLink 2 over UDP)", description=DESCRIPTION
    )
    add_arguments(parser)
    parser.set_defaults(func=run, extras=("sim",))  # lqgo[sim] (the lqgo command checks)


def main(argv: list[str] | None = None) -> int:
    """The `sim-vehicle` console script."""
    parser = argparse.ArgumentParser(prog="sim-vehicle", description=DESCRIPTION)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
