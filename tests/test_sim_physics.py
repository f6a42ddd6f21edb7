"""sim_vehicle.physics: the paper's f integrated with RK4, floor, noise, sensors and collisions."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from companion.geometry import Box, MovingObstacle, Sphere
from companion.models import quadrotor as quad
from mission.world import World
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.physics.collision import CollisionWorld

PRM = quad.QuadrotorParams()
G, M, KV = PRM.gravity_mps2, PRM.mass_kg, PRM.k_v


def airborne(x0, noise_scale=0.0, world=None, seed=0):
    return QuadrotorSim(
        PRM, world, PhysicsConfig(noise_scale=noise_scale, seed=seed, initial_state=tuple(x0))
    )


def run(sim, u, seconds):
    frames = [sim.step_period(np.asarray(u, dtype=float)) for _ in range(round(seconds * PRM.camera_rate_hz))]
    return frames


def _right_jacobian(r):
    """J_r(r) = sum_n (-[r])^n / (n + 1)!, summed here (not the model's closed forms); |r| <= 3.5."""
    K = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    J, term = np.zeros((3, 3)), np.eye(3)
    for n in range(40):
        J += term / math.factorial(n + 1)
        term = -term @ K
    return J


def _vector_form(x, u, wind=np.zeros(3)):
    """f of Section V-B-2 in vector form, with scipy's rotation and the exact kinematics r' = J_r(r)^-1 w
    solved for: what the scalar model must equal."""
    v, r, w, phi = x[3:6], x[6:9], x[9:12], x[12]
    e3 = np.array([0.0, 0.0, 1.0])
    return np.concatenate(
        [
            v,
            -G * e3 + (Rotation.from_rotvec(r).as_matrix() @ (e3 * phi) - KV * (v - wind)) / M,
            np.linalg.solve(_right_jacobian(r), w),
            PRM.k_w * (u[:3] - w),
            [PRM.k_phi * (u[3] - phi)],
        ]
    )


@pytest.mark.slow
@settings(max_examples=300)
@given(st.lists(st.floats(-5, 5, allow_nan=False), min_size=17, max_size=17))
def test_simulated_dynamics_is_the_paper_model(values):
    """The simulator integrates companion.models.quadrotor.dynamics (one implementation, scalar);
    the attitude within |r| <= 1.1 pi (the simulator keeps it in the ball; J_r is singular at 2 pi)."""
    x, u = np.array(values[:13]), np.array(values[13:])
    x[6:9] *= 0.4
    np.testing.assert_allclose(quad.dynamics(x, u, PRM), _vector_form(x, u), rtol=0, atol=1e-12)


@settings(max_examples=100)
@given(st.lists(st.floats(-5, 5, allow_nan=False), min_size=20, max_size=20))
def test_simulated_dynamics_in_wind_is_the_paper_model_on_the_airspeed(values):
    x, u, wind = np.array(values[:13]), np.array(values[13:17]), np.array(values[17:])
    x[6:9] *= 0.4  # |r| <= 1.1 pi, as above
    np.testing.assert_allclose(quad.dynamics(x, u, PRM, wind), _vector_form(x, u, wind), rtol=0, atol=1e-12)


def test_dynamics_near_zero_rotation():
    x = quad.hover_state(np.zeros(3), 0.0, PRM)
    x[quad.R] = [1e-9, -2e-9, 5e-10]
    np.testing.assert_allclose(quad.dynamics(x, np.ones(4), PRM), _vector_form(x, np.ones(4)), atol=1e-15)


@pytest.mark.parametrize("yaw", [0.0, 1.0])
def test_hover_equilibrium_holds_exactly(yaw):
    sim = airborne(quad.hover_state(np.array([3.0, 2.0, 1.5]), yaw, PRM))
    run(sim, quad.hover_input(PRM), 10.0)
    np.testing.assert_allclose(sim.state, quad.hover_state(np.array([3.0, 2.0, 1.5]), yaw, PRM), atol=1e-9)
    assert sim.time_s == pytest.approx(10.0)


def test_free_fall_with_drag_matches_closed_form():
    """phi = 0: v_z' = -g - k_v v_z / m, so v_z(t) = -v_t (1 - e^{-t/tau}), tau = m / k_v, v_t = g tau."""
    z0, tau = 50.0, M / KV
    sim = airborne([0, 0, z0] + [0.0] * 10)
    run(sim, np.zeros(4), 2.0)
    t, vt = sim.time_s, G * tau
    assert sim.state[5] == pytest.approx(-vt * (1 - math.exp(-t / tau)), abs=1e-9)
    assert sim.state[2] == pytest.approx(z0 - vt * t + vt * tau * (1 - math.exp(-t / tau)), abs=1e-8)


@pytest.mark.slow
def test_terminal_velocity_from_drag():
    sim = airborne([0, 0, 5000.0] + [0.0] * 10)
    run(sim, np.zeros(4), 40.0)  # 12 time constants
    np.testing.assert_allclose(sim.state[3:6], [0, 0, -M * G / KV], rtol=1e-5)


def test_rate_and_thrust_follow_first_order_response():
    sim = airborne(quad.hover_state(np.array([0.0, 0.0, 100.0]), 0.0, PRM))
    w_cmd, phi_cmd = np.array([0.4, -0.2, 0.3]), PRM.hover_thrust_n + 1.0
    frames = run(sim, [*w_cmd, phi_cmd], 0.3)
    for truth in (s for f in frames for s in f.truth):
        t = truth.time_s
        np.testing.assert_allclose(truth.state[quad.W], w_cmd * (1 - math.exp(-PRM.k_w * t)), atol=1e-7)
        assert truth.state[quad.PHI] == pytest.approx(
            PRM.hover_thrust_n + 1.0 * (1 - math.exp(-PRM.k_phi * t)), abs=1e-7
        )


def test_starts_landed_and_cannot_sink():
    sim = QuadrotorSim(
        PRM, config=PhysicsConfig(noise_scale=5.0, seed=3, start_enu_m=(2.0, 3.0), start_yaw_rad=0.4)
    )
    assert sim.landed
    run(sim, [1.0, -1.0, 0.5, 0.5 * PRM.hover_thrust_n], 2.0)  # rates and too little thrust
    x = sim.state
    assert sim.landed and x[2] == 0.0
    np.testing.assert_allclose(x[0:2], [2.0, 3.0])  # no sliding (despite motion noise)
    np.testing.assert_allclose(x[quad.R], [0, 0, 0.4])  # no tipping, heading kept
    np.testing.assert_array_equal(x[quad.V], 0.0)


def test_takeoff_and_landing_on_the_floor():
    sim = QuadrotorSim(PRM, config=PhysicsConfig(noise_scale=0.0))
    run(sim, [0, 0, 0, 1.2 * PRM.hover_thrust_n], 1.0)
    assert not sim.landed and sim.state[2] > 0.3
    run(sim, [0, 0, 0, 0.0], 3.0)
    assert sim.landed and sim.state[2] == 0.0 and sim.state[5] == 0.0


def test_sensors_are_the_observation_model_at_their_rates():
    x0 = quad.hover_state(np.array([4.0, 2.0, 1.0]), 0.3, PRM)
    sim = airborne(x0)
    frame = sim.step_period(quad.hover_input(PRM))
    assert [s.time_s for s in frame.imu] == pytest.approx([1 / 60, 2 / 60])
    assert frame.camera.time_s == pytest.approx(1 / 30)
    z = quad.observe(x0, PRM)
    imu = frame.imu[-1]
    np.testing.assert_allclose(imu.accel_flu_mps2, z[quad.Z_A], atol=1e-12)
    np.testing.assert_allclose(imu.mag_flu_gauss, z[quad.Z_D], atol=1e-12)
    np.testing.assert_allclose(imu.gyro_flu_radps, z[quad.Z_G], atol=1e-12)
    assert imu.altitude_m == pytest.approx(1.0)
    np.testing.assert_allclose(frame.camera.b, z[quad.Z_B], atol=1e-12)
    assert frame.camera.rho_rad == pytest.approx(z[quad.Z_RHO])


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1.0, 5.0])
def test_sensor_noise_has_sigma_times_scale(scale):
    x0 = quad.hover_state(np.array([4.0, 2.0, 1.0]), 0.0, PRM)
    sim = QuadrotorSim(PRM, config=PhysicsConfig(noise_scale=scale, seed=1, initial_state=tuple(x0)))
    sim._motion_std[:] = 0.0  # isolate the sensor noise: the state stays at x0
    frames = run(sim, quad.hover_input(PRM), 40.0)
    z = quad.observe(x0, PRM)
    accel = np.array([s.accel_flu_mps2 for f in frames for s in f.imu]) - z[quad.Z_A]
    b = np.array([f.camera.b for f in frames]) - z[quad.Z_B]
    np.testing.assert_allclose(accel.std(axis=0), PRM.sensor_sigma(scale)[quad.Z_A], rtol=0.1)
    np.testing.assert_allclose(b.std(axis=0), PRM.sensor_sigma(scale)[quad.Z_B], rtol=0.1)


