"""The simulated vehicle's configuration: physics (backend, airframe, noise, start, wind) and the server.

Light on purpose (dataclasses only, no physics or collision library), so ``lqgo sim --help`` can
show the defaults without loading a simulator, and the physics flags that ``lqgo sim``, ``lqgo fly``,
``lqgo sweep`` and ``lqgo batch`` share (:func:`add_physics_arguments`) are defined with them.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from typing import Any

from companion.argtypes import finite
from companion.mavlink.autopilots import DIALECTS
from companion.models.airframe import DEFAULT_AIRFRAME, add_airframe_argument

PHYSICS_BACKENDS = ("paper", "rotorpy")
TURBULENCE_LEVELS = ("none", "light", "moderate", "severe")


@dataclass(frozen=True)
class WindConfig:
    """The air mass: a mean wind (world ENU, m/s: x east, y north, z up) and Dryden gusts on it."""

    mean_enu_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence: str = "none"  # one of TURBULENCE_LEVELS

    def __post_init__(self) -> None:
        if self.turbulence not in TURBULENCE_LEVELS:
            raise ValueError(
                f"turbulence must be one of {', '.join(TURBULENCE_LEVELS)}, got {self.turbulence!r}"
            )
        if len(self.mean_enu_mps) != 3:
            raise ValueError(f"mean wind needs 3 components (E N U, m/s), got {self.mean_enu_mps!r}")

    @property
    def calm(self) -> bool:
        return not any(self.mean_enu_mps) and self.turbulence == "none"


def run_conditions(
    backend: str, airframe_name: str, wind: WindConfig, start_yaw_rad: float = 0.0
) -> dict[str, Any]:
    """What a run flew in, as the flight summaries state it (``lqgo fly --json``, ``lqgo batch``):
    the physics backend, the airframe's name, the mean wind (ENU, m/s), the turbulence level and
    the start heading (``yaw_deg``, degrees counter-clockwise from east, as ``--yaw`` gave it)."""
    return {
        "physics": backend,
        "airframe": airframe_name,
        "wind_enu_mps": [float(c) for c in wind.mean_enu_mps],
        "turbulence": wind.turbulence,
        "yaw_deg": yaw_degrees(start_yaw_rad),
    }


def yaw_degrees(yaw_rad: float) -> float:
    """A start heading in degrees, rounded to 1e-9 (so ``--yaw 179`` reads back as 179.0)."""
    return round(math.degrees(yaw_rad), 9) + 0.0  # + 0.0: no -0.0


@dataclass(frozen=True)
class AirframeScales:
    """How far the simulated vehicle is off its airframe file, which the companion flies with
    (``lqgo batch`` / ``lqgo campaign`` ``--mass-scale``, ``--drag-scale``, ``--rate-scale``):
    mass (and inertia), drag and body-rate response times these; applied by
    :mod:`sim_vehicle.airframe_scales`."""

    mass_scale: float = 1.0
    drag_scale: float = 1.0
    rate_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("mass_scale", "drag_scale", "rate_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")


@dataclass(frozen=True)
class PhysicsConfig:
    """Integration, noise and start configuration of one simulated run.

    ``substeps_per_period`` RK4 sub-steps make one camera period (1 / camera_rate_hz); the
    default 8 gives 240 Hz physics. The vehicle starts landed at ``start_enu_m`` (z = 0) with
    heading ``start_yaw_rad`` (counter-clockwise from east, any value: ``--yaw`` in degrees) unless
    ``initial_state`` (13,) is given.
    ``airframe`` names the airframe file (a shipped name or a path, :mod:`companion.models.airframe`)
    the vehicle's parameters come from; the rotorpy backend flies its ``[rotorpy]`` section.
    """

    substeps_per_period: int = 8
    noise_scale: float = 1.0
    seed: int = 0
    start_enu_m: tuple[float, float] = (1.0, 1.0)
    start_yaw_rad: float = 0.0
    initial_state: tuple[float, ...] | None = None
    backend: str = "paper"  # one of PHYSICS_BACKENDS
    wind: WindConfig = field(default_factory=WindConfig)
    airframe: str = DEFAULT_AIRFRAME
    airframe_scales: AirframeScales = field(default_factory=AirframeScales)  # the vehicle vs its file


# A fleet's vehicle k flies the seed ``seed + FLEET_SEED_STRIDE * (k - 1)``: per-vehicle noise, one
# number for the fleet (lqgo sim --vehicles, and fleets flown in process)
FLEET_SEED_STRIDE = 1000


@dataclass(frozen=True)
class ServerConfig:
    """Where the vehicle listens and how its frames are clocked.

    ``duration_s`` stops the run after that much simulated time (None: until stopped).
    ``signing_key`` (32 bytes): sign every frame sent, accept only frames signed with it
    (unsigned HEARTBEATs excepted, see :data:`sim_vehicle.server.UNSIGNED_ALLOWED`).
    """

    host: str = "127.0.0.1"
    port: int = 14560
    system_id: int = 1  # the vehicle's MAVLink system (a fleet's vehicle k is system k)
    lockstep: bool = False
    # lock-step: step a frame nobody answered after this much wall time (s); None: wait for the
    # answer, repeating the frame (sim_vehicle.clock.LockstepGate)
    lockstep_wait_s: float | None = None
    peer_timeout_s: float = 5.0
    duration_s: float | None = None
    signing_key: bytes | None = field(default=None, repr=False)
    # more connections beside the UDP port (``--serve URL``, companion.mavlink.transport): udpout to
    # a companion that listens, a TCP server, a UART; the vehicle streams to each of them
    serve: tuple[str, ...] = ()
    autopilot: str = "px4"  # the personality (sim_vehicle.personality): "px4" or "ardupilot"
    # a constant error of the vehicle's own estimate that its reported covariance does not show
    # (world ENU, m; ``--estimate-bias``): sim_vehicle.estimator
    estimate_bias_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def add_autopilot_argument(parser: argparse._ActionsContainer) -> None:
    """--autopilot: the simulated vehicle's personality (`lqgo sim`, and `lqgo fly`, which passes it
    to the simulator and the companion)."""
    parser.add_argument(
        "--autopilot",
        choices=tuple(DIALECTS),
        default=ServerConfig().autopilot,
        help="speak and behave as PX4 (OFFBOARD) or as ArduCopter (GUIDED_NOGPS): HEARTBEAT, modes, "
        "parameters, failsafes (docs/wire-protocol.md; default %(default)s)",
    )


def add_estimate_bias_argument(parser: argparse._ActionsContainer) -> None:
    """--estimate-bias: make the vehicle's own estimate (its ODOMETRY, its automatic modes) lie
    (`lqgo sim`, `lqgo fly`)."""
    parser.add_argument(
        "--estimate-bias",
        type=float,
        nargs=3,
        default=ServerConfig().estimate_bias_enu_m,
        metavar=("E", "N", "U"),
        help="a constant error of the vehicle's own estimate (m east, north, up) that the covariance "
        "it reports in ODOMETRY does not show, to see what a lying estimator costs (default: none)",
    )


def add_physics_arguments(parser: argparse._ActionsContainer, yaw_aliases: tuple[str, ...] = ()) -> None:
    """--physics, --airframe, --wind, --turbulence and --yaw: shared by `lqgo sim`, `lqgo fly`, `lqgo
    sweep` and `lqgo batch`; ``yaw_aliases``: more names for --yaw (`lqgo sim`'s --start-yaw)."""
    physics, wind = PhysicsConfig(), WindConfig()
    parser.add_argument(
        "--physics",
        choices=PHYSICS_BACKENDS,
        default=physics.backend,
        help="physics backend: the paper's model, or rotorpy's multirotor (default %(default)s)",
    )
    add_airframe_argument(parser)
    parser.add_argument(
        "--wind",
        type=float,
        nargs=3,
        default=wind.mean_enu_mps,
        metavar=("E", "N", "U"),
        help="mean wind, m/s towards east, north, up (paper frame; default 0 0 0)",
    )
    parser.add_argument(
        "--turbulence",
        choices=TURBULENCE_LEVELS,
        default=wind.turbulence,
        help="Dryden gusts on the mean wind, seeded by --seed (default %(default)s)",
    )
    parser.add_argument(
        "--yaw",
        *yaw_aliases,
        dest="yaw",
        type=finite,
        default=math.degrees(physics.start_yaw_rad),
        metavar="DEG",
        help="the simulated vehicle's start heading, degrees counter-clockwise from east (the paper "
        "frame's x); the companion flies from whatever heading it starts at (default %(default)g)",
    )


def start_yaw_rad(args: argparse.Namespace) -> float:
    """The start heading (rad) the --yaw flag asks for."""
    return math.radians(args.yaw)


def wind_config(args: argparse.Namespace) -> WindConfig:
    """The air mass the --wind and --turbulence flags ask for."""
    return WindConfig(mean_enu_mps=tuple(args.wind), turbulence=args.turbulence)
