"""The rotorpy backend: rotorpy's multirotor (an independent model) behind the paper backend's interface.

:class:`RotorpySim` steps `rotorpy <https://github.com/spencerfolk/rotorpy>`_'s ``Multirotor`` in
its ``cmd_ctbr`` abstraction (collective thrust and body rates) with aerodynamics on: rotor drag
(H force, k_d), induced inflow (k_z), translational lift (k_h), parasitic drag (c_D) and the
5 ms first-order motor lag (tau_m), all acting on the airspeed v - wind. Its on-board rate loop
is rotorpy's: a P loop on the rate error (gain k_w) through the inertia and the mixer, no
integrator, so with rotor damping it leaves a small steady rate error the paper's model has not.
The companion's f (:mod:`companion.models.quadrotor`) is nowhere used to move the vehicle: the
model error is the point of this backend.

It offers exactly what :class:`~sim_vehicle.physics.paper.QuadrotorSim` offers (the
:class:`~sim_vehicle.physics.Physics` protocol): ``step_period(u)`` with the paper's input
u = [w* (body FLU, rad/s), phi* (N)] held for one camera period of ``config.substeps_per_period``
sub-steps; per sub-step:

    wind  <- WindField.velocity_enu_mps(t, p)            into rotorpy's state (it never updates it)
    cmd   <- clip(rotorpy's rate loop + mixer (w*, phi*))  rotor speeds, held over the sub-step as in its step
    s     <- RK4(rotorpy's state derivative, s, cmd, dt)   20-D rotorpy state, quaternion renormalised
    s     <- s + [0, sqrt(M_v dt) n, 0, sqrt(M_w dt) n]    motion noise as force and torque impulses
    floor contact                                          z >= 0; a landed vehicle neither slides nor tips
    collision query                                        fcl, counted on entry into contact

Sensors are what a real IMU measures: the accelerometer reads the specific force, the
non-gravitational force over the mass in the body frame (rotor thrust, rotor drag, inflow and
parasitic drag, plus the floor's normal force while landed, so it reads +g up at rest); the
gyro the body rates; the magnetometer R^T k_d; the altimeter p_z; the camera b and rho from the
position, exactly as :func:`companion.models.quadrotor.observe`. Noise is
``params.sensor_sigma(noise_scale)`` on the same components as the paper backend.

The motor-speed mode (:meth:`RotorpySim.step_rotor_speeds`) skips the rate loop and the mixer:
one sub-step with the four rotor speeds given (rotorpy's ``cmd_motor_speeds``), the same wind,
motion noise, floor and collisions. The real firmware in the loop flies it that way
(:mod:`sim_vehicle.firmware`: ArduCopter's motor outputs become rotor speeds); the cmd_ctbr path
above is unchanged by it.

Frames: rotorpy's world is ENU (z up) and its body FLU, the paper's; its quaternion is
[x, y, z, w] (scalar last) body -> world. :attr:`RotorpySim.state` maps it to the paper's 13-D
state [p, v, r (axis-angle), w, phi (k_eta sum omega_i^2)].
"""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np
from numpy.typing import NDArray
from rotorpy.vehicles.hummingbird_params import quad_params as HUMMINGBIRD_PARAMS
from rotorpy.vehicles.multirotor import Multirotor
from scipy.spatial.transform import Rotation

from companion.models import quadrotor as quad
from companion.models.quadrotor import QuadrotorParams
from mission.world import World
from sim_vehicle.config import PhysicsConfig
from sim_vehicle.physics.samples import CameraSample, CollisionEvent
from sim_vehicle.physics.stepping import Floor, SteppedPhysics, rk4_step
from sim_vehicle.physics.wind import WindField

Array = np.ndarray

# rotorpy's 20-D state vector (Multirotor._pack_state; 4 rotors only).
X, V, Q, W, WIND, ROTORS = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13), slice(13, 16), slice(16, 20)
N_ROTORPY_STATE = 20
# the control dict key of the motor-speed mode (rotorpy's own name for it): rotor speeds, rad/s
MOTOR_SPEEDS = "cmd_motor_speeds"


