"""sim_vehicle.autopilot: arming, PX4's modes (OFFBOARD, TAKEOFF, HOLD, LAND), the offboard-loss
failsafe and its action (NAV_RCL_ACT: the vehicle has no RC link), the landed state, and the AUTO
modes' flight on the vehicle's estimate; ArduCopter's (GUIDED_NOGPS and its thrust option,
GUID_TIMEOUT, the GCS failsafe, GUIDED takeoff, arming, auto-disarm)."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.models import quadrotor as quad
from sim_vehicle.autopilot import (
    ArduCopterAutopilot,
    ArduCopterMode,
    AutoController,
    FlightMode,
    GcsFailsafe,
    OffboardLossAction,
    Px4Autopilot,
    RcLossAction,
)
from sim_vehicle.estimator import EstimatorConfig, OnboardEstimator
from sim_vehicle.personality import PX4_PERSONALITY
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim

PRM = quad.QuadrotorParams()


def _sim_at(position_m, yaw_rad: float, seed: int) -> QuadrotorSim:
    """A noisy simulator (1x) starting in hover at ``position_m``, heading ``yaw_rad``."""
    x0 = quad.hover_state(np.array(position_m, dtype=float), yaw_rad, PRM)
    return QuadrotorSim(PRM, config=PhysicsConfig(noise_scale=1.0, seed=seed, initial_state=tuple(x0)))


def _estimator(seed: int) -> OnboardEstimator:
    return OnboardEstimator(EstimatorConfig(), np.random.default_rng(seed))


def test_custom_mode_encoding_is_px4s():
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16
    assert FlightMode.AUTO_LAND.custom_mode == (4 << 16) | (6 << 24)
    assert (
        FlightMode.AUTO_LOITER.custom_mode == (4 << 16) | (3 << 24)
        and FlightMode.AUTO_LOITER.label == "AUTO.LOITER"
    )
    assert (
        FlightMode.from_px4(4, 6) is FlightMode.AUTO_LAND
        and FlightMode.from_px4(4, 3) is FlightMode.AUTO_LOITER
    )
    assert FlightMode.from_px4(4, 2) is FlightMode.AUTO_TAKEOFF and FlightMode.from_px4(4, 4) is None


def test_offboard_rates_frd_become_clamped_flu_inputs():
    ap = Px4Autopilot(PRM)
    ap.on_setpoint(np.array([0.5, 0.2, -9.0]), 0.75, now_s=0.0)
    assert ap.set_mode(FlightMode.OFFBOARD, 0.1, landed=True).accepted and ap.arm(0.1).accepted
    u, notices = ap.update(np.zeros(13), 0.2, landed=True)
    np.testing.assert_allclose(u, [0.5, -0.2, PRM.max_rate_radps, 0.75 * PRM.max_thrust_n])
    assert notices == []


def test_refusals_say_why():
    ap = Px4Autopilot(PRM)
    assert "setpoint" in ap.set_mode(FlightMode.OFFBOARD, 0.0, landed=True).reason
    ap.arm(0.0)
    assert "in air" in ap.disarm(landed=False, force=False).reason and ap.armed
    assert ap.disarm(landed=False, force=True).accepted and not ap.armed


def test_failsafe_after_the_loss_timeout_then_lands_and_disarms():
    sim = _sim_at([2.0, 2.0, 1.5], 0.3, seed=2)
    ap = Px4Autopilot(PRM, loss_timeout_s=0.5)
    ap.on_setpoint(np.array([0.3, 0.0, 0.0]), 0.5, sim.time_s)  # a last setpoint, tilting the vehicle
    ap.set_mode(FlightMode.OFFBOARD, sim.time_s, sim.landed)
    ap.arm(sim.time_s)
    failsafe_at = None
    while sim.time_s < 10.0 and ap.armed:
        u, notices = ap.update(sim.state, sim.time_s, sim.landed)
        if any("Failsafe" in n.text for n in notices):
            failsafe_at = sim.time_s
        sim.step_period(u)
    assert failsafe_at == pytest.approx(0.5, abs=1 / 30 + 1e-9)
    assert ap.mode is FlightMode.AUTO_LAND and not ap.armed and sim.landed and ap.failsafe_count == 1
    assert sim.time_s - failsafe_at < 1.5 / 0.5 + 1.0  # about 0.5 m/s down from 1.5 m


def test_failsafe_descent_brakes_instead_of_coasting():
    """A vehicle lost at 2 m/s stops within about a metre and lands there, as PX4's land mode."""
    params = quad.QuadrotorParams()
    x = quad.hover_state(np.array([5.0, 2.5, 1.5]), 0.0, params)
    x[3] = 2.0  # east at 2 m/s
    sim = QuadrotorSim(params, None, PhysicsConfig(noise_scale=0.0, initial_state=tuple(x)))
    auto = AutoController()
    for _ in range(150):  # 5 s
        sim.step_period(auto.land(sim.state, params, 0.0))
    assert sim.landed
    assert 5.0 < sim.state[0] < 6.5 and abs(sim.state[1] - 2.5) < 0.05


