"""The generic LQR / LQG-Obstacle core pinned to known answers (Eq. 6-7, 17-18, 20-25)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from companion.geometry import Box, Sphere
from companion.lqg import (
    LinearGaussianModel,
    furthest_free,
    horizon_from_eigenvalues,
    kalman_gain,
    kappa,
    lqr_gains,
    predict,
    select_target,
)
from companion.models.planar import planar_model

A1 = np.array([[0.0, 1.0], [0.0, 0.0]])
B1 = np.array([[0.0], [1.0]])
C1 = np.array([[1.0, 0.0]])


@pytest.mark.parametrize("q, r", [(1.0, 1.0), (4.0, 0.5), (0.1, 3.0)])
def test_lqr_double_integrator_closed_form(q, r):
    L, E = lqr_gains(A1, B1, C1, [[q]], [[r]])
    w = np.sqrt(q / r)
    np.testing.assert_allclose(L, [[w, np.sqrt(2 * w)]], rtol=1e-9)
    np.testing.assert_allclose(E, [[w]], rtol=1e-9)  # unit DC gain: E = L[0] for position


@pytest.mark.parametrize("m1, m2, n", [(0.01, 0.01, 0.01), (0.0, 0.2, 0.05), (1.0, 0.1, 2.0)])
def test_kalman_double_integrator_closed_form(m1, m2, n):
    K, P = kalman_gain(A1, C1, np.diag([m1, m2]), [[n]])
    p2 = np.sqrt(m2 * n)
    p1 = np.sqrt(n * (2 * p2 + m1))
    np.testing.assert_allclose(P, [[p1, p2], [p2, p1 * p2 / n]], rtol=1e-8)
    np.testing.assert_allclose(K, P @ C1.T / n, rtol=1e-12)


def test_kalman_without_motion_noise_is_the_lqr_case():
    K, P = kalman_gain(A1, C1, np.zeros((2, 2)), [[0.1]])
    assert not K.any() and not P.any()


def _augmented_ode(model):
    At, Bt, Mt = model.A_tilde, model.B_tilde, model.M_tilde
    k = At.shape[0]
    c = np.array([0.7, -0.3])

    def rhs(t, z):
        y, Y = z[:k], z[k:].reshape(k, k)
        return np.concatenate([At @ y + Bt @ c, (At @ Y + Y @ At.T + Mt).ravel()])

    return rhs, c


def test_predict_matches_numerical_integration():
    model = planar_model()
    times = np.array([0.1, 0.5, 1.3, 4.0])
    F, G, Y = predict(model, times)
    n = model.n
    assert F.shape == (4, 2 * n, 2 * n) and G.shape == (4, 2 * n, 2) and Y.shape == (4, 2 * n, 2 * n)
    rhs, c = _augmented_ode(model)
    y0 = np.array([0.2, 0.1, -0.5, 0.3, 0.25, 0.05, -0.4, 0.2])
    Y0 = np.zeros((2 * n, 2 * n))
    Y0[:n, :n] = model.kalman[1]
    sol = solve_ivp(rhs, (0, 4.0), np.concatenate([y0, Y0.ravel()]), t_eval=times, rtol=1e-11, atol=1e-13)
    for i in range(len(times)):
        np.testing.assert_allclose(F[i] @ y0 + G[i] @ c, sol.y[: 2 * n, i], atol=1e-8)
        np.testing.assert_allclose(Y[i], sol.y[2 * n :, i].reshape(2 * n, 2 * n), atol=1e-8)


def test_uneven_time_grid_equals_even_one():
    model = planar_model()
    _, G_even, Y_even = predict(model, np.linspace(0.1, 2.0, 20))
    _, G_odd, Y_odd = predict(model, [0.3, 0.7, 2.0])
    np.testing.assert_allclose(G_odd[-1], G_even[-1], atol=1e-12)
    np.testing.assert_allclose(Y_odd[-1], Y_even[-1], atol=1e-12)


def test_steady_state_reaches_the_target():
    model = planar_model()
    _, G, _ = predict(model, [60.0])
    np.testing.assert_allclose(model.C_tilde @ G[-1], np.eye(2), atol=1e-9)


def test_sigma_is_symmetric_positive_definite():
    model = planar_model()
    pred = model.prediction(np.linspace(0.05, 4.0, 80))
    sigma = pred.sigma()
    assert sigma.shape == (80, 2, 2)
    np.testing.assert_allclose(sigma, sigma.transpose(0, 2, 1), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(sigma) > 0)


def test_horizon_from_eigenvalues_is_finite_and_positive():
    T = horizon_from_eigenvalues(planar_model())
    assert 2.0 < T < 20.0


def test_undamped_mode_is_named():
    # A double integrator plus an uncosted integrator (like a quadrotor's yaw).
    A = np.zeros((3, 3))
    A[0, 1] = 1.0
    B = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"undamped mode.*\[2\].*Q_x"):
        lqr_gains(A, B, C, [[1.0]], np.eye(2))
    L, E = lqr_gains(A, B, C, [[1.0]], np.eye(2), Q_x=np.diag([0.0, 0.0, 1.0]))
    assert np.all(np.linalg.eigvals(A - B @ L).real < 0)


def test_not_stabilizable_raises():
    A = np.array([[1.0, 0.0], [0.0, 0.0]])  # unstable mode x0 not reached by u
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match="stabiliz"):
        lqr_gains(A, B, np.eye(2), np.eye(2), [[1.0]])


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(B=np.zeros((3, 2))), "B"),
        (dict(C=np.zeros((2, 5))), "C"),
        (dict(Q=np.eye(3)), "Q"),
        (dict(R=-np.eye(2)), "R"),
        (dict(N=np.eye(3)), "N"),
    ],
)
def test_bad_shapes_name_the_argument(kwargs, name):
    m = planar_model()
    args = dict(A=m.A, B=m.B, C=m.C, Q=m.Q, R=m.R, H=m.H, M=m.M, N=m.N) | kwargs
    with pytest.raises(ValueError, match=rf"^{name}\b"):
        model = LinearGaussianModel(**args)
        model.lqr, model.kalman


CORRIDOR = [Box([1.0, 0.6], [3.0, 2.0]), Box([1.0, -2.0], [3.0, -0.6]), Sphere([4.0, 0.0], 0.4)]
PATH = [[0.0, 0.0], [3.5, 0.0], [3.5, 2.0]]
X_HAT = np.array([0.0, 0.0, 0.8, 0.3])


@pytest.mark.parametrize(
    "x_hat, path, p_bar, match",
    [
        (np.array([np.nan, 0, 0, 0]), PATH, 0.05, "x_hat"),
        (np.zeros(3), PATH, 0.05, "x_hat"),
        (X_HAT, [], 0.05, "path"),
        (X_HAT, [[0.0, np.inf]], 0.05, "path"),
        (X_HAT, PATH, 0.0, "p_bar"),
        (X_HAT, PATH, 1.5, "p_bar"),
    ],
)
def test_select_target_bad_input(x_hat, path, p_bar, match):
    with pytest.raises(ValueError, match=match):
        select_target(planar_model(), x_hat, path, CORRIDOR, p_bar)


def test_bad_constraint_and_mode():
    with pytest.raises(ValueError, match="constraint"):
        select_target(planar_model(), X_HAT, PATH, CORRIDOR, 0.05, constraint="box")
    with pytest.raises(ValueError, match="mode"):
        select_target(planar_model(), X_HAT, PATH, CORRIDOR, 0.05, mode="fast")


def _lqr_mean_trajectory(model, x0, c, T=8.0, steps=4000):
    """The noise-free closed loop integrated finely, independent of the selector's grid."""
    L, E = model.lqr
    sol = solve_ivp(
        lambda t, x: model.A @ x + model.B @ (-L @ x + E @ c),
        (0, T),
        x0,
        t_eval=np.linspace(0, T, steps),
        rtol=1e-9,
        atol=1e-11,
    )
    return (model.C @ sol.y).T


