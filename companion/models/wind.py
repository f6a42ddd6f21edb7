"""The quadrotor with more states than the paper's 13: the air mass (three) and the disturbance
(four, :mod:`companion.models.disturbance`), the model the companion estimates and controls with,
so that it flies in wind and flies a vehicle its file does not describe exactly.

State x = [x_q (13, the paper's state, :mod:`companion.models.quadrotor`), w (3, wind, world
ENU, m/s; with a wind model), a_ext (3, external acceleration, world ENU, m/s^2) and theta (thrust
scale; with a disturbance model)]; :class:`States` gives the layout. The quadrotor's drag acts on
the airspeed v - w; the accelerometer reads it, and a_ext. The wind is a first-order Gauss-Markov
process (as EKF2 and EKF3 model wind, a slowly varying state):

    w' = -w / tau + n_w,    n_w ~ N(0, (2 sigma^2 / tau) I)

with stationary standard deviation sigma: ``tau`` large makes the wind nearly a random walk
that the accelerometer and the camera reveal; a finite ``tau`` keeps the mode stable, so the
LQR (Eq. 6-7, stabilizability) and the Kalman gain (Eq. 17-18, detectability) of the generic
core exist for the augmented model. The LQR then feeds the estimated wind forward (the
controller leans into it: offset-free to within the model's linearization), and the closed-loop
prediction of the LQG-Obstacle (Eq. 22-24) carries the wind's uncertainty and its gusts, so
gusts and a poorly known wind grow the obstacle. The disturbance's two states are the same kind
of process (their module's docstring).

Every function takes the augmentation as ``model``: a :class:`States`, or a
:class:`WindModel` / None for the wind alone / the paper's 13 states.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.models import quadrotor as quad
from companion.models.disturbance import N_DISTURBANCE, N_FORCE, DisturbanceModel

Array = NDArray[np.float64]

N_WIND = 3
N_STATE = quad.N_STATE + N_WIND  # 16 with the wind alone
WIND = slice(quad.N_STATE, N_STATE)  # the wind's place whenever there is a wind state


@dataclass(frozen=True)
class WindModel:
    """The estimator's and controller's belief about the air mass (not the simulator's wind)."""

    time_constant_s: float = 10.0  # tau: how long a wind persists
    std_mps: float = 1.0  # sigma: the typical wind (prior and stationary standard deviation)

    def __post_init__(self) -> None:
        if not (self.time_constant_s > 0 and self.std_mps > 0):
            raise ValueError(f"wind model needs tau > 0 and sigma > 0, got {self}")

    @property
    def noise_density(self) -> float:
        """The spectral density 2 sigma^2 / tau of n_w ((m/s)^2 / s)."""
        return 2.0 * self.std_mps**2 / self.time_constant_s


@dataclass(frozen=True)
class States:
    """The augmentation: the wind (None: none) and the disturbance (None: none) after the paper's
    13 states, in that order."""

    wind: WindModel | None = None
    disturbance: DisturbanceModel | None = None

    @cached_property
    def n(self) -> int:
        """The state's length: 13, 16, 17 or 20."""
        added = N_WIND * (self.wind is not None) + N_DISTURBANCE * (self.disturbance is not None)
        return quad.N_STATE + added

    @cached_property
    def force(self) -> slice | None:
        """a_ext's slice (world ENU, m/s^2), None without a disturbance."""
        if self.disturbance is None:
            return None
        start = quad.N_STATE + N_WIND * (self.wind is not None)
        return slice(start, start + N_FORCE)

    @cached_property
    def scale(self) -> int | None:
        """theta's index, None without a disturbance."""
        return None if self.force is None else self.force.stop


def states(model: States | WindModel | None) -> States:
    """``model`` as a :class:`States` (a WindModel or None: the wind alone, or nothing)."""
    return model if isinstance(model, States) else States(wind=model)


def state_dim(model: States | WindModel | None) -> int:
    """The augmented state's length (13 for the paper's model alone)."""
    return states(model).n


def _parts(x: Array, s: States) -> tuple[Array, Array | None, Array | None, float]:
    """(x_q, wind or None, a_ext or None, theta (1 without a disturbance)) of x."""
    wind = x[WIND] if s.wind is not None else None
    if s.force is None:
        return x[: quad.N_STATE], wind, None, 1.0
    return x[: quad.N_STATE], wind, x[s.force], float(x[s.scale])


def _scaled_input(u: Array, theta: float) -> Array:
    """u with its thrust scaled by theta: what the vehicle makes of u."""
    if theta == 1.0:
        return u
    scaled = np.array(u, dtype=float)
    scaled[3] *= theta
    return scaled


def _effective_wind(w: Array | None, a_ext: Array | None, params: quad.QuadrotorParams) -> Array | None:
    """The wind whose drag -k_v (v - w_eff) / m is the drag of w plus a_ext: w + (m / k_v) a_ext,
    so the paper's functions compute the external acceleration's terms with the wind's, one rotation
    for both (None where a_ext is not a state, or the file has no drag: then it is added apart)."""
    if a_ext is None or params.k_v <= 0.0:
        return w
    scaled = (params.mass_kg / params.k_v) * a_ext
    return scaled if w is None else w + scaled


def _folded(params: quad.QuadrotorParams) -> bool:
    """Whether :func:`_effective_wind` carries a_ext (a file with drag)."""
    return params.k_v > 0.0


def dynamics(x: Array, u: Array, params: quad.QuadrotorParams, model: States | WindModel | None) -> Array:
    """f(x, u) of the augmented state; the paper's f for a 13-D state."""
    s = states(model)
    x_q, w, a_ext, theta = _parts(x, s)
    f = quad.dynamics(x_q, _scaled_input(u, theta), params, _effective_wind(w, a_ext, params))
    if s.n == quad.N_STATE:
        return f
    out = np.empty(s.n)
    out[: quad.N_STATE] = f
    if s.wind is not None:
        out[WIND] = -w / s.wind.time_constant_s
    if a_ext is not None:
        if not _folded(params):
            out[3:6] += a_ext
        out[s.force] = -a_ext / s.disturbance.force_time_constant_s
        out[s.scale] = -(theta - 1.0) / s.disturbance.scale_time_constant_s
    return out


def dynamics_jacobians(
    x: Array, u: Array, params: quad.QuadrotorParams, model: States | WindModel | None
) -> tuple[Array, Array]:
    """A = df/dx and B = df/du (n x 4) of the augmented model (Eq. 28 with the added states)."""
    s = states(model)
    A, B_q = state_jacobian(x, u, params, s), quad.input_jacobian(params)
    if s.n == quad.N_STATE:
        return A, B_q
    B = np.zeros((s.n, quad.N_INPUT))
    B[: quad.N_STATE] = B_q
    if s.disturbance is not None:
        B[quad.PHI, 3] *= float(x[s.scale])
    return A, B


def state_jacobian(
    x: Array, u: Array, params: quad.QuadrotorParams, model: States | WindModel | None
) -> Array:
    """A = df/dx of the augmented model alone (what the EKF's prediction needs of
    :func:`dynamics_jacobians`): the paper's 13 x 13 block, the added states' constant rows and
    columns (:func:`_added_block`), and the two that move, the wind's drag on the paper's states
    and the thrust scale's k_phi phi*."""
    s = states(model)
    x_q = x[: quad.N_STATE]
    A_q = quad.state_jacobian(x_q, params)
    if s.n == quad.N_STATE:
        return A_q
    A = _added_block(s).copy()
    A[: quad.N_STATE, : quad.N_STATE] = A_q
    if s.wind is not None:
        A[: quad.N_STATE, WIND] = quad.wind_jacobians(x_q, params)[0]
    if s.disturbance is not None:
        A[quad.PHI, s.scale] = params.k_phi * float(u[3])
    return A


@lru_cache(maxsize=16)
def _added_block(s: States) -> Array:
    """The part of A that depends on the layout alone: the wind's and the disturbance's decay, and
    a_ext's unit column in v' (read-only: cached)."""
    A = np.zeros((s.n, s.n))
    if s.wind is not None:
        A[WIND, WIND] = -np.eye(N_WIND) / s.wind.time_constant_s
    if s.disturbance is not None:
        d = s.disturbance
        A[quad.V, s.force] = np.eye(N_FORCE)
        A[s.force, s.force] = -np.eye(N_FORCE) / d.force_time_constant_s
        A[s.scale, s.scale] = -1.0 / d.scale_time_constant_s
    return A


def _accel_force(x_q: Array, a_ext: Array) -> tuple[Array, Array, Array]:
    """The accelerometer's reading of a_ext: exp([r])^T a_ext (3,), its derivative in r (3x3) and
    in a_ext (exp([r])^T)."""
    Rt = quad.rotation(x_q[quad.R]).T
    return Rt @ a_ext, Rt @ quad.skew(a_ext) @ quad.right_jacobian(-x_q[quad.R]), Rt


def observe(x: Array, params: quad.QuadrotorParams) -> Array:
    """h(x) (13,): the paper's observations with the accelerometer reading the airspeed's drag
    and a_ext (the added states by x's length, :func:`layout_of`)."""
    s = layout_of(x)
    x_q, w, a_ext, _ = _parts(x, s)
    h = quad.observe(x_q, params, _effective_wind(w, a_ext, params))
    if a_ext is not None and not _folded(params):
        h[quad.Z_A] += _accel_force(x_q, a_ext)[0]
    return h


def observation_jacobian(x: Array, params: quad.QuadrotorParams) -> Array:
    """H = dh/dx (13 x n) of the augmented model (Eq. 29 with the added states)."""
    s = layout_of(x)
    x_q, w, a_ext, _ = _parts(x, s)
    H_q = quad.observation_jacobian(x_q, params, _effective_wind(w, a_ext, params))
    if s.n == quad.N_STATE:
        return H_q
    H = np.zeros((quad.N_OBS, s.n))
    H[:, : quad.N_STATE] = H_q
    _added_columns(H, quad.Z_A, x_q, w, a_ext, s, params)
    return H


def _added_columns(
    H: Array,
    rows: slice,
    x_q: Array,
    w: Array | None,
    a_ext: Array | None,
    s: States,
    params: quad.QuadrotorParams,
) -> None:
    """The accelerometer ``rows`` of H's added columns (and, with a_ext not folded into the wind,
    its attitude terms): the wind's (k_v / m) exp([r])^T and a_ext's exp([r])^T, both read off the
    velocity's column -(k_v / m) exp([r])^T where the file has drag."""
    if w is None and a_ext is None:
        return
    if _folded(params):
        Rt = -(params.mass_kg / params.k_v) * H[rows, quad.V]
    else:
        Rt = quad.rotation(x_q[quad.R]).T
    if w is not None:
        H[rows, WIND] = (params.k_v / params.mass_kg) * Rt
    if a_ext is not None:
        if not _folded(params):
            H[rows, quad.R] += _accel_force(x_q, a_ext)[1]
        H[rows, s.force] = Rt


def imu_observation(x: Array, params: quad.QuadrotorParams) -> tuple[Array, Array]:
    """h (10,) and H (10 x n) of the IMU's components alone
    (:func:`companion.models.quadrotor.imu_observation`, with the added states' columns)."""
    s = layout_of(x)
    x_q, w, a_ext, _ = _parts(x, s)
    h, H_q = quad.imu_observation(x_q, params, _effective_wind(w, a_ext, params))
    if s.n == quad.N_STATE:
        return h, H_q
    H = np.zeros((len(quad.IMU_COMPONENTS), s.n))
    H[:, : quad.N_STATE] = H_q
    rows = slice(quad.Z_A.start - 3, quad.Z_A.stop - 3)
    if a_ext is not None and not _folded(params):
        h[rows] += _accel_force(x_q, a_ext)[0]
    _added_columns(H, rows, x_q, w, a_ext, s, params)
    return h, H


def layout_of(x: Array) -> States:
    """The layout of a state by its length (13, 16, 17 or 20; the observations depend on the
    layout alone, not on the added states' time constants)."""
    layout = _LAYOUTS.get(len(x))
    if layout is None:
        raise ValueError(f"a state has 13, 16, 17 or 20 components, got {len(x)}")
    return layout


# each length's layout, made once (layout_of is on every observation's path)
_LAYOUTS = {
    layout.n: layout
    for layout in (States(w, d) for w in (None, WindModel()) for d in (None, DisturbanceModel()))
}


def motion_noise(params: quad.QuadrotorParams, noise_scale: float, model: States | WindModel | None) -> Array:
    """M: the quadrotor's motion noise at ``noise_scale`` and the added states' process noise."""
    s = states(model)
    M = np.zeros((s.n, s.n))
    M[: quad.N_STATE, : quad.N_STATE] = params.M(noise_scale)
    # a noise-free plan (noise scale 0, the paper's maximum-likelihood runs) knows them too
    on = noise_scale > 0
    if s.wind is not None:
        M[WIND, WIND] = (s.wind.noise_density if on else 0.0) * np.eye(N_WIND)
    if s.disturbance is not None:
        M[s.force, s.force] = np.diag(s.disturbance.force_noise_density if on else np.zeros(N_FORCE))
        M[s.scale, s.scale] = s.disturbance.scale_noise_density if on else 0.0
        M[quad.PHI, quad.PHI] += s.disturbance.thrust_noise_density_n2ps if on else 0.0
    return M


def hover_state(
    position: Array, yaw_rad: float, params: quad.QuadrotorParams, model: States | WindModel | None
) -> Array:
    """The steady state of a vehicle its file describes, in still air: the paper's hover, no wind,
    no external force, thrust scale 1."""
    s = states(model)
    x = np.zeros(s.n)
    x[: quad.N_STATE] = quad.hover_state(position, yaw_rad, params)
    if s.scale is not None:
        x[s.scale] = 1.0
    return x
