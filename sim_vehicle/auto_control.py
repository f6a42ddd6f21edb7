"""The AUTO modes' flight control on the vehicle's own estimate (:class:`AutoController`): hold a
position and heading (and take off), land, or level and hold the altitude, as the simulated
autopilot's hold and land behaviours fly them (:mod:`sim_vehicle.autopilot`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.models import quadrotor as quad
from companion.models.quadrotor import QuadrotorParams

Array = np.ndarray


@dataclass(frozen=True)
class AutoController:
    """The AUTO modes' flight control on the vehicle's estimate: a velocity loop under a position
    loop, and the heading held.

    The wanted velocity v* comes from the mode: toward a held position (HOLD, TAKEOFF: k_p times
    the error, at most ``max_speed_mps`` across and ``climb_rate_mps`` / ``descent_rate_mps`` up and
    down), or braking to a stop while descending at ``descent_rate_mps`` (LAND, as PX4's land mode:
    it stops the horizontal motion rather than coast). The commanded acceleration
    a* = (k_vh (v*_xy - v_xy), k_vz (v*_z - v_z)), its horizontal part limited to ``max_brake_mps2``,
    sets the wanted thrust direction n* = (a*_xy, g) / |(a*_xy, g)|. Rates w* = k_level (e3 x n*_b),
    n*_b = exp([r])^T n* (n* seen in the body), turn the body z axis onto n*, and k_yaw times the
    heading error turns the nose; thrust phi* solves the vertical row of the paper's v' for a*_z.
    """

    descent_rate_mps: float = 0.5
    climb_rate_mps: float = 0.7
    max_speed_mps: float = 1.0
    k_p_per_s: float = 1.0
    k_level_per_s: float = 4.0
    k_vz_per_s: float = 2.0
    k_vh_per_s: float = 1.5
    k_yaw_per_s: float = 1.5
    max_brake_mps2: float = 3.0

    def hold(self, x: Array, params: QuadrotorParams, position_m: Array, yaw_rad: float) -> Array:
        """u flying the estimate ``x`` to ``position_m`` (world ENU) and heading ``yaw_rad``."""
        error = np.asarray(position_m, dtype=float) - x[quad.P]
        across = self.k_p_per_s * error[:2]
        across *= min(1.0, self.max_speed_mps / max(float(np.linalg.norm(across)), 1e-9))
        up = float(np.clip(self.k_p_per_s * error[2], -self.descent_rate_mps, self.climb_rate_mps))
        return self._track(x, params, self._brake(x, across), up, yaw_rad)

    def land(self, x: Array, params: QuadrotorParams, yaw_rad: float) -> Array:
        """u braking the estimate ``x`` to a stop and descending, at heading ``yaw_rad``."""
        return self._track(x, params, self._brake(x, np.zeros(2)), -self.descent_rate_mps, yaw_rad)

    def level(self, x: Array, params: QuadrotorParams, yaw_rad: float) -> Array:
        """u levelling the body and holding the altitude (climb rate 0), free to drift across:
        ArduCopter's guided mode after its timeout."""
        return self._track(x, params, np.zeros(2), 0.0, yaw_rad)

    def thrust_for_climb(self, x: Array, params: QuadrotorParams, climb_mps: float) -> float:
        """phi* (N) making the estimate ``x`` climb at ``climb_mps``: the vertical row of the
        paper's v' solved for k_vz (climb_mps - v_z), the tilt compensated."""
        tilt_cos = max(quad.rotation(x[quad.R])[2, 2], 0.5)
        v_z = x[5]
        accel_z = self.k_vz_per_s * (climb_mps - v_z)
        phi = (params.mass_kg * (params.gravity_mps2 + accel_z) + params.k_v * v_z) / tilt_cos
        return float(np.clip(phi, 0.0, params.max_thrust_n))

    def _brake(self, x: Array, v_wanted_xy: Array) -> Array:
        """The horizontal acceleration (m/s^2) toward ``v_wanted_xy``, at most ``max_brake_mps2``."""
        accel = self.k_vh_per_s * (v_wanted_xy - x[3:5])
        return accel * min(1.0, self.max_brake_mps2 / max(float(np.linalg.norm(accel)), 1e-9))

    def _track(
        self, x: Array, params: QuadrotorParams, accel_xy: Array, climb_mps: float, yaw_rad: float
    ) -> Array:
        Rm = quad.rotation(x[quad.R])
        wanted = np.array([accel_xy[0], accel_xy[1], params.gravity_mps2])
        up_b = Rm.T @ (wanted / np.linalg.norm(wanted))
        yaw_error = math.remainder(yaw_rad - quad.yaw_of(x[quad.R]), 2.0 * math.pi)
        rates = np.array(
            [-self.k_level_per_s * up_b[1], self.k_level_per_s * up_b[0], self.k_yaw_per_s * yaw_error]
        )
        rates = np.clip(rates, -params.max_rate_radps, params.max_rate_radps)
        return np.array([*rates, self.thrust_for_climb(x, params, climb_mps)])
