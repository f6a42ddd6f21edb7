"""The quadrotor as a linear Gaussian model: relinearization about the nearest hover (IV-C).

With ``QuadrotorLqgConfig.wind`` the model is the paper's 13 states and the wind (16,
:mod:`companion.models.wind`): the wind deviation is the estimate's wind itself (the steady state
is still air), so u = u-bar - L dx leans into the estimated wind, and the closed-loop prediction
grows with its uncertainty. ``QuadrotorLqgConfig.disturbance`` (on by default) adds the external
acceleration and the thrust scale (:mod:`companion.models.disturbance`) the same way: the steady
state is the file's vehicle (no force, scale 1), the LQR feeds the estimated ones forward, and
``setpoint`` makes the thrust scale's feed-forward exact beyond the linearization. The model does
not carry the estimate's states one for one (:func:`model_view`): in the paper's drag model the
wind's force and the external acceleration are the same column of A and H, and a vertical force
is, at a hover, a thrust scale; states that only the filter's priors tell apart make the Riccati
solves ill-conditioned (7 of 219 cold solves of the paper airframe failed with all three), so the
model carries their sums: the horizontal unmodelled force and the vertical one as a thrust scale,
with the estimate's mean and covariance mapped through the same matrix.

The nearest steady state of an estimate x_hat is the hover x-bar = (p, 0, (0, 0, psi), 0, m g):
level, still, at the estimate's heading psi in (-pi, pi] (rounded to ``yaw_step_rad``); the
deviation from it takes the estimate's attitude in x-bar's branch of the axis-angle (``deviation``),
so that every heading, pi included, linearizes alike. f does not depend on p, so A, B (Eq. 28)
are the same for every position, and the model is written in absolute position: the state
deviation is x - x-bar(p = 0), its configuration C (x - x-bar) is the
position itself, and targets and obstacles stay in world coordinates. H (Eq. 29) depends on
the position relative to the overhead camera, so the Kalman gain, and with it the closed-loop
prediction, is cached per cell of ``position_step_m``; the LQR gains (A, B only) per heading bin.
A new cell's Kalman gain is refined from the first one built (the path's start; Newton-Kleinman, a
few Lyapunov solves), which is exact and several times cheaper than a fresh Riccati solve, and
makes a cell's model a function of its key alone, whichever order or thread builds it.

A vehicle leaning into a force its file lacks (several times the file's drag in a 2 m/s wind leans
it 30-50 degrees) is far from that level hover: there its thrust phi holds its weight with phi cos
(tilt), and its thrust's horizontal part is g tan(tilt) per unit of lift, where the level model has
phi and g tilt. With the thrust scale a state, ``deviation`` takes the estimate in those terms: the
thrust and the scale times cos(tilt) (the tilt's loss of lift is a thrust scale, so ``setpoint``
divides it out exactly, as it does a payload's), and the attitude deviation changed, least, so that
the model's horizontal thrust per unit of lift is the vehicle's (:func:`_tilt_correction`). Before,
the model took a vehicle leaning still at 35 degrees for one climbing at 2.2 m/s^2, cut its thrust,
and it sank; and fed a force forward with a tilt that made 1.2-1.4 times that force. What is still
the level hover's: the rates' effect on that tilt (sec^2(tilt) along it) and the covariance
(``model_cov`` maps P as at the level hover).

``prewarm(keys)`` builds cells ahead of need (the controller's cells along its guiding path, in a
background worker when a mission is accepted): the cache is shared under a lock with the control
thread, and each build runs outside it, so neither waits for the other's solve.

A cell whose gains cannot be solved raises :class:`LinearizationError`. Its model depends on the
cache key alone (the warm start only speeds the solve), so the failure is remembered and the next
lookups raise at once: a vehicle held in such a cell does not pay for a cold Riccati solve
(16-44 ms here, more than a camera period) every cycle.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.lqg import InputLimits, LinearGaussianModel, lqr_gains
from companion.lqg.gains import kalman_gain, kalman_gain_near
from companion.models import quadrotor as quad
from companion.models import wind as air
from companion.models.disturbance import DisturbanceModel

Array = NDArray[np.float64]
Key = tuple[int, int, int, int]  # (heading bin, cell x, cell y, cell z)
KLEINMAN_COLD_ITERATIONS = 40  # Newton-Kleinman steps from the paper's solution (_cold_kalman)
SATURATION_TOLERANCE = 1e-9  # of an input's range: beyond its limit by more than rounding (setpoint)
MIN_TILT_COS = 0.25  # beyond this tilt (75 degrees) the deviation takes no tilt correction (_tilt_correction)
TILT_JACOBIANS_KEPT = 256  # steady states whose tilt Jacobian is kept (one per heading bin flown)
MIN_THRUST_SCALE = 0.2  # the thrust scale a setpoint divides by is at least this (a wild estimate's)
PREWARM_HEADROOM = 64  # cache entries prewarm leaves free (a 0.5 m cell's model is ~85 KB)


@dataclass(frozen=True)
class LqgSetup:
    """A :class:`QuadrotorLqg`'s inputs, and the Kalman solution its cells are refined from: all a
    worker process needs to build the same cells (picklable)."""

    params: quad.QuadrotorParams
    noise_scale: float
    config: "QuadrotorLqgConfig"
    reference_kalman: tuple[Array, Array] | None


@dataclass(frozen=True)
class ModelView:
    """How the model's states come from the estimate's: x_model = T x_estimate, P_model = T P T^T.

    ``linearized`` is the layout A, B and H are computed in, ``keep`` the states of it the model
    keeps, ``scale`` the thrust scale's index in the model (None: not a state)."""

    linearized: air.States
    keep: NDArray[np.int_]
    T: Array
    scale: int | None


