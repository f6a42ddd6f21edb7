"""The paper's quadrotor (Section V-B-2): 13-D state, non-linear dynamics f and observations h.

Paper world frame: x east, y north, z up (m); body frame x forward, y left, z up. State

    x = [p (3), v (3), r (3, axis-angle), w (3, body rates, rad/s), phi (1, collective thrust, N)]
    u = [w* (3, commanded body rates, rad/s), phi* (1, commanded thrust, N)]

Dynamics (V-B-2), with an optional wind w (world, m/s; zero in the paper) so drag acts on the
airspeed v - w:
    p' = v
    v' = [0 0 -g] + (exp([r]) [0 0 phi] - k_v (v - w)) / m
    r' = w + [r] w / 2
    w' = k_w (w* - w)
    phi' = k_phi (phi* - phi)

Observations z = [b (2), rho (1), a (3), d (3), g (3), eta (1)] (13):
    b = (p_xy - cam_xy) / (cam_z - p_z)          overhead camera, normalized image position
    rho = arcsin(r_ball / |p - cam|)              apparent radius of the ball (rad)
    a = ([0 0 phi] - exp([r])^T k_v (v - w)) / m  accelerometer (specific force, body, m/s^2)
    d = exp([r])^T k_d                            magnetometer (body, gauss)
    g = w                                         rate gyro (body, rad/s)
    eta = p_z                                     altimeter (m above the floor)

Jacobians are analytic (tested against finite differences): the derivative of the rotation
uses the right Jacobian of SO(3), d(exp([r]) v)/dr = -exp([r]) [v] J_r(r). ``wind_jacobians`` gives
df/dw and dh/dw, for an estimator that carries the wind as a state.
The same model serves the simulator (truth) and the companion's EKF, as the paper assumes a
known model; the simulator adds the noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

N_STATE = 13
N_INPUT = 4
N_OBS = 13
# Index slices into the state and observation vectors.
P, V, R, W, PHI = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), 12
Z_B, Z_RHO, Z_A, Z_D, Z_G, Z_ETA = slice(0, 2), 2, slice(3, 6), slice(6, 9), slice(9, 12), 12
# The two measurement groups as indices into z: the overhead camera (b, rho) and the IMU (a, d, g, eta).
CAMERA_COMPONENTS = np.arange(0, 3)
IMU_COMPONENTS = np.arange(3, 13)
# where z's IMU components sit among the IMU's rows alone (imu_observation)
_IA, _ID, _IG = (slice(z.start - 3, z.stop - 3) for z in (Z_A, Z_D, Z_G))
_IETA = Z_ETA - 3


def _diag(*blocks: tuple[float, int]) -> Array:
    return np.concatenate([np.full(n, v) for v, n in blocks])


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical, sensor and noise parameters of a small research quadrotor (SI units).

    Loosely an Ascending Technologies Hummingbird/ResearchPilot class vehicle. Noise values
    are the "1x realistic" level; simulator and companion scale them by one noise factor.
    """

    mass_kg: float = 0.5
    gravity_mps2: float = 9.8
    k_v: float = 0.15  # rotor drag / induced inflow (N s/m)
    k_w: float = 20.0  # body-rate response (1/s): 50 ms time constant
    k_phi: float = 15.0  # thrust response (1/s)
    max_thrust_n: float = 9.8  # collective thrust at normalized thrust 1.0 (2 x hover)
    max_rate_radps: float = 3.0  # |w*| limit per axis accepted by the vehicle
    robot_radius_m: float = 0.25  # encapsulating sphere
    ball_radius_m: float = 0.05  # tracking ball on top, seen by the overhead camera
    camera_position_m: tuple[float, float, float] = (5.0, 2.5, 4.0)  # p-check, paper frame
    k_d_gauss: tuple[float, float, float] = (0.0, 0.2, -0.45)  # Earth field, paper frame (north, down)
    # Motion noise spectral density M (diagonal, per state, units^2/s) at 1x.
    motion_noise_density: Array = field(
        default_factory=lambda: _diag((1e-6, 3), (4e-3, 3), (1e-5, 3), (4e-3, 3), (1e-3, 1))
    )
    # Sensor noise standard deviations at 1x, per observation component, and sample rates.
    sensor_std: Array = field(
        default_factory=lambda: _diag((2e-3, 2), (5e-4, 1), (0.05, 3), (5e-3, 3), (5e-3, 3), (0.02, 1))
    )
    camera_rate_hz: float = 30.0
    imu_rate_hz: float = 60.0

    @property
    def camera(self) -> Array:
        return np.asarray(self.camera_position_m, dtype=float)

    @property
    def k_d(self) -> Array:
        return np.asarray(self.k_d_gauss, dtype=float)

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_mps2

    def M(self, noise_scale: float = 1.0) -> Array:
        """Motion-noise spectral density (13x13) for Eq. 14 at the given noise scale."""
        return np.diag(self.motion_noise_density * noise_scale**2)

    def sensor_sigma(self, noise_scale: float = 1.0) -> Array:
        """Per-sample sensor standard deviations (13,) at the given noise scale."""
        return self.sensor_std * noise_scale

    def N(self, noise_scale: float = 1.0) -> Array:
        """Sensor-noise spectral density (13x13) for the continuous-time Kalman filter (Eq. 15).

        A sample of variance sigma^2 taken at rate f carries density sigma^2 / f.
        """
        rates = np.where(np.arange(N_OBS) < 3, self.camera_rate_hz, self.imu_rate_hz)
        return np.diag(self.sensor_sigma(noise_scale) ** 2 / rates)