def _fly(sim, ap, estimator, seconds, log=None, gcs_silent_s=None):
    """Fly ``ap`` on ``estimator``'s estimate of ``sim`` for ``seconds``; the landed states seen."""
    states = []
    for _ in range(int(round(seconds * 30))):
        x = estimator.step(sim.state, sim.camera_period_s)
        u, notices = ap.update(x, sim.time_s, sim.landed, gcs_silent_s)
        states.append(ap.landed_state(sim.landed))
        if log is not None:
            log.extend(n.text for n in notices)
        sim.step_period(u)
    return states


def test_takeoff_climbs_then_holds_then_lands_with_one_landed_state_at_a_time():
    """MAV_CMD_NAV_TAKEOFF, then HOLD, then NAV_LAND: the landed state goes ON_GROUND, TAKEOFF,
    IN_AIR, LANDING, ON_GROUND, never back and never stuck; the hold keeps position and heading
    on the estimate."""
    sim, est = _sim_at([4.0, 2.0, 0.0], 0.4, seed=3), _estimator(3)
    ap = Px4Autopilot(PRM)
    assert "disarmed" in ap.takeoff(1.2, sim.landed).reason
    assert (
        ap.set_mode(FlightMode.AUTO_LOITER, sim.time_s, sim.landed).accepted and ap.arm(sim.time_s).accepted
    )
    states = _fly(sim, ap, est, 1.0)  # held on the floor: idle
    assert sim.landed and set(states) == {1}
    assert ap.takeoff(1.2, sim.landed).accepted and ap.mode is FlightMode.AUTO_TAKEOFF
    log: list[str] = []
    states += _fly(sim, ap, est, 6.0, log)
    assert ap.mode is FlightMode.AUTO_LOITER and "Takeoff complete: AUTO.LOITER" in log
    p_hold, yaw_hold = sim.state[:3].copy(), quad.yaw_of(sim.state[quad.R])
    _fly(sim, ap, est, 5.0)
    assert np.linalg.norm(sim.state[:3] - p_hold) < 0.15 and abs(sim.state[2] - 1.2) < 0.15
    assert abs(quad.yaw_of(sim.state[quad.R]) - 0.4) < 0.05 and abs(yaw_hold - 0.4) < 0.05
    assert ap.set_mode(FlightMode.AUTO_LAND, sim.time_s, sim.landed).accepted
    states += _fly(sim, ap, est, 5.0)
    assert sim.landed and not ap.armed
    runs = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]  # the sequence of states
    assert runs == [1, 3, 2, 4, 1]  # ON_GROUND, TAKEOFF, IN_AIR, LANDING, ON_GROUND


@pytest.mark.parametrize("with_rc", [OffboardLossAction.LAND, OffboardLossAction.HOLD])
def test_offboard_loss_holds_where_it_was_when_nav_rcl_act_says_hold(with_rc):
    """No RC link: NAV_RCL_ACT's action is flown, whatever COM_OBL_RC_ACT (the RC link's) says."""
    sim, est = _sim_at([3.0, 2.0, 1.0], 0.0, seed=5), _estimator(5)
    ap = Px4Autopilot(PRM, loss_timeout_s=0.5, loss_action=with_rc, rc_loss_action=RcLossAction.HOLD)
    _lose_the_setpoints(ap, sim)
    log: list[str] = []
    _fly(sim, ap, est, 6.0, log)
    assert ap.mode is FlightMode.AUTO_LOITER and ap.in_failsafe and ap.armed and ap.failsafe_count == 1
    assert any("AUTO.LOITER" in text for text in log)
    assert np.linalg.norm(sim.state[:3] - [3.0, 2.0, 1.0]) < 0.25 and not sim.landed


@pytest.mark.parametrize("with_rc", [OffboardLossAction.HOLD, OffboardLossAction.POSITION])
def test_offboard_loss_returns_by_default_and_lands_with_no_home(with_rc):
    """PX4's default NAV_RCL_ACT is Return (2); the vehicle has no home (no GPS), so Return falls
    back to Land, as PX4's does: it lands and disarms, even with COM_OBL_RC_ACT at hold."""
    sim, est = _sim_at([3.0, 2.0, 1.0], 0.0, seed=6), _estimator(6)
    ap = Px4Autopilot(PRM, loss_timeout_s=0.5, loss_action=with_rc)
    assert ap.rc_loss_action is RcLossAction.RETURN and int(ap.rc_loss_action) == 2
    _lose_the_setpoints(ap, sim)
    log: list[str] = []
    _fly(sim, ap, est, 6.0, log)
    assert ap.mode is FlightMode.AUTO_LAND and not ap.armed and sim.landed and ap.failsafe_count == 1
    assert any(text.startswith("Failsafe: no setpoint") and "AUTO.LAND" in text for text in log)


