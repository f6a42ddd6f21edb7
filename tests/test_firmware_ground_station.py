"""A ground station beside the companion on the real ArduCopter 4.6.2 (free running, its own quad
model), as a user runs both: ``lqgo companion --vehicle tcp:...`` on the firmware's SERIAL0 and
MAVProxy 1.8 (driven on its console) on its SERIAL1; the firmware routes between them.

- MAVProxy sees the companion's STATUSTEXTs and lists its parameters (component 191:
  ``set target_component 191``, ``param fetch``, ``param show``); a PARAM_SET is refused, the value kept.
- Pre-arm: the ground station makes the firmware refuse to arm (BATT_ARM_VOLT above the battery's);
  the companion logs the firmware's PreArm reason as it waits (a ``vehicle_text`` event) and arms
  once the ground station clears it; its tlog shows it set GUIDED_NOGPS only after the firmware had
  left MAV_STATE_BOOT and said "ArduPilot Ready", and the mode was not reset to STABILIZE.

Needs ``LQGO_ARDUCOPTER`` (tests/sitl.py); skips without it.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from sitl import ARDUPILOT_BASE_PORT, arducopter_binary, arducopter_quad
from test_stock_clients import MavproxyConsole

from companion.mavlink.ids import ARDUCOPTER_GUIDED_NOGPS, ARDUCOPTER_STABILIZE, COMPANION_COMPONENT_ID
from companion.tools.harness import free_port
from mission.examples import example_mission
from mission.zenoh_config import ZenohSettings
from mission.zenoh_io import open_session, upload_mission

pytestmark = pytest.mark.slow
INSTANCE = 4  # clear of the free-flight test's (3) and a user's (0)
SERIAL0, SERIAL1 = ARDUPILOT_BASE_PORT + 10 * INSTANCE, ARDUPILOT_BASE_PORT + 10 * INSTANCE + 2
READY_WITHIN_S = 90.0  # of the firmware's start: the companion's autopilot event (EKF3 origin ~41 s)


def _wait_for_line(log: Path, text: str, timeout_s: float, alive: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in log.read_text(errors="replace"):
        assert alive.poll() is None, f"the companion exited ({alive.returncode}) before {text!r}"
        assert time.monotonic() < deadline, f"no {text!r}: {log.read_text(errors='replace')[-3000:]}"
        time.sleep(0.2)


def _upload(endpoint: str) -> None:
    session = open_session(ZenohSettings.client(endpoint))
    try:
        deadline = time.monotonic() + 30.0
        while True:
            try:
                assert upload_mission(session, 1, example_mission("open-field"), timeout_s=2.0)["accepted"]
                return
            except TimeoutError:
                assert time.monotonic() < deadline, "the companion never answered the upload"
    finally:
        session.close()


def _set(console: MavproxyConsole, name: str, value: float) -> None:
    """``param set`` on MAVProxy's console until ``param show`` reads the value back."""
    deadline = time.monotonic() + 20.0
    while True:
        console.type(f"param set {name} {value:g}")
        time.sleep(1.0)
        mark = console.type(f"param show {name}")
        time.sleep(0.5)
        shown = console.value(name, mark)
        if shown is not None and float(shown) == value:
            return
        assert time.monotonic() < deadline, console.lines[-20:]


def _mission_id(log: Path) -> str:
    line = next(x for x in log.read_text().splitlines() if "companion: armed: mission_id=" in x)
    return line.rsplit("=", 1)[1].strip()


def _tlog(path: Path) -> list[mavlink2.MAVLink_message]:
    log = mavutil.mavlink_connection(str(path), dialect="common")
    messages = []
    while (msg := log.recv_match()) is not None:
        messages.append(msg)
    return messages


