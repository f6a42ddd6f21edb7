"""The paper's quadrotor (Section V-B-2): 13-D state, non-linear dynamics f and observations h.

Paper world frame: x east, y north, z up (m); body frame x forward, y left, z up. State

    x = [p (3), v (3), r (3, axis-angle), w (3, body rates, rad/s), phi (1, collective thrust, N)]
    u = [w* (3, commanded body rates, rad/s), phi* (1, commanded thrust, N)]

Dynamics (V-B-2), with an optional wind w (world, m/s; zero in the paper) so drag acts on the
airspeed v - w:
    p' = v
    v' = [0 0 -g] + (exp([r]) [0 0 phi] - k_v (v - w)) / m
    r' = J_r(r)^-1 w = w + [r] w / 2 + c(|r|) [r]^2 w
    w' = k_w (w* - w)
    phi' = k_phi (phi* - phi)

The attitude kinematics are exact: exp([r])' = exp([r]) [w] for body rates w, so r' = J_r(r)^-1 w
with J_r the right Jacobian of SO(3) (below) and c(theta) = 1 / theta^2 - cot(theta / 2) / (2 theta)
(1/12 + theta^2/720 + ... near 0). The paper writes r' = w + [r] w / 2, the first-order truncation,
good only near the identity: at a heading of 180 degrees it turns a roll-rate command 32.5 degrees
off-axis and 18.5 % too fast. J_r^-1 is regular on the ball |r| <= pi, where the estimator and the
simulator keep r (:func:`wrap_axis_angle`); it is singular only at |r| = 2 pi.

Observations z = [b (2), rho (1), a (3), d (3), g (3), eta (1)] (13):
    b = (p_xy - cam_xy) / (cam_z - p_z)          overhead camera, normalized image position
    rho = arcsin(r_ball / |p - cam|)              apparent radius of the ball (rad)
    a = ([0 0 phi] - exp([r])^T k_v (v - w)) / m  accelerometer (specific force, body, m/s^2)
    d = exp([r])^T k_d                            magnetometer (body, gauss)
    g = w                                         rate gyro (body, rad/s)
    eta = p_z                                     altimeter (m above the floor)

Jacobians are analytic (tested against finite differences): the derivative of the rotation
uses the right Jacobian of SO(3), d(exp([r]) v)/dr = -exp([r]) [v] J_r(r), that of the kinematics
d(J_r(r)^-1 w)/dr (:func:`attitude_rate_jacobian`). ``wind_jacobians`` gives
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


def _kinematics_coefficients(th2: float) -> tuple[float, float]:
    """(c, d) at theta^2 = ``th2``: c(theta) = 1 / theta^2 - cot(theta / 2) / (2 theta), the [r]^2
    coefficient of J_r(r)^-1, and d = c'(theta) / theta = -2 / theta^4 + 1 / (4 theta^2 sin^2(theta / 2))
    + cot(theta / 2) / (2 theta^3), so that dc/dr = d r^T.

    Below theta = 0.5, where the closed forms cancel, their Taylor series (c = -sum_n (-1)^n B_2n
    theta^(2n - 2) / (2n)!, B the Bernoulli numbers: 1/12 + theta^2/720 + theta^4/30240 + ...; d
    term by term), to theta^12 and theta^10: 1e-12 relative or better everywhere. cot(theta / 2)
    rather than (1 + cos) / sin: no 0/0 at pi.
    """
    if th2 < 0.25:
        t = th2
        c = _C0 + t * (_C1 + t * (_C2 + t * (_C3 + t * (_C4 + t * (_C5 + t * _C6)))))
        d = _D0 + t * (_D1 + t * (_D2 + t * (_D3 + t * (_D4 + t * _D5))))
        return c, d
    th = math.sqrt(th2)
    s, co = math.sin(0.5 * th), math.cos(0.5 * th)
    cot_half = co / s
    c = 1.0 / th2 - cot_half / (2.0 * th)
    d = -2.0 / (th2 * th2) + 1.0 / (4.0 * th2 * s * s) + cot_half / (2.0 * th2 * th)
    return c, d


# the series of c(theta) and d(theta) in theta^2 (_kinematics_coefficients)
_C0, _C1, _C2, _C3, _C4 = 1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160
_C5, _C6 = 691 / 1307674368000, 1 / 74724249600
_D0, _D1, _D2, _D3, _D4, _D5 = (2 * n * c for n, c in enumerate((_C1, _C2, _C3, _C4, _C5, _C6), start=1))


def inverse_right_jacobian(r: Array) -> Array:
    """J_r(r)^-1 = I + [r] / 2 + c(|r|) [r]^2: the exact attitude kinematics r' = J_r(r)^-1 w for
    body rates w (the module's docstring). Regular for |r| < 2 pi."""
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    c, _ = _kinematics_coefficients(rx * rx + ry * ry + rz * rz)
    return _i_plus(rx, ry, rz, 0.5, c)


def attitude_rate_jacobian(r: Array, w: Array) -> Array:
    """d(J_r(r)^-1 w)/dr (3x3): A[R, R] of the exact kinematics.

    With J_r^-1 w = w + [r] w / 2 + c(|r|) (r (r . w) - |r|^2 w) and dc/dr = d r^T
    (:func:`_kinematics_coefficients`):
        d/dr = -[w] / 2 + c ((r . w) I + r w^T - 2 w r^T) + d (r (r . w) - |r|^2 w) r^T.
    At a hover (w = 0) it vanishes.
    """
    return _kinematics_blocks(r, w)[:, :3]


def _kinematics_blocks(r: Array, w: Array) -> Array:
    """[d(J_r(r)^-1 w)/dr, J_r(r)^-1] (3x6): the rows R of A in the columns R and W, in scalars
    (the EKF builds A every prediction step)."""
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    th2, rw = rx * rx + ry * ry + rz * rz, rx * wx + ry * wy + rz * wz
    c, d = _kinematics_coefficients(th2)
    # d/dr = -[w]/2 + c rw I + c r w^T + e r^T with e = d g - 2 c w, g = [r]^2 w = r rw - th2 w
    ex = d * (rx * rw - th2 * wx) - 2.0 * c * wx
    ey = d * (ry * rw - th2 * wy) - 2.0 * c * wy
    ez = d * (rz * rw - th2 * wz) - 2.0 * c * wz
    crw, cx, cy, cz = c * rw, c * rx, c * ry, c * rz
    hx, hy, hz = 0.5 * rx, 0.5 * ry, 0.5 * rz
    diag = 1.0 - c * th2
    return np.array(
        [
            [
                crw + cx * wx + ex * rx,
                0.5 * wz + cx * wy + ex * ry,
                -0.5 * wy + cx * wz + ex * rz,
                diag + cx * rx,
                -hz + cx * ry,
                hy + cx * rz,
            ],
            [
                -0.5 * wz + cy * wx + ey * rx,
                crw + cy * wy + ey * ry,
                0.5 * wx + cy * wz + ey * rz,
                hz + cy * rx,
                diag + cy * ry,
                -hx + cy * rz,
            ],
            [
                0.5 * wy + cz * wx + ez * rx,
                -0.5 * wx + cz * wy + ez * ry,
                crw + cz * wz + ez * rz,
                -hy + cz * rx,
                hx + cz * ry,
                diag + cz * rz,
            ],
        ]
    )


def wrap_axis_angle(r: Array) -> tuple[Array, Array]:
    """The axis-angle vector of rotation(r) with |r| <= pi, and its Jacobian d r_wrapped / d r.

    Rotations by theta and theta - 2 pi k about the same axis coincide, so r_wrapped = s r with
    s = 1 - 2 pi k / theta; then d r_wrapped / d r = s I + (2 pi k / theta) r_hat r_hat^T. The EKF
    wraps its estimate (and maps P through the Jacobian) after every step, the paper simulator its
    state after every sub-step.
    """
    theta = float(np.linalg.norm(r))
    if theta <= math.pi:
        return r, np.eye(3)
    k = math.floor((theta + math.pi) / (2.0 * math.pi))
    c = 2.0 * math.pi * k / theta
    r_hat = r / theta
    return (1.0 - c) * r, (1.0 - c) * np.eye(3) + c * np.outer(r_hat, r_hat)


def axis_angle_near(r: Array, r_ref: Array) -> Array:
    """The axis-angle vector of rotation(r) nearest ``r_ref``: r + 2 pi k r_hat, k in {-1, 0, 1}.

    Near |r| = pi a rotation has two axis-angle vectors near the ball's rim, 2 pi apart (r and
    (|r| - 2 pi) r_hat, one each side); a deviation r - r_ref (a linearization about r_ref) is only
    small, and its tilt only of the right sign, with r in r_ref's branch. With |r|, |r_ref| <= pi,
    k = 1 is never the nearest.
    """
    rx, ry, rz = float(r[0]), float(r[1]), float(r[2])
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-24:
        return np.array([rx, ry, rz])
    theta, dot = math.sqrt(th2), rx * float(r_ref[0]) + ry * float(r_ref[1]) + rz * float(r_ref[2])
    # |s r - r_ref|^2 - |r_ref|^2 = s (s theta^2 - 2 r . r_ref) for s = 1 + 2 pi k / theta
    best, best_scale = th2 - 2.0 * dot, 1.0
    for k in (-1.0, 1.0):
        s = 1.0 + 2.0 * math.pi * k / theta
        if s * (s * th2 - 2.0 * dot) < best:
            best, best_scale = s * (s * th2 - 2.0 * dot), s
    if best_scale == 1.0:
        return np.array([rx, ry, rz])
    return np.array([best_scale * rx, best_scale * ry, best_scale * rz])


def axis_angle(Rm: Array) -> Array:
    """log of a rotation matrix: the axis-angle vector r with exp([r]) = Rm, |r| <= pi.

    Exact to rounding over the whole ball. Up to theta = 2 pi / 3 (trace >= 0) from theta =
    arccos((trace - 1) / 2) and the skew part w = vee(Rm - Rm^T) = 2 sin(theta) axis, r = theta /
    (2 sin theta) w (w / 2 below theta = 1e-8); beyond, where sin(theta) -> 0 makes that quotient
    lose digits, by :func:`_axis_angle_beyond`. At exactly pi, r and -r are the same rotation:
    either may be returned.
    """
    if float(Rm[0, 0] + Rm[1, 1] + Rm[2, 2]) < 0.0:  # 1 + 2 cos(theta) < 0: theta > 2 pi / 3
        return _axis_angle_beyond(Rm)
    cos_t = np.clip((np.trace(Rm) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    w = np.array([Rm[2, 1] - Rm[1, 2], Rm[0, 2] - Rm[2, 0], Rm[1, 0] - Rm[0, 1]])
    if theta < 1e-8:
        return 0.5 * w
    return theta / (2.0 * np.sin(theta)) * w


def _axis_angle_beyond(Rm: Array) -> Array:
    """axis_angle for theta > 2 pi / 3 (trace < 0), through the quaternion (Shepperd's method).

    The unit quaternion q, scaled by 4 q_k, is read off Rm for k its largest diagonal element:
    4 q_k^2 = 1 + 2 Rm[k, k] - trace (> 1 here, so no cancellation), the other components from
    sums (q_k q_j) and differences (q_k q_w) of Rm's off-diagonal pairs. Then theta = 2 atan2(|q_xyz|,
    |q_w|) in [0, pi] and r = theta q_xyz / |q_xyz|, with the sign of q_w (q and -q are one rotation).
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = Rm.tolist()
    if m00 >= m11 and m00 >= m22:
        qx, qy, qz, qw = 1.0 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12
    elif m11 >= m22:
        qx, qy, qz, qw = m01 + m10, 1.0 + m11 - m00 - m22, m12 + m21, m02 - m20
    else:
        qx, qy, qz, qw = m02 + m20, m12 + m21, 1.0 + m22 - m00 - m11, m10 - m01
    norm = math.sqrt(qx * qx + qy * qy + qz * qz)  # >= 4 q_k^2 > 1
    scale = math.copysign(2.0 * math.atan2(norm, abs(qw)) / norm, qw)
    return np.array([scale * qx, scale * qy, scale * qz])


def dynamics(x: Array, u: Array, params: QuadrotorParams, wind_enu_mps: Array | None = None) -> Array:
    """f(x, u): the noise-free state derivative of Section V-B-2, with the exact kinematics
    r' = J_r(r)^-1 w (the module's docstring).

    Scalar arithmetic (the simulator calls it four times per RK4 sub-step and the EKF once per
    prediction step): the thrust direction is exp([r]) e3 = e3 + a [r] e3 + b [r]^2 e3, and
    J_r^-1 w = w + [r] w / 2 + c (r (r . w) - |r|^2 w) is written out. ``tests/test_quadrotor_model.py``
    pins it to the vector form.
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
    c = _kinematics_coefficients(th2)[0]
    rw = rx * wx + ry * wy + rz * wz
    k_v, inv_m, k_w = params.k_v, 1.0 / params.mass_kg, params.k_w
    return np.array(
        [
            vx,
            vy,
            vz,
            ((a * ry + b * rx * rz) * phi - k_v * ax) * inv_m,
            ((-a * rx + b * ry * rz) * phi - k_v * ay) * inv_m,
            ((1.0 + b * (rz * rz - th2)) * phi - k_v * az) * inv_m - params.gravity_mps2,
            wx + 0.5 * (ry * wz - rz * wy) + c * (rx * rw - th2 * wx),
            wy + 0.5 * (rz * wx - rx * wz) + c * (ry * rw - th2 * wy),
            wz + 0.5 * (rx * wy - ry * wx) + c * (rz * rw - th2 * wz),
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
    :func:`wind_jacobians`). Neither depends on u: A is :func:`state_jacobian`, B
    :func:`input_jacobian`.
    """
    return state_jacobian(x, params), input_jacobian(params)


def state_jacobian(x: Array, params: QuadrotorParams) -> Array:
    """A = df/dx (13x13) at x (Eq. 28; the thrust's and the rates' responses are linear in u)."""
    r, phi = x[R], float(x[PHI])
    m = params.mass_kg
    Rm = rotation(r)
    # Rm [e3 phi] = phi [Rm[:, 1], -Rm[:, 0], 0] (columns)
    Rm_skew = np.zeros((3, 3))
    Rm_skew[:, 0], Rm_skew[:, 1] = Rm[:, 1], -Rm[:, 0]
    A = np.zeros((N_STATE, N_STATE))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3, 3] = A[4, 4] = A[5, 5] = -params.k_v / m
    A[V, R] = (-phi / m) * (Rm_skew @ right_jacobian(r))
    A[V, PHI] = Rm[:, 2] / m
    A[R, 6:12] = _kinematics_blocks(r, x[W])  # A[R, R] = d(J_r(r)^-1 w)/dr, A[R, W] = J_r(r)^-1
    A[9, 9] = A[10, 10] = A[11, 11] = -params.k_w
    A[PHI, PHI] = -params.k_phi
    return A


def input_jacobian(params: QuadrotorParams) -> Array:
    """B = df/du (13x4): the rate loop's k_w on the rates, k_phi on the thrust."""
    B = np.zeros((N_STATE, N_INPUT))
    B[9, 0] = B[10, 1] = B[11, 2] = params.k_w
    B[PHI, 3] = params.k_phi
    return B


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


def position_from_camera(b: Array, rho_rad: float, params: QuadrotorParams) -> Array:
    """Invert the camera model of Section V-B-2 for the ball's position p (world, m).

    b = (p_xy - cam_xy) / (cam_z - p_z) gives p - cam = depth [b, -1], and
    rho = arcsin(r_ball / |p - cam|) gives |p - cam| = r_ball / sin(rho).
    """
    b = np.asarray(b, dtype=float)
    distance_m = params.ball_radius_m / math.sin(rho_rad)
    ray = np.array([b[0], b[1], -1.0])
    return params.camera + distance_m / float(np.linalg.norm(ray)) * ray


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


def resting_accelerometer(x: Array, params: QuadrotorParams) -> Array:
    """The accelerometer (3,) of a vehicle resting on the floor, FLU: the floor's reaction to its
    weight, exp([r])^T (0, 0, g), whatever its thrust below the hover's (a real IMU on the pad;
    the paper's h, phi / m e3, knows no floor)."""
    return rotation(x[R]).T @ np.array([0.0, 0.0, params.gravity_mps2])


def yaw_of(r: Array) -> float:
    """Heading (rad, about world z, counter-clockwise from east) of the attitude r."""
    rx, ry, rz, a, b = _so3_coefficients(r)
    return math.atan2(a * rz + b * rx * ry, 1.0 - b * (ry * ry + rz * rz))
