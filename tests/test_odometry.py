"""ODOMETRY (331): in the paper's frames (companion.mavlink.odometry, frames and covariances both
ways, refusals of what cannot be read), from the simulator over UDP to the companion's link, and
into the EKF (``--estimate odometry``)."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from serving import served

from companion import frames
from companion.estimation.ekf import EKF
from companion.link import LinkConfig, VehicleLink
from companion.mavlink import odometry
from companion.models import quadrotor as quad
from sim_vehicle.config import ServerConfig
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.server import SimVehicleServer

MAV = mavlink2.MAVLink(None, 1, 1)
PRM = quad.QuadrotorParams()


def _random_estimate(rng: np.random.Generator) -> odometry.OdometryEstimate:
    """An estimate whose covariance the wire carries whole, as PX4 sends one: variances only,
    diagonal in NED (position, velocity), an attitude uncertainty the same about every axis, and
    the body rates' as the decoder states them when unknown."""
    x = np.r_[rng.normal(size=3) * 3, rng.normal(size=3), rng.normal(size=3) * 0.5, rng.normal(size=3) * 0.3]
    variances = np.r_[
        rng.uniform(1e-4, 1e-1, 6),
        np.full(3, rng.uniform(1e-5, 1e-3)),
        [odometry.UNKNOWN_RATE_STD_RADPS**2] * 3,
    ]
    order = np.r_[0:3, 3:6, 6:9, 9:12]
    return odometry.OdometryEstimate(
        1_234_567, x, np.diag(variances[order]), reset_counter=int(rng.integers(9))
    )


def _wire(msg):
    """The message as a peer receives it: packed and parsed (single precision on the wire)."""
    return mavlink2.MAVLink(None).parse_char(msg.pack(MAV))


@pytest.mark.parametrize("seed", range(5))
def test_an_estimate_survives_the_wire(seed):
    estimate = _random_estimate(np.random.default_rng(seed))
    back = odometry.decode(_wire(odometry.encode(MAV, estimate)))
    assert back.time_usec == estimate.time_usec and back.time_boot_ms == 1235
    assert back.reset_counter == estimate.reset_counter
    np.testing.assert_allclose(quad.rotation(back.x[6:9]), quad.rotation(estimate.x[6:9]), atol=1e-6)
    np.testing.assert_allclose(
        np.r_[back.x[:6], back.x[9:]], np.r_[estimate.x[:6], estimate.x[9:]], atol=1e-5
    )
    np.testing.assert_allclose(back.P, estimate.P, rtol=1e-6, atol=1e-12)


def test_the_wire_is_what_px4_sends():
    """PX4 v1.17's ODOMETRY (measured on its SITL): frame and child frame LOCAL_NED (the velocity in
    NED), only the covariances' diagonals (off-diagonal NaN), no variance of the body rates (NaN),
    quality 0, estimator type 8. 1 m east, 2 m north, 3 m up, flying east at 1 m/s, yawed 90
    degrees left (nose north)."""
    x = np.zeros(12)
    x[0:3], x[3:6], x[6:9], x[9:12] = (
        [1.0, 2.0, 3.0],
        [1.0, 0.0, 0.0],
        [0.0, 0.0, math.pi / 2],
        [0.1, 0.0, 0.2],
    )
    P = np.diag([0.01, 0.04, 0.09, 1e-4, 1e-4, 4e-4, 1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 1e-6])
    msg = _wire(odometry.encode(MAV, odometry.OdometryEstimate(5_000_000, x, P)))
    assert (msg.frame_id, msg.child_frame_id) == (mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_LOCAL_NED)
    assert (msg.quality, msg.estimator_type) == (0, mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT)
    assert (msg.x, msg.y, msg.z) == pytest.approx((2.0, 1.0, -3.0))
    assert frames.euler_from_matrix(frames.matrix_from_quaternion(msg.q))[2] == pytest.approx(0.0, abs=1e-9)
    assert (msg.vx, msg.vy, msg.vz) == pytest.approx((0.0, 1.0, 0.0), abs=1e-9)  # east, in NED
    assert (msg.rollspeed, msg.pitchspeed, msg.yawspeed) == pytest.approx((0.1, 0.0, -0.2))
    pose = odometry.from_upper_triangle(msg.pose_covariance)
    assert np.diag(pose)[:3] == pytest.approx([0.04, 0.01, 0.09])  # north's is y's, east's x's
    assert np.isnan(pose[0, 1]) and np.isnan(msg.velocity_covariance[15])  # unknown: NaN
    back = odometry.decode(msg)
    np.testing.assert_allclose(np.diag(back.P)[9:], [odometry.UNKNOWN_RATE_STD_RADPS**2] * 3)
    np.testing.assert_allclose(back.x[3:6], [1.0, 0.0, 0.0], atol=1e-6)


