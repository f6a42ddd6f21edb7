"""Extended Kalman filter on the paper's non-linear quadrotor (Sections IV-A, IV-C and V-B-2).

The paper's LQG controller runs a Kalman filter (Eqs. 16-18) on the model linearized as in
Eqs. 28-29; on the real vehicle the measurement groups arrive at their own rates and times, so
the companion runs the discrete-time extended form of that filter on the same model
(``companion.models.quadrotor``):

* prediction to a time t (Eq. 26 with the commanded input u held constant), in sub-steps of at
  most ``EkfConfig.max_step_s``, with the Jacobian A = df/dx of Eq. 28 at the sub-step's start:
  the mean by the locally linearized (exponential-Euler) step x + dt phi1(A dt) f(x, u),
  phi1(X) = I + X/2 + X^2/6 + X^3/24, exact for the linear parts of f and needing one evaluation
  of f where RK4 needs four; the covariance by Phi = I + A dt + (A dt)^2/2 + (A dt)^3/6 and
  Q = G M G^T dt with G = I + A dt/2 (midpoint rule of Van Loan's integral, positive
  semi-definite by construction);
* update with any subset of the 13 observations z = h(x) + n of Eq. 27 (H = dh/dx of Eq. 29,
  per-sample noise variance sigma^2 of ``QuadrotorParams.sensor_sigma``), Joseph form, after a
  chi-square gate on the innovation's Mahalanobis distance (its normalized innovation squared,
  NIS) and a finiteness check;
* gating that never starves the filter: a message that fails the gate is applied sensor by sensor
  (the accelerometer's model error does not cost the altimeter, gyro and magnetometer their
  updates); a sensor gated again and again means the filter, not the sensor, is wrong
  (over-confident), so its covariance is inflated step by step, never past the prior, until the
  sensor passes again; a reset of position and velocity to the prior is the last resort, counted
  and recorded with its reason (:class:`EkfReset`);
* process noise matched to the innovations (covariance matching, as Mehra's adaptive filters
  do): M scaled by s, an integral controller on the camera's mean NIS per component, so model
  error the filter does not know of grows s until the innovations are consistent again
  (``docs/estimation.md``); and the rate loop's own error (``EkfConfig.rate_response_rel_std``);
* the floor: a vehicle resting on it is pinned there, its accelerometer reads the floor's reaction;
* the estimate stays finite: a prediction or update that would make x-hat or P non-finite is
  not taken, and the filter resets from its last good estimate (the next camera fix corrects it);
* after every step the attitude r (axis-angle) is kept in |r| <= pi (same rotation as
  axis_angle(rotation(r))), its covariance carried through the chart change.

The state is the paper's 13 (slices P, V, R, W, PHI of ``companion.models.quadrotor``) and, with
``EkfConfig.wind``, the wind (slice WIND of ``companion.models.wind``, 16 in all): drag then acts
on the airspeed v - wind in the prediction and in the accelerometer's model, so the filter
estimates the wind (and absorbs a steady force the model lacks) instead of gating the
accelerometer. With ``EkfConfig.disturbance`` four more (``companion.models.disturbance``): an
external acceleration and a thrust scale, what the airframe file gets wrong, observed by the camera
and the accelerometer whatever the drag model (held while dead reckoning, unobserved on the floor,
as the wind; ``docs/estimation.md``, "The disturbance"); on the autopilot's estimate, its velocity
corrects them before each adoption. All SI units in the paper's
frames: world ENU, body FLU, magnetic field in gauss.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from companion.estimation import kalman
from companion.estimation.ekf_types import (
    DisturbanceEstimate,
    EkfConfig,
    EkfCounters,
    EkfReset,
    UpdateOutcome,
    held_layout,
    noise_scale_for,
)
from companion.estimation.groups import Group, Health, driven_states, group_name, imu_rows, sensor_rows
from companion.estimation.model_terms import ModelTerms
from companion.lqg.quantiles import chi2_quantile
from companion.mavlink.odometry import N_KINEMATIC, OdometryEstimate
from companion.models import wind as air
from companion.models.quadrotor import (
    CAMERA_COMPONENTS,
    IMU_COMPONENTS,
    N_INPUT,
    N_OBS,
    N_STATE,
    PHI,
    Z_A,
    Z_ETA,
    P,
    QuadrotorParams,
    R,
    V,
    W,
    camera_observation,
    position_from_camera,
    resting_accelerometer,
    rotation,
    wrap_axis_angle,
    yaw_of,
)
from companion.models.wind import WIND, States

__all__ = ["EKF", "EkfConfig", "EkfReset", "UpdateOutcome", "noise_scale_for"]  # also from here

Array = NDArray[np.float64]
Components = Sequence[int] | NDArray[np.bool_] | NDArray[np.int_]

# p_z, v, roll/pitch, w: the states a vehicle resting on the floor pins.
_RESTING_PINNED = np.array([2, 3, 4, 5, 6, 7, 9, 10, 11])
_MOVING = np.r_[P, V]  # the states a reset puts back to the prior
_STILL = np.r_[R, W, PHI]  # the others: a reset caps their variance at the prior
_RESETS_KEPT = 32  # the newest resets ``take_resets`` can hand over


class EKF:
    """Extended Kalman filter of the 13-D quadrotor state x-hat with covariance P (Eqs. 16-18, 26-29).

    Time ``time_s`` is the vehicle's clock (s). Feed it, in time order, ``predict`` to each
    measurement's time with the input u = [w* (FLU, rad/s), phi* (N)] in force over that interval,
    then ``update`` with the measurement; ``process`` does both.
    """

    def __init__(
        self,
        x0: Array,
        P0: Array,
        time_s: float,
        params: QuadrotorParams,
        noise_scale: float = 1.0,
        config: EkfConfig = EkfConfig(),
    ) -> None:
        x0 = np.asarray(x0, dtype=float)
        P0 = np.asarray(P0, dtype=float)
        self.states = layout = config.layout
        n = layout.n
        if x0.shape != (n,) or P0.shape != (n, n):
            what = f"for {n - N_STATE} states beyond the paper's 13"
            raise ValueError(f"x0 must be ({n},) and P0 ({n}, {n}) {what}; got {x0.shape}, {P0.shape}")
        self.x: Array = x0.copy()
        self.P: Array = 0.5 * (P0 + P0.T)
        self.time_s = float(time_s)
        self.params = params
        self.noise_scale = float(noise_scale)
        self.config = config
        self.counters = EkfCounters()
        self._terms = ModelTerms(params)  # f, A and the IMU's h, H: compiled where they can be
        self._M_diag = np.diag(air.motion_noise(params, noise_scale, layout)).copy()  # M is diagonal
        self._sensor_var = params.sensor_sigma(noise_scale) ** 2
        self._prior_var = np.diag(config.prior_cov()).copy()  # no inflation goes past it
        self._gate_chi2 = chi2_quantile(config.gate_probability, np.arange(N_OBS + 1))
        self._groups: dict[bytes, Group] = {}
        self._resting = False  # on the floor without lift (see _apply_floor)
        self._last_fix_s = self.time_s  # of the last camera update applied (dead reckoning since)
        # the states beyond the paper's 13 (the wind, the disturbance): unobserved on the floor
        self._added = np.arange(N_STATE, n)
        self._unreported = np.arange(N_KINEMATIC, n)  # the states ODOMETRY does not carry
        # the prediction's model and M's diagonal while aided, and while dead reckoning
        held = held_layout(layout)
        self._held = (held, np.diag(air.motion_noise(params, noise_scale, held)).copy())
        self._health: dict[bytes, Health] = {}
        self.process_noise_scale = 1.0  # s of the adapted M = s M (EkfConfig.noise_adapt_gain)
        self._resets: deque[EkfReset] = deque(maxlen=_RESETS_KEPT)  # not yet taken
        for components in (CAMERA_COMPONENTS, IMU_COMPONENTS):  # the wire's two: set up before the first
            self._group(components)
        self._renormalize_attitude()

    # ----- initialization -------------------------------------------------------------------
    @classmethod
    def landed(
        cls,
        position_guess_m: Array,
        yaw_rad: float,
        params: QuadrotorParams,
        noise_scale: float = 1.0,
        *,
        time_s: float = 0.0,
        config: EkfConfig = EkfConfig(),
    ) -> EKF:
        """A vehicle at rest, level, heading ``yaw_rad``, near ``position_guess_m``.

        The prior mean is the model's steady state x-bar (hover thrust); the thrust prior is
        wide enough for motors idling on the floor, which the accelerometer then reveals.
        """
        x0 = air.hover_state(np.asarray(position_guess_m, dtype=float), yaw_rad, params, config.layout)
        return cls(x0, config.prior_cov(), time_s, params, noise_scale, config)

    @classmethod
    def from_camera(
        cls,
        b: Array,
        rho_rad: float,
        yaw_rad: float,
        params: QuadrotorParams,
        noise_scale: float = 1.0,
        *,
        time_s: float = 0.0,
        config: EkfConfig = EkfConfig(),
        altitude_m: float | None = None,
    ) -> EKF:
        """At rest at the position of the first camera fix (b, rho), with that fix's covariance.

        The apparent radius rho fixes the range only roughly (~0.2 m at 4 m at 1x noise); with
        the altimeter's ``altitude_m`` the height comes from it instead and b places x, y along
        the camera ray. The position covariance is the measurement noise mapped through the
        inverse of the 3x3 position block of H (Eq. 29) of the measurements used.
        """
        rows = np.r_[CAMERA_COMPONENTS[:2], Z_ETA] if altitude_m is not None else CAMERA_COMPONENTS
        p0 = position_from_camera(b, rho_rad, params)
        if altitude_m is not None:
            depth = params.camera[2] - altitude_m
            p0 = np.array([params.camera[0] + b[0] * depth, params.camera[1] + b[1] * depth, altitude_m])
        x0 = air.hover_state(p0, yaw_rad, params, config.layout)
        P0 = config.prior_cov()
        H_inv = np.linalg.inv(air.observation_jacobian(x0, params)[rows][:, P])
        var = params.sensor_sigma(noise_scale)[rows] ** 2
        P0[P, P] = H_inv @ np.diag(var) @ H_inv.T
        return cls(x0, P0, time_s, params, noise_scale, config)

    @classmethod
    def from_odometry(
        cls,
        estimate: OdometryEstimate,
        params: QuadrotorParams,
        noise_scale: float = 1.0,
        *,
        config: EkfConfig = EkfConfig(),
    ) -> EKF:
        """The autopilot's estimate (ODOMETRY) as x-hat and P, at its time: the thrust (and any
        wind state) from the prior of a vehicle at rest, which the accelerometer then corrects."""
        x0 = air.hover_state(estimate.x[P], yaw_of(estimate.x[R]), params, config.layout)
        ekf = cls(x0, config.prior_cov(), estimate.time_s, params, noise_scale, config)
        ekf.adopt(estimate, np.zeros(N_INPUT))
        return ekf

    def adopt(self, estimate: OdometryEstimate, u: Array) -> None:
        """Take the autopilot's estimate (``--estimate odometry``): predict to its time under u (the
        thrust, and any wind state, move on with the model), then the twelve kinematic states
        and their covariance are the autopilot's, and their cross terms with the rest, which
        ODOMETRY does not carry, are zero. The states beyond the kinematic ones (the wind, the
        disturbance) are first corrected by the autopilot's velocity as a measurement
        (:meth:`_observe_added`): a disturbance observer on the autopilot's estimate, so the
        controller stays offset-free on it."""
        self.predict(estimate.time_s, u)
        self._observe_added(estimate)
        k = slice(0, N_KINEMATIC)
        x, P_new = self.x.copy(), self.P.copy()
        x[k] = estimate.x
        P_new[k, :], P_new[:, k] = 0.0, 0.0
        P_new[k, k] = estimate.P
        if not _finite(x, P_new):
            self._reset(EkfReset(self.time_s, "odometry", "non-finite", 0, math.nan, math.nan))
            return
        self.x, self.P = x, P_new
        self._last_fix_s = self.time_s  # dead reckoning counts from the last fix
        self._renormalize_attitude()

    def _observe_added(self, estimate: OdometryEstimate) -> None:
        """The Kalman update, by the autopilot's velocity v_ap (covariance R its block), of the states
        ODOMETRY does not carry (the thrust and the added states, o): K = P[o, V] S^-1 with
        S = P[V, V] + R, x[o] += K (v_ap - v), P[o, o] -= K S K^T. The velocity and the rest are then
        the autopilot's (``adopt``), so only these rows are kept; the prediction since the last
        estimate correlated them with the velocity through the force (and the thrust scale through
        the thrust). All of o at once: updating the added states alone, their cross terms with the
        thrust left as they were, made P indefinite within five estimates (the thrust scale's
        variance went negative and the observer ran away)."""
        if not self._added.size:
            return
        rest = self._unreported
        S = self.P[V, V] + estimate.P[V, V]
        try:
            gain = np.linalg.solve(S, self.P[V][:, rest]).T  # P[o, V] S^-1 (S symmetric)
        except np.linalg.LinAlgError:
            return
        x, P_oo = self.x.copy(), self.P[np.ix_(rest, rest)] - gain @ self.P[V][:, rest]
        x[rest] += gain @ (estimate.x[V] - self.x[V])
        if _finite(x, P_oo):
            self.x = x
            self.P[np.ix_(rest, rest)] = 0.5 * (P_oo + P_oo.T)

    # ----- prediction -----------------------------------------------------------------------
    def predict(self, time_s: float, u: Array) -> None:
        """Propagate x-hat and P to ``time_s`` under u (zero-order hold); no-op if not later.

        A prediction that would leave x-hat or P non-finite is not taken: the filter keeps its
        last good estimate, resets (counted, recorded) and moves on to ``time_s``."""
        total_s = time_s - self.time_s
        if total_s <= 0.0:
            return
        u = np.asarray(u, dtype=float)
        good_x, good_P = self.x, self.P  # every step below makes new arrays before changing them
        steps = math.ceil(total_s / self.config.max_step_s - 1e-9)
        dt = total_s / steps
        for _ in range(steps):
            self._predict_step(u, dt)
            if self.config.floor_contact:
                self._apply_floor()
        self.time_s = float(time_s)
        if not _finite(self.x, self.P):
            self.x, self.P = good_x, good_P
            self._reset(EkfReset(self.time_s, "prediction", "non-finite", 0, math.nan, math.nan))
        self._renormalize_attitude()

    def _predict_step(self, u: Array, dt: float) -> None:
        model, M_diag = self._prediction_model()
        xdot, A = self._terms.predict(self.x, u, model)
        q_diag = M_diag * self.process_noise_scale  # and the rate loop's error, from the starting rates:
        q_diag[W] += self._rate_response_var(u)
        self.x, self.P = kalman.propagate(self.x, self.P, xdot, A, dt, q_diag)

    def _rate_response_var(self, u: Array) -> Array:
        """sigma^2 k_w (w* - w)^2 per rate (rad^2/s^3): the rate loop's k_w uncertain (``EkfConfig``)."""
        k_w, sigma = self.params.k_w, self.config.rate_response_rel_std
        return sigma**2 * k_w * (u[:3] - self.x[W]) ** 2

    def _prediction_model(self) -> tuple[States, Array]:
        """The added states' model and M's diagonal of this prediction: the configured ones, or,
        dead reckoning (no camera fix for ``wind_held_after_s``), the wind and the disturbance held
        (``EkfConfig``)."""
        dead_reckoning = self.time_s - self._last_fix_s > self.config.wind_held_after_s
        return self._held if dead_reckoning else (self.states, self._M_diag)

    def _apply_floor(self) -> None:
        """The floor (p_z = 0), which the paper's f does not know: as the vehicle meets it.

        Below the floor with net lift, only the downward motion stops. Without lift the vehicle
        rests: still, level at its heading, on the floor; those states are pinned in P (a
        resting vehicle neither slides nor tips), so only x, y, heading and thrust are estimated.
        """
        x = self.x
        self._resting = False
        if x[2] > 0.0:
            return
        lift_n = rotation(x[R])[2, 2] * x[PHI] - self.params.hover_thrust_n
        x[2] = 0.0
        if lift_n > 0.0:
            x[5] = max(x[5], 0.0)
            return
        self._resting = True
        x[V], x[W] = 0.0, 0.0
        x[R] = [0.0, 0.0, yaw_of(x[R])]
        self._decouple(_RESTING_PINNED, self.config.resting_std**2)
        if self._added.size:  # unobserved on the floor (_observation): nothing ties them to x
            self._decouple(self._added, np.diag(self.P)[self._added])  # a copy: kept as they are

    def _observation(self, group: Group) -> tuple[Array, Array]:
        """h(x-hat) and H = dh/dx for the observation components of ``group`` (Eq. 27, 29).

        A vehicle resting on the floor: its accelerometer reads the floor's reaction to its weight
        (``resting_accelerometer``), no drag, no thrust: no state moves it, so the wind, the external
        acceleration and the thrust are not observed there (else the filter would learn still air,
        confidently, before every take-off; ``_apply_floor`` keeps the added states apart)."""
        if group.name == "camera":  # the camera's rows alone: the position's (camera_observation)
            return camera_observation(self.x, self.params)
        index = group.index
        if group.name == "imu":  # the IMU's rows alone (imu_observation), in the message's order
            h, H = self._terms.imu(self.x)
            if group.imu_rows is not None:
                h, H = h[group.imu_rows], H[group.imu_rows]
        else:
            h, H = (
                air.observe(self.x, self.params)[index],
                air.observation_jacobian(self.x, self.params)[index],
            )
        if self._resting:
            rows = np.flatnonzero((index >= Z_A.start) & (index < Z_A.stop))
            h[rows], H[rows] = resting_accelerometer(self.x, self.params)[index[rows] - Z_A.start], 0.0
        return h, H

    # ----- update ---------------------------------------------------------------------------
    def update(self, z: Array, components: Components) -> UpdateOutcome:
        """Correct x-hat and P with the values ``z`` of the observation ``components`` (Eq. 27).

        ``components`` lists the indices into the 13-vector z = [b, rho, a, d, g, eta] that the
        message carries (or is a boolean mask of length 13); ``z`` holds exactly those values.
        An update that would leave x-hat or P non-finite is not applied (``REJECTED``); the
        filter resets instead.
        """
        group = self._group(components)
        z = np.asarray(z, dtype=float)
        if z.shape != group.index.shape:
            raise ValueError(f"z has shape {z.shape}, the components need {group.index.shape}")
        if not math.isfinite(float(z.sum())):  # a NaN or inf anywhere makes the sum non-finite
            self.counters.rejected += 1
            return UpdateOutcome.REJECTED
        h, H = self._observation(group)
        innovation = z - h
        try:
            terms = self._gate(group, H, innovation)
        except np.linalg.LinAlgError:  # a singular S: P has lost its meaning
            return self._reject_non_finite(group)
        if terms is None and len(group.sensors) > 1:
            return self._update_by_sensor(group, z)
        if terms is None:
            self.counters.gated += 1
            return UpdateOutcome.GATED
        PHt, S_inv = terms
        x_new, P_new = kalman.joseph_update(self.x, self.P, H, PHt, S_inv, group.noise_var, innovation)
        if not _finite(x_new, P_new):
            return self._reject_non_finite(group)
        self.x, self.P = x_new, P_new
        self._renormalize_attitude()
        self.counters.updates += 1
        if group.name == "camera":
            self._last_fix_s = self.time_s
        return UpdateOutcome.APPLIED

    def _update_by_sensor(self, group: Group, z: Array) -> UpdateOutcome:
        """A message whose joint update failed the gate, one sensor after the other (exact for
        independent noise): the consistent sensors are applied, each other one is gated (inflated
        for, reset by) on its own. APPLIED if any sensor was."""
        outcomes = [self.update(z[rows], group.index[rows]) for rows in group.sensors]
        return UpdateOutcome.APPLIED if UpdateOutcome.APPLIED in outcomes else outcomes[0]

    def _reject_non_finite(self, group: Group) -> UpdateOutcome:
        """The update would make x-hat or P non-finite: not applied, the filter resets instead."""
        self._reset(EkfReset(self.time_s, group.name, "non-finite", 0, math.nan, math.nan))
        return UpdateOutcome.REJECTED

    def _gate(self, group: Group, H: Array, innovation: Array) -> tuple[Array, Array] | None:
        """P H^T and S^-1 for the update if it is to be applied, else None: gated, or for a message
        of several sensors to be applied sensor by sensor. For a single sensor, inflates P, or as
        the last resort resets it, when its innovations say the filter is over-confident
        (``EkfConfig``, gating)."""
        config, health = self.config, self._health[group.key]
        PHt, S_inv, nis = kalman.gain_terms(self.P, H, group.noise_cov, innovation)
        terms = PHt, S_inv
        health.observe(min(nis, group.gate_chi2) / group.index.size, config.nis_window)
        if group.name == "camera":
            self._match_process_noise(health.nis_mean)
        if nis <= group.gate_chi2:
            for key in group.sensor_keys:  # a run of gated updates is broken for each of its sensors
                if key in self._health:
                    self._health[key].gated_in_row = 0
            return terms
        if len(group.sensors) > 1:
            return None  # to be applied sensor by sensor
        health.gated_in_row += 1
        if health.gated_in_row >= config.reset_after_gated:
            self._reset(EkfReset(self.time_s, group.name, "gated", health.gated_in_row, nis, health.nis_mean))
            health.gated_in_row = 0
            return kalman.gain_terms(self.P, H, group.noise_cov, innovation)[:2]
        if health.gated_in_row < config.inflate_after_gated:
            return None  # an outlier, as far as anyone can tell yet
        self._inflate(group.inflated, config.inflation)
        self.counters.inflations += 1
        PHt, S_inv, nis = kalman.gain_terms(self.P, H, group.noise_cov, innovation)
        if nis > group.gate_chi2:
            return None
        health.gated_in_row = 0
        return PHt, S_inv

    def _match_process_noise(self, nis_mean: float) -> None:
        """One step of the integral controller that scales M until the camera's mean NIS per
        component is 1 (``EkfConfig.noise_adapt_gain``)."""
        c = self.config
        excess = nis_mean - 1.0
        if 0.0 < excess <= c.noise_adapt_dead_band:
            return
        s = self.process_noise_scale * math.exp(c.noise_adapt_gain * excess)
        self.process_noise_scale = min(max(s, 1.0), c.noise_adapt_max_scale)

    def _inflate(self, states: NDArray[np.int_], factor: float) -> None:
        """Multiply the variance of ``states`` by ``factor``, but never past the prior's (what a
        reset would give) nor below what it is."""
        self._scale(states, np.clip(self._prior_var[states] / self._variance(states), 1.0, factor))

    def _scale(self, states: NDArray[np.int_], factors: Array) -> None:
        """Multiply the variance of each of ``states`` by its factor and each covariance by the
        roots of its two: P -> D P D with D = diag(sqrt(factor) on ``states``, 1 elsewhere), so P
        stays positive semi-definite and the correlations are kept."""
        root = np.sqrt(factors)
        self.P[states, :] *= root[:, None]
        self.P[:, states] *= root

    def _decouple(self, states: NDArray[np.int_], variance: float | Array) -> None:
        """``states`` uncorrelated with every other, with ``variance`` each."""
        self.P[states, :] = 0.0
        self.P[:, states] = 0.0
        self.P[states, states] = variance

    def _variance(self, states: NDArray[np.int_]) -> Array:
        return np.maximum(np.diag(self.P)[states], 1e-300)

    def reset(self, cause: str) -> None:
        """Position and velocity back to their prior uncertainty about the current mean, for a
        ``cause`` found outside the filter (e.g. the daemon's, an exception in ``process``)."""
        self._reset(EkfReset(self.time_s, "outside", cause, 0, math.nan, math.nan))

    def restart_clock(self, time_s: float, cause: str) -> None:
        """The vehicle's clock restarted (a reboot) or jumped: the filter's time becomes ``time_s``,
        and position and velocity go back to their prior uncertainty about the current mean (the
        vehicle may have moved meanwhile; the next camera fixes tell), a reset for ``cause``."""
        self.time_s = self._last_fix_s = float(time_s)
        self._reset(EkfReset(self.time_s, "outside", cause, 0, math.nan, math.nan))

    def take_resets(self) -> list[EkfReset]:
        """The resets since the last call, oldest first (at most the newest 32)."""
        resets = list(self._resets)
        self._resets.clear()
        return resets

    def _reset(self, reset: EkfReset) -> None:
        """Position and velocity back to their prior uncertainty, correlations dropped, and no
        other variance above its prior's; counted and recorded with ``reset``'s reason."""
        self._decouple(_MOVING, self._prior_var[_MOVING])
        self._scale(_STILL, np.minimum(self._prior_var[_STILL] / self._variance(_STILL), 1.0))
        counters = self.counters
        counters.resets += 1
        counters.resets_gated += reset.cause == "gated"
        counters.resets_non_finite += reset.cause == "non-finite"
        counters.resets_by_group[reset.group] = counters.resets_by_group.get(reset.group, 0) + 1
        self._resets.append(reset)

    def process(self, time_s: float, z: Array, components: Components, u: Array) -> UpdateOutcome:
        """``predict`` to the measurement's ``time_s`` under u, then ``update``.

        A measurement up to ``max_lag_s`` older than the filter is applied at the filter's time
        (sensor groups of one frame share a time); an older one is dropped and counted late.
        """
        if time_s < self.time_s - self.config.max_lag_s:
            self.counters.late += 1
            return UpdateOutcome.LATE
        self.predict(time_s, u)
        return self.update(z, components)

    def _group(self, components: Components) -> Group:
        c = np.asarray(components)
        index = np.flatnonzero(c) if c.dtype == np.bool_ else c.astype(np.int_)
        if c.dtype == np.bool_ and c.shape != (N_OBS,):
            raise ValueError(f"a component mask must have {N_OBS} entries, got shape {c.shape}")
        key = index.tobytes()
        group = self._groups.get(key)
        if group is None:
            distinct = index.ndim == 1 and index.size > 0 and np.unique(index).size == index.size
            if not distinct or index.min() < 0 or index.max() >= N_OBS:
                raise ValueError(f"components must be distinct indices in 0..{N_OBS - 1}, got {index}")
            noise_var = self._sensor_var[index]
            gate = float(self._gate_chi2[index.size])
            name, inflated, sensors = (
                group_name(index),
                driven_states(index, self.params, self.states),
                sensor_rows(index),
            )
            keys = tuple(index[rows].tobytes() for rows in sensors)
            rows = imu_rows(index) if name == "imu" else None
            group = Group(index, noise_var, np.diag(noise_var), gate, name, inflated, sensors, keys, rows)
            self._groups[key] = group
            self._health[key] = Health()
        return group

    def _renormalize_attitude(self) -> None:
        """Keep |r| <= pi; map P through the chart change r -> r_wrapped."""
        rx, ry, rz = self.x[R].tolist()
        if rx * rx + ry * ry + rz * rz <= math.pi * math.pi:
            return
        r, J = wrap_axis_angle(self.x[R])
        self.x[R] = r
        self.P[R, :] = J @ self.P[R, :]
        self.P[:, R] = self.P[:, R] @ J.T

    # ----- read-out -------------------------------------------------------------------------
    def wind_enu_mps(self) -> Array | None:
        """The estimated wind (world ENU, m/s); None without a wind state."""
        return None if self.config.wind is None else self.x[WIND].copy()

    def disturbance(self) -> DisturbanceEstimate | None:
        """The disturbance's estimate now (:class:`DisturbanceEstimate`); None without its states."""
        layout = self.states
        if layout.force is None:
            return None
        sigma = np.sqrt(np.diag(self.P)[np.r_[layout.force, layout.scale]])
        return DisturbanceEstimate(
            force_mps2=self.x[layout.force].copy(),
            force_std_mps2=sigma[:3],
            thrust_scale=float(self.x[layout.scale]),
            thrust_scale_std=float(sigma[3]),
        )

    def camera_nis_mean(self) -> float:
        """The camera's mean NIS per component over its last ``nis_window`` updates (1 for a
        consistent filter)."""
        return self._health[CAMERA_COMPONENTS.tobytes()].nis_mean

    def position_cov(self) -> Array:
        """Covariance (3x3, m^2) of the position p."""
        return self.P[P, P].copy()


def _finite(x: Array, P: Array) -> bool:
    """Whether x and P are finite: a NaN or inf anywhere makes their sum non-finite (and so does a
    sum beyond 1e308, which no state of this vehicle comes near); a third of np.isfinite's cost."""
    return math.isfinite(float(x.sum()) + float(P.sum()))
