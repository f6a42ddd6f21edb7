"""The paper's quadrotor (Section V-B-2): 13-D state, non-linear dynamics f and observations h.

Paper world frame: x east, y north, z up (m); body frame x forward, y left, z up. State

    x = [p (3), v (3), r (3, axis-angle), w (3, body rates, rad/s), phi (1, collective thrust, N)]
    u = [w* (3, commanded body rates, rad/s), phi* (1, commanded thrust, N)]

Dynamics (V-B-2):
    p' = v
    v' = [0 0 -g] + (exp([r]) [0 0 phi] - k_v v) / m
    r' = w + [r] w / 2
    w' = k_w (w* - w)
    phi' = k_phi (phi* - phi)

Observations z = [b (2), rho (1), a (3), d (3), g (3), eta (1)] (13):
    b = (p_xy - cam_xy) / (cam_z - p_z)          overhead camera, normalized image position
    rho = arcsin(r_ball / |p - cam|)              apparent radius of the ball (rad)
    a = ([0 0 phi] - exp([r])^T k_v v) / m        accelerometer (specific force, body, m/s^2)
    d = exp([r])^T k_d                            magnetometer (body, gauss)
    g = w                                         rate gyro (body, rad/s)
    eta = p_z                                     altimeter (m above the floor)

Jacobians are analytic (tested against finite differences): the derivative of the rotation
uses the right Jacobian of SO(3), d(exp([r]) v)/dr = -exp([r]) [v] J_r(r).
The same model serves the simulator (truth) and the companion's EKF, as the paper assumes a
known model; the simulator adds the noise.
"""
from __future__ import annotations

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


def skew(v: Array) -> Array:
    """[v]: the cross-product matrix, skew(a) @ b == cross(a, b)."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rotation(r: Array) -> Array:
    """exp([r]): rotation matrix of the axis-angle vector r (Rodrigues)."""
    theta = float(np.linalg.norm(r))
    K = skew(r)
    if theta < 1e-8:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(theta) / theta * K + (1 - np.cos(theta)) / theta**2 * K @ K


def right_jacobian(r: Array) -> Array:
    """J_r(r) of SO(3): exp([r + d]) ~= exp([r]) exp([J_r(r) d]) for small d."""
    theta = float(np.linalg.norm(r))
    K = skew(r)
    if theta < 1e-6:
        return np.eye(3) - 0.5 * K + K @ K / 6.0
    return np.eye(3) - (1 - np.cos(theta)) / theta**2 * K + (theta - np.sin(theta)) / theta**3 * K @ K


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


def dynamics(x: Array, u: Array, prm: QuadrotorParams) -> Array:
    """f(x, u): the noise-free state derivative of Section V-B-2."""
    v, r, w, phi = x[V], x[R], x[W], x[PHI]
    e3 = np.array([0.0, 0.0, 1.0])
    xdot = np.empty(N_STATE)
    xdot[P] = v
    xdot[V] = -prm.gravity_mps2 * e3 + (rotation(r) @ (e3 * phi) - prm.k_v * v) / prm.mass_kg
    xdot[R] = w + 0.5 * np.cross(r, w)
    xdot[W] = prm.k_w * (u[:3] - w)
    xdot[PHI] = prm.k_phi * (u[3] - phi)
    return xdot


def dynamics_jacobians(x: Array, u: Array, prm: QuadrotorParams) -> tuple[Array, Array]:
    """A = df/dx (13x13) and B = df/du (13x4) at (x, u) (Section IV-C, Eq. 28)."""
    v, r, w, phi = x[V], x[R], x[W], x[PHI]
    m = prm.mass_kg
    e3 = np.array([0.0, 0.0, 1.0])
    Rm = rotation(r)
    A = np.zeros((N_STATE, N_STATE))
    A[P, V] = np.eye(3)
    A[V, V] = -prm.k_v / m * np.eye(3)
    A[V, R] = -Rm @ skew(e3 * phi) @ right_jacobian(r) / m
    A[V, PHI] = Rm @ e3 / m
    A[R, R] = -0.5 * skew(w)
    A[R, W] = np.eye(3) + 0.5 * skew(r)
    A[W, W] = -prm.k_w * np.eye(3)
    A[PHI, PHI] = -prm.k_phi
    B = np.zeros((N_STATE, N_INPUT))
    B[W, :3] = prm.k_w * np.eye(3)
    B[PHI, 3] = prm.k_phi
    return A, B


def observe(x: Array, prm: QuadrotorParams) -> Array:
    """h(x): the noise-free measurement vector of Section V-B-2."""
    p, v, r, w, phi = x[P], x[V], x[R], x[W], x[PHI]
    cam = prm.camera
    Rt = rotation(r).T
    z = np.empty(N_OBS)
    z[Z_B] = (p[:2] - cam[:2]) / (cam[2] - p[2])
    z[Z_RHO] = np.arcsin(prm.ball_radius_m / np.linalg.norm(p - cam))
    z[Z_A] = (np.array([0.0, 0.0, phi]) - Rt @ (prm.k_v * v)) / prm.mass_kg
    z[Z_D] = Rt @ prm.k_d
    z[Z_G] = w
    z[Z_ETA] = p[2]
    return z


def observation_jacobian(x: Array, prm: QuadrotorParams) -> Array:
    """H = dh/dx (13x13) at x (Section IV-C, Eq. 29)."""
    p, v, r = x[P], x[V], x[R]
    cam = prm.camera
    m = prm.mass_kg
    Rt = rotation(r).T
    Jl = right_jacobian(-r)  # d(exp([r])^T y)/dr = exp([r])^T [y] J_r(-r)
    H = np.zeros((N_OBS, N_STATE))
    depth = cam[2] - p[2]
    H[Z_B, 0:2] = np.eye(2) / depth
    H[Z_B, 2] = (p[:2] - cam[:2]) / depth**2
    d = p - cam
    q = np.linalg.norm(d)
    ratio = prm.ball_radius_m / q
    H[Z_RHO, P] = -ratio / (q * np.sqrt(1.0 - ratio**2)) * d / q
    H[Z_A, V] = -prm.k_v / m * Rt
    H[Z_A, R] = -prm.k_v / m * Rt @ skew(v) @ Jl
    H[Z_A, PHI] = np.array([0.0, 0.0, 1.0 / m])
    H[Z_D, R] = Rt @ skew(prm.k_d) @ Jl
    H[Z_G, W] = np.eye(3)
    H[Z_ETA, 2] = 1.0
    return H


def hover_state(position: Array, yaw_rad: float, prm: QuadrotorParams) -> Array:
    """The steady state x-bar with f(x-bar, u-bar) = 0: at ``position``, level, heading ``yaw_rad``."""
    x = np.zeros(N_STATE)
    x[P] = position
    x[R] = [0.0, 0.0, yaw_rad]
    x[PHI] = prm.hover_thrust_n
    return x


def hover_input(prm: QuadrotorParams) -> Array:
    """u-bar: zero rates and hover thrust."""
    return np.array([0.0, 0.0, 0.0, prm.hover_thrust_n])


def yaw_of(r: Array) -> float:
    """Heading (rad, about world z, counter-clockwise from east) of the attitude r."""
    Rm = rotation(r)
    return float(np.arctan2(Rm[1, 0], Rm[0, 0]))
