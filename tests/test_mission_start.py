"""The flight core's decisions (docs/safety.md): when an accepted mission may start (never a
zero-thrust OFFBOARD in the air, never a swap under the camera-loss failsafe, never a landed vehicle
judged airborne by an early estimate), a vehicle reboot, a silent link.

The core (:class:`companion.flight.core.FlightCore`) has no I/O: these drive it directly, with the
real controller of the shipped 3-Window mission.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from companion.control.controller import LqgObstacleController
from companion.control.failsafe import clear_columns
from companion.daemon import Companion, CompanionConfig
from companion.estimation.ekf import EKF
from companion.flight.actions import Event
from companion.flight.config import FlightConfig
from companion.flight.core import FlightCore
from companion.flight.phases import Phase
from companion.flight.records import AcceptedMission
from companion.link import VehicleStatus
from companion.mavlink.autopilots import PX4
from companion.models import quadrotor as quad
from companion.tools.inprocess import params_for
from mission.examples import resolve_mission

MISSION, DATA = resolve_mission("3-window")
PARAMS = params_for(MISSION)


def _status(armed: bool, mode: str) -> VehicleStatus:
    return VehicleStatus(
        armed=armed, mode=mode, dialect=PX4, custom_mode=0, base_mode=0, system_status=4, received_s=0.0
    )


def _settled(ekf: EKF) -> EKF:
    """The estimate after the filter has converged on the floor (altitude and climb well known)."""
    ekf.P[2, 2] = ekf.P[5, 5] = 1e-6
    return ekf


def _core(phase: Phase, altitude_m: float, armed: bool, mode: str = "AUTO.LAND") -> FlightCore:
    core = FlightCore(FlightConfig(), PARAMS)
    core.phase = phase
    core.ekf = _settled(EKF.landed(np.array([5.0, 2.5, 0.0]), 0.0, PARAMS, time_s=10.0))
    core.ekf.x[2] = altitude_m
    core.status = _status(armed, mode)
    core.answered_ms = 0
    return core


def _pend(core: FlightCore, take_over: bool = False) -> AcceptedMission:
    mission = dataclasses.replace(MISSION, take_over_airborne=take_over)
    controller = LqgObstacleController(mission, PARAMS)
    return AcceptedMission(controller, clear_columns(controller, core.failsafe_config))


def _events(core: FlightCore, name: str) -> list[dict[str, Any]]:
    return [a.fields for a in core.take_actions() if isinstance(a, Event) and a.name == name]


def test_a_mission_for_a_vehicle_descending_in_its_own_failsafe_waits_until_it_is_disarmed_on_the_floor():
    core = _core(Phase.TAKEN_OVER, altitude_m=1.2, armed=True)  # AUTO.LAND, still in the air
    pending = _pend(core)
    for _ in range(3):
        assert not core.take_pending(pending, 0.0)
    assert core.phase is Phase.TAKEN_OVER and core.controller is None
    (queued,) = _events(core, "mission_queued")  # announced once
    assert queued["mission_id"] == MISSION.mission_id and "armed" in queued["reason"]
    core.status = _status(False, "AUTO.LAND")  # disarmed, but the estimate is still off the floor
    assert not core.take_pending(pending, 0.0)
    assert core.phase is Phase.TAKEN_OVER and "off the floor" in _events(core, "mission_queued")[0]["reason"]
    core.ekf.x[2] = 0.0  # landed
    assert core.take_pending(pending, 0.0)
    assert core.phase is Phase.STARTING and core.controller is pending.controller
    core.last_frame_ms = 1000
    np.testing.assert_array_equal(core.input(), np.zeros(quad.N_INPUT))  # idle on the floor


def test_a_landed_vehicle_is_not_judged_by_an_early_estimate_and_its_frames_are_answered_meanwhile():
    """Right after the first fix the estimate is as uncertain as the prior: a mission waits for it
    to settle (saying so), answering frames at rest so that a lock-step vehicle's clock runs, and
    starts as soon as it has; the autopilot's landed state may veto, never replace, the estimate."""
    core = _core(Phase.IDLE, altitude_m=0.08, armed=False, mode="MANUAL")  # one seed's early estimate
    core.ekf.P[2, 2] = core.ekf.P[5, 5] = 0.04**2
    core.last_frame_ms = 1000
    pending = _pend(core)
    assert not core.take_pending(pending, 0.0)
    (queued,) = _events(core, "mission_queued")
    assert "settling" in queued["reason"] and "off the floor" not in queued["reason"]
    assert core.owes_answer()
    np.testing.assert_array_equal(core.input(), np.zeros(quad.N_INPUT))  # answered at rest: no deadlock
    core.answered(np.zeros(quad.N_INPUT), 1000)
    assert not core.owes_answer()
    core.landed_state = 2  # MAV_LANDED_STATE_IN_AIR: the autopilot says otherwise
    _settled(core.ekf).x[2] = 0.0
    assert not core.take_pending(pending, 0.0)
    assert "autopilot says" in _events(core, "mission_queued")[0]["reason"]
    core.landed_state = 1  # ON_GROUND
    assert core.take_pending(pending, 0.0) and core.phase is Phase.STARTING


