"""Moving obstacles with uncertain positions in the core (issue 13, part 1): at grid time t an
obstacle is where its trajectory puts it at time_s + t, and the chance constraint uses the relative
Gaussian of robot and obstacle (S(t) + Sigma_j(t)). Checked against the brute-force selection,
against the static case it must reduce to, and against a Monte-Carlo of both."""

from __future__ import annotations

import numpy as np
import pytest

from companion.control.controller import LqgObstacleController
from companion.control.quadrotor_lqg import QuadrotorLqg
from companion.geometry import Box, MovingObstacle, MovingSpheres, Sphere, interpolated
from companion.lqg import discretize, merged_intervals, select_target, time_grid
from companion.lqg.spheres import inflated_radii
from companion.models import quadrotor as quad
from companion.models import wind as air
from companion.tools.inprocess import fly_in_process
from mission.examples import load_example

PARAMS = quad.QuadrotorParams()
TIMES = time_grid(4.0, 0.05)
START = np.array([1.0, 2.5, 1.0])
PATH = np.array([START, START + [3.0, 0.0, 0.0], START + [6.0, 1.0, 0.0]])


@pytest.fixture(scope="module")
def cell():
    """The paper quadrotor's model at a hover and the state deviation there."""
    lqg = QuadrotorLqg(PARAMS, 1.0)
    hover = air.hover_state(START, 0.0, PARAMS, None)
    model, x_bar = lqg.model_for(hover)
    return model, lqg.deviation(hover, x_bar)


def _crossing(rng: np.random.Generator, std_m: float) -> list[MovingObstacle]:
    """A sphere and a rotated box that cross the path ahead within the horizon, on random lines."""
    ahead = START + [rng.uniform(1.5, 4.0), 0.0, 0.0]
    knots = []
    for _ in range(2):
        side = rng.choice([-1.0, 1.0]) * np.array([0.0, rng.uniform(2.0, 4.0), rng.uniform(-0.5, 0.5)])
        t_cross = rng.uniform(0.5, 3.5)
        knots.append([[t_cross - 2.0, *(ahead + side)], [t_cross + 2.0, *(ahead - side)]])
    yaw = rng.uniform(0, np.pi)
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    return [
        MovingObstacle.isotropic(Sphere([0, 0, 0], rng.uniform(0.3, 0.7)), knots[0], std_m),
        MovingObstacle.isotropic(Box([-0.4, -0.2, -0.5], [0.4, 0.2, 0.5], R), knots[1], std_m),
    ]


@pytest.mark.parametrize("constraint", ["halfspace", "ellipsoid"])
@pytest.mark.parametrize("seed", range(6))
def test_continuous_agrees_with_bruteforce(cell, constraint, seed):
    model, dx = cell
    rng = np.random.default_rng(seed)
    moving = _crossing(rng, std_m=rng.uniform(0.0, 0.2))
    kwargs = dict(constraint=constraint, moving=moving, time_s=0.0)
    exact = select_target(model, dx, PATH, [], 0.01, **kwargs)
    brute = select_target(model, dx, PATH, [], 0.01, mode="bruteforce", spacing=0.01, **kwargs)
    assert exact.safe == brute.safe
    if exact.safe:
        # the brute force's candidates are 1 cm apart; a free gap narrower than that it may miss
        assert brute.path_param <= exact.path_param + 1e-9
        assert exact.path_param - brute.path_param < 0.011 or _blocked_between(exact, brute)


def _blocked_between(exact, brute) -> bool:
    """Whether the continuous selection's intervals leave only sub-centimetre gaps past the brute
    force's pick (the brute force can step over them)."""
    gaps = np.diff(np.sort(exact.blocked.ravel()))
    return bool(np.all(gaps[gaps > 0] < 0.011))


@pytest.mark.parametrize("seed", range(4))
def test_the_moving_broad_phase_changes_nothing(cell, seed):
    """Twenty spheres wandering the lab, most far from the path: skipping those whose bounds miss
    every segment's tube gives the same blocked intervals as testing them all, one by one or
    stacked in one MovingSpheres (as a fleet's neighbours are)."""
    model, dx = cell
    rng = np.random.default_rng(seed)
    knots = rng.uniform([0, 0, 0], [10, 5, 3], (20, 2, 3))
    std = rng.uniform(0.0, 0.2, 20)
    spheres = [
        MovingObstacle.isotropic(Sphere([0, 0, 0], 0.5), [[0.0, *a], [4.0, *b]], s)
        for (a, b), s in zip(knots, std)
    ]
    cov = (std**2)[:, None, None, None] * np.eye(3) * np.ones((20, 2, 1, 1))
    stacked = MovingSpheres(np.full(20, 0.5), np.tile([0.0, 4.0], (20, 1)), knots, cov)
    runs = [
        select_target(model, dx, PATH, [], 0.01, moving=moving, time_s=0.0, broad_phase=prune)
        for moving in (spheres, [stacked])
        for prune in (True, False)
    ]
    for other in runs[1:]:
        assert other.path_param == runs[0].path_param or (
            np.isnan(other.path_param) and np.isnan(runs[0].path_param)
        )
        np.testing.assert_allclose(
            merged_intervals(other.blocked), merged_intervals(runs[0].blocked), atol=1e-12
        )


