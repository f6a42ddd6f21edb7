"""The EKF's model terms compiled (numba): f and A = df/dx of the augmented state for a prediction
step, and the IMU's h and H for an update, in one call each, for a file with drag (k_v > 0).

Why compiled: the EKF evaluates them three and two times a camera period, and in numpy each is a
chain of a few dozen small array constructions and slice assignments at a microsecond apiece
(``companion.models.quadrotor`` and ``companion.models.wind``), more than the arithmetic. The
rotation, the right Jacobian, the kinematics' blocks and their coefficients are the model
module's own functions compiled as they are (:func:`_compiled`); f and the assembly of A, h and H
are those functions' arithmetic in the same order of operations (the same scalar formulas, the
same 3 x 3 products), so the kernels give the same numbers bit for bit
(tests/test_model_compiled.py). The numpy functions remain the model's definition, which the
simulator integrates, and what runs where numba cannot (:mod:`companion.estimation.model_terms`
picks). The added states are those of ``companion.models.wind.States``: the wind (3, after the
paper's 13) if any, then the external acceleration (3) and the thrust scale if any; ``layout`` is
(wind time constant, force time constant, scale time constant), 0 for a state that is not there
(inf for one held while dead reckoning). ``params`` is (mass, gravity, k_v, k_w, k_phi,
k_d east, north, up): :func:`companion.estimation.model_terms.packed`.
"""

from __future__ import annotations

import math
import types

import numba
import numpy as np
from numba import types as nt

from companion.models import quadrotor as quad

_jit = numba.njit(cache=True, nogil=True)
_v, _m = nt.float64[::1], nt.float64[:, ::1]


def _compiled(function, **callees):
    """``function`` of companion.models.quadrotor compiled as it is, its calls to ``callees`` (by
    name) going to their compiled forms: one home for each formula, the model module's."""
    names = dict(function.__globals__, **callees)
    copy = types.FunctionType(function.__code__, names, function.__name__, function.__defaults__)
    return _jit(copy)


_i_plus = _jit(quad._i_plus)
_so3_coefficients = _jit(quad._so3_coefficients)
_kinematics_coefficients = _jit(quad._kinematics_coefficients)
_rotation = _compiled(quad.rotation, _i_plus=_i_plus, _so3_coefficients=_so3_coefficients)
_right_jacobian = _compiled(quad.right_jacobian, _i_plus=_i_plus)
_kinematics_blocks = _compiled(quad._kinematics_blocks, _kinematics_coefficients=_kinematics_coefficients)
_skew = _jit(quad.skew)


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
    Rm = _rotation(x[6:9])
    Rm_skew = np.zeros((3, 3))
    for i in range(3):
        Rm_skew[i, 0], Rm_skew[i, 1] = Rm[i, 1], -Rm[i, 0]
    A[3:6, 6:9] = (-phi / mass) * (Rm_skew @ _right_jacobian(x[6:9]))
    for i in range(3):
        A[3 + i, 12] = Rm[i, 2] / mass
    A[6:9, 6:12] = _kinematics_blocks(x[6:9], x[9:12])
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
    Rt = _rotation(x[6:9]).T
    airspeed = np.empty(3)
    for i in range(3):
        airspeed[i] = x[3 + i] - wind[i]
    inv_m = 1.0 / mass
    h = np.empty(10)
    h[0:3] = Rt @ ((-k_v * airspeed) * inv_m)
    h[2] += x[12] * inv_m
    h[3:6] = Rt @ params[5:8]
    h[6], h[7], h[8], h[9] = x[9], x[10], x[11], x[2]
    Jl = _right_jacobian(-x[6:9])
    H = np.zeros((10, n))
    H[0:3, 3:6] = (-k_v / mass) * Rt
    H[0:3, 6:9] = (-k_v / mass) * (Rt @ _skew(airspeed) @ Jl)
    H[2, 12] = 1.0 / mass
    H[3:6, 6:9] = Rt @ _skew(params[5:8]) @ Jl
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