def test_a_really_airborne_vehicle_keeps_its_mission_queued():
    core = _core(Phase.IDLE, altitude_m=1.5, armed=False, mode="MANUAL")  # settled, 1.5 m up
    assert not core.take_pending(_pend(core), 0.0)
    assert "off the floor" in _events(core, "mission_queued")[0]["reason"]
    assert core.phase is Phase.IDLE


def test_an_operator_may_take_over_an_airborne_vehicle_and_it_is_held_at_hover_thrust_not_zero():
    core = _core(Phase.IDLE, altitude_m=1.2, armed=True, mode="AUTO.LOITER")
    pending = _pend(core, take_over=True)
    assert core.take_pending(pending, 0.0)
    assert core.phase is Phase.STARTING and core.controller is pending.controller
    core.last_frame_ms = 1000
    np.testing.assert_array_equal(core.input(), quad.hover_input(PARAMS))  # level, hover thrust
    assert _events(core, "mission_queued") == []


def test_no_mission_is_swapped_in_under_the_camera_loss_failsafe():
    core = _core(Phase.HOLDING, altitude_m=1.5, armed=True, mode="OFFBOARD")
    flying = core.controller = LqgObstacleController(MISSION, PARAMS)
    new = _pend(core, take_over=True)  # not even a take-over: the failsafe's world is the old one
    assert not core.take_pending(new, 0.0)
    assert core.phase is Phase.HOLDING and core.controller is flying
    assert "failsafe" in _events(core, "mission_queued")[0]["reason"]
    core.phase = Phase.FLYING  # the camera is back
    assert core.take_pending(new, 0.0)
    assert core.controller is new.controller and core.phase is Phase.FLYING


@pytest.mark.parametrize("phase", [Phase.FLYING, Phase.AT_GOAL])
def test_a_flying_vehicle_takes_a_new_mission_at_once(phase):
    core = _core(phase, altitude_m=1.5, armed=True, mode="OFFBOARD")
    core.controller = LqgObstacleController(MISSION, PARAMS)
    new = _pend(core)
    assert core.take_pending(new, 10.0)  # accepted at 0, the hover's warm wait (1 s) is over
    assert core.controller is new.controller and core.phase is Phase.FLYING


def test_every_transition_is_in_the_table():
    from companion.flight.phases import TRANSITIONS, IllegalTransition

    core = _core(Phase.IDLE, altitude_m=0.0, armed=False)
    assert set(TRANSITIONS) == set(Phase)
    with pytest.raises(IllegalTransition):
        core._enter(Phase.AT_GOAL)  # never from the floor straight to the goal
    assert [p for p in Phase if p.airborne] == [Phase.FLYING, Phase.AT_GOAL, Phase.HOLDING]


def test_a_vehicle_reboot_restarts_the_estimator_on_the_new_clock():
    from companion.link import VehicleReboot

    core = _core(Phase.FLYING, altitude_m=1.0, armed=True, mode="OFFBOARD")
    core.last_frame_ms = core.last_imu_ms = core.answered_ms = 10_000
    resets = core.ekf.counters.resets
    core.receive([VehicleReboot(time_usec=250_000, cause="reboot")])
    assert core.ekf.time_s == 0.25 and core.ekf.counters.resets == resets + 1
    assert core.answered_ms == -1 and core.last_frame_ms is None
    (event,) = _events(core, "vehicle_reboot")
    assert event == {"cause": "reboot", "vehicle_time_s": 0.25, "phase": "flying"}


class RecordingPublisher:
    def __init__(self) -> None:
        self.events: list[tuple[str, dict[str, Any]]] = []

    def event(self, name: str, /, **fields: Any) -> None:
        self.events.append((name, fields))


def test_a_silent_vehicle_link_is_reported_once_lost_and_once_restored():
    companion = Companion.__new__(Companion)  # the link watch alone: no link, no Zenoh
    companion.config, companion.telemetry = CompanionConfig(), RecordingPublisher()
    companion.core = _core(Phase.FLYING, altitude_m=1.0, armed=True, mode="OFFBOARD")
    companion.link = type("Link", (), {"endpoint": "udpout:127.0.0.1:14560"})()
    companion._last_heard_wall, companion._link_lost_at = 0.0, None
    companion._watch_link(True, 10.0)
    companion._watch_link(False, 10.9)  # under CompanionConfig.link_silent_s
    companion._watch_link(False, 11.1)
    companion._watch_link(False, 12.0)
    companion._watch_link(True, 12.5)
    events = companion.telemetry.events
    assert [fields for name, fields in events if name == "link_lost"] == [
        {"endpoint": "udpout:127.0.0.1:14560", "phase": "flying"}
    ]
    assert [fields for name, fields in events if name == "link_restored"] == [
        {"endpoint": "udpout:127.0.0.1:14560", "silent_s": 2.5}
    ]


