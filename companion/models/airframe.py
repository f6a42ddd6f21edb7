"""Airframes: one vehicle's model parameters, read from a TOML file (``docs/airframes.md``).

The companion's model of the vehicle, :class:`~companion.models.quadrotor.QuadrotorParams` (mass,
drag k_v, rate constant k_w, thrust constant k_phi, limits, size, camera, Earth field, noise and
sensor rates, as in the paper's dynamics ``v' = [0 0 -g] + (exp([r]) [0 0 phi] - k_v v) / m``,
``w' = k_w (w* - w)``, ``phi' = k_phi (phi* - phi)``), comes from an airframe file::

    name = "hummingbird"
    description = "rotorpy's AscTec Hummingbird as lqgo sim --physics rotorpy flies it"
    estimate_wind = true      # the companion's default --estimate-wind (false if left out)

    [params]                  # QuadrotorParams' fields, same names and units (in the key names)
    mass_kg = 0.5             # a key left out keeps the paper's value (the `paper` airframe)
    k_v = 0.223

    [rotorpy]                 # optional: the vehicle the simulator's rotorpy backend flies
    vehicle = "hummingbird"   # rotorpy.vehicles.hummingbird_params.quad_params ...
    k_w = 20.0                # ... with these numbers replaced

A bare name (``paper``, ``hummingbird``) is a shipped airframe (``companion/models/airframes/``),
anything else a file path. Loading reports every problem at once (:class:`AirframeError`).

The vehicle is a sphere of radius max(world ``robot_radius_m``, airframe ``robot_radius_m``):
planning inflates the obstacles by it and the simulator checks collisions with it
(:meth:`Airframe.vehicle_radius_m`), so neither a world nor an airframe can make it smaller.
"""

from __future__ import annotations

import argparse
import copy
import difflib
import json
import math
import re
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

from companion import geometry
from companion.models.quadrotor import QuadrotorParams

AIRFRAMES_DIR = Path(__file__).with_name("airframes")
DEFAULT_AIRFRAME = "paper"
TOP_KEYS = ("name", "description", "estimate_wind", "params", "rotorpy")
PARAM_KEYS = tuple(f.name for f in fields(QuadrotorParams))
# What each [params] key is, with its unit: the comment a written airframe file gives it.
PARAM_NOTES: dict[str, str] = {
    "mass_kg": "kg",
    "gravity_mps2": "m/s^2",
    "k_v": "drag, N/(m/s): the force -k_v (v - wind), world frame",
    "k_w": "rate response, 1/s: w' = k_w (w* - w)",
    "k_phi": "thrust response, 1/s: phi' = k_phi (phi* - phi)",
    "max_thrust_n": "N at normalized thrust 1.0 (SET_ATTITUDE_TARGET's thrust mapping)",
    "max_rate_radps": "|w*| limit per axis, rad/s",
    "robot_radius_m": "encapsulating sphere, m (the larger of it and the world's is used)",
    "ball_radius_m": "tracking ball the overhead camera sees, m",
    "camera_position_m": "overhead camera, world x east, y north, z up, m",
    "k_d_gauss": "Earth's magnetic field, world ENU, gauss",
    "motion_noise_density": "M at 1x, per state p(3) v(3) r(3) w(3) phi(1), units^2/s",
    "sensor_std": "per-sample std at 1x, per z: b(2) rho(1) a(3) d(3) g(3) eta(1)",
    "camera_rate_hz": "camera frames per second (the control rate)",
    "imu_rate_hz": "IMU samples per second (a multiple of the camera rate)",
}
_POSITIVE = ("mass_kg", "gravity_mps2", "k_w", "k_phi", "max_thrust_n", "max_rate_radps", "ball_radius_m")
_NON_NEGATIVE = ("k_v", "robot_radius_m", "motion_noise_density", "sensor_std")
_RULES: dict[str, tuple[Callable[[float], bool], str]] = {
    **{key: (lambda v: v > 0.0, "> 0") for key in (*_POSITIVE, "camera_rate_hz", "imu_rate_hz")},
    **{key: (lambda v: v >= 0.0, ">= 0") for key in _NON_NEGATIVE},
}
_DEFAULTS = QuadrotorParams()
_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


class AirframeError(ValueError):
    """An airframe that cannot be used; ``problems`` lists every reason, one line each."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.problems = list(problems)
        listed = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"airframe {source}: {len(self.problems)} problem(s):\n{listed}")


@dataclass(frozen=True)
class RotorpyVehicle:
    """The ``[rotorpy]`` section: rotorpy's ``quad_params`` of ``vehicle``, with ``overrides`` replaced."""

    vehicle: str = "hummingbird"
    overrides: tuple[tuple[str, float], ...] = ()

    @property
    def module(self) -> str:
        """The rotorpy module whose ``quad_params`` dict describes the vehicle."""
        return f"rotorpy.vehicles.{self.vehicle}_params"

    def quad_params(self, base: Mapping[str, Any]) -> dict[str, Any]:
        """A deep copy of rotorpy's dict ``base`` (``<module>.quad_params``) with the overrides;
        an override that is not a key of ``base`` is an :class:`AirframeError`."""
        unknown = [key for key, _ in self.overrides if key not in base]
        if unknown:
            raise AirframeError(
                f"[rotorpy] {self.vehicle}",
                [f"{key}: not a key of {self.module}.quad_params" for key in unknown],
            )
        quad_params = copy.deepcopy(dict(base))
        quad_params.update(self.overrides)
        return quad_params