_I3 = np.eye(3)


def _so3_coefficients(r: Array) -> tuple[float, float, float, float, float]:
    """(rx, ry, rz, a, b) with exp([r]) = I + a [r] + b [r]^2: a = sin|r| / |r|, b = (1 - cos|r|) / |r|^2
    (the series I + [r] + [r]^2 / 2 below |r| = 1e-8)."""
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-16:
        return rx, ry, rz, 1.0, 0.5
    th = math.sqrt(th2)
    return rx, ry, rz, math.sin(th) / th, (1.0 - math.cos(th)) / th2


def _i_plus(rx: float, ry: float, rz: float, a: float, b: float) -> Array:
    """I + a [r] + b [r]^2, using [r]^2 = r r^T - |r|^2 I."""
    th2 = rx * rx + ry * ry + rz * rz
    return np.array(
        [
            [1.0 + b * (rx * rx - th2), -a * rz + b * rx * ry, a * ry + b * rx * rz],
            [a * rz + b * rx * ry, 1.0 + b * (ry * ry - th2), -a * rx + b * ry * rz],
            [-a * ry + b * rx * rz, a * rx + b * ry * rz, 1.0 + b * (rz * rz - th2)],
        ]
    )


def skew(v: Array) -> Array:
    """[v]: the cross-product matrix, skew(a) @ b == cross(a, b)."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation(r: Array) -> Array:
    """exp([r]): rotation matrix of the axis-angle vector r (Rodrigues)."""
    return _i_plus(*_so3_coefficients(r))


def right_jacobian(r: Array) -> Array:
    """J_r(r) of SO(3): exp([r + d]) ~= exp([r]) exp([J_r(r) d]) for small d.

    J_r = I - (1 - cos|r|) / |r|^2 [r] + (|r| - sin|r|) / |r|^3 [r]^2 (I - [r]/2 + [r]^2/6 below |r| = 1e-6).
    """
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-12:
        return _i_plus(rx, ry, rz, -0.5, 1.0 / 6.0)
    th = math.sqrt(th2)
    return _i_plus(rx, ry, rz, -(1.0 - math.cos(th)) / th2, (th - math.sin(th)) / (th2 * th))


def axis_angle(Rm: Array) -> Array:
    """log of a rotation matrix: the axis-angle vector r with exp([r]) = Rm."""
    cos_t = np.clip((np.trace(Rm) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    w = np.array([Rm[2, 1] - Rm[1, 2], Rm[0, 2] - Rm[2, 0], Rm[1, 0] - Rm[0, 1]])
    if theta < 1e-8:
        return 0.5 * w
    if np.pi - theta < 1e-6:
        axis = np.sqrt(np.maximum((np.diag(Rm) + 1.0) / 2.0, 0.0))
        axis *= np.where(w >= 0, 1.0, -1.0) if np.any(w) else 1.0
        return theta * axis / np.linalg.norm(axis)
    return theta / (2.0 * np.sin(theta)) * w


def dynamics(x: Array, u: Array, params: QuadrotorParams, wind_enu_mps: Array | None = None) -> Array:
    """f(x, u): the noise-free state derivative of Section V-B-2.

    Scalar arithmetic (the simulator calls it four times per RK4 sub-step and the EKF once per
    prediction step): the thrust direction is exp([r]) e3 = e3 + a [r] e3 + b [r]^2 e3, and
    [r] w / 2 is written out. ``tests/test_quadrotor_model.py`` pins it to the vector form.
    ``wind_enu_mps`` (3, world, m/s; None: still air, the paper's model): the drag acts on the
    airspeed v - wind.
    """
    _, _, _, vx, vy, vz, rx, ry, rz, wx, wy, wz, phi = x.tolist()
    ux, uy, uz, uphi = u.tolist()
    ax, ay, az = (vx, vy, vz) if wind_enu_mps is None else _airspeed(vx, vy, vz, wind_enu_mps)
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-16:  # |r| < 1e-8: the same series as rotation()
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    k_v, inv_m, k_w = params.k_v, 1.0 / params.mass_kg, params.k_w
    return np.array(
        [
            vx,
            vy,
            vz,
            ((a * ry + b * rx * rz) * phi - k_v * ax) * inv_m,
            ((-a * rx + b * ry * rz) * phi - k_v * ay) * inv_m,
            ((1.0 + b * (rz * rz - th2)) * phi - k_v * az) * inv_m - params.gravity_mps2,
            wx + 0.5 * (ry * wz - rz * wy),
            wy + 0.5 * (rz * wx - rx * wz),
            wz + 0.5 * (rx * wy - ry * wx),
            k_w * (ux - wx),
            k_w * (uy - wy),
            k_w * (uz - wz),
            params.k_phi * (uphi - phi),
        ]
    )


def _airspeed(vx: float, vy: float, vz: float, wind_enu_mps: Array) -> tuple[float, float, float]:
    wind_x, wind_y, wind_z = (float(c) for c in wind_enu_mps)
    return vx - wind_x, vy - wind_y, vz - wind_z


def dynamics_jacobians(
    x: Array, u: Array, params: QuadrotorParams, wind_enu_mps: Array | None = None
) -> tuple[Array, Array]:
    """A = df/dx (13x13) and B = df/du (13x4) at (x, u) (Section IV-C, Eq. 28).

    The drag is linear in the airspeed and acts in the world frame, so the wind changes neither
    A nor B; ``wind_enu_mps`` is taken for symmetry with :func:`dynamics` (df/dwind is in
    :func:`wind_jacobians`).
    """
    r, phi = x[R], float(x[PHI])
    m = params.mass_kg
    Rm = rotation(r)
    # Rm [e3 phi] = phi [Rm[:, 1], -Rm[:, 0], 0] (columns)
    Rm_skew = np.zeros((3, 3))
    Rm_skew[:, 0], Rm_skew[:, 1] = Rm[:, 1], -Rm[:, 0]
    wx, wy, wz = float(x[9]), float(x[10]), float(x[11])
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    A = np.zeros((N_STATE, N_STATE))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3, 3] = A[4, 4] = A[5, 5] = -params.k_v / m
    A[V, R] = (-phi / m) * (Rm_skew @ right_jacobian(r))
    A[V, PHI] = Rm[:, 2] / m
    A[R, R] = [[0.0, 0.5 * wz, -0.5 * wy], [-0.5 * wz, 0.0, 0.5 * wx], [0.5 * wy, -0.5 * wx, 0.0]]  # -[w]/2
    A[R, W] = [
        [1.0, -0.5 * rz, 0.5 * ry],
        [0.5 * rz, 1.0, -0.5 * rx],
        [-0.5 * ry, 0.5 * rx, 1.0],
    ]  # I + [r]/2
    A[9, 9] = A[10, 10] = A[11, 11] = -params.k_w
    A[PHI, PHI] = -params.k_phi
    B = np.zeros((N_STATE, N_INPUT))
    B[9, 0] = B[10, 1] = B[11, 2] = params.k_w
    B[PHI, 3] = params.k_phi
    return A, B


def observe(x: Array, params: QuadrotorParams, wind_enu_mps: Array | None = None) -> Array:
    """h(x): the noise-free measurement vector of Section V-B-2.

    ``wind_enu_mps`` (3, world, m/s; None: still air): the accelerometer reads the drag of the
    airspeed v - wind.
    """
    z = np.empty(N_OBS)
    z[CAMERA_COMPONENTS] = _camera(x, params)[0]
    z[IMU_COMPONENTS] = _imu_values(x, params, rotation(x[R]).T, _airspeed_of(x, wind_enu_mps))
    return z


def _airspeed_of(x: Array, wind_enu_mps: Array | None) -> Array:
    """v - wind (world, m/s): the velocity the drag acts on (v itself in still air)."""
    return x[V] if wind_enu_mps is None else x[V] - np.asarray(wind_enu_mps, dtype=float)


def _imu_values(x: Array, params: QuadrotorParams, Rt: Array, airspeed: Array) -> Array:
    """The IMU's rows of h (10,): a = exp([r])^T (-k_v / m airspeed) + phi / m e3, d = exp([r])^T
    k_d, g = w, eta = p_z (Rt = exp([r])^T)."""
    inv_m = 1.0 / params.mass_kg
    h = np.empty(len(IMU_COMPONENTS))
    h[_IA] = Rt @ ((-params.k_v * airspeed) * inv_m)
    h[_IA.stop - 1] += float(x[PHI]) * inv_m
    h[_ID] = Rt @ np.asarray(params.k_d_gauss, dtype=float)
    h[_IG] = x[W]
    h[_IETA] = x[2]
    return h


def _imu_rows(x: Array, params: QuadrotorParams, Rt: Array, airspeed: Array) -> Array:
    """The IMU's rows of H = dh/dx (10 x 13) (Eq. 29; Rt = exp([r])^T)."""
    m = params.mass_kg
    Jl = right_jacobian(-x[R])  # d(exp([r])^T y)/dr = exp([r])^T [y] J_r(-r)
    H = np.zeros((len(IMU_COMPONENTS), N_STATE))
    H[_IA, V] = (-params.k_v / m) * Rt
    H[_IA, R] = (-params.k_v / m) * (Rt @ skew(airspeed) @ Jl)
    H[_IA.stop - 1, PHI] = 1.0 / m
    H[_ID, R] = Rt @ skew(params.k_d_gauss) @ Jl
    H[_IG, W] = _I3
    H[_IETA, 2] = 1.0
    return H


def imu_observation(
    x: Array, params: QuadrotorParams, wind_enu_mps: Array | None = None
) -> tuple[Array, Array]:
    """h and H (10 x 13) of the IMU's components alone (accelerometer, magnetometer, gyro,
    altimeter), one rotation for both: what an estimator's IMU update needs, none of the
    camera's work (the same numbers as the IMU rows of :func:`observe` and
    :func:`observation_jacobian`)."""
    Rt, airspeed = rotation(x[R]).T, _airspeed_of(x, wind_enu_mps)
    return _imu_values(x, params, Rt, airspeed), _imu_rows(x, params, Rt, airspeed)


def _camera(x: Array, params: QuadrotorParams) -> tuple[Array, Array]:
    """The overhead camera's rows of h and of H's position columns (3, and 3 x 3): b = (p_xy -
    cam_xy) / (cam_z - p_z), rho = arcsin(r_ball / |p - cam|) (Section V-B-2, Eq. 27 and 29)."""
    px, py, pz = float(x[0]), float(x[1]), float(x[2])
    cx, cy, cz = params.camera_position_m
    depth = cz - pz
    dx, dy, dz = px - cx, py - cy, pz - cz
    q2 = dx * dx + dy * dy + dz * dz
    ratio = params.ball_radius_m / math.sqrt(q2)
    g = -ratio / (q2 * math.sqrt(1.0 - ratio * ratio))
    h = np.array([dx / depth, dy / depth, math.asin(ratio)])
    H = np.array(
        [[1.0 / depth, 0.0, dx / depth**2], [0.0, 1.0 / depth, dy / depth**2], [g * dx, g * dy, g * dz]]
    )
    return h, H


def camera_observation(x: Array, params: QuadrotorParams) -> tuple[Array, Array]:
    """h and H (3 x len(x)) of the camera's components alone: they depend on the position only,
    so an estimator's camera update needs none of the attitude's work of :func:`observe` and
    :func:`observation_jacobian` (the same numbers as their camera rows; any state length, the
    wind-augmented one included)."""
    h, H_p = _camera(x, params)
    H = np.zeros((len(CAMERA_COMPONENTS), len(x)))
    H[:, P] = H_p
    return h, H


def observation_jacobian(x: Array, params: QuadrotorParams, wind_enu_mps: Array | None = None) -> Array:
    """H = dh/dx (13x13) at x (Section IV-C, Eq. 29); with ``wind_enu_mps`` (see :func:`observe`),
    the accelerometer's attitude derivative is that of the airspeed's drag."""
    H = np.zeros((N_OBS, N_STATE))
    H[CAMERA_COMPONENTS, :3] = _camera(x, params)[1]
    H[IMU_COMPONENTS] = _imu_rows(x, params, rotation(x[R]).T, _airspeed_of(x, wind_enu_mps))
    return H


def wind_jacobians(x: Array, params: QuadrotorParams) -> tuple[Array, Array]:
    """(df/dwind (13x3), dh/dwind (13x3)) at x: the derivatives of :func:`dynamics` and
    :func:`observe` with respect to their ``wind_enu_mps``, for an estimator with a wind state.

    Both are linear in the wind, so neither depends on its value: df/dwind = -A[V, V] in the
    velocity rows (k_v / m I), dh/dwind = -H[Z_A, V] in the accelerometer rows (k_v / m exp([r])^T).
    """
    gain = params.k_v / params.mass_kg
    F_w = np.zeros((N_STATE, 3))
    F_w[V] = gain * _I3
    H_w = np.zeros((N_OBS, 3))
    H_w[Z_A] = gain * rotation(x[R]).T
    return F_w, H_w


def hover_state(position: Array, yaw_rad: float, params: QuadrotorParams) -> Array:
    """The steady state x-bar with f(x-bar, u-bar) = 0: at ``position``, level, heading ``yaw_rad``."""
    x = np.zeros(N_STATE)
    x[P] = position
    x[R] = [0.0, 0.0, yaw_rad]
    x[PHI] = params.hover_thrust_n
    return x


def hover_input(params: QuadrotorParams) -> Array:
    """u-bar: zero rates and hover thrust."""
    return np.array([0.0, 0.0, 0.0, params.hover_thrust_n])


def yaw_of(r: Array) -> float:
    """Heading (rad, about world z, counter-clockwise from east) of the attitude r."""
    rx, ry, rz, a, b = _so3_coefficients(r)
    return math.atan2(a * rz + b * rx * ry, 1.0 - b * (ry * ry + rz * rz))