def model_view(params: quad.QuadrotorParams, estimate: air.States) -> ModelView:
    """The model's view of an estimate laid out as ``estimate``: without a disturbance, the
    estimate's own states; with one, the paper's 13, the horizontal force a_x + (k_v / m) w_x,
    a_y + (k_v / m) w_y (the wind's drag and the external acceleration, world ENU, m/s^2) and the
    thrust scale theta + (a_z + (k_v / m) w_z) / g (a vertical force per unit mass a is, at a
    hover, a thrust scale of 1 + a / g): 16 states."""
    n = estimate.n
    if estimate.disturbance is None:
        return ModelView(estimate, np.arange(n), np.eye(n), None)
    linearized = air.States(None, estimate.disturbance)
    force = linearized.force
    keep = np.r_[np.arange(quad.N_STATE), force.start, force.start + 1, linearized.scale]
    T = np.zeros((len(keep), n))
    T[: quad.N_STATE, : quad.N_STATE] = np.eye(quad.N_STATE)
    scale, g = len(keep) - 1, params.gravity_mps2
    e = estimate.force.start
    T[quad.N_STATE, e] = T[quad.N_STATE + 1, e + 1] = 1.0
    T[scale, estimate.scale], T[scale, e + 2] = 1.0, 1.0 / g
    if estimate.wind is not None:
        drag = params.k_v / params.mass_kg  # the wind's force per unit mass, per m/s (the paper's drag)
        w = air.WIND.start
        T[quad.N_STATE, w] = T[quad.N_STATE + 1, w + 1] = drag
        T[scale, w + 2] = drag / g
    return ModelView(linearized, keep, T, scale)


class LinearizationError(ValueError):
    """No linearized model for a cell: its LQR or Kalman gains have no stabilizing solution."""


@dataclass(frozen=True)
class QuadrotorLqgConfig:
    """LQR weights (Eq. 4) and relinearization grid for the quadrotor."""

    q_position: float = 1.0  # Q = q I on the position error (1/m^2)
    r_rate: float = 1.0  # R on commanded body rates (1/(rad/s)^2)
    r_thrust: float = 0.5  # R on commanded thrust (1/N^2)
    q_yaw: float = 1.0  # Q_x on the heading deviation: keeps yaw from drifting (E needs it damped)
    yaw_step_rad: float = np.deg2rad(5.0)
    position_step_m: float = 0.5
    # the air mass the model carries (companion.models.wind): the LQR feeds the estimated wind
    # forward, and the prediction carries its uncertainty and gusts
    wind: air.WindModel | None = None  # the same as the EKF's (EkfConfig.wind); None: the paper's 13 states
    # what the airframe file gets wrong (companion.models.disturbance), on for every airframe: the
    # same as the EKF's (EkfConfig.disturbance); None: not estimated (the behaviour before issue 26)
    disturbance: DisturbanceModel | None = DisturbanceModel()
    cache_size: int = 512  # models kept (least recently used dropped); as many failed cells remembered

    @cached_property
    def states(self) -> air.States:
        """The states beyond the paper's 13: the wind's and the disturbance's, as configured (the
        disturbance's horizontal force small beside a wind state: ``DisturbanceModel.beside_wind``)."""
        disturbance = self.disturbance
        if disturbance is not None and self.wind is not None:
            disturbance = disturbance.beside_wind()
        return air.States(self.wind, disturbance)