@dataclass(frozen=True)
class Airframe:
    """A vehicle: its name, a description, the companion's model ``params`` and, optionally, the
    vehicle the simulator's rotorpy backend flies (``rotorpy``). ``source`` is the file read."""

    name: str
    description: str
    params: QuadrotorParams
    rotorpy: RotorpyVehicle | None = None
    source: str = ""
    # Whether the companion estimates the wind by default (``--estimate-wind``): worth it where the
    # drag makes the wind observable (docs/wind.md: on the paper's k_v = 0.15 N/(m/s) the wind's
    # error of ~0.1 m/s is what dead reckoning drifts with when the camera is lost).
    estimate_wind: bool = False

    def vehicle_radius_m(self, world_radius_m: float) -> float:
        """The vehicle's sphere for planning and the collision truth: the larger of the world's
        ``robot_radius_m`` and the airframe's."""
        return geometry.vehicle_radius_m(world_radius_m, self.params.robot_radius_m)


def shipped_airframes() -> tuple[str, ...]:
    """The names of the airframes shipped with the package."""
    return tuple(sorted(p.stem for p in AIRFRAMES_DIR.glob("*.toml")))


def airframe_path(name_or_path: str | Path) -> Path:
    """The file of a shipped airframe's name, else ``name_or_path`` itself as a path."""
    text = str(name_or_path)
    return AIRFRAMES_DIR / f"{text}.toml" if text in shipped_airframes() else Path(text)


def load_airframe(name_or_path: str | Path = DEFAULT_AIRFRAME) -> Airframe:
    """The airframe a shipped name or a TOML file describes; :class:`AirframeError` lists every problem."""
    path = airframe_path(name_or_path)
    try:
        with path.open("rb") as handle:
            data = tomllib.load(handle)
    except OSError as exc:
        shipped = ", ".join(shipped_airframes())
        reason = f"cannot read {path}: {exc.strerror or exc} (a shipped airframe: {shipped}; or a TOML file)"
        raise AirframeError(str(name_or_path), [reason]) from None
    except tomllib.TOMLDecodeError as exc:
        raise AirframeError(str(path), [f"not valid TOML: {exc}"]) from None
    return parse_airframe(data, path)


def parse_airframe(data: Mapping[str, Any], path: Path) -> Airframe:
    """The airframe of a TOML document ``data`` read from ``path`` (its name defaults to the file's)."""
    problems: list[str] = []
    _unknown_keys(data, TOP_KEYS, "", problems)
    name = _string(data, "name", path.stem, problems)
    description = _string(data, "description", "", problems)
    estimate_wind = data.get("estimate_wind", False)
    if not isinstance(estimate_wind, bool):
        problems.append(f"estimate_wind: must be true or false, got {estimate_wind!r}")
    params = _params(_table(data, "params", problems) or {}, problems)
    section = _table(data, "rotorpy", problems)
    rotorpy = None if section is None else _rotorpy(section, problems)
    if problems:
        raise AirframeError(str(path), problems)
    return Airframe(name, description, params, rotorpy, str(path), estimate_wind)


def airframe_toml(
    airframe: Airframe, notes: Mapping[str, str] | None = None, header: Iterable[str] = ()
) -> str:
    """The airframe as a file :func:`load_airframe` reads back: ``header`` lines as comments, then
    every [params] key with its note (``notes[key]`` or :data:`PARAM_NOTES`), then [rotorpy]."""
    notes = {**PARAM_NOTES, **(notes or {})}
    lines = [f"# {line}" if line else "#" for line in header]
    lines += [f"name = {_toml_string(airframe.name)}", f"description = {_toml_string(airframe.description)}"]
    wind = "true" if airframe.estimate_wind else "false"
    lines += [f"estimate_wind = {wind}  # the companion's default --estimate-wind"]
    lines += ["", "[params]"]
    lines += [f"{key} = {_toml_value(getattr(airframe.params, key))}  # {notes[key]}" for key in PARAM_KEYS]
    if airframe.rotorpy is not None:
        lines += ["", "[rotorpy]", f"vehicle = {_toml_string(airframe.rotorpy.vehicle)}"]
        lines += [f"{key} = {_toml_value(value)}" for key, value in airframe.rotorpy.overrides]
    return "\n".join(lines) + "\n"


