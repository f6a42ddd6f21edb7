"""The daemon's decisions without I/O (docs/safety.md): when an accepted mission may start (never a
zero-thrust OFFBOARD in the air, never a swap under the camera-loss failsafe), a vehicle reboot, a
silent link.

The daemon's mission hand-over alone (``Companion._take_pending`` and the starting setpoints), on
a Companion without link or Zenoh, with the real controller of the shipped 3-Window mission.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from companion.control.controller import LqgObstacleController
from companion.control.failsafe import FailsafeConfig, clear_columns
from companion.daemon import AcceptedMission, Companion, CompanionConfig, FaultLog, FlightLog, Phase
from companion.estimation.ekf import EKF
from companion.link import VehicleStatus
from companion.mavlink.autopilots import PX4
from companion.models import quadrotor as quad
from companion.tools.inprocess import params_for
from mission.examples import resolve_mission

MISSION, DATA = resolve_mission("3-window")
PARAMS = params_for(MISSION)


@dataclass
class RecordingPublisher:
    events: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    def event(self, name: str, /, **fields: Any) -> None:
        self.events.append((name, fields))


def _status(armed: bool, mode: str) -> VehicleStatus:
    return VehicleStatus(
        armed=armed, mode=mode, dialect=PX4, custom_mode=0, base_mode=0, system_status=4, received_s=0.0
    )


def _companion(phase: Phase, altitude_m: float, armed: bool, mode: str = "AUTO.LAND") -> Companion:
    companion = Companion.__new__(Companion)  # the hand-over alone: no link, no Zenoh
    companion.config, companion.params, companion.phase = CompanionConfig(), PARAMS, phase
    companion.log, companion.faults = FlightLog(), FaultLog(report_every_s=1.0)
    companion.telemetry, companion._lock = RecordingPublisher(), threading.Lock()
    companion._pending = companion._controller = companion._columns = None
    companion._queued_id, companion._frames_streamed, companion._answered_ms = None, 0, 0
    companion._command, companion._frame_owed = None, False
    companion._last_heard_wall, companion._link_lost_at = 0.0, None
    companion.link = type("Link", (), {"endpoint": "udpout:127.0.0.1:14560"})()
    companion._failsafe_config = FailsafeConfig(descend_after_s=3.0, descent_lookahead_m=0.3)
    companion.ekf = EKF.landed(np.array([5.0, 2.5, 0.0]), 0.0, PARAMS, time_s=10.0)
    companion.ekf.x[2] = altitude_m
    companion.status = _status(armed, mode)
    return companion


def _pend(companion: Companion, take_over: bool = False) -> LqgObstacleController:
    mission = dataclasses.replace(MISSION, take_over_airborne=take_over)
    controller = LqgObstacleController(mission, PARAMS)
    companion._pending = AcceptedMission(controller, clear_columns(controller, companion._failsafe_config))
    return controller


def _events(companion: Companion, name: str) -> list[dict[str, Any]]:
    return [fields for event, fields in companion.telemetry.events if event == name]


def test_a_mission_for_a_vehicle_descending_in_its_own_failsafe_waits_until_it_is_disarmed_on_the_floor():
    companion = _companion(Phase.LANDED, altitude_m=1.2, armed=True)  # AUTO.LAND, still in the air
    controller = _pend(companion)
    for _ in range(3):
        companion._take_pending()
    assert companion.phase is Phase.LANDED and companion._controller is None
    (queued,) = _events(companion, "mission_queued")  # announced once
    assert queued["mission_id"] == MISSION.mission_id and "armed" in queued["reason"]
    companion.status = _status(False, "AUTO.LAND")  # disarmed, but the estimate is still off the floor
    companion._take_pending()
    assert companion.phase is Phase.LANDED
    companion.ekf.x[2] = 0.0  # landed
    companion._take_pending()
    assert companion.phase is Phase.STARTING and companion._controller is controller
    assert companion._pending is None
    np.testing.assert_array_equal(
        companion._start_sequence(1000), np.zeros(quad.N_INPUT)
    )  # idle on the floor


def test_an_operator_may_take_over_an_airborne_vehicle_and_it_is_held_at_hover_thrust_not_zero():
    companion = _companion(Phase.IDLE, altitude_m=1.2, armed=True, mode="AUTO.LOITER")
    controller = _pend(companion, take_over=True)
    companion._take_pending()
    assert companion.phase is Phase.STARTING and companion._controller is controller
    u = companion._start_sequence(1000)
    np.testing.assert_array_equal(u, quad.hover_input(PARAMS))  # level, hover thrust
    assert _events(companion, "mission_queued") == []


def test_no_mission_is_swapped_in_under_the_camera_loss_failsafe():
    companion = _companion(Phase.HOLDING, altitude_m=1.5, armed=True, mode="OFFBOARD")
    flying = companion._controller = LqgObstacleController(MISSION, PARAMS)
    new = _pend(companion, take_over=True)  # not even a take-over: the failsafe's world is the old one
    companion._take_pending()
    assert companion.phase is Phase.HOLDING and companion._controller is flying
    assert "failsafe" in _events(companion, "mission_queued")[0]["reason"]
    companion.phase = Phase.FLYING  # the camera is back
    companion._take_pending()
    assert companion._controller is new and companion.phase is Phase.FLYING


@pytest.mark.parametrize("phase", [Phase.FLYING, Phase.AT_GOAL])
def test_a_flying_vehicle_takes_a_new_mission_at_once(phase):
    companion = _companion(phase, altitude_m=1.5, armed=True, mode="OFFBOARD")
    companion._controller = LqgObstacleController(MISSION, PARAMS)
    new = _pend(companion)
    companion._take_pending()
    assert companion._controller is new and companion.phase is Phase.FLYING


def test_a_vehicle_reboot_restarts_the_estimator_on_the_new_clock():
    from companion.link import VehicleReboot

    companion = _companion(Phase.FLYING, altitude_m=1.0, armed=True, mode="OFFBOARD")
    companion._last_frame_ms = companion._last_imu_ms = companion._answered_ms = 10_000
    resets = companion.ekf.counters.resets
    companion._on_vehicle_clock_restart(VehicleReboot(time_usec=250_000, cause="reboot"))
    assert companion.ekf.time_s == 0.25 and companion.ekf.counters.resets == resets + 1
    assert companion._answered_ms == -1 and companion._last_frame_ms is None
    (event,) = _events(companion, "vehicle_reboot")
    assert event == {"cause": "reboot", "vehicle_time_s": 0.25, "phase": "flying"}


def test_a_silent_vehicle_link_is_reported_once_lost_and_once_restored():
    companion = _companion(Phase.FLYING, altitude_m=1.0, armed=True, mode="OFFBOARD")
    companion._watch_link(True, 10.0)
    companion._watch_link(False, 10.9)  # under CompanionConfig.link_silent_s
    assert _events(companion, "link_lost") == []
    companion._watch_link(False, 11.1)
    companion._watch_link(False, 12.0)
    companion._watch_link(True, 12.5)
    assert _events(companion, "link_lost") == [{"endpoint": "udpout:127.0.0.1:14560", "phase": "flying"}]
    assert _events(companion, "link_restored") == [{"endpoint": "udpout:127.0.0.1:14560", "silent_s": 2.5}]
