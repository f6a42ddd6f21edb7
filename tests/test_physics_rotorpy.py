"""sim_vehicle.physics.rotorpy_backend: rotorpy's multirotor behind the paper backend's interface.

Real rotorpy throughout, no mocks: hover, floor and a real accelerometer, drag on the airspeed in
wind, the state mapping, the integrator against rotorpy's own step, collisions, seeding, the
``lqgo sim --physics rotorpy`` command line and in-process flights.
"""

import math
import re
import subprocess
import sys

import numpy as np
import pytest
from rotorpy.vehicles.hummingbird_params import quad_params as HUMMINGBIRD
from rotorpy.vehicles.multirotor import Multirotor
from scipy.spatial.transform import Rotation

from companion.geometry import Box
from companion.models import quadrotor as quad
from mission.world import World
from sim_vehicle.config import WindConfig
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim, make_physics
from sim_vehicle.physics.rotorpy_backend import RotorpySim, default_vehicle

PRM = quad.QuadrotorParams()
G = 9.81  # rotorpy's gravity (the paper's is 9.8)
HOVER_N = HUMMINGBIRD["mass"] * G
K_ETA, K_D = HUMMINGBIRD["k_eta"], HUMMINGBIRD["k_d"]


def hover_state(position, yaw=0.0, thrust_n=HOVER_N):
    x = quad.hover_state(np.asarray(position, dtype=float), yaw, PRM)
    x[quad.PHI] = thrust_n
    return x


def airborne(x0, noise_scale=0.0, world=None, seed=0, wind=(0.0, 0.0, 0.0)):
    config = PhysicsConfig(
        backend="rotorpy",
        noise_scale=noise_scale,
        seed=seed,
        initial_state=tuple(x0),
        wind=WindConfig(mean_enu_mps=tuple(wind)),
    )
    return RotorpySim(PRM, world, config)


def run(sim, u, seconds):
    return [sim.step_period(np.asarray(u, dtype=float)) for _ in range(round(seconds * PRM.camera_rate_hz))]


def hover_input():
    return np.array([0.0, 0.0, 0.0, HOVER_N])


def test_the_factory_builds_it_with_the_paper_backends_interface():
    sim = make_physics(PRM, World(), PhysicsConfig(backend="rotorpy"))
    assert isinstance(sim, RotorpySim)
    assert sim.substep_s == pytest.approx(1 / 240) and sim.camera_period_s == pytest.approx(1 / 30)
    for name in ("params", "world", "config", "collision_count", "min_clearance_m", "noise_scale"):
        assert hasattr(sim, name)
    assert sim.landed and sim.time_s == 0.0 and sim.time_boot_ms == 0 and sim.collision_count == 0
    np.testing.assert_allclose(sim.state, [1, 1, 0] + [0.0] * 10)  # the default start, rotors stopped
    frame = sim.step_period(np.zeros(4))
    assert [s.time_s for s in frame.imu] == pytest.approx([1 / 60, 2 / 60])
    assert [s.time_s for s in frame.truth] == pytest.approx([1 / 60, 2 / 60])
    assert frame.camera.time_s == pytest.approx(1 / 30) and sim.time_boot_ms == 33
    with pytest.raises(ValueError):
        sim.step_period(np.array([0.0, 0.0, math.nan, 1.0]))
    with pytest.raises(ValueError):
        sim.noise_scale = -1.0


def test_default_vehicle_is_the_hummingbird_with_the_papers_rate_loop():
    vehicle = default_vehicle(PRM)
    assert vehicle["k_w"] == PRM.k_w == 20.0 and HUMMINGBIRD["k_w"] == 1  # rotorpy's own file untouched
    assert vehicle["mass"] == PRM.mass_kg == 0.5 and vehicle["tau_m"] == 0.005
    sim = RotorpySim(PRM, vehicle={**vehicle, "mass": 0.6})
    assert sim.hover_thrust_n == pytest.approx(0.6 * G)
    with pytest.raises(ValueError, match="4 rotors"):
        RotorpySim(PRM, vehicle={**vehicle, "num_rotors": 6})