def default_vehicle(params: QuadrotorParams) -> dict[str, Any]:
    """rotorpy's AscTec Hummingbird (``hummingbird_params.quad_params``, 0.5 kg, as the paper's)
    with the body-rate gain ``k_w`` set to the paper's rate loop, ``params.k_w`` (20 1/s; the
    Hummingbird file's k_w = 1 is a ~1 s rate loop no autopilot flies)."""
    vehicle = copy.deepcopy(HUMMINGBIRD_PARAMS)
    vehicle["k_w"] = float(params.k_w)
    return vehicle


def _state_dict(s: Array) -> dict[str, Array]:
    """rotorpy's state dict of the 20-vector s (views, as Multirotor._unpack_state)."""
    return {"x": s[X], "v": s[V], "q": s[Q], "w": s[W], "wind": s[WIND], "rotor_speeds": s[ROTORS]}


def _level_quat(q: Array) -> Array:
    """The level attitude ([x, y, z, w]) with the heading of q."""
    yaw = float(Rotation.from_quat(q).as_euler("ZYX")[0])
    return np.array([0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)])


class RotorpySim(SteppedPhysics):
    """rotorpy's multirotor with aerodynamics, wind, noise, a floor, real-IMU sensors and collisions.

    ``params`` is the companion's vehicle description: it gives the camera and IMU rates and
    sensor noise, the camera position, the Earth field, the robot radius and the motion-noise
    density; the vehicle's physics (mass, inertia, rotors, drag, motor lag, rate gain) are the
    rotorpy ``quad_params`` dict ``vehicle`` (default :func:`default_vehicle`, a Hummingbird),
    which may differ from ``params`` as a real vehicle does.
    """

    def __init__(
        self,
        params: QuadrotorParams | None = None,
        world: World | None = None,
        config: PhysicsConfig | None = None,
        vehicle: dict[str, Any] | None = None,
    ) -> None:
        self._init_stepping(params, world, config)
        params = self.params
        self.vehicle = copy.deepcopy(vehicle) if vehicle is not None else default_vehicle(params)
        if self.vehicle.get("num_rotors") != 4:
            raise ValueError(
                f"rotorpy's state holds 4 rotors, the vehicle has {self.vehicle.get('num_rotors')}"
            )
        self.multirotor = Multirotor(
            self.vehicle,
            initial_state=_state_dict(np.zeros(N_ROTORPY_STATE)),  # only stored: step() never reads it
            control_abstraction="cmd_ctbr",
            aero=True,
            enable_ground=False,  # the floor is ours (below): no per-step friction, no sliding
        )
        mr = self.multirotor
        self.gravity_mps2 = float(mr.g)
        self.mass_kg = float(mr.mass)
        # RK4 is stable and accurate for the motor lag only with steps below ~tau_m: split if needed.
        self._rk_steps = max(1, math.ceil(self.substep_s / mr.tau_m - 1e-9))
        self._rk_dt = self.substep_s / self._rk_steps
        self._f = lambda s, cmd: mr._s_dot_fn(0.0, s, cmd)  # rotorpy's own ODE right-hand side
        self._wind = WindField(self.config.wind, self._wind_seed, self.substep_s)
        self.noise_scale = self.config.noise_scale
        self._s = self._initial_state()
        self._floor = Floor(self._s[2] <= 0.0, self._s[0:2].copy(), _level_quat(self._s[Q]))

    # ------------------------------------------------------------------ state
    def _initial_state(self) -> Array:
        """rotorpy's 20-vector from ``config.initial_state`` (the paper's 13-D x: rotor speeds all
        equal, giving phi) or landed at the start, rotors stopped."""
        if self.config.initial_state is not None:
            x = np.array(self.config.initial_state, dtype=float)
            if x.shape != (quad.N_STATE,) or not np.all(np.isfinite(x)) or x[2] < 0 or x[quad.PHI] < 0:
                raise ValueError("initial_state must be 13 finite numbers with p_z >= 0 and phi >= 0")
        else:
            x = np.zeros(quad.N_STATE)
            x[0:2] = self.config.start_enu_m
            x[quad.R] = [0.0, 0.0, self.config.start_yaw_rad]
        s = np.zeros(N_ROTORPY_STATE)
        s[X], s[V], s[W] = x[quad.P], x[quad.V], x[quad.W]
        s[Q] = Rotation.from_rotvec(x[quad.R]).as_quat()
        s[ROTORS] = math.sqrt(x[quad.PHI] / (4.0 * self.multirotor.k_eta))
        s[WIND] = self.config.wind.mean_enu_mps
        return s

    def _set_motion_noise(self, noise_scale: float) -> None:
        density = np.diag(self.params.M(noise_scale))
        self._motion_std_v = np.sqrt(density[quad.V] * self.substep_s)  # m/s per sub-step: force impulses
        self._motion_std_w = np.sqrt(density[quad.W] * self.substep_s)  # rad/s per sub-step: torque impulses
        self._motor_std = abs(float(self.vehicle.get("motor_noise_std", 0.0))) * noise_scale  # rad/s

    @property
    def state(self) -> Array:
        """The true state as the paper's 13-D x = [p, v, r, w, phi]: r the axis-angle of rotorpy's
        body -> world quaternion, w the body rates, phi = k_eta sum(omega_i^2) (N)."""
        s = self._s
        x = np.empty(quad.N_STATE)
        x[quad.P], x[quad.V], x[quad.W] = s[X], s[V], s[W]
        x[quad.R] = Rotation.from_quat(s[Q]).as_rotvec()
        x[quad.PHI] = self.multirotor.k_eta * float(np.dot(s[ROTORS], s[ROTORS]))
        return x

    @property
    def rotorpy_state(self) -> dict[str, Array]:
        """A copy of rotorpy's state dict (x, v, q [x, y, z, w], w, wind, rotor_speeds)."""
        return {key: value.copy() for key, value in _state_dict(self._s).items()}

    @property
    def wind_enu_mps(self) -> Array:
        """The wind at the vehicle during the last sub-step (world ENU, m/s): truth, for scoring."""
        return self._s[WIND].copy()

    @property
    def hover_thrust_n(self) -> float:
        """The collective thrust that holds this vehicle in still air: m g (rotorpy's g = 9.81)."""
        return self.mass_kg * self.gravity_mps2

    # ------------------------------------------------------------------ stepping
    def _command(self, u: Array) -> dict[str, Any]:
        """rotorpy's cmd_ctbr control: collective thrust (N) and body rates (FLU, rad/s)."""
        return {"cmd_thrust": float(u[3]), "cmd_w": u[0:3].copy()}

    def _substep(self, control: dict[str, Any]) -> CollisionEvent | None:
        mr, s = self.multirotor, self._s.copy()
        s[WIND] = self._wind.velocity_enu_mps(self.time_s, s[X].copy())
        # rotorpy's step(): its rate loop and mixer once per step from the state at its start, clipped
        cmd = np.clip(self._rotor_command(s, control), mr.rotor_speed_min, mr.rotor_speed_max)
        for _ in range(self._rk_steps):
            s = rk4_step(self._f, s, cmd, self._rk_dt)
        s[Q] /= np.linalg.norm(s[Q])
        if self._motor_std:
            s[ROTORS] += self._motor_std * self._motion_rng.standard_normal(4)
        s[ROTORS] = np.clip(s[ROTORS], mr.rotor_speed_min, mr.rotor_speed_max)
        s[V] += self._motion_std_v * self._motion_rng.standard_normal(3)
        s[W] += self._motion_std_w * self._motion_rng.standard_normal(3)
        self._s = self._apply_floor(s)
        self.substep_index += 1
        return self._check_collision(self._s[X])

    def _rotor_command(self, s: Array, control: dict[str, Any]) -> Array:
        """The rotor speeds commanded for this sub-step (rad/s, rotorpy's rotor order): given outright
        in the motor-speed mode, else rotorpy's cmd_ctbr rate loop and mixer on the state ``s``."""
        if MOTOR_SPEEDS in control:
            return control[MOTOR_SPEEDS]
        return self.multirotor.get_cmd_motor_speeds(_state_dict(s), control)

    def step_rotor_speeds(self, cmd_rotor_speeds_radps: Array) -> CollisionEvent | None:
        """The motor-speed mode: one sub-step (``substep_s``) with the four rotors commanded to
        these speeds (rad/s, rotorpy's rotor order: ``vehicle["rotor_pos"]`` r1..r4), clipped to the
        vehicle's ``rotor_speed_min`` / ``rotor_speed_max`` and reached through its motor lag tau_m;
        wind, motion noise, floor and collisions as in :meth:`step_period`. No rate loop, no mixer:
        whoever commands the rotors (the real firmware, ``sim_vehicle.firmware``) flies the vehicle.
        Returns the collision entered during the sub-step, if any."""
        cmd = np.array(cmd_rotor_speeds_radps, dtype=float)
        if cmd.shape != (4,) or not np.all(np.isfinite(cmd)):
            raise ValueError(f"rotor speed commands must be 4 finite numbers (rad/s), got {cmd!r}")
        return self._substep({MOTOR_SPEEDS: cmd})

    def camera_sample(self) -> CameraSample:
        """What the overhead camera sees now (b, rho with the camera noise), at :attr:`time_s`."""
        return self._sample_camera(self.state)

    def _body_force_n(self, s: Array) -> Array:
        """rotorpy's rotor and aerodynamic force on the body (N, body frame): all but gravity and floor."""
        Rm = Rotation.from_quat(s[Q]).as_matrix()
        force_b, _ = self.multirotor.compute_body_wrench(s[W], s[ROTORS], Rm.T @ (s[V] - s[WIND]))
        return force_b

    def _apply_floor(self, s: Array) -> Array:
        """Keep z >= 0. On the floor with no net lift, the vehicle rests: level, still, in place.

        It lifts off once the vertical component of its non-gravitational force (thrust, drag,
        translational lift from the current rotor speeds) exceeds its weight; the rotors spin up
        through their lag meanwhile.
        """
        if s[2] > 0.0 and not self._floor.landed:
            return s
        Rm = Rotation.from_quat(s[Q]).as_matrix()
        lift_n = float((Rm @ self._body_force_n(s))[2]) - self.hover_thrust_n
        if lift_n > 0.0:  # taking off: only the downward motion is stopped
            s[2], s[5] = max(s[2], 0.0), max(s[5], 0.0)
            self._floor.landed = False
            return s
        if not self._floor.landed:
            self._floor = Floor(True, s[0:2].copy(), _level_quat(s[Q]))
        s[0:2] = self._floor.spot_xy
        s[2] = 0.0
        s[V] = 0.0
        s[Q] = self._floor.rest_attitude
        s[W] = 0.0
        return s

    # ------------------------------------------------------------------ sensors
    def specific_force_flu_mps2(self) -> Array:
        """What a perfect accelerometer at the centre of mass reads now (body FLU, m/s^2): the
        non-gravitational force over the mass; at rest on the floor its normal force, R^T [0 0 g]."""
        if self._floor.landed:
            Rm = Rotation.from_quat(self._s[Q]).as_matrix()
            return Rm.T @ np.array([0.0, 0.0, self.gravity_mps2])
        return self._body_force_n(self._s) / self.mass_kg

    def _noisy_observation(self, x: Array, components: NDArray[np.int_]) -> Array:
        """h(x) (13,) with the accelerometer's true specific force (the paper's h would give
        phi / m - k_v v / m), and sensor noise drawn for, and added to, ``components`` only."""
        z = quad.observe(x, self.params)
        if quad.Z_A.start in components:
            z[quad.Z_A] = self.specific_force_flu_mps2()
        return self._noise(z, components)