def test_motion_noise_variance_is_M_dt():
    """Pure diffusion of p over T seconds at v = 0 mean: Var(p) grows as M_pp T (plus velocity noise)."""
    finals = []
    for seed in range(30):
        sim = QuadrotorSim(
            PRM,
            config=PhysicsConfig(
                noise_scale=1.0,
                seed=seed,
                initial_state=tuple(quad.hover_state(np.array([5.0, 2.5, 100.0]), 0.0, PRM)),
            ),
        )
        run(sim, quad.hover_input(PRM), 0.5)
        finals.append(sim.state[quad.PHI])
    # phi: an Ornstein-Uhlenbeck process, stationary variance M_phi / (2 k_phi), reached after 0.5 s
    expected = PRM.motion_noise_density[quad.PHI] / (2 * PRM.k_phi)
    assert np.var(finals) == pytest.approx(expected, rel=0.5)


def test_same_seed_same_run_different_seed_different_run():
    def final(seed):
        sim = QuadrotorSim(
            PRM,
            config=PhysicsConfig(
                noise_scale=1.0,
                seed=seed,
                initial_state=tuple(quad.hover_state(np.array([5.0, 2.5, 1.0]), 0.0, PRM)),
            ),
        )
        frames = run(sim, quad.hover_input(PRM), 1.0)
        return np.concatenate([sim.state, frames[-1].camera.b])

    np.testing.assert_array_equal(final(7), final(7))
    assert not np.allclose(final(7), final(8))


