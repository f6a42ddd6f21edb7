"""A simulated vehicle that is not its airframe file: the companion flies the file, the physics
flies the file with its mass, drag and rate response scaled (:class:`sim_vehicle.config.AirframeScales`).

* ``paper``: the paper's model with ``mass_kg``, ``k_v`` and ``k_w`` scaled;
* ``rotorpy``: the multirotor's ``mass`` and inertia (a payload as heavy, spread as the frame
  is), its drag (parasitic ``c_Dx``, ``c_Dy``, ``c_Dz``, rotor drag ``k_d`` and induced inflow
  ``k_z``) and its rate-loop gain ``k_w`` scaled.

The motors are the file's: a setpoint's full thrust is the same force, so a heavier vehicle
hovers at a larger fraction of it.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Any

from companion.argtypes import finite
from companion.models.quadrotor import QuadrotorParams
from sim_vehicle.config import AirframeScales

ROTORPY_MASS_KEYS = ("mass", "Ixx", "Iyy", "Izz", "Ixy", "Iyz", "Ixz")
ROTORPY_DRAG_KEYS = ("c_Dx", "c_Dy", "c_Dz", "k_d", "k_z")


def scaled_params(params: QuadrotorParams, error: AirframeScales) -> QuadrotorParams:
    """The paper's model of a vehicle ``error`` off ``params``."""
    if error == AirframeScales():
        return params
    return replace(
        params,
        mass_kg=params.mass_kg * error.mass_scale,
        k_v=params.k_v * error.drag_scale,
        k_w=params.k_w * error.rate_scale,
    )


def scaled_rotorpy(vehicle: dict[str, Any], error: AirframeScales) -> dict[str, Any]:
    """rotorpy's ``quad_params`` of a vehicle ``error`` off ``vehicle`` (a new dict)."""
    scaled = dict(vehicle)
    for keys, factor in (
        (ROTORPY_MASS_KEYS, error.mass_scale),
        (ROTORPY_DRAG_KEYS, error.drag_scale),
        (("k_w",), error.rate_scale),
    ):
        for key in keys:
            if key in scaled:
                scaled[key] = float(scaled[key]) * factor
    return scaled


def add_airframe_scale_arguments(parser: argparse._ActionsContainer) -> None:
    """--mass-scale, --drag-scale, --rate-scale: the simulated vehicle that much off its file (the
    companion flies the file)."""
    for name, what in (
        ("mass", "mass and inertia (a payload, another battery)"),
        ("drag", "drag (rotor drag, inflow, parasitic)"),
        ("rate", "body-rate response (the rate loop's gain)"),
    ):
        parser.add_argument(
            f"--{name}-scale",
            type=finite,
            default=1.0,
            metavar="F",
            help=f"the simulated vehicle's {what} is F times its airframe file's, which the companion "
            "flies with (default %(default)g)",
        )


def airframe_scales_from(args: argparse.Namespace) -> AirframeScales:
    """The error the --mass-scale, --drag-scale and --rate-scale flags ask for."""
    return AirframeScales(args.mass_scale, args.drag_scale, args.rate_scale)