@pytest.mark.parametrize("seed", range(8))
def test_deterministic_target_never_collides(seed):
    rng = np.random.default_rng(seed)
    model = planar_model()
    x = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1.5), rng.uniform(-1, 1)])
    sel = select_target(model, x, PATH, CORRIDOR, p_bar=1.0, horizon=8.0, dt=0.01)
    assert sel.safe
    traj = _lqr_mean_trajectory(model, x, sel.target)
    clearance = np.min([o.signed_distance(traj).min() for o in CORRIDOR])
    # The guarantee holds at the prediction times; between two of them the mean can cut a
    # corner by at most half the distance it travels in one step (docs/api.md).
    speed = np.linalg.norm(np.diff(traj, axis=0), axis=1).max() / (8.0 / 3999)
    assert clearance > -0.5 * speed * 0.01


@pytest.mark.parametrize("constraint", ["halfspace", "ellipsoid"])
def test_selection_is_monotone_in_p_bar(constraint):
    model = planar_model()
    sels = [
        select_target(model, X_HAT, PATH, CORRIDOR, p, constraint=constraint)
        for p in (1.0, 0.2, 0.05, 0.02, 0.01, 0.001)
    ]
    params = [s.path_param if s.safe else -np.inf for s in sels]
    assert sels[0].safe and all(a >= b - 1e-9 for a, b in zip(params, params[1:])), params