def test_mavproxy_beside_the_companion_lists_its_parameters_and_the_companion_waits_out_pre_arm(tmp_path):
    arducopter_binary()  # skip before anything starts
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    tlog, log = tmp_path / "companion.tlog", tmp_path / "companion.log"
    command = [sys.executable, "-m", "companion.cli", "companion", "--vehicle", f"tcp:127.0.0.1:{SERIAL0}"]
    command += [
        "--estimate",
        "autopilot",
        "--world-from-mission",
        "--listen",
        endpoint,
        "--airframe",
        "paper",
    ]
    command += ["--connect-timeout", str(READY_WITHIN_S), "--tlog", str(tlog)]
    with arducopter_quad(INSTANCE):
        companion = subprocess.Popen(command, stdout=log.open("w"), stderr=subprocess.STDOUT)
        console = None
        try:
            _wait_for_line(log, "companion: autopilot: name=ardupilot", READY_WITHIN_S, companion)
            console = MavproxyConsole(SERIAL1, tmp_path, master=f"tcp:127.0.0.1:{SERIAL1}")
            assert console.saw("parameters", timeout_s=60.0), console.lines[-20:]  # the firmware's, fetched
            _set(console, "BATT_ARM_VOLT", 30.0)  # SITL's battery: 12.6 V
            _upload(endpoint)
            _wait_for_line(log, "PreArm", 60.0, companion)  # the firmware's reason, in the companion's log
            assert "armed: mission_id" not in log.read_text()
            _set(console, "BATT_ARM_VOLT", 0.0)
            _wait_for_line(log, "companion: armed:", 60.0, companion)

            # (MAVProxy's console prints the STATUSTEXTs of its target component only; the firmware
            # routes the companion's to its link: MAVProxy's mav.tlog, below, holds every one)
            console.type("set target_component 191")
            mark = console.type("param fetch")
            assert console.saw("Received 5 parameters", mark, 20.0), console.lines[-30:]
            mark = console.type("param show LQGO*")
            assert console.saw("LQGO_VEHICLE_ID", mark), console.lines[-30:]
            shown = {n: console.value(n, mark) for n in ("LQGO_ESTIMATE", "LQGO_AIRFRAME", "LQGO_VEHICLE_ID")}
            assert shown == {"LQGO_ESTIMATE": "2.0", "LQGO_AIRFRAME": "0.0", "LQGO_VEHICLE_ID": "1.0"}, shown
            p_bar = float(console.value("LQGO_P_BAR", mark) or "nan")
            assert p_bar == pytest.approx(example_mission("open-field")["p_bar"])
            mark = console.type("param set LQGO_P_BAR 0.5")  # read-only: answered with the value kept
            # the companion's STATUSTEXT, routed by the firmware, shown: MAVProxy targets it now
            assert console.saw("AP: lqgo: LQGO_P_BAR is read-only", mark, 10.0), console.lines[-20:]
            mark = console.type("param show LQGO_P_BAR")
            assert console.saw("LQGO_P_BAR", mark), console.lines[-20:]
            assert float(console.value("LQGO_P_BAR", mark) or "nan") == pytest.approx(p_bar)
        finally:
            if console is not None:
                console.close()
            if companion.poll() is None:
                companion.send_signal(signal.SIGINT)
                companion.wait(30.0)
    heard = [
        (m.get_srcComponent(), m.text) for m in _tlog(tmp_path / "mav.tlog") if m.get_type() == "STATUSTEXT"
    ]
    assert (COMPANION_COMPONENT_ID, f"lqgo armed: {_mission_id(log)}") in heard, heard
    lines = log.read_text(errors="replace").splitlines()
    assert any("vehicle_text" in line and "PreArm" in line for line in lines), lines[-30:]
    _mode_set_only_once_ready(_tlog(tlog))


def _heartbeats(messages: list[mavlink2.MAVLink_message]) -> list[tuple[int, mavlink2.MAVLink_message]]:
    """The firmware's HEARTBEATs in the tlog, with their places."""
    return [
        (i, m) for i, m in enumerate(messages) if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
    ]


def _mode_set_only_once_ready(messages: list[mavlink2.MAVLink_message]) -> None:
    """In the companion's tlog: the first GUIDED_NOGPS request after the firmware's first HEARTBEAT
    past BOOT and its "ArduPilot Ready"; from its accepted ACK to the arm, the mode stays."""

    def first(kind: str, predicate) -> int:
        return next(i for i, m in enumerate(messages) if m.get_type() == kind and predicate(m))

    beats = _heartbeats(messages)
    ready = first("STATUSTEXT", lambda m: m.text.startswith("ArduPilot Ready"))
    past_boot = next(i for i, m in beats if m.system_status != mavlink2.MAV_STATE_BOOT)
    mode_set = first(
        "COMMAND_LONG",
        lambda m: (
            m.get_srcComponent() == COMPANION_COMPONENT_ID
            and m.command == mavlink2.MAV_CMD_DO_SET_MODE
            and int(m.param2) == ARDUCOPTER_GUIDED_NOGPS
        ),
    )
    assert ready < mode_set and past_boot < mode_set
    accepted = first("COMMAND_ACK", lambda m: m.command == mavlink2.MAV_CMD_DO_SET_MODE and m.result == 0)
    armed = next(i for i, m in beats if m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
    modes = [m.custom_mode for i, m in beats if accepted < i <= armed]
    assert ARDUCOPTER_STABILIZE not in modes[1:] and modes[-1] == ARDUCOPTER_GUIDED_NOGPS, modes
