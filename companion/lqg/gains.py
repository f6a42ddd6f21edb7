"""LQR gains L, E (Eq. 6-7) and the steady-state Kalman gain K, P (Eq. 17-18).

Both Riccati equations are solved with scipy's continuous-time ARE solver (:func:`solve_care`).
Errors name the argument or the mode that is at fault, so a model author can fix the weights.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

# An eigenvalue with real part above -UNDAMPED_TOL is treated as undamped.
UNDAMPED_TOL = 1e-9


def as_matrix(value: ArrayLike, name: str, shape: tuple[int | None, int | None]) -> Array:
    """``value`` as a finite 2-D float array of ``shape`` (None: any size), else ValueError."""
    M = np.atleast_2d(np.asarray(value, dtype=float))
    if M.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got {M.ndim} dimensions")
    for axis, want in enumerate(shape):
        if want is not None and M.shape[axis] != want:
            raise ValueError(f"{name} must have shape {_shape_text(shape)}, got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return M


def _shape_text(shape: tuple[int | None, int | None]) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"


def _check_symmetric(M: Array, name: str, definite: bool) -> None:
    if not np.allclose(M, M.T, atol=1e-10 * max(1.0, np.abs(M).max())):
        raise ValueError(f"{name} must be symmetric")
    low = np.linalg.eigvalsh(M).min()
    if definite and low <= 0:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {low:.3g})")
    if not definite and low < -1e-10 * max(1.0, np.abs(M).max()):
        raise ValueError(f"{name} must be positive semi-definite (smallest eigenvalue {low:.3g})")


def _hidden_mode(A: Array, other: Array, transpose: bool) -> tuple[complex, Array] | None:
    """A mode of A with Re(lambda) >= 0 that ``other`` cannot see (PBH test).

    ``transpose=False``: rank [A - lambda I; other] < n (unobservable through ``other``).
    ``transpose=True``: rank [A - lambda I, other] < n (unreachable through ``other``).
    Returns (lambda, mode direction) or None.
    """
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real < -UNDAMPED_TOL:
            continue
        shifted = A - lam * np.eye(n)
        stacked = np.hstack([shifted, other]).conj().T if transpose else np.vstack([shifted, other])
        _, sv, vh = np.linalg.svd(stacked)
        if sv.size < n or sv[n - 1] <= 1e-9 * max(1.0, sv[0]):
            return lam, np.abs(vh[n - 1])
    return None


def _states_of(direction: Array) -> list[int]:
    return [int(s) for s in np.flatnonzero(direction > 0.3 * direction.max())]


def solve_care(a: Array, b: Array, q: Array, r: Array) -> Array:
    """X solving a^T X + X a - X b r^-1 b^T X + q = 0 (scipy's solve_continuous_are), balanced first
    and, should that fail, unbalanced.

    scipy balances the Hamiltonian pencil before its ordered Schur form; on some well-posed
    problems (a stabilizable, detectable quadrotor with a wind state, at some headings and heights)
    the balanced pencil's reordering fails, "too far from generalized Schur form", where the
    unbalanced one solves to a residual of 1e-12. A problem with no stabilizing solution fails both
    (the LinAlgError or ValueError of the second).
    """
    try:
        return sla.solve_continuous_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError):
        return sla.solve_continuous_are(a, b, q, r, balanced=False)


def lqr_gains(
    A: ArrayLike, B: ArrayLike, C: ArrayLike, Q: ArrayLike, R: ArrayLike, Q_x: ArrayLike | None = None
) -> tuple[Array, Array]:
    """LQR feedback L and feed-forward E of u = -L x + E c (Eq. 5-7).

    S solves A^T S + S A - S B R^-1 B^T S + C^T Q C + Q_x = 0 (Eq. 7, with an optional extra
    state weight Q_x >= 0 for modes the configuration cost ignores, e.g. a quadrotor's yaw),
    L = R^-1 B^T S and E = R^-1 B^T (B L - A)^-T C^T Q (Eq. 6).
    """
    A = as_matrix(A, "A", (None, None))
    n = A.shape[0]
    A = as_matrix(A, "A", (n, n))
    B = as_matrix(B, "B", (n, None))
    C = as_matrix(C, "C", (None, n))
    c, m = C.shape[0], B.shape[1]
    Q = as_matrix(Q, "Q", (c, c))
    R = as_matrix(R, "R", (m, m))
    _check_symmetric(Q, "Q", definite=False)
    _check_symmetric(R, "R", definite=True)
    state_cost = C.T @ Q @ C
    if Q_x is not None:
        Qx = as_matrix(Q_x, "Q_x", (n, n))
        _check_symmetric(Qx, "Q_x", definite=False)
        state_cost = state_cost + Qx
    unreachable = _hidden_mode(A, B, transpose=True)
    if unreachable:
        lam, v = unreachable
        raise ValueError(
            f"(A, B) is not stabilizable: the mode with eigenvalue {lam:.3g} in state "
            f"component(s) {_states_of(v)} cannot be influenced by u"
        )
    blind = _hidden_mode(A, state_cost, transpose=False)
    if blind:
        lam, v = blind
        states = _states_of(v)
        raise ValueError(
            f"the LQR would leave an undamped mode (eigenvalue {lam:.3g}) in state component(s) "
            f"{states}: the cost C^T Q C does not see it, so (BL - A) is singular and E of Eq. 6 "
            f"does not exist. Weight that mode: pass Q_x with Q_x[{states[0]}, {states[0]}] > 0 "
            f"(an extra state cost x^T Q_x x), or include it in C and Q."
        )
    try:
        S = solve_care(A, B, state_cost, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"no stabilizing LQR solution for this (A, B, Q, R): {exc}") from exc
    L = np.linalg.solve(R, B.T @ S)
    E = np.linalg.solve(R, B.T @ np.linalg.solve((B @ L - A).T, C.T @ Q))
    return L, E


def kalman_gain(A: ArrayLike, H: ArrayLike, M: ArrayLike, N: ArrayLike) -> tuple[Array, Array]:
    """Steady-state Kalman gain K = P H^T N^-1 (Eq. 17), P solving Eq. 18.

    A P + P A^T + M - P H^T N^-1 H P = 0. With no motion noise (M = 0) the state is known
    exactly once known: P = 0 and K = 0, the LQR case of Section III.
    """
    A = as_matrix(A, "A", (None, None))
    n = A.shape[0]
    A = as_matrix(A, "A", (n, n))
    H = as_matrix(H, "H", (None, n))
    z = H.shape[0]
    M = as_matrix(M, "M", (n, n))
    N = as_matrix(N, "N", (z, z))
    _check_symmetric(M, "M", definite=False)
    _check_symmetric(N, "N", definite=True)
    if not np.any(M):
        return np.zeros((n, z)), np.zeros((n, n))
    unseen = _hidden_mode(A, H, transpose=False)
    if unseen:
        lam, v = unseen
        raise ValueError(
            f"(A, H) is not detectable: the mode with eigenvalue {lam:.3g} in state "
            f"component(s) {_states_of(v)} is not seen by the measurements"
        )
    try:
        P = solve_care(A.T, H.T, M, N)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"no stabilizing Kalman solution: (A, H) must be detectable ({exc})") from exc
    P = 0.5 * (P + P.T)
    K = P @ H.T @ np.linalg.inv(N)
    return K, P


def kalman_gain_near(
    A: ArrayLike,
    H: ArrayLike,
    M: ArrayLike,
    N: ArrayLike,
    P_guess: ArrayLike,
    max_iterations: int = 8,
    tol: float = 1e-11,
) -> tuple[Array, Array]:
    """:func:`kalman_gain` warm-started from ``P_guess``, the P of a nearby (A, H, M, N).

    Newton-Kleinman: with A_k = A - P_k H^T N^-1 H stable, P_k+1 solves the Lyapunov equation
    A_k P + P A_k^T + M + P_k H^T N^-1 H P_k = 0; the iterates converge quadratically to the
    stabilizing solution of Eq. 18. The result is accepted only as that solution: Eq. 18's
    residual below ``tol`` (relative), P symmetric positive semi-definite and A - P H^T N^-1 H
    stable, which also certifies what kalman_gain's detectability check would. Otherwise (a
    guess too far off, a model kalman_gain would reject) this falls back to kalman_gain itself,
    errors included. A few 13x13 Lyapunov solves instead of a CARE and its checks.
    """
    A = as_matrix(A, "A", (None, None))
    n = A.shape[0]
    A = as_matrix(A, "A", (n, n))
    H = as_matrix(H, "H", (None, n))
    M = as_matrix(M, "M", (n, n))
    N = as_matrix(N, "N", (H.shape[0], H.shape[0]))
    P = as_matrix(P_guess, "P_guess", (n, n))
    if np.any(M) and np.any(P):
        N_inv = np.linalg.inv(N)
        S = H.T @ N_inv @ H
        scale = max(1.0, float(np.abs(M).max()), float(np.abs(A @ P).max()))
        # Kleinman: once A_0 is stable, every later A_k is too (checked again at the end).
        stable = np.max(np.linalg.eigvals(A - P @ S).real) < 0
        for _ in range(max_iterations if stable else 0):
            P = sla.solve_continuous_lyapunov(A - P @ S, -(M + P @ S @ P))
            P = 0.5 * (P + P.T)
            residual = A @ P + P @ A.T + M - P @ S @ P
            if float(np.abs(residual).max()) <= tol * scale:
                if np.max(np.linalg.eigvals(A - P @ S).real) < 0 and np.linalg.eigvalsh(
                    P
                ).min() >= -1e-12 * max(1.0, float(np.abs(P).max())):
                    return P @ H.T @ N_inv, P
                break
    return kalman_gain(A, H, M, N)