def test_collisions_are_counted_on_entry_with_clearance():
    world = World(obstacles=(Box([2.0, -1.0, 0.0], [2.5, 1.0, 3.0]), Sphere([0.0, 5.0, 1.0], 0.5)))
    x0 = quad.hover_state(np.array([0.5, 0.0, 1.0]), 0.0, PRM)
    x0[3] = 1.0  # flying east at 1 m/s toward the box, drag slows it only a little
    sim = airborne(x0, world=world)
    frames = run(sim, quad.hover_input(PRM), 2.2)
    events = [e for f in frames for e in f.collisions]
    assert sim.collision_count == 1 and len(events) == 1
    assert events[0].position_enu_m[0] == pytest.approx(2.0 - PRM.robot_radius_m, abs=0.01)
    assert sim.in_collision and sim.min_clearance_m < 0


def test_rotated_box_and_sphere_contacts():
    c = math.cos(math.pi / 4)
    rot = np.array([[c, -c, 0], [c, c, 0], [0, 0, 1]])
    world = World(obstacles=(Box([-1, -0.1, 0], [1, 0.1, 2], rot), Sphere([5, 0, 1], 0.5)))
    cw = CollisionWorld(world)
    assert cw.query(np.array([0.5, 0.5, 1.0])).in_collision  # on the rotated diagonal
    free = cw.query(np.array([0.7, -0.7, 1.0]))  # across it: 0.99 m from the centre plane
    assert not free.in_collision and free.clearance_m == pytest.approx(0.99 - 0.1 - 0.25, abs=1e-3)
    near = cw.query(np.array([5.0, 0.8, 1.0]))
    assert near.in_collision == (0.8 < 0.75) and near.clearance_m == pytest.approx(0.05, abs=1e-6)
    assert CollisionWorld(World()).query(np.zeros(3)).clearance_m == math.inf


