"""Physics backends of the simulated vehicle, behind one interface (:class:`Physics`).

* ``paper`` (:class:`~sim_vehicle.physics.paper.QuadrotorSim`): the paper's 13-state model, the
  same f the companion linearizes: no model error, for reproducing the paper;
* ``rotorpy`` (:mod:`sim_vehicle.physics.rotorpy_backend`): rotorpy's multirotor with rotor drag,
  induced inflow, parasitic drag and motor lag, an independent model the companion does not share.

Every backend takes the paper's input u = [w* (body FLU, rad/s), phi* (N)] for one camera
period, and returns the period's sensor samples, truth and collisions
(:class:`~sim_vehicle.physics.samples.PeriodResult`); its ``state`` is always the paper's 13-D
state, so the autopilot and the ground truth read every backend alike.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import numpy as np

from companion.models.airframe import load_airframe
from companion.models.quadrotor import QuadrotorParams
from mission.world import World
from sim_vehicle.airframe_scales import scaled_params, scaled_rotorpy
from sim_vehicle.config import PHYSICS_BACKENDS, PhysicsConfig
from sim_vehicle.physics.paper import QuadrotorSim
from sim_vehicle.physics.samples import CameraSample, CollisionEvent, ImuSample, PeriodResult, TruthSample

__all__ = [
    "CameraSample",
    "CollisionEvent",
    "ImuSample",
    "PeriodResult",
    "Physics",
    "PhysicsConfig",
    "QuadrotorSim",
    "TruthSample",
    "make_physics",
]


class Physics(Protocol):
    """What the server, the autopilot and the in-process loop read of a physics backend."""

    params: QuadrotorParams
    world: World
    config: PhysicsConfig
    camera_period_s: float  # one step_period (1 / camera rate)
    substep_s: float  # the integration step
    collision_count: int
    min_clearance_m: float  # robot surface to nearest obstacle surface so far (m; inf: no obstacles)
    noise_scale: float  # settable (SIM_NOISE_SCALE)

    @property
    def wind_enu_mps(self) -> np.ndarray:
        """The true wind at the vehicle now (world ENU, m/s)."""
        ...

    @property
    def state(self) -> np.ndarray:
        """The true state as the paper's 13-D x = [p, v, r, w, phi] (world ENU, body FLU)."""
        ...

    @property
    def time_s(self) -> float: ...

    @property
    def time_boot_ms(self) -> int: ...

    @property
    def landed(self) -> bool: ...

    def step_period(self, u: np.ndarray) -> PeriodResult:
        """Advance one camera period with u = [w* (FLU rad/s), phi* (N)] held."""
        ...


def make_physics(params: QuadrotorParams, world: World, config: PhysicsConfig) -> Physics:
    """The backend ``config.backend`` names, for the vehicle ``params`` in ``world``, that much
    off them as ``config.airframe_scales`` says (:mod:`sim_vehicle.airframe_scales`; the
    backend's ``params`` are then the vehicle's, not the file's)."""
    error = config.airframe_scales
    if config.backend == "paper":
        return QuadrotorSim(scaled_params(params, error), world, config)
    if config.backend == "rotorpy":
        from sim_vehicle.physics.rotorpy_backend import RotorpySim, default_vehicle  # imported only when used

        vehicle = rotorpy_vehicle(config.airframe) or default_vehicle(params)
        return RotorpySim(params, world, config, vehicle=scaled_rotorpy(vehicle, error))
    raise ValueError(f"unknown physics backend {config.backend!r}; known: {', '.join(PHYSICS_BACKENDS)}")


def rotorpy_vehicle(airframe: str) -> dict[str, Any] | None:
    """rotorpy's quad_params for the [rotorpy] section of ``airframe`` (None: the backend's default)."""
    section = load_airframe(airframe).rotorpy
    if section is None:
        return None
    return section.quad_params(importlib.import_module(section.module).quad_params)
