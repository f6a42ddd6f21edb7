"""The EKF's Kalman arithmetic (``companion.estimation.ekf``), as plain numpy functions that numba
also compiles (:mod:`companion.estimation.kalman`): one source for both, so the compiled steps give
the numpy ones' numbers bit for bit (the same BLAS and LAPACK calls in the same order; S^-1 by
LAPACK's gesv against I, as numpy's inv is). At the EKF's 13-20 states every numpy call costs
more than its arithmetic, so compiled they take a quarter of the time (docs/benchmarks.md).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


def propagate(x: Array, P: Array, xdot: Array, A: Array, dt: float, q_diag: Array) -> tuple[Array, Array]:
    """One prediction sub-step of length dt from x, P with f(x, u) = ``xdot`` and A = df/dx.

    The mean by the locally linearized (exponential-Euler) step x + dt phi1(A dt) f with
    phi1(X) = I + X/2 + X^2/6 + X^3/24; the covariance Phi P Phi^T + G diag(q) G^T dt with
    Phi = I + A dt + (A dt)^2/2 + (A dt)^3/6 and G = I + A dt/2 (the midpoint rule of Van Loan's
    integral of Q = G M G^T). P comes back symmetrized."""
    eye = np.eye(x.shape[0])
    A_dt = A * dt
    A_dt2 = A_dt @ A_dt
    Phi = eye + A_dt + 0.5 * A_dt2 + (A_dt2 @ A_dt) / 6.0
    G = eye + 0.5 * A_dt
    x_new = x + dt * (xdot + A_dt @ (xdot / 2.0 + A_dt @ (xdot / 6.0 + A_dt @ xdot / 24.0)))
    P_new = Phi @ P @ Phi.T + (G * q_diag) @ G.T * dt
    return x_new, 0.5 * (P_new + P_new.T)


def gain_terms(P: Array, H: Array, noise_cov: Array, innovation: Array) -> tuple[Array, Array, float]:
    """P H^T, S^-1 with S = H P H^T + R the innovation covariance (Eq. 17), and the innovation's
    normalized square e^T S^-1 e (NIS). Raises LinAlgError for a singular S."""
    PHt = P @ H.T
    S = H @ PHt + noise_cov
    S_inv = np.ascontiguousarray(np.linalg.solve(S, np.eye(S.shape[0])))
    return PHt, S_inv, float(innovation @ S_inv @ innovation)


def joseph_update(
    x: Array, P: Array, H: Array, PHt: Array, S_inv: Array, noise_var: Array, innovation: Array
) -> tuple[Array, Array]:
    """The update (Eq. 18) with the gain K = P H^T S^-1: x + K e, and P in Joseph form,
    (I - K H) P (I - K H)^T + K R K^T (R = diag(noise_var)), positive semi-definite whatever K's
    rounding; P comes back symmetrized."""
    K = PHt @ S_inv
    I_KH = np.eye(x.shape[0]) - K @ H
    P_new = I_KH @ P @ I_KH.T + (K * noise_var) @ K.T
    return x + K @ innovation, 0.5 * (P_new + P_new.T)