def test_a_body_velocity_is_read_too_and_what_is_no_estimate_is_refused():
    estimate = _random_estimate(np.random.default_rng(9))
    msg = _wire(odometry.encode(MAV, estimate))
    v_frd = frames.flu_to_frd(quad.rotation(estimate.x[6:9]).T @ estimate.x[3:6])
    msg.child_frame_id, (msg.vx, msg.vy, msg.vz) = mavlink2.MAV_FRAME_BODY_FRD, v_frd
    np.testing.assert_allclose(odometry.decode(msg).x[3:6], estimate.x[3:6], atol=1e-5)
    refusals = {
        "frames": lambda m: setattr(m, "frame_id", mavlink2.MAV_FRAME_LOCAL_ENU),
        "unknown": lambda m: m.pose_covariance.__setitem__(0, math.nan),  # the spec: whole matrix unknown
        "failed": lambda m: setattr(m, "quality", -1),
        "infinite": lambda m: m.pose_covariance.__setitem__(1, math.inf),
        "semi-definite": lambda m: m.pose_covariance.__setitem__(1, 1e30),  # huge, finite: indefinite
        "negative": lambda m: m.velocity_covariance.__setitem__(0, -1.0),
    }
    for reason, spoil in refusals.items():
        bad = _wire(odometry.encode(MAV, estimate))
        spoil(bad)
        with pytest.raises(odometry.OdometryError, match=reason):
            odometry.decode(bad)


def test_quaternions_and_matrices_are_inverse():
    for r in np.random.default_rng(3).normal(size=(20, 3)):
        R = quad.rotation(r)
        np.testing.assert_allclose(
            frames.matrix_from_quaternion(frames.quaternion_from_matrix(R)), R, atol=1e-12
        )


@pytest.mark.slow
def test_the_vehicle_publishes_its_estimate_and_the_link_reads_it_when_asked():
    """The simulator's ODOMETRY over UDP: the stated bias shows in the estimate, not in the
    covariance it reports; a link not asked for ODOMETRY ignores it (and decodes nothing)."""
    sim = QuadrotorSim(PRM, None, PhysicsConfig(noise_scale=1.0, seed=3))
    bias = (0.3, 0.0, 0.0)
    config = ServerConfig(port=0, lockstep=True, lockstep_wait_s=0.2, estimate_bias_enu_m=bias)
    with served(SimVehicleServer(sim, config)) as server:  # landed, disarmed: the truth stays put
        with VehicleLink(LinkConfig(vehicle_port=server.address[1], estimate="odometry")) as link:
            streams = link.connect(5.0)
        assert streams.camera is None and streams.odometry is not None
        estimate, truth = streams.odometry, server.sim.state
        error = estimate.x[:3] - truth[:3]
        assert abs(error[0] - 0.3) < 0.1 and np.all(np.abs(error[1:]) < 0.1), error
        np.testing.assert_allclose(np.diag(estimate.P)[:6], [0.02**2] * 3 + [0.03**2] * 3, rtol=1e-5)
        np.testing.assert_allclose(quad.rotation(estimate.x[6:9]), quad.rotation(truth[6:9]), atol=1e-6)
        with VehicleLink(LinkConfig(vehicle_port=server.address[1])) as camera_link:
            streams = camera_link.connect(5.0)
            items = camera_link.poll(1.5)  # the held frame, repeated
            assert streams.odometry is None and streams.camera is not None
            assert not any(isinstance(i, odometry.OdometryEstimate) for i in items)
            assert camera_link.counters.ignored > 0


def test_the_ekf_adopts_the_autopilots_estimate_and_carries_the_thrust_on_the_model():
    x = quad.hover_state(np.array([2.0, 1.0, 1.5]), 0.4, PRM)
    P = np.diag([4e-4] * 3 + [9e-4] * 3 + [1e-6] * 6)
    ekf = EKF.from_odometry(odometry.OdometryEstimate(1_000_000, x[:12], P), PRM)
    np.testing.assert_allclose(ekf.x[:12], x[:12])
    np.testing.assert_allclose(ekf.P[:12, :12], P)
    assert ekf.time_s == 1.0 and np.all(ekf.P[12, :12] == 0.0) and ekf.P[12, 12] > 0.0
    assert ekf.x[quad.PHI] == pytest.approx(PRM.hover_thrust_n)  # the prior: at rest, hovering
    idle = np.zeros(quad.N_INPUT)
    ekf.adopt(odometry.OdometryEstimate(2_000_000, x[:12], P), idle)  # a second later, motors cut
    assert ekf.time_s == 2.0 and ekf.x[quad.PHI] < 0.01 * PRM.hover_thrust_n  # k_phi = 15/s
    np.testing.assert_allclose(ekf.x[:12], x[:12])
    resets = ekf.counters.resets
    ekf.adopt(odometry.OdometryEstimate(3_000_000, np.full(12, np.nan), P), idle)
    assert ekf.counters.resets == resets + 1 and np.all(np.isfinite(ekf.x))  # refused, kept finite
