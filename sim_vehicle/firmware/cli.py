"""`lqgo sim --firmware FILE|FOLDER`: the real firmware flying the simulator's physics, lock-step:
ArduCopter SITL (a FILE, its binary) or PX4 SITL (a FOLDER with ``bin/px4`` and ``etc/``).

The flags are defined here without loading the physics (``lqgo sim --help`` stays light); the
run (:func:`run_firmware`) builds the vehicle as ``lqgo sim`` does (airframe, world, start, seed,
noise, wind), boots the firmware behind it (:class:`~sim_vehicle.firmware.arducopter.FirmwareLoop`,
:class:`~sim_vehicle.firmware.px4.Px4Loop`) and prints where the companion connects.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from companion.argtypes import positive
from companion.mavlink.ids import CAMERA_COMPONENT_ID, TRUTH_COMPONENT_ID
from companion.models.airframe import load_airframe
from mission.world import World, load_world

if TYPE_CHECKING:
    from sim_vehicle.firmware.arducopter import BridgeLoop
    from sim_vehicle.firmware.bridge import BridgeSummary

DEFAULT_PHYSICS_RATE_HZ = 1200.0  # as sim_vehicle.firmware.arducopter (not imported: it loads rotorpy)
PX4_PHYSICS_RATE_HZ = 300.0  # as sim_vehicle.firmware.px4: one HIL_SENSOR per step
PX4_MIN_PHYSICS_RATE_HZ = 240.0  # PX4's simulators send 250 Hz; its EKF2 and rate loop expect about that
PX4_MAX_INSTANCE = 9  # from 10, PX4 sends every instance's offboard link to one port
FIRMWARE_LOG_NAME = "firmware.log"  # as sim_vehicle.firmware.arducopter.FIRMWARE_LOG
MIN_PHYSICS_RATE_HZ = 720.0  # ArduCopter refuses to arm with its gyro below 1.8 x its 400 Hz loop


def add_firmware_arguments(parser: argparse.ArgumentParser) -> None:
    """--firmware and what goes with it (the rest of `lqgo sim`'s flags apply where they make sense)."""
    group = parser.add_argument_group(
        "the real firmware in the loop",
        "with --firmware the vehicle is ArduCopter SITL (FILE) or PX4 SITL (FOLDER) flying rotorpy's "
        "multirotor through its motors (--physics is ignored), lock-step; the companion connects to the "
        "firmware's own MAVLink port (ArduCopter: tcp:127.0.0.1:5760+10*INSTANCE; PX4: its offboard "
        "link, udpin:0.0.0.0:14540+INSTANCE), and --host:--port (UDP) carries only the ground truth "
        "(docs/sim_vehicle.md, 'The real firmware in the loop')",
    )
    group.add_argument(
        "--firmware",
        nargs="?",
        const="",
        metavar="FILE|FOLDER",
        help="ArduCopter SITL binary (./waf configure --board sitl && ./waf copter), or a PX4 SITL folder "
        "(bin/px4 and etc/: PX4-Autopilot's build/px4_sitl_default after make px4_sitl_default); "
        "without either, $LQGO_ARDUCOPTER",
    )
    group.add_argument(
        "--firmware-params",
        metavar="FILE",
        help="its default parameters (ArduPilot's Tools/autotest/default_params/copter.parm; default "
        "$LQGO_ARDUCOPTER_PARAMS, else the one copter*.parm beside the binary)",
    )
    group.add_argument(
        "--instance",
        type=int,
        default=0,
        metavar="N",
        help="firmware instance: ArduCopter's ports are 5760/5762 (TCP) and 9002 (UDP) + 10 N; PX4's "
        "(N 0-9) 4560 (TCP), 14540, 14280 and 14030 (UDP) + N (default %(default)s)",
    )
    group.add_argument(
        "--physics-rate",
        type=positive,
        default=None,
        metavar="HZ",
        help=f"physics steps per second, a multiple of 60: ArduCopter one per servo frame, at least "
        f"{MIN_PHYSICS_RATE_HZ:g} (default {DEFAULT_PHYSICS_RATE_HZ:g}, ArduPilot's SIM_RATE_HZ); PX4 one "
        f"per HIL_SENSOR, at least {PX4_MIN_PHYSICS_RATE_HZ:g} (default {PX4_PHYSICS_RATE_HZ:g})",
    )
    group.add_argument(
        "--firmware-dir",
        metavar="DIR",
        help="keep the firmware's working directory here (firmware.log; ArduCopter's eeprom.bin and "
        "DataFlash logs/, PX4's parameters.bson and log/ with its ULog; default: a temporary one, "
        "removed at the end)",
    )
    group.add_argument("--truth-csv", metavar="FILE", help="write the true path here (time_s, x_m, y_m, z_m)")


def is_px4(args: argparse.Namespace) -> bool:
    """Whether --firmware names a folder (PX4's); a file, or none ($LQGO_ARDUCOPTER), is ArduCopter's."""
    return bool(args.firmware) and Path(args.firmware).expanduser().is_dir()


def physics_rate_hz(args: argparse.Namespace) -> float:
    """--physics-rate, or the firmware's default."""
    if args.physics_rate is not None:
        return float(args.physics_rate)
    return PX4_PHYSICS_RATE_HZ if is_px4(args) else DEFAULT_PHYSICS_RATE_HZ


def firmware_problem(args: argparse.Namespace) -> str | None:
    """Why the flags cannot run the firmware in the loop, or None."""
    if args.vehicles != 1:
        return "--firmware flies one vehicle (run one firmware instance per vehicle)"
    if args.serve or args.signing_key:
        return (
            "--serve and --signing-key are the firmware's business with --firmware (its SERIALn, its signing)"
        )
    rate, least = physics_rate_hz(args), PX4_MIN_PHYSICS_RATE_HZ if is_px4(args) else MIN_PHYSICS_RATE_HZ
    if rate < least or abs(rate / 60.0 - round(rate / 60.0)) > 1e-9:
        return f"--physics-rate must be a multiple of 60 Hz and at least {least:g}, got {rate:g}"
    last = PX4_MAX_INSTANCE if is_px4(args) else 99
    if not 0 <= args.instance <= last:
        return f"--instance must be 0-{last}, got {args.instance}"
    return None


def build_loop(args: argparse.Namespace) -> BridgeLoop:
    """The firmware and the physics the flags ask for, not started (rotorpy and fcl load here)."""
    from sim_vehicle.cli import physics_config

    airframe = load_airframe(args.airframe)
    world = load_world(args.world) if args.world else World()
    world = replace(world, robot_radius_m=airframe.vehicle_radius_m(world.robot_radius_m))
    params = replace(airframe.params, robot_radius_m=world.robot_radius_m)
    work_dir = Path(args.firmware_dir) if args.firmware_dir else None
    rate = physics_rate_hz(args)
    if is_px4(args):
        from sim_vehicle.firmware.px4 import Px4Config, Px4Loop, locate_px4, px4_physics

        sim = px4_physics(params, world, physics_config(args), rate)
        px4 = Px4Config(locate_px4(args.firmware), args.instance, rate, work_dir=work_dir, host=args.host)
        return Px4Loop(sim, px4, truth_port=args.port, duration_s=args.duration)
    from sim_vehicle.firmware.arducopter import (
        FirmwareConfig,
        FirmwareLoop,
        firmware_physics,
        locate_firmware,
    )

    sim = firmware_physics(params, world, physics_config(args), rate)
    config = FirmwareConfig(
        files=locate_firmware(args.firmware or None, args.firmware_params),
        instance=args.instance,
        physics_rate_hz=rate,
        work_dir=work_dir,
        host=args.host,
    )
    return FirmwareLoop(sim, config, truth_port=args.port, duration_s=args.duration)


def banner(loop: BridgeLoop, args: argparse.Namespace) -> str:
    """Where everything is: the companion's port first."""
    sim, bridge, config = loop.bridge.sim, loop.bridge, loop.config
    truth_host, truth_port = bridge.truth_address
    start_x, start_y = sim.config.start_enu_m
    world = f"{args.world} ({len(sim.world.obstacles)} obstacles)" if args.world else "empty"
    wind = sim.config.wind
    air = (
        "still air"
        if wind.calm
        else f"wind {tuple(wind.mean_enu_mps)} m/s E N U, turbulence {wind.turbulence}"
    )
    lines = _px4_lines(loop) if is_px4(args) else _arducopter_lines(loop)
    return "\n".join(
        [
            *lines[:2],
            f"  ground truth: udp {truth_host}:{truth_port} (component {TRUTH_COMPONENT_ID}, to whoever "
            "sends a HEARTBEAT)",
            f"  vehicle: airframe {sim.config.airframe}, {bridge.frame}, rotors to "
            f"{sim.multirotor.rotor_speed_max:.0f} rad/s, hover thrust {bridge.hover_thrust:.3f}; {air}",
            f"  noise scale {sim.noise_scale:g}, seed {sim.config.seed}; world {world}; landed at "
            f"({start_x:g}, {start_y:g}) m facing {math.degrees(sim.config.start_yaw_rad):g} deg from east",
            f"  firmware working directory {loop.process.work_dir} "
            f"({'kept' if config.work_dir else 'removed at the end'}; its console in {FIRMWARE_LOG_NAME})",
            lines[2],
        ]
    )


def _arducopter_lines(loop: BridgeLoop) -> list[str]:
    sim, config = loop.bridge.sim, loop.config
    return [
        f"sim_vehicle: ArduCopter SITL in the loop ({config.files.binary.name}, "
        f"instance {config.instance}), lock-step: rotorpy's multirotor through its motors at "
        f"{1 / sim.substep_s:.0f} Hz",
        f"  companion / ground station: {config.mavlink_url}  (the firmware's SERIAL0; "
        f"mavproxy.py --master={config.mavlink_url})\n"
        f"  camera: LANDING_TARGET from system 1 component {CAMERA_COMPONENT_ID} into SERIAL1 "
        f"(tcp {config.host}:{config.port(5762)}), routed by the firmware to the companion's link",
        "  the firmware arms about 25 s after boot (its EKF and pre-arm checks); Ctrl-C stops",
    ]


def _px4_lines(loop: BridgeLoop) -> list[str]:
    sim, config, bridge = loop.bridge.sim, loop.config, loop.bridge
    host, port = bridge.simulator_address
    return [
        f"sim_vehicle: PX4 SITL in the loop ({config.files.folder}, instance {config.instance}, "
        f"airframe 10016_none_iris), lock-step: rotorpy's multirotor through its motors, one "
        f"HIL_SENSOR per step at {1 / sim.substep_s:.0f} Hz (simulator_mavlink, tcp {host}:{port})",
        f"  companion: {config.mavlink_url}  (PX4's offboard link; a ground station: udp 18570+N "
        f"-> 14550)\n"
        f"  camera: LANDING_TARGET from system 1 component {CAMERA_COMPONENT_ID} into PX4's "
        f"onboard-payload link (udp {config.host}:{bridge.side.address[1]}), forwarded by PX4 to the "
        "offboard link once the companion has spoken there",
        "  PX4 arms a few seconds after boot (EKF2's tilt and yaw alignment); Ctrl-C stops",
    ]


def run_firmware(args: argparse.Namespace, say_truth_port: Callable[[int], None] | None = None) -> int:
    """``lqgo sim --firmware``; ``say_truth_port``, if given, hears the truth stream's UDP port once
    it is bound (``--port 0 --port-fd FD``: the port the child bound, not one picked for it)."""
    problem = firmware_problem(args)
    if problem is not None:
        print(f"sim_vehicle: cannot start: {problem}", file=sys.stderr)
        return 2
    from sim_vehicle.firmware.arducopter import FirmwareNotFound

    try:
        loop = build_loop(args)
    except (FirmwareNotFound, OSError, ValueError, KeyError) as exc:
        print(f"sim_vehicle: cannot start: {exc}", file=sys.stderr)
        return 2
    if say_truth_port is not None and loop.bridge.truth_address is not None:
        say_truth_port(loop.bridge.truth_address[1])
    try:
        loop.start()
    except OSError as exc:
        print(f"sim_vehicle: cannot start the firmware: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(banner(loop, args), flush=True)
        while not stop.is_set() and loop.running:
            stop.wait(0.2)
        failed = loop.bridge.failure is not None
        tail = loop.process.log_tail() if failed else ""
        summary = loop.stop()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return report(loop, summary, args, tail)


def report(loop: BridgeLoop, summary: BridgeSummary, args: argparse.Namespace, firmware_tail: str) -> int:
    """Print the outcome, write the summary and the truth; 1 if the firmware failed (exited early or
    never answered), with the end of its console output."""
    clearance = "n/a" if summary.min_clearance_m is None else f"{summary.min_clearance_m:.3f} m"
    print(
        f"sim_vehicle: stopped at t={summary.sim_time_s:.2f} s physics ({summary.wall_time_s:.2f} s wall, "
        f"{summary.physics_frames} frames, {summary.camera_sent} of {summary.camera_frames} camera frames "
        f"sent): {summary.collisions} collisions, min clearance {clearance}; firmware {summary.firmware}",
        flush=True,
    )
    if args.summary_json:
        summary.write(args.summary_json)
        print(f"sim_vehicle: summary written to {args.summary_json}", flush=True)
    if args.truth_csv:
        loop.bridge.truth.write_csv(args.truth_csv)
        print(f"sim_vehicle: truth written to {args.truth_csv}", flush=True)
    if summary.failure is not None:
        print(f"sim_vehicle: {summary.failure}; its last lines:\n{firmware_tail}", file=sys.stderr)
        return 1
    return 0
