"""The estimator's and controller's belief about what the airframe file gets wrong: an external
acceleration and a thrust scale, four more states that need no drag model to be observed.

A real vehicle is never its file: a payload or another battery changes the mass, props the
thrust per command, a frame the drag, the wind a force the paper's model has not. Two states
absorb all of it (as PX4's hover-thrust estimator and ArduPilot's MOT_HOVER_LEARN integrate a
steady disturbance away):

* the external acceleration a_ext (3, world ENU, m/s^2): a force per unit mass the model lacks,
  added to v' and read by the accelerometer (it is non-gravitational: a real aerodynamic force);
  the camera or odometry sees it as the difference between the modelled and the flown path,
  whatever the drag model;
* the thrust scale theta (dimensionless, 1 for a file that is right): the vehicle's thrust is
  theta x the commanded thrust, phi' = k_phi (theta phi* - phi). A heavier vehicle (or weaker
  motors) has theta < 1 (m_file / m_true for a payload); it tilts as commanded but accelerates
  less, which a world-frame force cannot mimic.

Both are first-order Gauss-Markov processes, as the wind (:mod:`companion.models.wind`):

    a_ext' = -a_ext / tau_a + n_a,       n_a ~ N(0, (2 sigma_a^2 / tau_a) I)
    theta' = -(theta - 1) / tau_s + n_s, n_s ~ N(0, 2 sigma_s^2 / tau_s)

slow (tau of tens of seconds: nearly random walks the measurements reveal), stable so that the
LQR (stabilizability) and the Kalman gain (detectability) of the augmented model exist. The LQR
feeds both forward (offset-free: theta enters in the input's own channel, so its feed-forward is
exact, see ``QuadrotorLqg.setpoint``), and the closed-loop prediction of the LQG-Obstacle
(Eq. 22-24) carries their uncertainty. How they share the unmodelled force with the wind state:
``docs/estimation.md``, "The disturbance".
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

N_FORCE = 3  # the external acceleration (world ENU, m/s^2)
N_DISTURBANCE = N_FORCE + 1  # and the thrust scale
# the horizontal sigma_a beside a wind state (m/s^2): against the wind's (k_v / m) 1 m/s = 0.3 m/s^2
# on the paper's vehicle, the wind takes 97 % of a steady force
BESIDE_WIND_STD_MPS2 = 0.05


@dataclass(frozen=True)
class DisturbanceModel:
    """Time constants (s) and standard deviations (prior and stationary) of the two states."""

    force_time_constant_s: float = 30.0  # tau_a
    force_std_mps2: float = 1.0  # sigma_a east and north: 0.1 g (a 1 m/s wind on a Hummingbird)
    # sigma_a up: at a hover a vertical force and the thrust scale are one (only a tilt, or a
    # change of thrust, tells them apart), so the vertical force is kept small and slow beside the
    # scale, which takes what is proportional to the thrust (a payload, the motors): they do not
    # trade a large force against a large scale, each unobserved alone
    vertical_force_std_mps2: float = 0.2
    scale_time_constant_s: float = 60.0  # tau_s
    scale_std: float = 0.25  # sigma_s: a payload of a third of the mass is within 1.3 sigma
    # The thrust's response is the file's too (k_phi, a lag of 67 ms for the paper's): a vehicle
    # whose thrust follows faster or slower reads, through its accelerometer, a thrust that leads
    # or lags the model's at every change. Without more process noise on phi than the paper's
    # (1e-3 N^2/s), each such transient is read as a change of theta (its column k_phi phi* is
    # the largest in A), which then jumps by 0.5 within a second; this much more on phi
    # (N^2/s) takes the transients, and theta only what persists.
    thrust_noise_density_n2ps: float = 0.5

    def __post_init__(self) -> None:
        values = (
            self.force_time_constant_s,
            self.force_std_mps2,
            self.vertical_force_std_mps2,
            self.scale_time_constant_s,
            self.scale_std,
        )
        if not all(v > 0 for v in values):
            raise ValueError(f"disturbance model needs positive time constants and sigmas, got {self}")

    def beside_wind(self) -> "DisturbanceModel":
        """The model with a wind state beside it: the horizontal force ``BESIDE_WIND_STD_MPS2``, so
        that the wind, whose drag is the same column of A and H, takes the steady horizontal force
        (the filter splits a force the two share by their priors) and its estimate stays the wind's;
        the external acceleration keeps what the drag model does not explain, slowly."""
        return replace(self, force_std_mps2=min(self.force_std_mps2, BESIDE_WIND_STD_MPS2))

    @property
    def force_std(self) -> NDArray[np.float64]:
        """sigma_a per axis (east, north, up; m/s^2)."""
        return np.array([self.force_std_mps2, self.force_std_mps2, self.vertical_force_std_mps2])

    @property
    def force_noise_density(self) -> NDArray[np.float64]:
        """2 sigma_a^2 / tau_a per axis ((m/s^2)^2 / s)."""
        return 2.0 * self.force_std**2 / self.force_time_constant_s

    @property
    def scale_noise_density(self) -> float:
        """2 sigma_s^2 / tau_s (1 / s)."""
        return 2.0 * self.scale_std**2 / self.scale_time_constant_s