class QuadrotorLqg:
    """Builds and caches the linearized LinearGaussianModel for a given estimate."""

    def __init__(
        self, params: quad.QuadrotorParams, noise_scale: float, config: QuadrotorLqgConfig | None = None
    ) -> None:
        if not np.isfinite(noise_scale) or noise_scale < 0:
            raise ValueError(f"noise_scale must be >= 0, got {noise_scale}")
        self.params = params
        self.noise_scale = float(noise_scale)
        self.config = config or QuadrotorLqgConfig()
        self._cache: OrderedDict[Key, LinearGaussianModel] = OrderedDict()
        self._failed: OrderedDict[Key, str] = OrderedDict()  # cells whose gains failed, and why
        self._lqr: dict[int, tuple[Array, Array]] = {}  # per heading bin: (L, E)
        # (K, P) of the first cell built: every later cell's Kalman gain is refined from it, so a
        # cell's model depends on its key alone, whichever order (or thread) builds the cells
        self._reference_kalman: tuple[Array, Array] | None = None
        self.hits = 0
        self.misses = 0
        self.prewarmed = 0  # cells built by prewarm, ahead of need
        self._lock = threading.Lock()  # the cache, shared with a prewarm worker
        c = self.config
        self.view = model_view(params, c.states)
        n = len(self.view.keep)
        self.C = np.hstack([np.eye(3), np.zeros((3, n - 3))])
        self.Q = c.q_position * np.eye(3)
        self.R = np.diag([c.r_rate] * 3 + [c.r_thrust])
        Q_x = np.zeros((n, n))
        Q_x[8, 8] = c.q_yaw
        self.Q_x = Q_x
        T = self.view.T
        self.M = T @ air.motion_noise(params, self.noise_scale, c.states) @ T.T
        # With no motion noise the estimate is exact (P = 0, K = 0) and N only needs to be valid.
        self.N = params.N(self.noise_scale if self.noise_scale > 0 else 1.0)
        self.u_bar = quad.hover_input(params)
        rate = params.max_rate_radps
        self._u_lo = np.array([-rate, -rate, -rate, 0.0])  # body rates FLU (rad/s), thrust (N)
        self._u_hi = np.array([rate, rate, rate, params.max_thrust_n])
        self._u_beyond = SATURATION_TOLERANCE * (self._u_hi - self._u_lo)  # what setpoint counts as saturated

    def steady_state(self, x_hat: Array) -> tuple[Array, Key]:
        """x-bar(p = 0) at the binned heading of x_hat, and the cache key of x_hat's cell."""
        c = self.config
        yaw_bin = int(np.round(quad.yaw_of(x_hat[quad.R]) / c.yaw_step_rad))
        cell = tuple(int(v) for v in np.floor(x_hat[quad.P] / c.position_step_m))
        x_bar = self._hover(yaw_bin * c.yaw_step_rad)[self.view.keep]
        return x_bar, (yaw_bin, *cell)

    def model_for(self, x_hat: Array) -> tuple[LinearGaussianModel, Array]:
        """The linearized model at the nearest steady state of x_hat, and x-bar(p = 0); raises
        LinearizationError for a cell whose gains have no solution (remembered)."""
        x_bar, key = self.steady_state(x_hat)
        with self._lock:
            model = self._cache.get(key)
            if model is not None:
                self.hits += 1
                self._cache.move_to_end(key)
                return model, x_bar
            if key in self._failed:
                raise LinearizationError(self._failed[key])
            self.misses += 1
        return self._built(key), x_bar

    def prewarm(self, keys: Iterable[Key], times: Array, stop: threading.Event | None = None) -> int:
        """Build the models of ``keys`` not cached yet, with their closed-loop predictions over
        ``times`` (Eq. 22-24), until ``stop`` is set; a cell that fails is remembered, as a miss's
        would be. At most :attr:`prewarm_limit` cells. The number built."""
        built = 0
        for key in keys:
            if (stop is not None and stop.is_set()) or built >= self.prewarm_limit:
                break
            if self.known(key):
                continue
            try:
                self.build_cell(key, times)
            except LinearizationError:
                continue
            built += 1
            time.sleep(0)  # let the control thread have the GIL between cells
        with self._lock:
            self.prewarmed += built
        return built

    @property
    def prewarm_limit(self) -> int:
        """The most cells a prewarm builds: the cache's size less ``PREWARM_HEADROOM`` (room for the
        cells a flight still meets)."""
        return self.config.cache_size - PREWARM_HEADROOM

    def known(self, key: Key) -> bool:
        """Whether the cell ``key`` is cached, or known to fail."""
        with self._lock:
            return key in self._cache or key in self._failed

    def build_cell(self, key: Key, times: Array) -> LinearGaussianModel:
        """The model of the cell ``key`` with its closed-loop prediction over ``times``, built now and
        remembered (or its failure: LinearizationError)."""
        model = self._built(key)
        model.prediction(times)
        return model

    def _hover(self, yaw_rad: float) -> Array:
        """x-bar(p = 0) at heading ``yaw_rad`` in the linearization's layout (the model's states and
        those it folds, at the file's vehicle: no force, scale 1)."""
        return air.hover_state(np.zeros(3), yaw_rad, self.params, self.view.linearized)

    def worker_setup(self) -> "LqgSetup":
        """What another process needs to build this object's cells bit for bit (:meth:`from_setup`)."""
        return LqgSetup(self.params, self.noise_scale, self.config, self._reference_kalman)

    @classmethod
    def from_setup(cls, setup: "LqgSetup") -> "QuadrotorLqg":
        lqg = cls(setup.params, setup.noise_scale, setup.config)
        lqg._reference_kalman = setup.reference_kalman
        return lqg

    def adopt(self, key: Key, model: LinearGaussianModel | None, failure: str | None = None) -> None:
        """Take the cell ``key`` built elsewhere (``model``; None: it failed, for ``failure``),
        unless it is known already; a model adopted counts as prewarmed."""
        with self._lock:
            if key in self._cache or key in self._failed:
                return
            if model is None:
                _remember(self._failed, key, failure or f"no model for cell {key}", self.config.cache_size)
                return
            _remember(self._cache, key, model, self.config.cache_size)
            self.prewarmed += 1

    def _built(self, key: Key) -> LinearGaussianModel:
        """Build the cell ``key`` (outside the lock) and remember it, or its failure."""
        try:
            model = self._build(key)
        except (ArithmeticError, ValueError) as exc:  # LinAlgError is a ValueError
            reason = f"no model for cell {key}: {type(exc).__name__}: {exc}"
            with self._lock:
                _remember(self._failed, key, reason, self.config.cache_size)
            raise LinearizationError(reason) from exc
        with self._lock:
            _remember(self._cache, key, model, self.config.cache_size)
        return model

    def _build(self, key: Key) -> LinearGaussianModel:
        """A, B, H at the centre of the cell ``key``, with the LQR gains of its heading bin and
        its Kalman gain (solved now: a failure raises here, not on first use)."""
        centre = (np.array(key[1:]) + 0.5) * self.config.position_step_m
        x_lin = self._hover(key[0] * self.config.yaw_step_rad)
        x_lin[quad.P] = centre
        keep = self.view.keep
        A, B = air.dynamics_jacobians(x_lin, self.u_bar, self.params, self.view.linearized)
        A, B, H = A[np.ix_(keep, keep)], B[keep], air.observation_jacobian(x_lin, self.params)[:, keep]
        lqr = self._lqr.get(key[0])
        if lqr is None:
            lqr = self._lqr[key[0]] = lqr_gains(A, B, self.C, self.Q, self.R, self.Q_x)
        ref = self._reference_kalman
        kalman = self._cold_kalman(A, H) if ref is None else kalman_gain_near(A, H, self.M, self.N, ref[1])
        model = LinearGaussianModel(
            A, B, self.C, self.Q, self.R, H, self.M, self.N, Q_x=self.Q_x, known_lqr=lqr, known_kalman=kalman
        )
        if ref is None:
            self._reference_kalman = model.kalman
        return model

    def _cold_kalman(self, A: Array, H: Array) -> tuple[Array, Array]:
        """The Kalman gain of a first cell (Eq. 17-18), solved cold. With the disturbance's slow
        modes the Hamiltonian's reordering can fail on a well-posed model ("too far from generalized
        Schur form"); then Newton-Kleinman from the paper's 13 states' solution, the added states
        at zero covariance: A - K H is block-triangular there (nothing drives the added states),
        so the start is stabilizing and Kleinman's iterates converge to the stabilizing solution."""
        try:
            return kalman_gain(A, H, self.M, self.N)
        except ValueError:
            if self.view.scale is None:
                raise
        n, q = len(A), quad.N_STATE
        guess = np.zeros((n, n))
        guess[:q, :q] = kalman_gain(A[:q, :q], H[:, :q], self.M[:q, :q], self.N)[1]
        return kalman_gain_near(A, H, self.M, self.N, guess, max_iterations=KLEINMAN_COLD_ITERATIONS)

    def deviation(self, x_hat: Array, x_bar: Array) -> Array:
        """x_hat - x-bar, the attitude taken in x-bar's branch of the axis-angle first.

        Near a heading of pi a rotation has two axis-angle vectors (r and (|r| - 2 pi) r_hat, one
        each side of the ball's rim), and x_hat's (the EKF keeps |r| <= pi) need not be the one next
        to x-bar's (0, 0, psi) with psi in (-pi, pi]; subtracting across branches gives a deviation
        of about 2 pi in yaw and tilts of the wrong sign. So dx[R] = r* - r-bar with r* = r + 2 pi k
        r_hat, k in {-1, 0, 1}, nearest r-bar (:func:`~companion.models.quadrotor.axis_angle_near`):
        the deviation in the chart the model is linearized in (Eq. 28 about x-bar). With the thrust
        scale a state, the thrust, the scale and the tilt are taken in the level model's terms (the
        tilt's loss of lift, :func:`_tilt_correction`; the module's docs).
        """
        x_full = self.full_state(x_hat)
        dx = self.view.T @ x_full - x_bar
        dx[quad.R] = quad.axis_angle_near(x_hat[quad.R], x_bar[quad.R]) - x_bar[quad.R]
        scale = self.view.scale
        if scale is not None:  # the tilt's loss of lift, as a thrust scale (:meth:`setpoint`)
            b = quad.rotation(x_hat[quad.R])[:, 2]  # the thrust's direction, world ENU
            loss = float(b[2]) - 1.0
            dx[quad.PHI] += loss * float(x_full[quad.PHI])
            dx[scale] += loss * float(x_full[self.config.states.scale])
            dx[quad.R] += _tilt_correction(x_bar[quad.R], dx[quad.R], b)
        return dx

    def full_state(self, x_hat: Array) -> Array:
        """x_hat with the model's states it lacks (an estimate of the paper's 13, or with the wind
        alone, before the disturbance) at the file's vehicle: no wind, no force, scale 1."""
        n = self.config.states.n
        if len(x_hat) == n:
            return x_hat
        return np.concatenate(
            [x_hat, air.hover_state(np.zeros(3), 0.0, self.params, self.config.states)[len(x_hat) :]]
        )

    def model_cov(self, P: Array) -> Array:
        """The estimate's covariance P in the model's states (T P T^T, :func:`model_view`), the
        states :meth:`full_state` adds known exactly (zero variance). A noise-free plan (the
        paper's maximum-likelihood runs) knows the added states (the wind, the disturbance) as it
        knows their motion (no process noise, ``motion_noise``): their variance is zero there too,
        or a thrust scale not yet learnt (on the floor, which cannot teach it) would spread its
        prediction, which no Kalman gain of a noise-free model narrows, into every obstacle."""
        n, T = self.config.states.n, self.view.T
        if len(P) < n or self.noise_scale == 0.0:
            full = np.zeros((n, n))
            known = min(len(P), quad.N_STATE if self.noise_scale == 0.0 else n)
            full[:known, :known] = P[:known, :known]
            P = full
        return P if self.view.scale is None else T @ P @ T.T

    def control(self, model: LinearGaussianModel, dx: Array, target: Array) -> Array:
        """u = u-bar - L dx + E c (Eq. 19 about the steady state), clamped to the vehicle's limits."""
        return self.setpoint(model, dx, target)[0]

    def setpoint(self, model: LinearGaussianModel, dx: Array, target: Array) -> tuple[Array, bool]:
        """:meth:`control`'s u, and whether it was clamped (u-bar - L dx + E c outside the vehicle's
        limits: a saturated setpoint). A setpoint on a limit is not beyond it: with input limits the
        furthest target the selection keeps puts the input commanded now on the limit itself (the
        boundary of its half-space at t = 0, where the input is known), up to rounding, so the
        clamp counts only a miss of more than ``SATURATION_TOLERANCE`` of the input's range.

        With the thrust scale theta = 1 + dtheta a state, the linear model (about theta = 1) means
        the vehicle to make the thrust phi* + phi-bar dtheta; it makes theta phi*, so the thrust
        sent is (phi* + phi-bar dtheta) / theta: exact at any scale (the LQR's feed-forward of a
        thrust scale, which enters in the input's own channel, is phi* = phi-bar (1 - dtheta),
        giving phi-bar / theta, the hover thrust of the vehicle flown), where the linear u alone
        is off by phi-bar dtheta^2 (5 % of the hover thrust for a vehicle 30 % heavier)."""
        u = self.u_bar + model.control(dx, target)
        if self.view.scale is not None:
            d_theta = float(dx[self.view.scale])  # the thrust sent: u-bar + (u - u-bar) / theta
            u[3] = (u[3] + self.u_bar[3] * d_theta) / max(1.0 + d_theta, MIN_THRUST_SCALE)
        beyond = self._u_beyond
        saturated = bool(np.any((u < self._u_lo - beyond) | (u > self._u_hi + beyond)))
        return np.clip(u, self._u_lo, self._u_hi, out=u), saturated

    def input_limits(self, dx: Array | None = None) -> InputLimits:
        """The vehicle's rate and thrust limits about u-bar, in the models' input coordinates
        (select_target's ``input_limits``): rates within +-max_rate_radps, thrust 0 to max_thrust_n.
        With the thrust scale a state, the thrust sent is u-bar + (u - u-bar) / theta (``setpoint``),
        so the model's thrust is within theta times the thrust's limits about u-bar, theta that of
        the deviation ``dx`` (:meth:`deviation`: the tilt's loss of lift included; None: 1)."""
        lo, hi = self._u_lo - self.u_bar, self._u_hi - self.u_bar
        scale = self.view.scale
        if dx is not None and scale is not None:
            theta = max(1.0 + float(dx[scale]), MIN_THRUST_SCALE)
            lo[3], hi[3] = lo[3] * theta, hi[3] * theta
        return InputLimits(lo, hi)


