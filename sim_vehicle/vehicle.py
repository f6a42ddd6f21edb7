"""The simulated vehicle without sockets: a physics backend, its autopilot (a personality's) and the
autopilot's own estimate, stepped one camera period at a time.

:class:`sim_vehicle.server.SimVehicleServer` puts MAVLink in front of it; the in-process runners
(``lqgo batch``, ``lqgo bench``, the fleet batch) drive it directly, through the same commands and
setpoints the server decodes, so both fly the same vehicle.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_vehicle.autopilot import Autopilot, Mode, Notice, Outcome
from sim_vehicle.estimator import EstimatorConfig, OnboardEstimator
from sim_vehicle.personality import Personality, personality
from sim_vehicle.physics import PeriodResult, Physics

Array = np.ndarray


class SimulatedVehicle:
    """``sim`` flown by the ``autopilot_name`` personality's autopilot (or ``autopilot``)."""

    def __init__(
        self,
        sim: Physics,
        autopilot_name: str = "px4",
        estimator_config: EstimatorConfig = EstimatorConfig(),
        autopilot: Autopilot | None = None,
    ) -> None:
        self.sim = sim
        self.personality: Personality = personality(autopilot_name)
        self.autopilot = autopilot or self.personality.make_autopilot(sim.params)
        # the vehicle's own estimate, for its AUTO modes: a seed stream of its own (the run seed's
        # fourth child; the physics draws from the first three)
        estimator_seed = np.random.SeedSequence(sim.config.seed).spawn(4)[3]
        self.estimator = OnboardEstimator(estimator_config, np.random.default_rng(estimator_seed))
        self._estimate = self.estimator.step(
            sim.state, sim.camera_period_s, sim.noise_scale
        )  # of the state now

    def step_period(self, gcs_silent_s: float | None = None) -> tuple[PeriodResult, list[Notice]]:
        """One camera period under the input the autopilot derives (from the last setpoint, or its
        own modes), and what it announced. ``gcs_silent_s``: wall s since the ground station's last
        HEARTBEAT (None: never heard)."""
        u, notices = self.autopilot.update(self._estimate, self.sim.time_s, self.sim.landed, gcs_silent_s)
        result = self.sim.step_period(u)
        self._estimate = self.estimator.step(self.sim.state, self.sim.camera_period_s, self.sim.noise_scale)
        return result, notices

    def setpoint(self, rates_frd_radps: Array, thrust_norm: float) -> bool:
        """A SET_ATTITUDE_TARGET's body rates (FRD, rad/s) and thrust (0..1); False (ignored) unless
        finite with the thrust in range."""
        if not (np.all(np.isfinite(rates_frd_radps)) and 0.0 <= thrust_norm <= 1.0):
            return False  # NaN fails the thrust range test too
        self.autopilot.on_setpoint(np.asarray(rates_frd_radps, dtype=float), thrust_norm, self.sim.time_s)
        return True

    def arm_disarm(self, param1: float, param2: float) -> Outcome | None:
        """MAV_CMD_COMPONENT_ARM_DISARM; None for a param1 that is neither 1 nor 0."""
        if param1 == 1.0:
            return self.autopilot.arm(self.sim.time_s, force=param2 == self.personality.force_arm)
        if param1 == 0.0:
            return self.autopilot.disarm(self.sim.landed, force=param2 == self.personality.force_disarm)
        return None

    def set_mode(self, mode: Mode | None, asked: str) -> Outcome:
        """Switch to ``mode`` (None: one the personality does not know, asked for as ``asked``)."""
        if mode is None:
            return Outcome(False, f"mode {asked} unsupported: {self.personality.known_modes}")
        return self.autopilot.set_mode(mode, self.sim.time_s, self.sim.landed)

    def do_set_mode(self, param1: float, param2: float, param3: float) -> Outcome | None:
        """MAV_CMD_DO_SET_MODE: param1 the custom-mode flag, param2 (and PX4's param3) the mode;
        None without the custom-mode flag."""
        if not (math.isfinite(param1) and int(param1) & mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return None
        return self.set_mode(self.personality.command_mode(param2, param3), f"{param2:g}")

    def landed_state(self) -> int:
        return self.autopilot.landed_state(self.sim.landed)
