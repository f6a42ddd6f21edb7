"""The EKF's configuration and what it reports: its tuning (:class:`EkfConfig`), the outcome of an
update, its counters, its resets and the disturbance's estimate (``companion.estimation.ekf``)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from companion.models import wind as air
from companion.models.disturbance import DisturbanceModel
from companion.models.wind import States, WindModel

Array = NDArray[np.float64]

# The filter keeps at least this much assumed noise, even when a mission plans for none (a
# noise-free model would make it infinitely confident); see :func:`noise_scale_for`.
MIN_NOISE_SCALE = 0.1


def noise_scale_for(planned: float) -> float:
    """The noise scale the EKF assumes for a mission planning for ``planned``."""
    return max(planned, MIN_NOISE_SCALE)


@dataclass(frozen=True)
class EkfConfig:
    """Tuning of the filter (the noise models themselves come from ``QuadrotorParams``)."""

    max_step_s: float = 1.0 / 60.0  # longest RK4 / covariance sub-step of one prediction
    gate_probability: float = 0.9999  # innovation accepted if its chi-square CDF is below this
    max_lag_s: float = 0.02  # older measurements than time_s - max_lag_s are dropped (late)
    # Prior standard deviations for EKF.landed / EKF.from_camera.
    prior_position_std_m: float = 0.5
    prior_velocity_std_mps: float = 0.1
    prior_tilt_std_rad: float = 0.05
    prior_yaw_std_rad: float = 0.5
    prior_rate_std_radps: float = 0.05
    prior_thrust_std_n: float = 5.0  # covers idle (0 N) to hover (m g) on the floor
    floor_contact: bool = True  # model the floor at p_z = 0 as the vehicle meets it
    # The autopilot's rate loop is the model's w' = k_w (w* - w) only to within this fraction of
    # k_w (its input shaping and tuning, the props: ArduCopter's shaped rates identify at about 13
    # 1/s where the file says 20). The error in w' it leaves, (sigma k_w (w* - w)), persists about
    # the loop's time constant 1/k_w: white noise of density sigma^2 k_w (w* - w)^2 on each rate,
    # so a large rate step is not taken for the gyro's fault (its 15 gated updates were a reset).
    rate_response_rel_std: float = 0.5
    # Gating that never starves the filter. A message whose joint update fails the gate is applied
    # sensor by sensor, so one inconsistent sensor does not cost the others; the rest holds per
    # sensor. A sensor's gated update is an outlier until it has been gated ``inflate_after_gated``
    # times in a row: then the filter, not the sensor, is taken to be over-confident, and each
    # further gated update multiplies the variance of the states the sensor observes and of those
    # driving them by ``inflation``, never past the prior (a congruence, so P stays positive
    # semi-definite), and is tested again. As a last resort, ``reset_after_gated`` gated updates in
    # a row put position and velocity covariance back to the prior and the update is applied (as
    # PX4 EKF2 resets after persistent innovation-check failures). A reset records the sensor's
    # mean NIS per component over its last ``nis_window`` updates (each counted at most at the gate).
    inflate_after_gated: int = 3
    inflation: float = 4.0
    reset_after_gated: int = 15
    nis_window: int = 30
    resting_std: float = 1e-4  # std left on the states a resting vehicle pins (m, m/s, rad, rad/s)
    # The air mass as three more states (companion.models.wind): the wind, whose drag the
    # accelerometer reads, estimated as EKF2 and EKF3 do; its prior std is the model's sigma.
    # None: the paper's 13 states alone. The CLI's default is the airframe's (``estimate_wind``);
    # docs/wind.md measures both and says why the paper's airframe flies without it.
    wind: WindModel | None = None
    # What the airframe file gets wrong as four more states (companion.models.disturbance): an
    # external acceleration (world ENU) and a thrust scale, observed by the camera and the
    # accelerometer whatever the drag model; their prior stds are the model's sigmas. None: not
    # estimated. The flight core's default is on (QuadrotorLqgConfig.disturbance), for every airframe.
    disturbance: DisturbanceModel | None = None
    # Dead reckoning: without a camera fix for this long (s, vehicle time) the wind and the
    # disturbance are held, as the air mass (and the vehicle) persist when they are only
    # unobserved: no decay, no process noise. The
    # accelerometer reads the airspeed, so the ground velocity then stays known to the wind's
    # uncertainty at the last fix (else P would grow with the whole wind prior in seconds).
    wind_held_after_s: float = 0.2
    # Process noise matched to the camera's innovations (module docstring): M -> s M with
    # d ln s = noise_adapt_gain (mean NIS per component - 1) per camera update, s in
    # [1, noise_adapt_max_scale]; a gain of 0 keeps the model's M. A mean NIS in (1, 1 + dead band]
    # leaves s as it is: the mean over ``nis_window`` updates of a consistent filter spreads by
    # about 0.1 (chi-square), and growing on that spread made the exact model's P conservative.
    noise_adapt_gain: float = 0.05
    noise_adapt_max_scale: float = 10.0
    noise_adapt_dead_band: float = 0.3

    @property
    def layout(self) -> States:
        """The states beyond the paper's 13 the filter estimates (the wind, the disturbance)."""
        return States(self.wind, self.disturbance)

    def prior_cov(self) -> Array:
        """The prior covariance (diagonal) of EKF.landed and EKF.from_camera (their position's
        replaced by the first fix's) and the ceiling no inflation goes past."""
        d = self.disturbance
        std = np.concatenate(
            [
                np.full(3, self.prior_position_std_m),
                np.full(3, self.prior_velocity_std_mps),
                [self.prior_tilt_std_rad, self.prior_tilt_std_rad, self.prior_yaw_std_rad],
                np.full(3, self.prior_rate_std_radps),
                [self.prior_thrust_std_n],
                [] if self.wind is None else np.full(air.N_WIND, self.wind.std_mps),
                [] if d is None else [*d.force_std, d.scale_std],
            ]
        )
        return np.diag(std**2)