def test_halfspace_is_tighter_than_ellipsoid():
    model = planar_model()
    for p in (0.01, 0.03, 0.1):
        assert kappa(p, "halfspace", 2) < kappa(p, "ellipsoid", 2)
        hs = select_target(model, X_HAT, PATH, CORRIDOR, p, constraint="halfspace")
        el = select_target(model, X_HAT, PATH, CORRIDOR, p, constraint="ellipsoid")
        assert hs.safe or not el.safe
        if el.safe:
            assert hs.path_param >= el.path_param - 1e-9


@pytest.mark.parametrize("constraint", ["halfspace", "ellipsoid"])
@pytest.mark.parametrize("seed", range(6))
def test_continuous_agrees_with_bruteforce(constraint, seed):
    rng = np.random.default_rng(seed)
    model = planar_model()
    x = np.array(
        [rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), rng.uniform(0, 1.5), rng.uniform(-0.5, 0.5)]
    )
    cont = select_target(model, x, PATH, CORRIDOR, 0.03, constraint=constraint)
    brute = select_target(
        model, x, PATH, CORRIDOR, 0.03, constraint=constraint, mode="bruteforce", spacing=0.01
    )
    assert cont.safe or not brute.safe
    if not cont.safe:
        return
    if brute.safe:  # same or further along: the exact intervals see every free sliver
        assert brute.path_param - 1e-9 <= cont.path_param
    # the continuous target itself is outside the LQG-Obstacle (tested pointwise, just inside the boundary)
    from companion.geometry import ObstacleUnion
    from companion.lqg import ChanceInputs, GuidingPath

    pred = model.prediction(np.arange(1, 81) * 0.05)
    inputs = ChanceInputs.of(pred, x, ObstacleUnion.of(CORRIDOR), kappa(0.03, constraint, 2), None)
    guide = GuidingPath.of(PATH, 2)
    assert not inputs.blocked_points(guide.point_at(cont.path_param - 1e-6)[None])[0]


def test_no_safe_target_is_reported_not_hidden():
    model = planar_model()
    inside = np.array([2.0, 1.0, 0.0, 0.0])  # estimate inside the first box
    sel = select_target(model, inside, PATH, CORRIDOR, 0.05)
    assert not sel.safe and np.isnan(sel.path_param)
    np.testing.assert_allclose(sel.target, inside[:2])


def test_furthest_free_handles_seams_and_gaps():
    assert furthest_free(np.zeros((0, 2)), 5.0) == 5.0
    assert furthest_free(np.array([[1.0, 2.0], [3.0, 5.1]]), 5.0) == 3.0
    assert furthest_free(np.array([[2.9, 4.0], [3.0, 5.1], [1.0, 2.0]]), 5.0) == 2.9
    assert furthest_free(np.array([[-1e-9, 2.0], [2.0, 5.1]]), 5.0) == 2.0  # touching: 2.0 is free
    assert furthest_free(np.array([[-1e-9, 2.5], [2.0, 5.1]]), 5.0) is None


@pytest.mark.parametrize("constraint", ["halfspace", "ellipsoid"])
def test_continuous_reaches_at_least_as_far_as_bruteforce_when_both_safe(constraint):
    model = planar_model()
    x = np.array([0.0, 0.0, 0.5, 0.0])
    cont = select_target(model, x, PATH, CORRIDOR, 0.05, constraint=constraint)
    brute = select_target(
        model, x, PATH, CORRIDOR, 0.05, constraint=constraint, mode="bruteforce", spacing=0.01
    )
    assert cont.safe and brute.safe
    assert brute.path_param - 1e-9 <= cont.path_param <= brute.path_param + 0.01 + 1e-9