def add_airframe_argument(parser: argparse._ActionsContainer) -> None:
    """The ``--airframe NAME|FILE`` flag of ``lqgo companion``, ``sim``, ``fly`` and ``batch``."""
    parser.add_argument(
        "--airframe",
        metavar="NAME|FILE",
        default=DEFAULT_AIRFRAME,
        help=f"the vehicle's model parameters: a shipped airframe ({', '.join(shipped_airframes())}) "
        "or a TOML file, see docs/airframes.md (default %(default)s)",
    )


# ----- reading ----------------------------------------------------------------------------------
def _params(table: Mapping[str, Any], problems: list[str]) -> QuadrotorParams:
    _unknown_keys(table, PARAM_KEYS, "params", problems)
    values = {key: _param(key, table[key], problems) for key in PARAM_KEYS if key in table}
    params = QuadrotorParams(**{key: value for key, value in values.items() if value is not None})
    if params.max_thrust_n <= params.hover_thrust_n:
        problems.append(
            f"params.max_thrust_n: {params.max_thrust_n:g} N cannot lift the vehicle "
            f"(hover needs mass_kg * gravity_mps2 = {params.hover_thrust_n:g} N)"
        )
    return params


def _param(key: str, value: Any, problems: list[str]) -> Any:
    """One [params] value in the type of QuadrotorParams' default (float, tuple or array); None if bad."""
    default = getattr(_DEFAULTS, key)
    scalar = isinstance(default, float)
    size = 1 if scalar else len(default)
    if scalar:
        items = [value]
    else:
        items = value if isinstance(value, list) else []
    numbers = [_number(v) for v in items]
    if len(numbers) != size or None in numbers:
        expected = "a number" if scalar else f"an array of {size} numbers"
        problems.append(f"params.{key}: expected {expected}, got {_describe(value)}")
        return None
    ok, rule = _RULES.get(key, (lambda v: True, ""))
    if not all(ok(v) for v in numbers):
        problems.append(f"params.{key}: {value} is out of range (expected {rule})")
        return None
    if scalar:
        return numbers[0]
    return tuple(numbers) if isinstance(default, tuple) else np.array(numbers, dtype=float)


def _rotorpy(table: Mapping[str, Any], problems: list[str]) -> RotorpyVehicle:
    vehicle = table.get("vehicle")
    if not isinstance(vehicle, str) or not _IDENTIFIER.match(vehicle):
        problems.append(
            f'rotorpy.vehicle: expected a rotorpy vehicle such as "hummingbird", got {_describe(vehicle)}'
        )
    overrides = []
    for key, value in table.items():
        if key == "vehicle":
            continue
        number = _number(value)
        if not _IDENTIFIER.match(key) or number is None:
            problems.append(
                f"rotorpy.{key}: expected a number replacing rotorpy's value, got {_describe(value)}"
            )
            continue
        overrides.append((key, number))
    return RotorpyVehicle(vehicle if isinstance(vehicle, str) else "", tuple(overrides))


def _table(data: Mapping[str, Any], key: str, problems: list[str]) -> Mapping[str, Any] | None:
    """The table ``[key]``; None if absent or not a table (a problem then)."""
    value = data.get(key)
    if value is not None and not isinstance(value, dict):
        problems.append(f"{key}: expected a table ([{key}]), got {_describe(value)}")
    return value if isinstance(value, dict) else None


def _string(data: Mapping[str, Any], key: str, default: str, problems: list[str]) -> str:
    value = data.get(key, default)
    if isinstance(value, str):
        return value
    problems.append(f"{key}: expected a string, got {_describe(value)}")
    return default


def _unknown_keys(data: Mapping[str, Any], known: tuple[str, ...], where: str, problems: list[str]) -> None:
    for key in data:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean {close[0]}?)" if close else f" (known: {', '.join(known)})"
            problems.append(f"{where + '.' if where else ''}{key}: unknown key{hint}")


def _number(value: Any) -> float | None:
    """A finite TOML integer or float as a float; None for anything else (booleans too)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def _describe(value: Any) -> str:
    kinds = {bool: "a boolean", str: "a string", list: "an array", dict: "a table", type(None): "nothing"}
    finite = not isinstance(value, float) or math.isfinite(value)
    kind = next(
        (name for t, name in kinds.items() if isinstance(value, t)),
        "a number" if finite else "a non-finite number",
    )
    return f"{kind} ({value!r})" if kind != "nothing" else kind


# ----- writing ----------------------------------------------------------------------------------
def _toml_string(text: str) -> str:
    return json.dumps(text, allow_nan=False)  # a JSON string is a TOML basic string


def _toml_value(value: Any) -> str:
    if isinstance(value, (tuple, list, np.ndarray)):
        return "[" + ", ".join(repr(float(v)) for v in value) + "]"
    return repr(float(value))