def test_a_still_certain_obstacle_is_the_static_one(cell):
    model, dx = cell
    box = Box(START + [2.0, -0.6, -0.5], START + [2.5, 0.6, 0.5])
    sphere = Sphere(START + [4.5, 0.6, 0.0], 0.5)
    static = select_target(model, dx, PATH, [box, sphere], 0.01)
    still = [
        MovingObstacle.isotropic(Box(box.lo - box.center, box.hi - box.center), [[0.0, *box.center]]),
        MovingObstacle.isotropic(Sphere([0, 0, 0], 0.5), [[0.0, *sphere.center]]),
    ]
    moving = select_target(model, dx, PATH, [], 0.01, moving=still, time_s=7.0)
    assert moving.path_param == pytest.approx(static.path_param, abs=1e-9)
    np.testing.assert_allclose(merged_intervals(moving.blocked), merged_intervals(static.blocked), atol=1e-9)


def test_the_obstacle_is_where_it_is_at_time_s(cell):
    """The same trajectory asked about later: while the sphere crosses it blocks the path, once it
    has crossed nothing does."""
    model, dx = cell
    crossing = MovingObstacle.isotropic(
        Sphere([0, 0, 0], 0.5), [[10.0, *(START + [2.0, 3.0, 0.0])], [14.0, *(START + [2.0, -3.0, 0.0])]]
    )
    before = select_target(model, dx, PATH, [], 0.01, moving=[crossing], time_s=10.0)
    after = select_target(model, dx, PATH, [], 0.01, moving=[crossing], time_s=15.0)
    assert len(before.blocked) > 0 and len(after.blocked) == 0


def test_an_uncertain_obstacle_blocks_more(cell):
    model, dx = cell
    far = []
    for std_m in (0.0, 0.1, 0.3):
        rng = np.random.default_rng(3)  # the same trajectories, only the uncertainty grows
        sel = select_target(model, dx, PATH, [], 0.01, moving=_crossing(rng, std_m))
        far.append(sel.path_param if sel.safe else -1.0)
    assert far[0] >= far[1] >= far[2]
    assert far[0] > far[2]


def _sample_positions(model, dx, target, runs, rng):
    """Configurations C x(t) of ``runs`` closed loops (Eq. 20, exactly discretized) from
    x = x_hat + e, e ~ N(0, P), at every grid time: (runs, T, c)."""
    F, G, W = discretize(model, TIMES[0])
    n = model.n
    y = np.tile(np.concatenate([dx, dx]), (runs, 1))
    y[:, :n] += rng.multivariate_normal(np.zeros(n), model.kalman[1], size=runs)
    noise = np.linalg.cholesky(W + 1e-15 * np.eye(2 * n))
    out = []
    for _ in TIMES:
        y = y @ F.T + G @ target + rng.standard_normal((runs, 2 * n)) @ noise.T
        out.append(y[:, :n] @ model.C.T)
    return np.stack(out, axis=1)


@pytest.mark.slow
def test_the_chance_constraint_holds_on_the_relative_gaussian(cell):
    """A sphere whose uncertainty is as large as the robot's, crossing in front: the selected
    target's closed loop meets it at most p_bar of the time at each grid time (Monte-Carlo over the
    robot's motion and sensing noise and the obstacle's position)."""
    model, dx = cell
    p_bar, runs = 0.05, 6000
    sphere = MovingObstacle.isotropic(
        Sphere([0, 0, 0], 0.6), [[0.0, *(START + [2.5, 2.5, 0.0])], [4.0, *(START + [2.5, -2.5, 0.0])]], 0.15
    )
    straight = PATH[:2]
    sel = select_target(model, dx, straight, [], p_bar, moving=[sphere], time_s=0.0)
    assert sel.safe and sel.path_param < 2.9  # the sphere holds the robot back
    rng = np.random.default_rng(11)
    robot = _sample_positions(model, dx, sel.target, runs, rng)  # (runs, T, 3)
    centre, cov = sphere.at(TIMES)
    obstacle = centre[None] + rng.standard_normal((runs, len(TIMES), 3)) * np.sqrt(cov[0, 0, 0])
    inside = np.linalg.norm(robot - obstacle, axis=2) < 0.6
    worst = inside.mean(axis=0).max()
    assert worst <= p_bar + 3 * np.sqrt(p_bar * (1 - p_bar) / runs)
    # and the obstacle's covariance matters: ignoring it picks a bolder target that meets the
    # uncertain obstacle far more often than p_bar (26 % here)
    certain = MovingObstacle.isotropic(sphere.shape, np.column_stack([sphere.times_s, sphere.translation_m]))
    bolder = select_target(model, dx, straight, [], p_bar, moving=[certain], time_s=0.0)
    assert bolder.path_param > sel.path_param
    robot = _sample_positions(model, dx, bolder.target, runs, rng)
    assert (np.linalg.norm(robot - obstacle, axis=2) < 0.6).mean(axis=0).max() > 2 * p_bar