def test_nav_rcl_act_is_a_px4_parameter_with_px4s_default():
    """NAV_RCL_ACT as PX4 has it: INT32, default 2 (Return); the actions the simulator flies
    (1 Hold, 2 Return, 3 Land) are taken, others refused; setting it sets the action flown."""
    ap = Px4Autopilot(PRM)
    table = {p.name: p for p in PX4_PERSONALITY.parameters(ap)}
    param = table["NAV_RCL_ACT"]
    assert param.param_type == mavlink2.MAV_PARAM_TYPE_INT32 and param.get() == 2
    assert param.wire_value(PX4_PERSONALITY.dialect) == PX4_PERSONALITY.dialect.param_to_wire(2)
    assert not param.set(0.0).accepted and not param.set(5.0).accepted and ap.rc_loss_action == 2
    assert param.set(3.0).accepted and ap.rc_loss_action is RcLossAction.LAND


def _lose_the_setpoints(ap: Px4Autopilot, sim: QuadrotorSim) -> None:
    """Armed in OFFBOARD on one hover setpoint, the last the vehicle gets."""
    ap.on_setpoint(np.zeros(3), PRM.hover_thrust_n / PRM.max_thrust_n, sim.time_s)
    assert ap.set_mode(FlightMode.OFFBOARD, sim.time_s, sim.landed).accepted
    assert ap.arm(sim.time_s).accepted


def test_the_estimate_errs_as_it_reports_and_a_bias_is_not_reported():
    """The on-board estimator's position error over many frames: zero mean and the reported
    variance (to within sampling error), plus exactly the stated bias when one is set."""
    x = quad.hover_state(np.array([1.0, 2.0, 1.0]), 0.0, PRM)
    for bias in ((0.0, 0.0, 0.0), (0.3, 0.0, -0.1)):
        est = OnboardEstimator(EstimatorConfig(bias_enu_m=bias), np.random.default_rng(11))
        errors = np.array([est.step(x, 10.0)[:3] - x[:3] for _ in range(4000)])  # 5 tau apart: independent
        np.testing.assert_allclose(errors.mean(axis=0), bias, atol=0.003)
        np.testing.assert_allclose(errors.var(axis=0), np.diag(est.position_cov), rtol=0.1)


HOVER_NORM = PRM.hover_thrust_n / PRM.max_thrust_n
THRUST_OPTION = 8  # GUID_OPTIONS bit 3


def _guided_nogps(sim, options=THRUST_OPTION, **kw) -> ArduCopterAutopilot:
    """An ArduCopter armed in GUIDED_NOGPS on ``sim``, a hover setpoint just received."""
    ap = ArduCopterAutopilot(PRM, guided_options=options, **kw)
    ap.on_setpoint(np.zeros(3), HOVER_NORM, sim.time_s)
    assert ap.set_mode(ArduCopterMode.GUIDED_NOGPS, sim.time_s, sim.landed).accepted
    assert ap.arm(sim.time_s).accepted
    return ap


def test_arducopter_modes_are_numbered_and_named_as_arducopters():
    assert [int(m) for m in ArduCopterMode] == [0, 4, 5, 9, 20]
    assert ArduCopterMode.GUIDED_NOGPS.label == "GUIDED_NOGPS" and ArduCopterMode(20).custom_mode == 20
    assert ArduCopterAutopilot(PRM).mode is ArduCopterMode.STABILIZE


def test_arducopter_arming_wants_an_armable_mode_and_force_skips_the_checks():
    ap = ArduCopterAutopilot(PRM)
    assert "no RC" in ap.arm(0.0).reason and not ap.armed
    assert ap.arm(0.0, force=True).accepted and ap.armed
    ap.disarm(landed=True, force=False)
    ap.set_mode(ArduCopterMode.LAND, 0.0, landed=True)
    assert "not armable" in ap.arm(0.0).reason
    ap.set_mode(ArduCopterMode.GUIDED_NOGPS, 0.0, landed=True)  # no setpoint stream needed to enter
    assert ap.arm(0.0).accepted


