"""What every physics backend shares: the camera period made of sub-steps, the clock, the seeded
noise streams, the floor's contact state and the true collision count.

A backend subclasses :class:`SteppedPhysics` and supplies ``state`` (the paper's 13-D x),
``wind_enu_mps`` (the true wind of the last sub-step), ``_substep(command)`` (one integration
sub-step, ending with ``_check_collision``), ``_noisy_observation(x, components)`` and
``_set_motion_noise(noise_scale)``; ``_command(u)`` turns the input into what its integrator
takes (u itself unless overridden).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from companion.models import quadrotor as quad
from companion.models.quadrotor import QuadrotorParams
from mission.world import World
from sim_vehicle.config import PhysicsConfig
from sim_vehicle.physics.collision import CollisionWorld
from sim_vehicle.physics.samples import CameraSample, CollisionEvent, ImuSample, PeriodResult, TruthSample

Array = np.ndarray


def rk4_step(f: Callable[[Array, Any], Array], x: Array, u: Any, dt_s: float) -> Array:
    """One classical Runge-Kutta step of x' = f(x, u) with u held constant."""
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt_s * k1, u)
    k3 = f(x + 0.5 * dt_s * k2, u)
    k4 = f(x + dt_s * k3, u)
    return x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def period_in_substeps(rate_hz: float, substep_hz: float, name: str) -> int:
    """How many sub-steps one sample period of ``rate_hz`` is; it must divide the physics rate."""
    ratio = substep_hz / rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"{name} ({rate_hz} Hz) must divide the physics rate ({substep_hz} Hz)")
    return int(round(ratio))


@dataclass
class Floor:
    """Floor contact: landed, and the spot (x, y) and level attitude a landed vehicle keeps
    (``rest_attitude`` in the backend's own attitude form: axis-angle or quaternion)."""

    landed: bool = True
    spot_xy: Array = field(default_factory=lambda: np.zeros(2))
    rest_attitude: Array = field(default_factory=lambda: np.zeros(3))


