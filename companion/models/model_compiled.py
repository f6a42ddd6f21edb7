"""The EKF's model terms compiled (numba): f and A = df/dx of the augmented state for a prediction
step, and the IMU's h and H for an update, in one call each, for a file with drag (k_v > 0).

Why compiled: the EKF evaluates them three and two times a camera period, and in numpy each is a
chain of a few dozen small array constructions and slice assignments at a microsecond apiece
(``companion.models.quadrotor`` and ``companion.models.wind``), more than the arithmetic. These
kernels are those functions' arithmetic in the same order of operations (the same scalar
formulas, the same 3 x 3 products), so they give the same numbers bit for bit
(tests/test_model_compiled.py); the numpy functions remain the model's definition, which the
simulator integrates, and what runs where numba cannot (:mod:`companion.estimation.model_terms`
picks). The added states are those of ``companion.models.wind.States``: the wind (3, after the
paper's 13) if any, then the external acceleration (3) and the thrust scale if any; ``layout`` is
(wind time constant, force time constant, scale time constant), 0 for a state that is not there
(inf for one held while dead reckoning). ``params`` is (mass, gravity, k_v, k_w, k_phi,
k_d east, north, up): :func:`companion.estimation.model_terms.packed`.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import types as nt

from companion.models.quadrotor import _C0, _C1, _C2, _C3, _C4, _C5, _C6, _D0, _D1, _D2, _D3, _D4, _D5

_jit = numba.njit(cache=True, nogil=True)
_v, _m = nt.float64[::1], nt.float64[:, ::1]


@_jit
def _kinematics_coefficients(th2):
    """quadrotor._kinematics_coefficients."""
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


@_jit
def _i_plus(rx, ry, rz, a, b):
    """quadrotor._i_plus: I + a [r] + b [r]^2."""
    th2 = rx * rx + ry * ry + rz * rz
    out = np.empty((3, 3))
    out[0, 0], out[0, 1], out[0, 2] = 1.0 + b * (rx * rx - th2), -a * rz + b * rx * ry, a * ry + b * rx * rz
    out[1, 0], out[1, 1], out[1, 2] = a * rz + b * rx * ry, 1.0 + b * (ry * ry - th2), -a * rx + b * ry * rz
    out[2, 0], out[2, 1], out[2, 2] = -a * ry + b * rx * rz, a * rx + b * ry * rz, 1.0 + b * (rz * rz - th2)
    return out


@_jit
def _rotation(rx, ry, rz):
    """quadrotor.rotation (through _so3_coefficients)."""
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-16:
        return _i_plus(rx, ry, rz, 1.0, 0.5)
    th = math.sqrt(th2)
    return _i_plus(rx, ry, rz, math.sin(th) / th, (1.0 - math.cos(th)) / th2)


@_jit
def _right_jacobian(rx, ry, rz):
    """quadrotor.right_jacobian."""
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-12:
        return _i_plus(rx, ry, rz, -0.5, 1.0 / 6.0)
    th = math.sqrt(th2)
    return _i_plus(rx, ry, rz, -(1.0 - math.cos(th)) / th2, (th - math.sin(th)) / (th2 * th))


@_jit
def _skew(x, y, z):
    """quadrotor.skew."""
    out = np.zeros((3, 3))
    out[0, 1], out[0, 2], out[1, 0], out[1, 2], out[2, 0], out[2, 1] = -z, y, z, -x, -y, x
    return out


@_jit
def _kinematics_blocks(A, rx, ry, rz, wx, wy, wz):
    """quadrotor._kinematics_blocks, written into A's rows R, columns R and W."""
    th2, rw = rx * rx + ry * ry + rz * rz, rx * wx + ry * wy + rz * wz
    c, d = _kinematics_coefficients(th2)
    ex = d * (rx * rw - th2 * wx) - 2.0 * c * wx
    ey = d * (ry * rw - th2 * wy) - 2.0 * c * wy
    ez = d * (rz * rw - th2 * wz) - 2.0 * c * wz
    crw, cx, cy, cz = c * rw, c * rx, c * ry, c * rz
    hx, hy, hz = 0.5 * rx, 0.5 * ry, 0.5 * rz
    diag = 1.0 - c * th2
    A[6, 6], A[6, 7], A[6, 8] = (
        crw + cx * wx + ex * rx,
        0.5 * wz + cx * wy + ex * ry,
        -0.5 * wy + cx * wz + ex * rz,
    )
    A[6, 9], A[6, 10], A[6, 11] = diag + cx * rx, -hz + cx * ry, hy + cx * rz
    A[7, 6], A[7, 7], A[7, 8] = (
        -0.5 * wz + cy * wx + ey * rx,
        crw + cy * wy + ey * ry,
        0.5 * wx + cy * wz + ey * rz,
    )
    A[7, 9], A[7, 10], A[7, 11] = hz + cy * rx, diag + cy * ry, -hx + cy * rz
    A[8, 6], A[8, 7], A[8, 8] = (
        0.5 * wy + cz * wx + ez * rx,
        -0.5 * wx + cz * wy + ez * ry,
        crw + cz * wz + ez * rz,
    )
    A[8, 9], A[8, 10], A[8, 11] = -hy + cz * rx, hx + cz * ry, diag + cz * rz


@_jit
def _effective_wind(x, params, layout):
    """wind._effective_wind: the wind (if a state) plus (m / k_v) a_ext (if a state)."""
    w = np.zeros(3)
    at = 13
    if layout[0] != 0.0:
        w[0], w[1], w[2] = x[13], x[14], x[15]
        at = 16
    if layout[1] != 0.0:
        gain = params[0] / params[2]
        for i in range(3):
            w[i] = gain * x[at + i] if layout[0] == 0.0 else w[i] + gain * x[at + i]
    return w