@pytest.mark.slow
@pytest.mark.parametrize("yaw", [0.0, 1.0])
def test_hover_at_hover_thrust_stays_put_in_still_air(yaw):
    x0 = hover_state([3.0, 2.0, 1.5], yaw)
    sim = airborne(x0)
    frames = run(sim, hover_input(), 5.0)
    np.testing.assert_allclose(sim.state, x0, atol=1e-9)
    assert not sim.landed and sim.time_s == pytest.approx(5.0)
    imu = frames[-1].imu[-1]
    np.testing.assert_allclose(imu.accel_flu_mps2, [0.0, 0.0, G], atol=1e-9)  # thrust / m = g
    np.testing.assert_allclose(imu.gyro_flu_radps, 0.0, atol=1e-12)
    assert imu.altitude_m == pytest.approx(1.5)


@pytest.mark.slow
def test_resting_on_the_floor_the_accelerometer_reads_plus_g_and_it_neither_sinks_nor_slides():
    config = PhysicsConfig(
        backend="rotorpy", noise_scale=5.0, seed=3, start_enu_m=(2.0, 3.0), start_yaw_rad=0.4
    )
    sim = RotorpySim(PRM, config=config)
    assert sim.landed
    quiet = RotorpySim(PRM, config=PhysicsConfig(backend="rotorpy", noise_scale=0.0, start_yaw_rad=0.4))
    for frame in run(quiet, np.zeros(4), 1.0):
        for sample in frame.imu:
            np.testing.assert_allclose(sample.accel_flu_mps2, [0.0, 0.0, G], atol=1e-12)  # the floor's push
    frames = run(sim, [1.0, -1.0, 0.5, 0.5 * HOVER_N], 3.0)  # rates and too little thrust, in noise
    x = sim.state
    assert sim.landed and x[2] == 0.0
    np.testing.assert_allclose(x[0:2], [2.0, 3.0])  # no sliding (despite motion noise)
    np.testing.assert_allclose(x[quad.R], [0, 0, 0.4], atol=1e-12)  # no tipping, heading kept
    np.testing.assert_array_equal(x[quad.V], 0.0)
    accel = np.array([s.accel_flu_mps2 for f in frames for s in f.imu])
    np.testing.assert_allclose(accel.mean(axis=0), [0.0, 0.0, G], atol=0.05)  # + g up, with 5x noise
    assert min(s.altitude_m for f in frames for s in f.imu) > -0.5  # altimeter noise only


@pytest.mark.slow
def test_takeoff_and_landing_on_the_floor():
    sim = RotorpySim(PRM, config=PhysicsConfig(backend="rotorpy", noise_scale=0.0))
    run(sim, [0, 0, 0, 1.2 * HOVER_N], 1.0)  # rotors spin up through their 5 ms lag, then it climbs
    assert not sim.landed and sim.state[2] > 0.3
    run(sim, [0, 0, 0, 0.0], 3.0)
    assert sim.landed and sim.state[2] == 0.0 and sim.state[5] == 0.0
    assert sim.state[quad.PHI] == pytest.approx(0.0, abs=1e-9)  # rotors stopped


def test_hover_thrust_on_the_floor_does_not_lift_off():
    sim = RotorpySim(PRM, config=PhysicsConfig(backend="rotorpy", noise_scale=0.0))
    run(sim, [0, 0, 0, 0.999 * HOVER_N], 1.0)
    assert sim.landed and sim.state[2] == 0.0
    run(sim, [0, 0, 0, 1.01 * HOVER_N], 1.0)
    assert not sim.landed and sim.state[2] > 0.0