def test_cached_prediction_rows_equal_the_full_prediction():
    """ClosedLoopPrediction recurses only the C~ rows; they must equal C~ F, C~ G, C~ Y C~^T."""
    model = planar_model()
    for times in (np.arange(1, 81) * 0.05, np.array([0.1, 0.5, 1.3, 2.0])):
        F, G, Y = predict(model, times)
        pred = model.prediction(times)
        Ct = model.C_tilde
        np.testing.assert_allclose(pred.CF, Ct @ F, atol=1e-12)
        np.testing.assert_allclose(pred.CG, Ct @ G, atol=1e-12)
        np.testing.assert_allclose(pred.position_cov(), Ct @ Y @ Ct.T, atol=1e-12)


def test_kalman_gain_near_equals_kalman_gain():
    from companion.lqg.gains import kalman_gain_near

    K, P = kalman_gain(A1, C1, np.diag([0.01, 0.02]), [[0.01]])
    K2, P2 = kalman_gain_near(A1, C1, np.diag([0.011, 0.021]), [[0.01]], P)  # warm start from a neighbour
    K3, P3 = kalman_gain(A1, C1, np.diag([0.011, 0.021]), [[0.01]])
    np.testing.assert_allclose(P2, P3, rtol=1e-9)
    np.testing.assert_allclose(K2, K3, rtol=1e-9)
    K4, P4 = kalman_gain_near(
        A1, C1, np.diag([0.011, 0.021]), [[0.01]], -100 * np.eye(2)
    )  # useless guess: falls back
    np.testing.assert_allclose(P4, P3, rtol=1e-12)


@pytest.mark.parametrize("end_m", [-1.0, 0.0, 1.2, 3.5, 4.7, 5.5, 9.0])
def test_path_until_is_the_path_cut_there(end_m):
    """``GuidingPath.until`` (the selector's window, cut without recomputing the geometry) is the
    polyline from the start to ``end_m``: its vertices, its length, and the target chosen on it
    are those of the path rebuilt from the cut polyline."""
    from companion.lqg import GuidingPath

    guide = GuidingPath.of(PATH, 2)
    cut = guide.until(end_m)
    rebuilt = GuidingPath.of(guide.section(0.0, min(end_m, guide.length)), 2)
    np.testing.assert_allclose(cut.vertices, rebuilt.vertices, atol=1e-12)
    assert cut.length == pytest.approx(min(max(end_m, 0.0), guide.length), abs=1e-12)
    model, x = planar_model(), np.array([0.5, 0.5, 0.0, 0.0])
    a, b = (select_target(model, x, p, CORRIDOR, 0.03) for p in (cut, rebuilt.vertices))
    assert a.safe == b.safe and a.path_param == pytest.approx(b.path_param, abs=1e-9)


def test_a_riccati_equation_scipy_cannot_balance_is_solved_unbalanced(monkeypatch):
    """scipy's balanced CARE can fail to reorder a well-posed pencil ("too far from generalized Schur
    form", seen for the wind-state quadrotor at some headings): both gains then solve it unbalanced."""
    import scipy.linalg as sla

    from companion.lqg import gains

    solve = sla.solve_continuous_are
    calls = []

    def balanced_fails(a, b, q, r, e=None, s=None, balanced=True):
        calls.append(balanced)
        if balanced:
            raise np.linalg.LinAlgError("Reordering of (A, B) failed because the transformed matrix pair")
        return solve(a, b, q, r, balanced=False)

    expected_L, expected_K = (
        lqr_gains(A1, B1, C1, [[4.0]], [[0.5]]),
        kalman_gain(A1, C1, np.diag([0.0, 0.2]), [[0.05]]),
    )
    monkeypatch.setattr(gains.sla, "solve_continuous_are", balanced_fails)
    for got, want in zip(lqr_gains(A1, B1, C1, [[4.0]], [[0.5]]), expected_L):
        np.testing.assert_allclose(got, want, rtol=1e-9)
    for got, want in zip(kalman_gain(A1, C1, np.diag([0.0, 0.2]), [[0.05]]), expected_K):
        np.testing.assert_allclose(got, want, rtol=1e-9)
    assert calls == [True, False, True, False]