# ----- the start path over seeds: the daemon's core against the simulated vehicle, in process --------
START_BOUND_S = 1.0  # vehicle time from the first frame to arming, for a vehicle landed and disarmed
SINGLE_MISSIONS = ("3-window", "s-maze", "crossing-traffic")  # the shipped 3-D missions
SINGLE_SEEDS = range(67)  # 3 x 67 = 201 starts
FLEET_SEEDS = (5150, *range(12))  # 4 fleets x 13 = 52 starts; 5150 queued swap-4 forever before


def _armed_at_s(vehicle) -> float | None:
    """Vehicle time the flight core armed ``vehicle``'s mission, flying cycles until it has (or the
    bound has passed, or a frame went unanswered while it waited, which deadlocks a lock-step
    vehicle: None)."""
    while vehicle.core.log.started_time_s is None:
        if vehicle.core.ekf.time_s > START_BOUND_S + 1.0 or vehicle.unanswered:
            return None
        vehicle.cycle()
    return vehicle.core.log.started_time_s


@pytest.mark.slow
def test_every_shipped_mission_starts_within_the_bound_over_seeds():
    """A landed, disarmed vehicle's mission starts within START_BOUND_S of vehicle time, whatever
    its first estimate (one seed's can put it above the floor): the start path is the daemon's own
    (the flight core, its estimate and its wait), against the simulator's vehicle and autopilot."""
    from companion.tools.inprocess import InProcessVehicle, flight_physics
    from mission.examples import load_example

    late = []
    for name in SINGLE_MISSIONS:
        mission = load_example(name)
        for seed in SINGLE_SEEDS:
            armed_s = _armed_at_s(InProcessVehicle(mission, flight_physics(mission, None, seed, None)))
            if armed_s is None or armed_s > START_BOUND_S:
                late.append((name, seed, armed_s))
    assert late == []


@pytest.mark.slow
def test_every_shipped_fleet_starts_within_the_bound_over_seeds():
    from companion.tools.fleet import vehicle_physics
    from companion.tools.inprocess import InProcessVehicle
    from mission.fleets import fleet_missions, fleet_names

    late = []
    for name in fleet_names():
        missions = fleet_missions(name)
        for seed in FLEET_SEEDS:
            for k, mission in enumerate(missions, start=1):
                physics = vehicle_physics(mission, k, seed, None)
                armed_s = _armed_at_s(InProcessVehicle(mission, physics, vehicle_id=k))
                if armed_s is None or armed_s > START_BOUND_S:
                    late.append((name, seed, k, armed_s))
    assert late == []


def test_a_spoofed_boot_then_the_next_sample_restarts_the_clock_instead_of_integrating_the_gap(monkeypatch):
    """A BOOT HEARTBEAT (unsigned, anyone can send one) restarts the filter's clock at 0; the next
    IMU sample, 600 s later on the vehicle's clock, restarts it there: not 36,000 RK4 steps."""
    from companion.estimation.ekf import EKF as Filter
    from companion.link import ImuMeasurement, VehicleReboot

    steps = []
    step = Filter._predict_step
    monkeypatch.setattr(Filter, "_predict_step", lambda self, u, dt: (steps.append(dt), step(self, u, dt)))
    core = _core(Phase.FLYING, altitude_m=1.0, armed=True, mode="OFFBOARD")
    core.receive([VehicleReboot(time_usec=0, cause="boot")])
    z = core.ekf.x  # an IMU sample at rest, its values as the model predicts them
    imu = ImuMeasurement(600_000_000, np.array([0.0, 0.0, 9.81]), np.zeros(3), np.zeros(3), float(z[2]))
    core.receive([imu])
    assert core.ekf.time_s == 600.0 and len(steps) < 100
    assert any("gap" in a.fields.get("cause", "") for a in core.take_actions() if isinstance(a, Event))


def test_a_queued_mission_is_dropped_when_someone_else_arms_the_vehicle_or_when_it_has_waited_too_long():
    from companion.flight.config import QUEUE_EXPIRY_S

    core = _core(Phase.IDLE, altitude_m=1.5, armed=False, mode="MANUAL")  # settled, 1.5 m up: waits
    pending = _pend(core)
    assert not core.take_pending(pending, 0.0)
    core.receive([_status(True, "POSCTL")])  # a pilot arms it while the mission waits
    assert core.take_pending(pending, 0.0) and core.phase is Phase.IDLE  # let go of, never started
    (dropped,) = _events(core, "mission_dropped")
    assert "someone else armed" in dropped["reason"]
    later = _pend(core)
    core.receive([_status(False, "MANUAL")])
    assert not core.take_pending(later, 0.0)
    core.ekf.time_s += QUEUE_EXPIRY_S + 0.1
    assert core.take_pending(later, 0.0) and core.controller is None
    assert "waited over" in _events(core, "mission_dropped")[0]["reason"]