@pytest.mark.slow
def test_constant_wind_pushes_a_hovering_vehicle_downwind_by_rotor_drag():
    """Level hover in 1 m/s east wind: rotor drag 4 k_d omega_h (v - wind) pulls the vehicle along
    the airspeed, time constant tau = m / (4 k_d omega_h) = 2.24 s: x(2 s) ~ 0.68 m (the parasitic
    drag adds a little). Drag acts on the airspeed: at the wind's speed the vehicle feels none."""
    sim = airborne(hover_state([3.0, 2.0, 1.5]), wind=(1.0, 0.0, 0.0))
    first = sim.step_period(hover_input())
    run(sim, hover_input(), 2.0 - 1 / 30)
    omega_h = math.sqrt(HOVER_N / (4 * K_ETA))
    tau = HUMMINGBIRD["mass"] / (4 * K_D * omega_h)
    rotor_drag_only = 2.0 - tau * (1 - math.exp(-2.0 / tau))
    moved = sim.state[0] - 3.0
    assert rotor_drag_only < moved < 1.05 * rotor_drag_only  # 0.678 m < 0.686 m < 0.712 m
    assert moved == pytest.approx(0.686, abs=0.002)  # rotorpy's own step (research notes)
    assert abs(sim.state[1] - 2.0) < 1e-9 and 0 < sim.state[2] - 1.5 < 0.03  # translational lift only
    np.testing.assert_allclose(sim.wind_enu_mps, [1.0, 0.0, 0.0])
    # the accelerometer feels the drag (specific force): 0.457 m/s^2 downwind at the start
    assert first.imu[0].accel_flu_mps2[0] == pytest.approx(0.4567, abs=0.005)
    drifting = airborne(hover_state([3.0, 2.0, 1.5]) + np.r_[0, 0, 0, 1.0, [0.0] * 9], wind=(1.0, 0.0, 0.0))
    run(drifting, hover_input(), 1.0)
    assert drifting.state[3] == pytest.approx(1.0, abs=1e-6)  # moving with the air: no drag


@pytest.mark.slow
def test_the_integrator_is_rotorpys_own_dynamics():
    """Our fixed-step RK4 around rotorpy's state derivative against rotorpy's own ``Multirotor.step``
    (solve_ivp at a tight tolerance) through 2 s of thrust and rate steps in wind: the same model."""
    wind = np.array([1.0, -0.5, 0.2])
    x0 = hover_state([3.0, 2.0, 10.0], 0.3)
    x0[3] = 0.5
    sim = airborne(x0, wind=tuple(wind))
    reference = Multirotor(
        sim.vehicle,
        control_abstraction="cmd_ctbr",
        aero=True,
        integrator_kwargs={"method": "RK45", "rtol": 1e-10, "atol": 1e-10},
    )
    state = sim.rotorpy_state
    inputs = [
        np.array([0.8, -0.5, 0.3, HOVER_N + 1.0]),
        np.array([-0.6, 0.4, -0.2, HOVER_N - 0.5]),
        hover_input(),
    ]
    for k in range(60):
        u = inputs[(k // 10) % 3]
        sim.step_period(u)
        for _ in range(8):
            state["wind"] = wind
            state = reference.step(state, {"cmd_thrust": u[3], "cmd_w": u[:3]}, sim.substep_s)
    ours = sim.rotorpy_state
    np.testing.assert_allclose(ours["x"], state["x"], atol=3e-3)
    np.testing.assert_allclose(ours["v"], state["v"], atol=3e-3)
    np.testing.assert_allclose(ours["q"], state["q"], atol=3e-4)
    np.testing.assert_allclose(ours["w"], state["w"], atol=1e-5)
    np.testing.assert_allclose(ours["rotor_speeds"], state["rotor_speeds"], atol=1e-3)


@pytest.mark.parametrize(
    "r", [[0.0, 0.0, 0.0], [0.3, -0.2, 1.1], [-1.0, 0.5, -2.5], [0.0, 0.0, 3.1], [1e-9, -2e-9, 5e-10]]
)
def test_state_maps_rotorpys_quaternion_to_the_papers_axis_angle(r):
    x0 = hover_state([4.0, 2.0, 20.0])
    x0[quad.R] = r
    x0[quad.W] = [0.1, -0.2, 0.3]
    sim = airborne(x0)
    np.testing.assert_allclose(sim.state, x0, atol=1e-9)  # round trip through the quaternion
    q = sim.rotorpy_state["q"]  # [x, y, z, w], body -> world
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), quad.rotation(np.asarray(r)), atol=1e-12)
    assert sim.state[quad.PHI] == pytest.approx(K_ETA * np.sum(sim.rotorpy_state["rotor_speeds"] ** 2))
    frame = sim.step_period(x0[[9, 10, 11, 12]])  # hold the rates: the attitude moves
    x = frame.truth[-1].state
    z = quad.observe(x, PRM)
    imu = frame.imu[-1]
    np.testing.assert_allclose(imu.mag_flu_gauss, quad.rotation(x[quad.R]).T @ PRM.k_d, atol=1e-12)
    np.testing.assert_allclose(imu.gyro_flu_radps, x[quad.W], atol=1e-12)
    np.testing.assert_allclose(frame.camera.b, z[quad.Z_B], atol=1e-12)
    assert frame.camera.rho_rad == pytest.approx(z[quad.Z_RHO])