def test_moving_obstacles_are_where_they_truly_are():
    """A moving sphere and box, met where their trajectories put them (plus the seeded offset
    drawn from their position uncertainty), missed where they were before."""
    sphere = MovingObstacle.isotropic(
        Sphere([0, 0, 0], 0.5), [[0.0, 5.0, 0.0, 1.0], [10.0, 5.0, 10.0, 1.0]], 0.1
    )
    door = MovingObstacle.isotropic(Box([-0.1, -0.5, -1.0], [0.1, 0.5, 1.0]), [[2.0, 8.0, 0.0, 1.0]])
    cw = CollisionWorld(World(moving=(sphere, door)), seed=3)
    offset = cw.offsets_m[0]
    assert 0 < np.linalg.norm(offset) < 0.5 and np.all(cw.offsets_m[1] == 0)
    at_4s = np.array([5.0, 4.0, 1.0]) + offset
    assert cw.query(at_4s, 4.0).in_collision and not cw.query(at_4s, 8.0).in_collision
    assert cw.query(at_4s, 8.0).clearance_m == pytest.approx(4.0 - 0.5 - 0.25, abs=1e-6)
    assert cw.query(np.array([8.2, 0.0, 1.0]), 0.0).in_collision  # the box held at its one knot
    np.testing.assert_allclose(cw.moving_centres_m(4.0), [[5.0, 4.0, 1.0] + offset, [8.0, 0.0, 1.0]])
    again = CollisionWorld(World(moving=(sphere, door)), seed=3)
    np.testing.assert_array_equal(again.offsets_m[0], offset)


# A seeded still-air run, as the simulator flew it before it had wind (commit b98a31c), re-pinned
# when the attitude kinematics became exact (r' = J_r(r)^-1 w for the paper's w + [r] w / 2: at
# |r| ~ 0.45 the run ends within 1 cm of the old golden values).
STILL_AIR_GOLDEN = [
    *(0.0719641676787147, -1.3671001416334336, 1.6395255299955793),
    *(-1.2298101626897557, -3.5443034869095484, 0.2663338107633597),
    *(0.4116204854513121, -0.16932109039573875, 0.20210025350137503),
    *(0.2275340194422793, -0.10113722014044366, 0.04565906491778498, 5.149065273785214),
    *(0.49120833774937606, 1.014832491382264, 9.846257691240908),  # accelerometer
    *(-2.0894882327263438, -1.6370855343956094),  # camera b
]


def test_still_air_runs_are_the_runs_from_before_wind():
    """The default WindConfig passes no wind: the same noise, the same trajectory, the same samples."""
    config = PhysicsConfig(
        noise_scale=2.0, seed=3, initial_state=tuple(quad.hover_state(np.ones(3), 0.2, PRM))
    )
    sim = QuadrotorSim(PRM, config=config)
    frames = run(sim, [0.2, -0.1, 0.0, 1.05 * PRM.hover_thrust_n], 2.0)
    out = np.concatenate([sim.state, frames[-1].imu[-1].accel_flu_mps2, frames[-1].camera.b])
    np.testing.assert_allclose(out, STILL_AIR_GOLDEN, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(sim.wind_enu_mps, 0.0)
