"""The real PX4 v1.17 firmware (its SITL, free running with its own SIH quadrotor), flown by the
companion as a user flies it: ``lqgo companion --vehicle udpin:0.0.0.0:14540 --estimate odometry
--world-from-mission``, the shipped ``open-field`` mission uploaded over Zenoh. PX4's EKF2 is the
estimate (its ODOMETRY as PX4 really sends it), its rate controller and commander fly the
setpoints. Needs ``LQGO_PX4`` (tests/px4_sitl.py); skipped without it."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from px4_sitl import OFFBOARD_BASE_PORT, px4_folder, px4_sih

from companion.tools.harness import free_port
from mission.examples import example_mission
from mission.zenoh_config import ZenohSettings
from mission.zenoh_io import open_session, subscribe_events, upload_mission

pytestmark = pytest.mark.slow
INSTANCE = 3  # ports 14543 and up: clear of a PX4 a user may be running (instance 0)
AUTOPILOT_WITHIN_S = 30.0  # of the firmware's start: the bound
GOAL_WITHIN_S = 90.0  # of the upload (wall; PX4 runs in real time)


def _wait_for(events: list[dict], name: str, timeout_s: float, alive: subprocess.Popen) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = [e for e in list(events) if e.get("event") == name]
        if found:
            return found[0]
        assert alive.poll() is None, f"the companion exited ({alive.returncode}) before {name}"
        time.sleep(0.1)
    raise AssertionError(f"no {name} within {timeout_s:g} s; events: {[e.get('event') for e in events]}")


def _wait_for_line(log: Path, text: str, deadline: float, alive: subprocess.Popen) -> None:
    """Wait until ``log`` has a line with ``text`` (an event published before a ground station
    could subscribe is in the log)."""
    while text not in log.read_text(errors="replace"):
        assert alive.poll() is None, f"the companion exited ({alive.returncode}) before {text!r}"
        assert time.monotonic() < deadline, f"no {text!r} in time: {log.read_text(errors='replace')[-2000:]}"
        time.sleep(0.1)


def test_the_companion_flies_the_real_px4_on_its_own_estimate(tmp_path: Path) -> None:
    px4_folder()  # skip before anything starts
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    summary_path, log_path = tmp_path / "companion-summary.json", tmp_path / "companion.log"
    started = time.monotonic()
    with px4_sih(INSTANCE) as px4_log:
        companion = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "companion.cli",
                "companion",
                "--vehicle",
                f"udpin:0.0.0.0:{OFFBOARD_BASE_PORT + INSTANCE}",
                "--vehicle-id",
                str(INSTANCE + 1),  # PX4's instance N is system N + 1
                "--estimate",
                "odometry",
                "--world-from-mission",
                "--listen",
                endpoint,
                "--connect-timeout",
                "30",
                "--summary-json",
                str(summary_path),
            ],
            stdout=log_path.open("w"),
            stderr=subprocess.STDOUT,
        )
        session = open_session(ZenohSettings.client(endpoint))
        events: list[dict] = []
        subscriber = subscribe_events(session, INSTANCE + 1, events.append)
        try:
            named = "companion: autopilot: name=px4"
            _wait_for_line(log_path, named, started + AUTOPILOT_WITHIN_S, companion)
            mission = {**example_mission("open-field"), "vehicle": INSTANCE + 1}
            deadline = time.monotonic() + 30.0
            while True:
                try:
                    reply = upload_mission(session, INSTANCE + 1, mission, timeout_s=2.0)
                    break
                except TimeoutError:
                    assert time.monotonic() < deadline, "the companion never answered the upload"
            assert reply["accepted"], reply
            _wait_for(events, "armed", 30.0, companion)
            goal = _wait_for(events, "goal_reached", GOAL_WITHIN_S, companion)
        finally:
            subscriber.undeclare()
            session.close()
            if companion.poll() is None:
                companion.send_signal(signal.SIGINT)
                companion.wait(20.0)
            px4_tail = px4_log.read_text(errors="replace").splitlines()[-10:]
    summary = json.loads(summary_path.read_text())
    report = "\n".join([log_path.read_text(errors="replace")[-3000:], *px4_tail])
    assert summary["verdict"] == "SUCCESS" and summary["estimate_contacts"] == 0, report
    assert summary["estimate"] == "odometry" and summary["autopilot"] == "px4"
    assert summary["link"]["non_finite"] < 10, report  # PX4's ODOMETRY is read, not refused
    assert goal["time_to_goal_s"] < 30.0