class SteppedPhysics(ABC):
    """The camera period, the clock, the noise streams and the collision bookkeeping."""

    params: QuadrotorParams
    world: World
    config: PhysicsConfig
    _floor: Floor

    def _init_stepping(
        self, params: QuadrotorParams | None, world: World | None, config: PhysicsConfig | None
    ) -> None:
        self.params = params or QuadrotorParams()
        self.world = world or World()
        self.config = config or PhysicsConfig()
        if self.config.substeps_per_period < 1:
            raise ValueError(f"substeps_per_period must be >= 1, got {self.config.substeps_per_period}")
        self.camera_period_s = 1.0 / self.params.camera_rate_hz
        self.substep_s = self.camera_period_s / self.config.substeps_per_period
        substep_hz = self.params.camera_rate_hz * self.config.substeps_per_period
        self._imu_every = period_in_substeps(self.params.imu_rate_hz, substep_hz, "imu_rate_hz")
        # motion, sensor and wind noise and the moving obstacles' true offsets: independent streams
        # of one seed (the wind's is sim_vehicle.physics.wind.wind_seed_sequence)
        streams = np.random.SeedSequence(self.config.seed).spawn(4)
        motion_seed, sensor_seed, self._wind_seed, obstacle_seed = streams
        self._collisions = CollisionWorld(self.world, obstacle_seed)
        self._motion_rng = np.random.default_rng(motion_seed)
        self._sensor_rng = np.random.default_rng(sensor_seed)
        self.substep_index = 0
        self.collision_count = 0
        self.min_clearance_m = float("inf")
        self.in_collision = False

    @property
    def time_s(self) -> float:
        """Simulated time since boot (s)."""
        return self.substep_index * self.substep_s

    @property
    def time_boot_ms(self) -> int:
        """Sim time in whole milliseconds, as MAVLink's time_boot_ms: floor(round(t us) / 1000)."""
        return int(round(self.time_s * 1e6)) // 1000

    @property
    def landed(self) -> bool:
        """True while the vehicle rests on the floor (z = 0, thrust not lifting it)."""
        return self._floor.landed

    @property
    @abstractmethod
    def state(self) -> Array:
        """The true state as the paper's 13-D x = [p, v, r, w, phi] (world ENU, body FLU)."""

    @property
    @abstractmethod
    def wind_enu_mps(self) -> Array:
        """The true wind at the vehicle during the last sub-step (world ENU, m/s)."""

    @property
    def noise_scale(self) -> float:
        return self._noise_scale

    @noise_scale.setter
    def noise_scale(self, value: float) -> None:
        """Motion and sensor noise, times the realistic level (settable in flight: SIM_NOISE_SCALE)."""
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"noise_scale must be finite and >= 0, got {value}")
        self._noise_scale = float(value)
        self._sensor_std = self.params.sensor_sigma(value)
        self._set_motion_noise(self._noise_scale)

    def step_period(self, u: Array) -> PeriodResult:
        """Advance one camera period with the input u = [w* (FLU rad/s), phi* (N)] held constant."""
        u = np.asarray(u, dtype=float)
        if u.shape != (quad.N_INPUT,) or not np.all(np.isfinite(u)):
            raise ValueError(f"u must be 4 finite numbers [w*, phi*], got {u!r}")
        command = self._command(u)
        imu: list[ImuSample] = []
        truth: list[TruthSample] = []
        collisions: list[CollisionEvent] = []
        for _ in range(self.config.substeps_per_period):
            event = self._substep(command)
            if event is not None:
                collisions.append(event)
            if self.substep_index % self._imu_every == 0:
                x = self.state
                imu.append(self._sample_imu(x))
                truth.append(TruthSample(self.time_s, x, self.wind_enu_mps))
        return PeriodResult(tuple(imu), self._sample_camera(self.state), tuple(truth), tuple(collisions))

    def _check_collision(self, position: Array) -> CollisionEvent | None:
        """Query the true collision at ``position`` (after a sub-step): an event on entering contact."""
        contact = self._collisions.query(position, self.time_s)
        self.min_clearance_m = min(self.min_clearance_m, contact.clearance_m)
        entered = contact.in_collision and not self.in_collision
        self.in_collision = contact.in_collision
        if not entered:
            return None
        self.collision_count += 1
        return CollisionEvent(self.collision_count, self.time_s, np.array(position, dtype=float))

    def _noise(self, z: Array, components: np.ndarray) -> Array:
        """Sensor noise drawn for, and added to, ``components`` of the observation z only."""
        z[components] += self._sensor_std[components] * self._sensor_rng.standard_normal(len(components))
        return z

    def _sample_imu(self, x: Array) -> ImuSample:
        z = self._noisy_observation(x, quad.IMU_COMPONENTS)
        return ImuSample(
            self.time_s,
            accel_flu_mps2=z[quad.Z_A],
            gyro_flu_radps=z[quad.Z_G],
            mag_flu_gauss=z[quad.Z_D],
            altitude_m=float(z[quad.Z_ETA]),
        )

    def _sample_camera(self, x: Array) -> CameraSample:
        z = self._noisy_observation(x, quad.CAMERA_COMPONENTS)
        return CameraSample(self.time_s, b=z[quad.Z_B], rho_rad=float(z[quad.Z_RHO]))

    # ----- what a backend supplies ----------------------------------------------------------
    def _command(self, u: Array) -> Any:
        return u

    @abstractmethod
    def _substep(self, command: Any) -> CollisionEvent | None:
        """One integration sub-step under ``command``; the collision entered, if any."""

    @abstractmethod
    def _noisy_observation(self, x: Array, components: np.ndarray) -> Array:
        """h(x) (13,) as this backend's sensors read it, with noise on ``components`` (:meth:`_noise`)."""

    @abstractmethod
    def _set_motion_noise(self, noise_scale: float) -> None:
        """Derive the per-sub-step motion noise of ``noise_scale``."""
