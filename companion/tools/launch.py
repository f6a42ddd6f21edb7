"""The command lines the harnesses start, as typed arguments: ``lqgo companion``
(:class:`CompanionArgs`, parsed by companion/cli/companion.py) and ``lqgo sim`` (:class:`SimArgs`,
parsed by sim_vehicle/cli.py with sim_vehicle/config.py's physics flags and
sim_vehicle/firmware/cli.py's firmware flags). Each one's ``to_argv()`` spells its flags, so the
end-to-end harness (:mod:`companion.tools.harness`) and the fleet's
(:mod:`companion.tools.fleet_harness`) build no argv by hand and patch none afterwards: a field
left None is a flag not given (the command's own default). tests/test_launch.py parses each argv
back with the command's own parser."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path


def lqgo_command(*args: str) -> list[str]:
    """``lqgo ARGS...`` with this interpreter."""
    return [sys.executable, "-m", "companion.cli", *args]


def _flag(name: str, *values: object) -> list[str]:
    """``name`` and its values, or nothing when the (first) value is None."""
    return [] if not values or values[0] is None else [name, *(str(v) for v in values)]


@dataclass(frozen=True)
class CompanionArgs:
    """``lqgo companion``'s flags as the harnesses give them: the vehicle's map from ``world`` or,
    with ``world_from_mission`` (a demo's), the first mission's; ``extra``: more flags, as given."""

    world: Path | None  # the vehicle's own map; None with world_from_mission
    vehicle_port: int | None = None  # udpout to the loopback's port (the project's simulator)
    vehicle: str | None = None  # a MAVLink connection URL (the firmware's own port)
    connect_timeout_s: float | None = None
    origin_enu_m: tuple[float, float, float] | None = None
    vehicle_id: int | None = None
    listen: str | None = None  # Zenoh endpoints
    connect: str | None = None
    constraint: str | None = None
    summary_json: Path | None = None
    tlog: Path | None = None
    airframe: str | None = None
    autopilot: str | None = None
    estimate: str | None = None
    signing_key: Path | None = None
    world_from_mission: bool = False
    extra: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if (self.world is None) != self.world_from_mission:
            raise ValueError("lqgo companion takes its map from --world or --world-from-mission (one)")

    def to_argv(self) -> list[str]:
        origin = () if self.origin_enu_m is None else tuple(f"{c:g}" for c in self.origin_enu_m)
        timeout = None if self.connect_timeout_s is None else f"{self.connect_timeout_s:g}"
        return lqgo_command(
            "companion",
            *_flag("--vehicle-port", self.vehicle_port),
            *_flag("--vehicle", self.vehicle),
            *_flag("--connect-timeout", timeout),
            *(["--origin", *origin] if origin else []),
            *_flag("--vehicle-id", self.vehicle_id),
            *_flag("--listen", self.listen),
            *_flag("--connect", self.connect),
            *_flag("--constraint", self.constraint),
            *_flag("--summary-json", self.summary_json),
            *_flag("--tlog", self.tlog),
            *_flag("--airframe", self.airframe),
            *_flag("--autopilot", self.autopilot),
            *_flag("--estimate", self.estimate),
            *_flag("--world", self.world),
            *(["--world-from-mission"] if self.world_from_mission else []),
            *_flag("--signing-key", self.signing_key),
            *self.extra,
        )


@dataclass(frozen=True)
class SimFirmware:
    """``lqgo sim --firmware``: the firmware (PX4's folder or ArduCopter's binary, with its default
    parameters), its instance, its working directory and where the bridge writes the truth."""

    firmware: Path
    instance: int
    firmware_dir: Path | None  # None: a temporary one, removed when it stops
    truth_csv: Path
    firmware_params: Path | None = None  # ArduCopter's; PX4's folder has its own

    def to_argv(self) -> list[str]:
        return [
            *_flag("--firmware", self.firmware),
            *_flag("--firmware-params", self.firmware_params),
            *_flag("--instance", self.instance),
            *_flag("--firmware-dir", self.firmware_dir),
            *_flag("--truth-csv", self.truth_csv),
        ]


@dataclass(frozen=True)
class SimArgs:
    """``lqgo sim``'s flags as the harnesses give them: one vehicle per start (x, y), or
    ``vehicles`` of them; ``extra``: more flags, as given."""

    world: Path | None = None
    port: int | None = None  # 0: it binds a free one (and says which on port_fd)
    port_fd: int | None = None  # a pipe's file descriptor for its port (processes.start_saying_port)
    starts: tuple[tuple[float, float], ...] = ()
    noise_scale: float | None = None
    seed: int | None = None
    summary_json: Path | None = None
    airframe: str | None = None
    yaw_deg: float | None = None
    vehicles: int | None = None
    wind_enu_mps: tuple[float, float, float] | None = None
    turbulence: str | None = None
    physics: str | None = None
    autopilot: str | None = None
    estimate_bias_enu_m: tuple[float, float, float] | None = None
    lockstep: bool = False
    signing_key: Path | None = None
    firmware: SimFirmware | None = None
    extra: tuple[str, ...] = ()

    def to_argv(self) -> list[str]:
        noise = None if self.noise_scale is None else f"{self.noise_scale:g}"
        yaw = None if self.yaw_deg is None else repr(float(self.yaw_deg))
        wind = () if self.wind_enu_mps is None else tuple(repr(float(c)) for c in self.wind_enu_mps)
        bias = (
            ()
            if self.estimate_bias_enu_m is None
            else tuple(repr(float(c)) for c in self.estimate_bias_enu_m)
        )
        return lqgo_command(
            "sim",
            *_flag("--world", self.world),
            *_flag("--vehicles", self.vehicles),
            *_flag("--port", self.port),
            *_flag("--port-fd", self.port_fd),
            *_flag("--noise-scale", noise),
            *_flag("--seed", self.seed),
            *(arg for x, y in self.starts for arg in ("--start", f"{x:g}", f"{y:g}")),
            *_flag("--summary-json", self.summary_json),
            *_flag("--airframe", self.airframe),
            *(["--wind", *wind] if wind else []),
            *_flag("--turbulence", self.turbulence),
            *_flag("--yaw", yaw),
            *(self.firmware.to_argv() if self.firmware is not None else []),
            *_flag("--physics", self.physics),
            *_flag("--autopilot", self.autopilot),
            *(["--estimate-bias", *bias] if bias else []),
            *(["--lockstep"] if self.lockstep else []),
            *_flag("--signing-key", self.signing_key),
            *self.extra,
        )