def _tilt_correction(r_bar: Array, dr: Array, b: Array) -> Array:
    """The least change of the attitude deviation ``dr`` about ``r_bar`` that makes the model's
    horizontal thrust per unit of vertical thrust the vehicle's: J (dr + d) = b_xy / b_z, with J the
    linearization's d b_xy / d dr at r_bar (b = exp([r_bar + dr]) e3 ~ R-bar (e3 - [e3] J_r dr)).
    The linear model's is J dr, b_xy / b_z to first order: it misses tan(tilt) / tilt (14 % at 34
    degrees) of the force a tilted vehicle makes. Zero beyond 75 degrees of tilt."""
    if b[2] < MIN_TILT_COS:
        return np.zeros(3)
    J, JJt = _tilt_jacobian(r_bar.tobytes())
    miss = b[:2] / b[2] - J @ dr
    return J.T @ np.linalg.solve(JJt, miss)


@lru_cache(maxsize=TILT_JACOBIANS_KEPT)
def _tilt_jacobian(r_bar_bytes: bytes) -> tuple[Array, Array]:
    """J = d b_xy / d dr at r-bar (its bytes: a few steady states, one per heading bin) and J J^T,
    for :func:`_tilt_correction` (read-only: cached)."""
    r_bar = np.frombuffer(r_bar_bytes)
    J = (-quad.rotation(r_bar) @ quad.skew(np.array([0.0, 0.0, 1.0])) @ quad.right_jacobian(r_bar))[:2]
    return J, J @ J.T


def _remember(table: OrderedDict, key: Key, value: object, size: int) -> None:
    """Store ``value`` under ``key`` in the least-recently-used ``table`` of at most ``size`` entries."""
    table[key] = value
    if len(table) > size:
        table.popitem(last=False)