def held_layout(layout: States) -> States:
    """``layout`` with the wind and the disturbance held: no decay, no process noise (dead reckoning)."""
    wind, disturbance = layout.wind, layout.disturbance
    return States(
        None if wind is None else replace(wind, time_constant_s=math.inf),
        None
        if disturbance is None
        else replace(disturbance, force_time_constant_s=math.inf, scale_time_constant_s=math.inf),
    )


@dataclass(frozen=True)
class DisturbanceEstimate:
    """The disturbance's states (:mod:`companion.models.disturbance`) as estimated, with their
    standard deviations: the external acceleration (world ENU, m/s^2) and the thrust scale theta."""

    force_mps2: Array
    force_std_mps2: Array
    thrust_scale: float
    thrust_scale_std: float


class UpdateOutcome(enum.Enum):
    APPLIED = "applied"
    GATED = "gated"  # Mahalanobis distance beyond the chi-square gate: outlier, not applied
    REJECTED = "rejected"  # a NaN or inf value: not applied
    LATE = "late"  # older than the filter time by more than max_lag_s: not applied


@dataclass
class EkfCounters:
    updates: int = 0
    gated: int = 0
    rejected: int = 0
    late: int = 0
    resets: int = 0  # position and velocity back to the prior: every reason below together
    inflations: int = 0  # gated updates that inflated the covariance and were tested again
    resets_gated: int = 0  # after ``reset_after_gated`` gated updates in a row of one group
    resets_non_finite: int = 0  # a prediction or update would have made x-hat or P non-finite
    resets_by_group: dict[str, int] = field(default_factory=dict)  # EkfReset.group -> resets


@dataclass(frozen=True)
class EkfReset:
    """One reset of the filter and why (``EKF.take_resets``)."""

    time_s: float  # the filter's time (vehicle clock, s)
    group: str  # the measurement group ("camera", "imu", "z[0, 12]"), "prediction" or "outside"
    cause: str  # "gated" (a run of gated updates), "non-finite" (x-hat or P would have been) or from outside
    gated_in_row: int  # the group's gated updates in a row (0 for a non-finite result)
    nis: float  # the update's normalized innovation squared (NaN when not computed)
    nis_mean: float  # the group's mean NIS per component over its window (NaN for a prediction)

    def describe(self) -> str:
        """One line for a log."""
        gated = self.cause == "gated"
        detail = (
            f" ({self.gated_in_row} in a row, NIS {self.nis:.3g}, mean NIS per component {self.nis_mean:.3g})"
            if gated
            else ""
        )
        return f"EKF reset at t={self.time_s:.3f} s: {self.group} {self.cause}{detail}"
