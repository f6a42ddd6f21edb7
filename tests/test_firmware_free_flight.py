"""The real autopilot firmware, free running with its own physics in real time, flown by the
companion as a user flies it: ``lqgo companion --vehicle URL --estimate autopilot
--world-from-mission``, the shipped ``open-field`` mission (planned around the vehicle's home)
uploaded over Zenoh.

- PX4 v1.17 SITL with its SIH quadrotor: EKF2's ODOMETRY (as PX4 really sends it) is the estimate;
  PX4 streams what the companion needs unasked.
- ArduCopter 4.6.2 SITL with its own quad model: EKF3's LOCAL_POSITION_NED and
  ATTITUDE_QUATERNION are the estimate; ArduPilot sends nothing until asked, so the companion asks
  for its streams, sets GUID_OPTIONS' thrust bit and takes MOT_THST_HOVER as its thrust scale.

Their rate controllers, commanders and arming checks fly the setpoints. Needs ``LQGO_PX4`` and
``LQGO_ARDUCOPTER`` (tests/sitl.py); each test skips without its firmware.
"""

from __future__ import annotations

import contextlib
import json
import signal
import socket
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from sitl import (
    ARDUPILOT_BASE_PORT,
    OFFBOARD_BASE_PORT,
    arducopter_binary,
    arducopter_quad,
    px4_folder,
    px4_sih,
)

from companion.tools.harness import free_port
from companion.tools.launch import CompanionArgs
from mission.examples import example_mission
from mission.zenoh_config import ZenohSettings
from mission.zenoh_io import open_session, subscribe_events, upload_mission

pytestmark = pytest.mark.slow


@dataclass(frozen=True)
class Firmware:
    name: str  # the autopilot event's
    start: Callable[[int], contextlib.AbstractContextManager[Path]]  # instance -> the firmware's log
    vehicle: Callable[[int], str]  # instance -> the companion's --vehicle
    system_id: Callable[[int], int]  # instance -> its MAVLink system
    ready_within_s: float  # of the firmware's start: the companion's autopilot event
    needs: Callable[[], object]  # skips without the firmware


PX4 = Firmware(
    "px4",
    px4_sih,
    lambda i: f"udpin:0.0.0.0:{OFFBOARD_BASE_PORT + i}",
    lambda i: i + 1,  # PX4's instance N is system N + 1
    30.0,  # the bound
    px4_folder,
)
ARDUCOPTER = Firmware(
    "ardupilot",
    arducopter_quad,
    lambda i: f"tcp:127.0.0.1:{ARDUPILOT_BASE_PORT + 10 * i}",
    lambda i: 1,
    60.0,  # EKF3 sets its origin (LOCAL_POSITION_NED appears) about 41 s after boot
    arducopter_binary,
)
INSTANCE = 3  # clear of a firmware a user may be running (instance 0)
GOAL_WITHIN_S = 90.0  # of the upload (wall; the firmware runs in real time)


def _wait_for_line(log: Path, text: str, deadline: float, alive: subprocess.Popen) -> None:
    """Wait until ``log`` has a line with ``text`` (an event published before a ground station
    could subscribe is in the log)."""
    while text not in log.read_text(errors="replace"):
        assert alive.poll() is None, f"the companion exited ({alive.returncode}) before {text!r}"
        assert time.monotonic() < deadline, f"no {text!r} in time: {log.read_text(errors='replace')[-2000:]}"
        time.sleep(0.1)


def _wait_for(events: list[dict], name: str, timeout_s: float, alive: subprocess.Popen) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = [e for e in list(events) if e.get("event") == name]
        if found:
            return found[0]
        assert alive.poll() is None, f"the companion exited ({alive.returncode}) before {name}"
        time.sleep(0.1)
    raise AssertionError(f"no {name} within {timeout_s:g} s; events: {[e.get('event') for e in events]}")


def _companion(firmware: Firmware, endpoint: str, out: Path) -> subprocess.Popen:
    args = CompanionArgs(
        None,
        vehicle=firmware.vehicle(INSTANCE),
        vehicle_id=firmware.system_id(INSTANCE),
        estimate="autopilot",
        world_from_mission=True,
        listen=endpoint,
        connect_timeout_s=firmware.ready_within_s,
        summary_json=out / "companion-summary.json",
    )
    return subprocess.Popen(
        args.to_argv(), stdout=(out / "companion.log").open("w"), stderr=subprocess.STDOUT
    )


def _upload(session, vehicle: int) -> dict:
    mission = {**example_mission("open-field"), "vehicle": vehicle}
    deadline = time.monotonic() + 30.0
    while True:
        try:
            return upload_mission(session, vehicle, mission, timeout_s=2.0)
        except TimeoutError:
            assert time.monotonic() < deadline, "the companion never answered the upload"


@pytest.mark.parametrize("firmware", [PX4, ARDUCOPTER], ids=lambda f: f.name)
def test_the_companion_flies_the_real_firmware_on_its_own_estimate(
    firmware: Firmware, tmp_path: Path
) -> None:
    firmware.needs()  # skip before anything starts
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    vehicle = firmware.system_id(INSTANCE)
    started = time.monotonic()
    with firmware.start(INSTANCE) as firmware_log:
        companion = _companion(firmware, endpoint, tmp_path)
        session = open_session(ZenohSettings.client(endpoint))
        events: list[dict] = []
        subscriber = subscribe_events(session, vehicle, events.append)
        try:
            named = f"companion: autopilot: name={firmware.name}"
            _wait_for_line(tmp_path / "companion.log", named, started + firmware.ready_within_s, companion)
            assert _upload(session, vehicle)["accepted"]
            _wait_for(events, "armed", 30.0, companion)
            goal = _wait_for(events, "goal_reached", GOAL_WITHIN_S, companion)
        finally:
            subscriber.undeclare()
            session.close()
            if companion.poll() is None:
                companion.send_signal(signal.SIGINT)
                companion.wait(20.0)
            firmware_tail = firmware_log.read_text(errors="replace").splitlines()[-10:]
    summary = json.loads((tmp_path / "companion-summary.json").read_text())
    report = "\n".join([(tmp_path / "companion.log").read_text(errors="replace")[-3000:], *firmware_tail])
    assert summary["verdict"] == "SUCCESS" and summary["estimate_contacts"] == 0, report
    assert summary["estimate"] == "autopilot" and summary["autopilot"] == firmware.name
    assert summary["link"]["non_finite"] < 10, report  # the firmware's estimate is read, not refused
    assert goal["time_to_goal_s"] < 30.0