def test_bad_moving_obstacles_are_refused():
    with pytest.raises(ValueError, match="increase"):
        MovingObstacle.isotropic(Sphere([0, 0, 0], 1.0), [[1.0, 0, 0, 0], [1.0, 1, 0, 0]])
    with pytest.raises(ValueError, match="knots must be rows"):
        MovingObstacle.isotropic(Sphere([0, 0, 0], 1.0), [[1.0, 0, 0]])
    with pytest.raises(ValueError, match="semi-definite"):
        MovingObstacle(Sphere([0, 0, 0], 1.0), [0.0], [[0, 0, 0]], [-np.eye(3)])
    with pytest.raises(ValueError, match="increase"):
        MovingSpheres([0.5], [[1.0, 1.0]], np.zeros((1, 2, 3)), np.zeros((1, 2, 3, 3)))
    with pytest.raises(ValueError, match="radii"):
        MovingSpheres([0.0], [[1.0]], np.zeros((1, 1, 3)), np.zeros((1, 1, 3, 3)))


@pytest.mark.slow
def test_crossing_traffic_needs_the_moving_obstacles(monkeypatch):
    """The shipped crossing-traffic flight is a real test of them: flown in process, the companion
    that knows the trajectories reaches the goal without collision; one blind to them collides."""
    mission = load_example("crossing-traffic")
    assert fly_in_process(mission, seed=2).collisions == 0
    blind = LqgObstacleController.__init__

    def without_moving(self, *args, **kwargs):
        blind(self, *args, **kwargs)
        self.moving = ()

    monkeypatch.setattr(LqgObstacleController, "__init__", without_moving)
    assert fly_in_process(mission, seed=2).collisions > 0


def test_interpolated_is_np_interp_row_by_row():
    """Many trajectories of their own knots at once, against np.interp of each column of each: times
    before, between, on and after the knots, rising or not; one knot holds its value."""
    rng = np.random.default_rng(3)
    knots = np.cumsum(rng.uniform(0.05, 0.3, (5, 9)), axis=1) - rng.uniform(0.0, 0.4, (5, 1))
    mean, cov = rng.normal(size=(5, 9, 3)), rng.normal(size=(5, 9, 3, 3))
    for times in (np.linspace(-0.5, 3.5, 60), rng.uniform(-0.5, 3.5, 40), knots[2]):
        m, S = interpolated(knots, mean, cov, times)
        assert m.shape == (5, len(times), 3) and S.shape == (5, len(times), 3, 3)
        for g in range(5):
            expected = [np.interp(times, knots[g], column) for column in mean[g].T]
            np.testing.assert_allclose(m[g], np.transpose(expected), rtol=1e-12, atol=1e-12)
            flat = cov[g].reshape(9, 9)
            expected = [np.interp(times, knots[g], column) for column in flat.T]
            np.testing.assert_allclose(S[g].reshape(-1, 9), np.transpose(expected), rtol=1e-12, atol=1e-12)
    held, _ = interpolated(knots[:, :1], mean[:, :1], cov[:, :1], [0.0, 9.0])
    np.testing.assert_array_equal(held, np.repeat(mean[:, :1], 2, axis=1))


@pytest.mark.parametrize("c", [2, 3, 4])
def test_the_inflated_radius_is_lapacks_largest_eigenvalue(c):
    """radius + kappa sqrt(lambda_max(S + Sigma)) in closed form (c = 2, 3) and by LAPACK (c = 4)
    against eigvalsh, on random covariances from nearly singular to isotropic and zero (p = 0),
    split between the robot's S(t) and the neighbours' Sigma(t) (T, neighbours), as the selector
    asks."""
    rng = np.random.default_rng(c)
    A = rng.normal(size=(2000, c, c))
    M = A @ A.transpose(0, 2, 1) * rng.uniform(1e-8, 1.0, (2000, 1, 1))
    M = np.concatenate([M, [0.01 * np.eye(c), np.diag(np.r_[np.ones(c - 1), 2.0]), np.zeros((c, c))]])
    cov = M[:2002].reshape(-1, 7, c, c)  # (T, neighbours, c, c)
    S = cov[:, 0] * 0.5  # the robot's part, the same at every neighbour
    sigma = cov - S[:, None]
    radius, k = rng.uniform(0.1, 1.0, 7), 2.3
    expected = radius + k * np.sqrt(np.maximum(np.linalg.eigvalsh(cov)[..., -1], 0.0))
    np.testing.assert_allclose(inflated_radii(radius, S, sigma, k), expected, rtol=1e-9, atol=1e-12)
