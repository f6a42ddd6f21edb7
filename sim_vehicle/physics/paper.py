"""The simulated quadrotor: true state, RK4 integration of the paper's f, floor, noise, sensors.

Everything here is in the paper's frames (world x east, y north, z up; body x forward, y left,
z up; SI units) and needs no sockets, so a batch runner can step it in-process:

    sim = QuadrotorSim(QuadrotorParams(), World(), PhysicsConfig(noise_scale=1.0, seed=7))
    period = sim.step_period(u) # u = [w* (3, FLU rad/s), phi* (N)], held for one camera period
    period.imu, period.camera   # noisy measurements of Section V-B-2 taken during that frame

One camera period (1/30 s) is made of ``substeps_per_period`` RK4 sub-steps
(8 -> 240 Hz). Per sub-step (Section V-B-2 dynamics, Eq. 14 noise model):

    w <- wind at p                            sim_vehicle.physics.wind.WindField (mean + Dryden)
    x <- RK4(f, x, u, dt), w held             f = companion.models.quadrotor.dynamics: drag on v - w
    x <- x + sqrt(M dt) n,  n ~ N(0, I)       motion noise, M = params.M(noise_scale)
    r <- r (1 - 2 pi / |r|) if |r| > pi       the same rotation, kept in the ball |r| <= pi, where
                                              the exact kinematics r' = J_r(r)^-1 w are regular
    floor contact                             p_z >= 0; a landed vehicle neither slides nor tips
    collision query                           fcl, counted on entry into contact

Sensors sample z = h(x) + sensor_sigma * n (h = companion.models.quadrotor.observe): the IMU
part (a, d, g, eta) at params.imu_rate_hz, the camera part (b, rho) at params.camera_rate_hz.
The accelerometer reads the drag of the airspeed v - w (w: the last sub-step's wind), except on the
floor, where friction holds the vehicle against the wind and the accelerometer reads the floor's
reaction to the weight (+g up: ``companion.models.quadrotor.resting_accelerometer``), as a real
one. In still air (the default WindConfig) no wind is passed at all, so flights are those of the
paper's model (off the floor) exactly; the wind draws from a seed stream of its own
(``wind_seed_sequence``), so turning it on changes no motion or sensor noise.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray

from companion.models import quadrotor as quad
from companion.models.quadrotor import QuadrotorParams
from mission.world import World
from sim_vehicle.config import PhysicsConfig
from sim_vehicle.physics.samples import CollisionEvent
from sim_vehicle.physics.stepping import Floor, SteppedPhysics, rk4_step
from sim_vehicle.physics.wind import WindField

Array = np.ndarray
_PI2 = math.pi * math.pi


def level_attitude(r: Array) -> Array:
    """The axis-angle of the level attitude with the heading of r (rotation about world z)."""
    return np.array([0.0, 0.0, quad.yaw_of(r)])


class QuadrotorSim(SteppedPhysics):
    """The paper's quadrotor with motion and sensor noise, a floor and true collision detection."""

    def __init__(
        self,
        params: QuadrotorParams | None = None,
        world: World | None = None,
        config: PhysicsConfig | None = None,
    ) -> None:
        self._init_stepping(params, world, config)
        self._f = functools.partial(quad.dynamics, params=self.params)  # the model itself (~3 us a call)
        self._wind_field = (
            None if self.config.wind.calm else WindField(self.config.wind, self._wind_seed, self.substep_s)
        )
        self._wind: Array | None = None  # the wind of the last sub-step (None: still air)
        self.noise_scale = self.config.noise_scale
        self._x = self._initial_state()
        self._floor = Floor(self._x[2] <= 0.0, self._x[0:2].copy(), level_attitude(self._x[quad.R]))

    def _initial_state(self) -> Array:
        if self.config.initial_state is not None:
            x = np.array(self.config.initial_state, dtype=float)
            if x.shape != (quad.N_STATE,) or not np.all(np.isfinite(x)) or x[2] < 0:
                raise ValueError("initial_state must be 13 finite numbers with p_z >= 0")
            return x
        x = np.zeros(quad.N_STATE)
        x[0:2] = self.config.start_enu_m
        x[quad.R] = [0.0, 0.0, math.remainder(self.config.start_yaw_rad, 2.0 * math.pi)]  # in the ball
        return x

    def _set_motion_noise(self, noise_scale: float) -> None:
        self._motion_std = np.sqrt(np.diag(self.params.M(noise_scale)) * self.substep_s)

    @property
    def state(self) -> Array:
        """A copy of the true 13-D state x = [p, v, r, w, phi] (paper frame)."""
        return self._x.copy()

    @property
    def wind_enu_mps(self) -> Array:
        """The true wind at the vehicle during the last sub-step (world ENU, m/s; zeros in still air)."""
        return np.zeros(3) if self._wind is None else self._wind.copy()

    def _substep(self, u: Array) -> CollisionEvent | None:
        if self._wind_field is None:
            f = self._f
        else:
            self._wind = wind = self._wind_field.velocity_enu_mps(self.time_s, self._x[quad.P])
            f = functools.partial(quad.dynamics, params=self.params, wind_enu_mps=wind)
        x = rk4_step(f, self._x, u, self.substep_s)
        x += self._motion_std * self._motion_rng.standard_normal(quad.N_STATE)
        if float(x[6] * x[6] + x[7] * x[7] + x[8] * x[8]) > _PI2:  # |r| > pi: the same rotation in the ball
            x[quad.R] = quad.wrap_axis_angle(x[quad.R])[0]
        self._x = self._apply_floor(x)
        self.substep_index += 1
        return self._check_collision(self._x[quad.P])

    def _apply_floor(self, x: Array) -> Array:
        """Keep p_z >= 0. On the floor with no net lift, the vehicle rests: level, still, in place.

        A resting vehicle stays put whatever the motion noise; it lifts off only when its thrust's
        vertical component exceeds its weight.
        """
        if x[2] > 0.0 and not self._floor.landed:
            return x
        lift_n = quad.rotation(x[quad.R])[2, 2] * x[quad.PHI] - self.params.hover_thrust_n
        if lift_n > 0.0:  # taking off: only the downward motion is stopped
            x[2], x[5] = max(x[2], 0.0), max(x[5], 0.0)
            self._floor.landed = False
            return x
        if not self._floor.landed:
            self._floor = Floor(True, x[0:2].copy(), level_attitude(x[quad.R]))
        x[0:2] = self._floor.spot_xy
        x[2] = 0.0
        x[quad.V] = 0.0
        x[quad.R] = self._floor.rest_attitude
        x[quad.W] = 0.0
        return x

    def _noisy_observation(self, x: Array, components: NDArray[np.int_]) -> Array:
        """h(x) (13,) with sensor noise drawn for, and added to, ``components`` only; resting on the
        floor, the accelerometer reads the floor's reaction (+g up), as a real IMU on the pad."""
        wind = None if self._floor.landed else self._wind  # on the floor, friction holds it in the wind
        h = quad.observe(x, self.params, wind)
        if self._floor.landed:
            h[quad.Z_A] = quad.resting_accelerometer(x, self.params)
        return self._noise(h, components)