def test_guided_nogps_thrust_is_a_thrust_only_with_the_guid_options_bit():
    x = quad.hover_state(np.array([1.0, 1.0, 1.0]), 0.0, PRM)
    with_bit = ArduCopterAutopilot(PRM, guided_options=THRUST_OPTION)
    without = ArduCopterAutopilot(PRM, guided_options=0)
    for ap in (with_bit, without):
        ap.set_mode(ArduCopterMode.GUIDED_NOGPS, 0.0, landed=False)
        ap.arm(0.0, force=True)
        ap.on_setpoint(np.array([0.5, 0.2, -9.0]), 0.75, 0.0)
    u_thrust, _ = with_bit.update(x, 0.1, landed=False)
    np.testing.assert_allclose(u_thrust, [0.5, -0.2, PRM.max_rate_radps, 0.75 * PRM.max_thrust_n])
    u_climb, _ = without.update(x, 0.1, landed=False)  # 0.75: climb at half the pilot speed
    np.testing.assert_allclose(u_climb[:3], u_thrust[:3])
    expected = AutoController().thrust_for_climb(x, PRM, 0.5 * without.pilot_speed_mps)
    assert u_climb[3] == pytest.approx(expected) and u_climb[3] != pytest.approx(u_thrust[3])


def test_guided_timeout_levels_and_holds_altitude_then_a_setpoint_takes_over_again():
    sim, est = _sim_at([3.0, 2.0, 1.5], 0.0, seed=7), _estimator(7)
    ap = _guided_nogps(sim)
    ap.on_setpoint(np.array([0.05, 0.0, 0.0]), HOVER_NORM, sim.time_s)  # a last setpoint, rolling 3 s
    log: list[str] = []
    _fly(sim, ap, est, 3.5, log)
    assert any("level, holding altitude" in t for t in log) and ap.in_failsafe and ap.failsafe_count == 1
    assert ap.mode is ArduCopterMode.GUIDED_NOGPS  # ArduCopter stays in its mode
    _fly(sim, ap, est, 4.0)
    tilt = np.degrees(np.arccos(quad.rotation(sim.state[quad.R])[2, 2]))
    assert tilt < 3.0 and abs(sim.state[2] - 1.5) < 0.3 and ap.armed, (tilt, sim.state[:3])
    ap.on_setpoint(np.zeros(3), HOVER_NORM, sim.time_s)
    assert not ap.in_failsafe and ap.failsafe_count == 1


def test_gcs_failsafe_lands_when_the_ground_stations_heartbeats_stop():
    sim, est = _sim_at([3.0, 2.0, 1.2], 0.0, seed=8), _estimator(8)
    ap = _guided_nogps(sim)
    log: list[str] = []
    _fly(sim, ap, est, 3.5, log, gcs_silent_s=4.0)  # setpoints stop (GUID_TIMEOUT), GCS still in time
    assert ap.mode is ArduCopterMode.GUIDED_NOGPS and ap.failsafe_count == 1
    _fly(sim, ap, est, 6.0, log, gcs_silent_s=5.5)
    assert any("GCS Failsafe" in t for t in log) and sim.landed and not ap.armed
    assert ap.failsafe_count == 1  # one loss, escalated
    quiet = _guided_nogps(_sim_at([3.0, 2.0, 1.2], 0.0, seed=8), gcs_failsafe=GcsFailsafe.DISABLED)
    assert quiet.update(sim.state, 10.0, False, gcs_silent_s=60.0)[1][-1].text.startswith("Guided")


def test_guided_takeoff_climbs_and_stays_guided_and_auto_disarm_on_the_floor():
    sim, est = _sim_at([4.0, 2.0, 0.0], 0.4, seed=9), _estimator(9)
    ap = ArduCopterAutopilot(PRM, disarm_delay_s=2.0)
    ap.set_mode(ArduCopterMode.GUIDED, sim.time_s, sim.landed)
    assert ap.arm(sim.time_s).accepted
    log: list[str] = []
    _fly(sim, ap, est, 2.5, log)  # armed on the floor, not taking off: auto-disarm after 2 s
    assert not ap.armed and any("auto-disarm" in t for t in log)
    ap.arm(sim.time_s)
    assert "no altitude" in ap.takeoff(float("nan"), sim.landed).reason
    assert ap.takeoff(1.0, sim.landed).accepted and ap.mode is ArduCopterMode.GUIDED
    states = _fly(sim, ap, est, 6.0, log)
    assert ap.mode is ArduCopterMode.GUIDED and "Takeoff complete: GUIDED" in log
    assert abs(sim.state[2] - 1.0) < 0.15 and ap.armed
    runs = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    assert runs == [1, 3, 2]  # ON_GROUND, TAKEOFF, IN_AIR
    assert "already flying" in ap.takeoff(2.0, sim.landed).reason
    ap.set_mode(ArduCopterMode.GUIDED_NOGPS, sim.time_s, sim.landed)
    assert "takeoff flies in GUIDED" in ap.takeoff(2.0, sim.landed).reason