def test_accelerometer_is_rotorpys_acceleration_minus_gravity_in_the_body_frame():
    x0 = hover_state([4.0, 2.0, 20.0], 0.5)
    x0[3:6] = [1.0, -0.5, 0.3]
    sim = airborne(x0, wind=(0.5, 1.0, 0.0))
    frame = run(sim, [0.4, -0.3, 0.2, HOVER_N + 1.0], 0.5)[-1]
    state = sim.rotorpy_state
    vdot = sim.multirotor.statedot(state, {"cmd_thrust": 0.0, "cmd_w": np.zeros(3)}, sim.substep_s)["vdot"]
    expected = Rotation.from_quat(state["q"]).as_matrix().T @ (vdot + [0.0, 0.0, G])
    np.testing.assert_allclose(frame.imu[-1].accel_flu_mps2, expected, atol=1e-12)


def test_the_same_input_moves_both_backends_alike():
    """Frames and signs agree with the paper backend: a short roll-pitch-yaw and thrust step."""
    u = [0.6, -0.4, 0.3, 6.0]
    ours = airborne(hover_state([4.0, 2.0, 20.0], 0.7))
    paper = QuadrotorSim(
        PRM, config=PhysicsConfig(noise_scale=0.0, initial_state=tuple(hover_state([4, 2, 20], 0.7)))
    )
    run(ours, u, 0.5)
    run(paper, u, 0.5)
    a, b = ours.state, paper.state
    np.testing.assert_allclose(a[quad.R], b[quad.R], atol=0.05)
    np.testing.assert_array_equal(np.sign(a[quad.V]), np.sign(b[quad.V]))
    np.testing.assert_allclose(a[quad.V], b[quad.V], rtol=0.25)  # rotorpy's drag is 1.5x the paper's k_v
    np.testing.assert_allclose(a[quad.W], b[quad.W], rtol=0.15)  # rotorpy's rate loop: P-only, ~92 %


@pytest.mark.slow
def test_collisions_are_counted_on_entry_against_a_box():
    world = World(obstacles=(Box([2.0, -1.0, 0.0], [2.5, 1.0, 3.0]),))
    x0 = hover_state([0.5, 0.0, 1.0])
    x0[3] = 1.5  # flying east toward the box; rotor drag slows it (tau 2.2 s)
    sim = airborne(x0, world=world)
    frames = run(sim, hover_input(), 2.0)
    events = [e for f in frames for e in f.collisions]
    assert sim.collision_count == 1 and len(events) == 1 and events[0].number == 1
    assert events[0].position_enu_m[0] == pytest.approx(2.0 - PRM.robot_radius_m, abs=0.01)
    assert sim.in_collision and sim.min_clearance_m < 0


@pytest.mark.slow
def test_same_seed_same_run_different_seed_different_noise():
    def final(seed, scale=1.0):
        sim = airborne(hover_state([5.0, 2.5, 1.0]), noise_scale=scale, seed=seed)
        frames = run(sim, hover_input(), 1.0)
        return np.concatenate([sim.state, frames[-1].camera.b, frames[-1].imu[-1].accel_flu_mps2])

    np.testing.assert_array_equal(final(7), final(7))
    assert not np.allclose(final(7), final(8))
    np.testing.assert_allclose(final(7, 0.0), final(8, 0.0), atol=0)  # noise-free: seed-independent