@numba.njit(nt.Tuple((_v, _m))(_v, _v, _v, _v), cache=True, nogil=True)
def predict_terms(x, u, params, layout):
    """(f(x, u), A = df/dx) of the augmented state: wind.dynamics and wind.state_jacobian."""
    n = x.shape[0]
    mass, gravity, k_v, k_w, k_phi = params[0], params[1], params[2], params[3], params[4]
    has_wind, has_force = layout[0] != 0.0, layout[1] != 0.0
    force = 16 if has_wind else 13
    theta = x[force + 3] if has_force else 1.0
    uphi = u[3] * theta if theta != 1.0 else u[3]
    wind = _effective_wind(x, params, layout)
    vx, vy, vz, rx, ry, rz, wx, wy, wz, phi = x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11], x[12]
    ax, ay, az = vx - wind[0], vy - wind[1], vz - wind[2]
    th2 = rx * rx + ry * ry + rz * rz
    if th2 < 1e-16:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    c = _kinematics_coefficients(th2)[0]
    rw = rx * wx + ry * wy + rz * wz
    inv_m = 1.0 / mass
    f = np.empty(n)
    f[0], f[1], f[2] = vx, vy, vz
    f[3] = ((a * ry + b * rx * rz) * phi - k_v * ax) * inv_m
    f[4] = ((-a * rx + b * ry * rz) * phi - k_v * ay) * inv_m
    f[5] = ((1.0 + b * (rz * rz - th2)) * phi - k_v * az) * inv_m - gravity
    f[6] = wx + 0.5 * (ry * wz - rz * wy) + c * (rx * rw - th2 * wx)
    f[7] = wy + 0.5 * (rz * wx - rx * wz) + c * (ry * rw - th2 * wy)
    f[8] = wz + 0.5 * (rx * wy - ry * wx) + c * (rz * rw - th2 * wz)
    f[9], f[10], f[11] = k_w * (u[0] - wx), k_w * (u[1] - wy), k_w * (u[2] - wz)
    f[12] = k_phi * (uphi - phi)
    A = np.zeros((n, n))
    A[0, 3] = A[1, 4] = A[2, 5] = 1.0
    A[3, 3] = A[4, 4] = A[5, 5] = -k_v / mass
    Rm = _rotation(rx, ry, rz)
    Rm_skew = np.zeros((3, 3))
    for i in range(3):
        Rm_skew[i, 0], Rm_skew[i, 1] = Rm[i, 1], -Rm[i, 0]
    A[3:6, 6:9] = (-phi / mass) * (Rm_skew @ _right_jacobian(rx, ry, rz))
    for i in range(3):
        A[3 + i, 12] = Rm[i, 2] / mass
    _kinematics_blocks(A, rx, ry, rz, wx, wy, wz)
    A[9, 9] = A[10, 10] = A[11, 11] = -k_w
    A[12, 12] = -k_phi
    if has_wind:
        tau = layout[0]
        for i in range(3):
            f[13 + i] = -x[13 + i] / tau
            A[3 + i, 13 + i] = (k_v / mass) * 1.0
            for j in range(3):
                A[13 + i, 13 + j] = -(1.0 if i == j else 0.0) / tau
    if has_force:
        tau_a, tau_s = layout[1], layout[2]
        for i in range(3):
            f[force + i] = -x[force + i] / tau_a
            A[3 + i, force + i] = 1.0
            for j in range(3):
                A[force + i, force + j] = -(1.0 if i == j else 0.0) / tau_a
        f[force + 3] = -(theta - 1.0) / tau_s
        A[12, force + 3] = k_phi * u[3]
        A[force + 3, force + 3] = -1.0 / tau_s
    return f, A


@numba.njit(nt.Tuple((_v, _m))(_v, _v, _v), cache=True, nogil=True)
def imu_terms(x, params, layout):
    """(h (10,), H (10 x n)) of the IMU's components: wind.imu_observation."""
    n = x.shape[0]
    mass, k_v = params[0], params[2]
    has_wind, has_force = layout[0] != 0.0, layout[1] != 0.0
    wind = _effective_wind(x, params, layout)
    rx, ry, rz = x[6], x[7], x[8]
    Rt = _rotation(rx, ry, rz).T
    airspeed = np.empty(3)
    for i in range(3):
        airspeed[i] = x[3 + i] - wind[i]
    inv_m = 1.0 / mass
    h = np.empty(10)
    h[0:3] = Rt @ ((-k_v * airspeed) * inv_m)
    h[2] += x[12] * inv_m
    h[3:6] = Rt @ params[5:8]
    h[6], h[7], h[8], h[9] = x[9], x[10], x[11], x[2]
    Jl = _right_jacobian(-rx, -ry, -rz)
    H = np.zeros((10, n))
    H[0:3, 3:6] = (-k_v / mass) * Rt
    H[0:3, 6:9] = (-k_v / mass) * (Rt @ _skew(airspeed[0], airspeed[1], airspeed[2]) @ Jl)
    H[2, 12] = 1.0 / mass
    H[3:6, 6:9] = Rt @ _skew(params[5], params[6], params[7]) @ Jl
    H[6, 9] = H[7, 10] = H[8, 11] = 1.0
    H[9, 2] = 1.0
    if has_wind or has_force:
        Rt_air = -(mass / k_v) * H[0:3, 3:6]
        if has_wind:
            H[0:3, 13:16] = (k_v / mass) * Rt_air
        if has_force:
            force = 16 if has_wind else 13
            H[0:3, force : force + 3] = Rt_air
    return h, H