@pytest.mark.slow
def test_turbulence_is_seeded_and_stirs_the_vehicle():
    def flight(seed):
        config = PhysicsConfig(
            backend="rotorpy",
            noise_scale=0.0,
            seed=seed,
            initial_state=tuple(hover_state([5.0, 2.5, 1.5])),
            wind=WindConfig(mean_enu_mps=(1.0, 0.0, 0.0), turbulence="moderate"),
        )
        sim = RotorpySim(PRM, config=config)
        winds = []
        for _ in range(30):
            sim.step_period(hover_input())
            winds.append(sim.wind_enu_mps)
        return np.array(winds), sim.state

    winds, state = flight(4)
    again, same = flight(4)
    np.testing.assert_array_equal(winds, again)
    np.testing.assert_array_equal(state, same)
    assert np.ptp(winds, axis=0).min() > 0.01  # gusts on every axis
    assert not np.allclose(flight(5)[0], winds)
    assert abs(state[1] - 2.5) > 1e-4  # a cross-wind gust moved it: drag on the airspeed


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_sensor_noise_has_sigma_times_scale(scale):
    sim = RotorpySim(PRM, config=PhysicsConfig(backend="rotorpy", noise_scale=scale, seed=1))
    frames = run(sim, np.zeros(4), 30.0)  # landed: the state stays put, only the sensor noise moves
    z = quad.observe(sim.state, PRM)
    sigma = PRM.sensor_sigma(scale)
    accel = np.array([s.accel_flu_mps2 for f in frames for s in f.imu])
    mag = np.array([s.mag_flu_gauss for f in frames for s in f.imu])
    b = np.array([f.camera.b for f in frames])
    np.testing.assert_allclose(accel.mean(axis=0), [0.0, 0.0, G], atol=4 * sigma[3] / math.sqrt(len(accel)))
    np.testing.assert_allclose(accel.std(axis=0), sigma[quad.Z_A], rtol=0.1)
    np.testing.assert_allclose(mag.std(axis=0), sigma[quad.Z_D], rtol=0.1)
    np.testing.assert_allclose((b - z[quad.Z_B]).std(axis=0), sigma[quad.Z_B], rtol=0.1)


@pytest.mark.slow
def test_motion_noise_is_a_force_and_torque_with_the_papers_density():
    """Velocity and body-rate kicks of sqrt(M dt) per sub-step: Ornstein-Uhlenbeck processes. The
    horizontal velocity is damped by rotor drag (a = 4 k_d omega_h / m = 0.45 1/s), so after T s
    Var(v) = M_v (1 - e^{-2 a T}) / (2 a); the rates are held by the rate loop (k_w, plus ~1.7 1/s
    of rotor damping), stationary Var(w) ~ M_w / (2 (k_w + 1.7))."""
    finals = []
    for seed in range(60):
        sim = airborne(hover_state([5.0, 2.5, 100.0]), noise_scale=1.0, seed=seed)
        run(sim, hover_input(), 0.5)
        finals.append(sim.state)
    finals = np.array(finals)
    m_v, m_w = PRM.motion_noise_density[3], PRM.motion_noise_density[9]
    a = 4 * K_D * math.sqrt(HOVER_N / (4 * K_ETA)) / HUMMINGBIRD["mass"]
    assert np.var(finals[:, 3:5]) == pytest.approx(m_v * (1 - math.exp(-2 * a * 0.5)) / (2 * a), rel=0.3)
    assert np.var(finals[:, 9:11]) == pytest.approx(m_w / (2 * (PRM.k_w + 1.7)), rel=0.3)


@pytest.mark.slow
def test_lqgo_sim_starts_on_the_rotorpy_backend():
    proc = subprocess.run(
        [sys.executable, "-m", "sim_vehicle.cli", "--physics", "rotorpy", "--port", "0", "--duration", "0.5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"udp 127\.0\.0\.1:\d+", proc.stdout), proc.stdout
    assert "physics rotorpy at 240 Hz, 8 sub-steps per 30 Hz camera period" in proc.stdout
    assert re.search(r"stopped at t=0\.5\d s sim .*: 0 collisions", proc.stdout), proc.stdout


@pytest.mark.slow
@pytest.mark.parametrize("name", ["3-window", "s-maze"])
def test_flies_in_process_with_the_companion(name):
    """The companion, never tuned for this model, flies it in lock-step: it takes off and heads for
    the goal (success is measured by ``lqgo batch --physics rotorpy``, not asserted here)."""
    from companion.tools.inprocess import fly_in_process
    from mission.examples import load_example

    mission = load_example(name)
    physics = PhysicsConfig(
        backend="rotorpy",
        noise_scale=mission.noise_scale,
        start_enu_m=(float(mission.start[0]), float(mission.start[1])),
    )
    result = fly_in_process(mission, physics=physics, seed=0)
    start = np.array([*mission.start[:2], 0.0])
    travelled = np.linalg.norm(np.array(result.final_position_m) - start)
    assert travelled > 1.0 and result.final_position_m[2] > 0.3  # airborne, away from the start
    assert math.isfinite(result.min_clearance_m) and result.seed == 0
