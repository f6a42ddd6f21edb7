"""Fault tolerance, end to end (issue #6; the table in docs/faults.md).

The simulator and the companion run as separate processes (FlightHarness), in lock-step except
the CPU-starvation test, which needs wall-clock frames. Faults are injected from outside, as they
would happen: a second MAVLink client switches the camera stream off and on
(MAV_CMD_SET_MESSAGE_INTERVAL), the companion is SIGKILLed or SIGSTOPped, a UDP relay loses and
reorders datagrams, the Zenoh client session is closed. Every verdict comes from the simulator's
ground truth (its collision counter, its HEARTBEAT's mode and armed flag, its run summary).
"""

from __future__ import annotations

import bisect
import contextlib
import json
import math
import signal
import socket
import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from udp_proxy import UdpFaultProxy

from companion.control.neighbours import SharedPrediction
from companion.tools.harness import FlightHarness, HarnessConfig
from mission.examples import resolve_mission
from mission.zenoh_io import prediction_key
from sim_vehicle.link import new_mavlink

pytestmark = pytest.mark.slow

LANDING_TARGET = mavlink2.MAVLINK_MSG_ID_LANDING_TARGET
AUTO_LAND = (4 << 16) | (6 << 24)  # PX4 custom_mode: main mode 4, sub-mode 6


@dataclass
class GroundStation:
    """A second MAVLink client of the vehicle (system 255, component 190), as QGroundControl is:
    records the vehicle's HEARTBEATs, the camera's frame times and the truth stream's time."""

    address: tuple[str, int]
    heartbeats: list[tuple[float, bool, int]] = field(default_factory=list)  # (wall, armed, custom_mode)
    camera_us: list[int] = field(default_factory=list)
    truth_ms: int = 0
    acks: list = field(default_factory=list)  # COMMAND_ACKs addressed to this ground station
    foreign_acks: list = field(default_factory=list)  # those addressed to another peer (the companion)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = new_mavlink(255, 190)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> "GroundStation":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.address)
        self.mav.seq = (self.mav.seq + 1) % 256

    def _run(self) -> None:
        beat = 0.0
        while not self._stop.is_set():
            if time.monotonic() > beat:
                self._send(
                    self.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                )
                beat = time.monotonic() + 1.0
            try:
                data = self.sock.recv(65536)
            except (socket.timeout, OSError):
                continue
            for m in self.mav.parse_buffer(data) or []:
                kind, comp = m.get_type(), m.get_srcComponent()
                if kind == "HEARTBEAT" and comp == 1:
                    armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
                    self.heartbeats.append((time.monotonic(), armed, m.custom_mode))
                elif kind == "LANDING_TARGET":
                    self.camera_us.append(m.time_usec)
                elif kind == "LOCAL_POSITION_NED":
                    self.truth_ms = m.time_boot_ms
                elif kind == "COMMAND_ACK":
                    (
                        self.acks
                        if (m.target_system, m.target_component) == (255, 190)
                        else self.foreign_acks
                    ).append(m)

    def command(self, command: int, *params: float, timeout_s: float = 5.0):
        p = list(params) + [0.0] * (7 - len(params))
        n = len(self.acks)
        self._send(self.mav.command_long_encode(1, 1, command, 0, *p))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for ack in self.acks[n:]:
                if ack.command == command:
                    return ack
            time.sleep(0.005)
        raise TimeoutError(f"no COMMAND_ACK for {command}")

    def camera(self, on: bool) -> None:
        # 0 restores the default 30 Hz (33333 us is refused: below 1/30 s by 1e-5, see docs/faults.md)
        ack = self.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, LANDING_TARGET, 0 if on else -1)
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED

    def wait_vehicle_time(self, dt_s: float, timeout_s: float = 20.0) -> None:
        start = self.truth_ms
        deadline = time.monotonic() + timeout_s
        while self.truth_ms - start < 1e3 * dt_s:
            assert time.monotonic() < deadline, "vehicle time did not advance"
            time.sleep(0.002)

    def last_state(self) -> tuple[bool, int]:
        return self.heartbeats[-1][1:]

    def disarmed_since(self, wall: float) -> bool:
        """A HEARTBEAT sent after ``wall`` (time.monotonic) says disarmed."""
        return any(not armed for w, armed, _ in self.heartbeats if w > wall)

    def camera_gap_s(self, after_us: int) -> float:
        """The largest gap between camera frames after ``after_us`` (s)."""
        t = np.array([u for u in self.camera_us if u >= after_us], dtype=float)
        return float(np.max(np.diff(t))) * 1e-6 if len(t) > 1 else math.nan


def _harness(tmp_path, lockstep=True, seed=0, sim_args=(), companion_args=(), proxy=None, mission="3-window"):
    m, data = resolve_mission(mission)
    config = HarnessConfig(
        out_dir=tmp_path,
        seed=seed,
        lockstep=lockstep,
        quiet=True,
        sim_args=tuple(sim_args),
        companion_args=tuple(companion_args),
    )
    return FlightHarness(m, data, config, vehicle_proxy=proxy)


def _report(name: str, **figures) -> None:
    """The measured figures of a fault test (shown with pytest -s; docs/faults.md quotes them)."""

    def rounded(value) -> list:
        return np.round(np.asarray(value, dtype=float), 3).tolist()

    print(f"\nFAULT {name}: " + json.dumps(figures, default=rounded))


def _wait(predicate, timeout_s: float, what: str, h: FlightHarness | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if h is not None:
            assert h.sim.poll() is None, "the simulator died"
        assert time.monotonic() < deadline, f"timed out waiting for {what}; last {h and h.progress.state}"
        time.sleep(0.01)


def _truth_x(h: FlightHarness) -> float:
    return h.truth.positions_m[-1][0] if h.truth.positions_m else math.nan


def _truth_at(h: FlightHarness, time_s: float) -> np.ndarray:
    """The true position at vehicle time ``time_s`` (the first sample at or after it), once the
    truth stream has got there: it runs behind the companion's events on a loaded machine (a goal
    declared at 26.6 s was read 2 m short, the stream still at the vehicle's position of a second
    before)."""
    _wait(lambda: h.truth.times_s and h.truth.times_s[-1] >= time_s, 20, f"the truth at {time_s:.2f} s", h)
    return np.array(h.truth.positions_m[bisect.bisect_left(h.truth.times_s, time_s)])


def _sim_summary(h: FlightHarness) -> dict:
    return json.loads((h.run_dir / "sim-summary.json").read_text())


def _events(h: FlightHarness, name: str) -> list[dict]:
    return [e for e in h.progress.events if e.get("event") == name]


class Telemetry:
    """Every state sample, for before/during/after comparisons."""

    def __init__(self, h: FlightHarness):
        self.samples: list[dict] = []
        h.add_state_listener(self.samples.append)


class Predictions:
    """What the companion shares with other vehicles (``lqgo/<id>/prediction``), decoded, with the
    wall time (time.monotonic) each came in, as another vehicle's companion hears it."""

    def __init__(self, h: FlightHarness):
        self.heard: list[tuple[float, SharedPrediction]] = []
        key = prediction_key(h.mission.vehicle)
        self._sub = h.session.declare_subscriber(
            key,
            lambda s: self.heard.append((time.monotonic(), SharedPrediction.from_json(s.payload.to_bytes()))),
        )

    def since(self, wall: float) -> list[SharedPrediction]:
        return [p for w, p in list(self.heard) if w > wall]


def _speed(h: FlightHarness, t0: float, t1: float) -> float:
    """Mean true horizontal speed between vehicle times t0 and t1 (m/s)."""
    t = np.array(h.truth.times_s)
    p = np.array(h.truth.positions_m)
    k = (t >= t0) & (t <= t1)
    return float(np.linalg.norm(p[k][-1, :2] - p[k][0, :2]) / (t[k][-1] - t[k][0]))


# ---------------------------------------------------------------------------------------------
def test_camera_drop_half_second_coasts_on_imu_covariance_grows(tmp_path):
    with _harness(tmp_path) as h, GroundStation(("127.0.0.1", h.vehicle_port)) as gs:
        tel = Telemetry(h)
        assert h.upload(h.data)["accepted"]
        _wait(lambda: _truth_x(h) < 6.6, 60, "the vehicle past the first window", h)
        t_off = h.truth.times_s[-1]
        before_us = gs.camera_us[-1]
        gs.camera(False)
        gs.wait_vehicle_time(0.5)
        # the camera back with the lock-step vehicle's time held: the companion stopped, no frame is
        # answered, so the command's round trip (0.67 s of vehicle time once, on a loaded machine)
        # adds nothing to the drop
        h.companion.send_signal(signal.SIGSTOP)
        try:
            gs.camera(True)
        finally:
            h.companion.send_signal(signal.SIGCONT)
        t_on = h.truth.times_s[-1]
        assert h.wait_for_goal(timeout_s=60)
    s = h.summary({"accepted": True})
    gap_s = gs.camera_gap_s(before_us)
    assert 0.45 <= gap_s <= 0.7, gap_s  # ~0.5 s of vehicle time without a camera frame (+ command latency)
    cov = [(x["time"], x["cov_trace"]) for x in tel.samples]
    cov_before = max(c for t, c in cov if t_off - 1.0 <= t <= t_off)
    cov_during = max(c for t, c in cov if t_off <= t <= t_on + 0.05)
    # The EKF coasts on the IMU and P grows (at 1x noise from ~1 to ~2 cm position std in 0.5 s:
    # too little to change the LQG-Obstacle's choice much, so the vehicle does not visibly slow).
    assert cov_during > 2 * cov_before, (cov_before, cov_during)
    _report(
        "camera 0.5 s",
        gap_s=gap_s,
        cov_trace_before=cov_before,
        cov_trace_during=cov_during,
        time_to_goal_s=s["time_to_goal_s"],
        min_clearance_m=s["min_clearance_m"],
        collisions=s["collisions"],
    )
    assert s["min_clearance_m"] > 0.05, s
    assert s["collisions"] == 0 and s["goal_reached"], s
    assert s["vehicle_failsafes"] == 0 and s["failsafes"] == 0, s  # below both timeouts: no failsafe
    assert "camera_restored" not in s["events"]  # never reached HOLDING
    assert all(x["phase"] != "holding" for x in tel.samples)


@dataclass
class CameraLossFlight:
    """What the camera-loss flight measured (one flight for the two tests below)."""

    event: dict
    hb_modes: set
    landed_at: np.ndarray
    landed_time: float
    t_off: float
    holding_seen: bool
    in_failsafe: list
    parked: list
    refined: SharedPrediction | None
    reply: dict | None
    goal_again: bool
    summary: dict
    failsafe_events: list


@pytest.fixture(scope="module")
def camera_loss_flight(tmp_path_factory) -> CameraLossFlight:
    """3-Window's vehicle loses its camera past the first window: the companion holds, descends and
    disarms; on the floor it shares where it sits; the camera back, it places it again; then a
    new mission from there."""
    with (
        _harness(tmp_path_factory.mktemp("camera-loss")) as h,
        GroundStation(("127.0.0.1", h.vehicle_port)) as gs,
    ):
        tel, shared = Telemetry(h), Predictions(h)
        assert h.upload(h.data)["accepted"]
        _wait(lambda: _truth_x(h) < 6.6, 60, "the vehicle past the first window", h)
        t_off, off_wall = h.truth.times_s[-1], time.monotonic()
        gs.camera(False)
        _wait(lambda: _events(h, "failsafe"), 20, "the companion's camera failsafe", h)
        event, failsafe_wall = _events(h, "failsafe")[0], time.monotonic()
        _wait(lambda: gs.disarmed_since(off_wall), 30, "the vehicle disarmed", h)
        landed_at, landed_time = np.array(h.truth.positions_m[-1]), h.truth.times_s[-1]
        # on the floor, disarmed: the others still hear where it is (it stays there)
        disarmed_wall = time.monotonic()
        _wait(lambda: len(shared.since(disarmed_wall)) >= 10, 10, "the landed vehicle's shared position", h)
        in_failsafe, parked = shared.since(failsafe_wall), shared.since(disarmed_wall)
        hb_modes = {mode for _, armed, mode in gs.heartbeats if armed}
        # the camera back: the spot shared is the camera's fix of it now, surer than the touchdown's
        # (the landed vehicle's frames are answered at rest, so a lock-step vehicle's time runs)
        camera_wall = time.monotonic()
        gs.camera(True)
        touchdown_trace = np.trace(parked[0].cov_m2[0])

        def refined_spots() -> list[SharedPrediction]:
            return [p for p in shared.since(camera_wall) if np.trace(p.cov_m2[0]) < 0.25 * touchdown_trace]

        _wait(refined_spots, 10, "the landed vehicle's spot refined by the camera", h)
        refined = refined_spots()[-1]
        # a new mission after the camera is back: the companion re-arms and flies to the goal
        # from where it landed (next to the second wall, east of it), up and away from the wall: a
        # straight climb so close to it is not safe at p_bar, and the vehicle would rightly stay down
        below = landed_at[:2].round(2).tolist()
        reply = h.upload({**h.data, "path": [[*below, 0.0], [below[0] + 0.5, below[1], 1.0]]})
        goal_again = False
        if reply["accepted"]:
            with contextlib.suppress(AssertionError):
                _wait(lambda: len(_events(h, "goal_reached")) >= 1, 40, "the vehicle at its goal again", h)
                goal_again = True
        holding_seen = any(x["phase"] == "holding" for x in tel.samples)
    return CameraLossFlight(
        event=event,
        hb_modes=hb_modes,
        landed_at=landed_at,
        landed_time=landed_time,
        t_off=t_off,
        holding_seen=holding_seen,
        in_failsafe=in_failsafe,
        parked=parked,
        refined=refined,
        reply=reply,
        goal_again=goal_again,
        summary=h.summary({"accepted": True}),
        failsafe_events=_events(h, "failsafe"),
    )


def test_camera_lost_holds_then_descends_and_disarms(camera_loss_flight):
    f = camera_loss_flight
    descend = f.failsafe_events[1]
    _report(
        "camera lost",
        failsafe_after_s=f.event["after_s"],
        hold_at_m=f.event["position_m"],
        descend_from_m=descend.get("from_m"),
        landed_at_m=f.landed_at,
        disarmed_vehicle_time_s=f.landed_time - f.t_off,
        parked_sigma_m=[np.sqrt(np.linalg.eigvalsh(p.cov_m2[0])[-1]) for p in (f.parked[0], f.refined)],
        parked_error_m=[np.linalg.norm(p.position_m - f.landed_at) for p in (f.parked[0], f.refined)],
        min_clearance_m=f.summary["min_clearance_m"],
        collisions=f.summary["collisions"],
        vehicle_failsafes=f.summary["vehicle_failsafes"],
    )
    assert f.event["reason"] == "camera lost" and 1.0 <= f.event["after_s"] <= 1.1, f.event
    assert AUTO_LAND not in f.hb_modes  # landed by the companion, in OFFBOARD: the vehicle's failsafe idle
    assert f.summary["vehicle_failsafes"] == 0, f.summary
    assert f.landed_at[2] < 0.05
    assert f.holding_seen
    # the failsafe's flight shared as it went, its covariance growing as the EKF coasts on the IMU
    flying = [p for p in f.in_failsafe if len(p.times_s) > 1]
    assert len(flying) > 30, len(flying)
    assert np.trace(flying[-1].cov_m2[0]) > 4 * np.trace(flying[0].cov_m2[0]), (
        flying[0].cov_m2[0],
        flying[-1].cov_m2[0],
    )
    # landed: one point, where it touched down, as sure as the estimate was then (truth within 3 sigma)
    parked, refined = f.parked, f.refined
    assert all(len(p.times_s) == 1 and p.still for p in parked)
    assert all(np.array_equal(p.mean_m, parked[0].mean_m) for p in parked)  # the same place, stamped anew
    assert parked[-1].time_s > parked[0].time_s
    for spot in (parked[0], refined):
        sigma_m = np.sqrt(np.linalg.eigvalsh(spot.cov_m2[0])[-1])
        assert np.linalg.norm(spot.position_m - f.landed_at) < 3 * sigma_m + 0.02, (spot, f.landed_at)
    assert len(refined.times_s) == 1 and refined.still
    actions = [e.get("action") for e in f.failsafe_events]
    assert actions[:3] == ["hold, then descend", "descend", "landed and disarmed"], actions


def test_camera_lost_flight_is_clean_and_flies_again(camera_loss_flight):
    f = camera_loss_flight
    assert f.summary["collisions"] == 0, f.summary
    assert f.reply["accepted"], (f.reply, f.landed_at)
    assert f.goal_again
    assert f.summary["events"].count("armed") == 2, f.summary["events"]  # re-armed for the new mission only


def test_a_landed_vehicle_armed_by_someone_else_is_no_longer_shared_as_parked(tmp_path):
    """After the camera failsafe landed it, the vehicle is shared where it touched down; once a
    ground station arms it (a pilot may fly it off), the companion stops, and does not start again
    when it is disarmed: that spot is no longer known to be where it is."""
    with _harness(tmp_path) as h, GroundStation(("127.0.0.1", h.vehicle_port)) as gs:
        shared = Predictions(h)
        assert h.upload(h.data)["accepted"]
        _wait(
            lambda: h.truth.positions_m and h.truth.positions_m[-1][2] > 0.8, 60, "the vehicle in the air", h
        )
        off_wall = time.monotonic()
        gs.camera(False)
        _wait(lambda: gs.disarmed_since(off_wall), 40, "the failsafe's landing", h)
        disarmed_wall = time.monotonic()
        _wait(lambda: len(shared.since(disarmed_wall)) >= 5, 10, "the landed vehicle's shared position", h)
        mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert (
            gs.command(mavlink2.MAV_CMD_DO_SET_MODE, mode, 1, 0).result == mavlink2.MAV_RESULT_ACCEPTED
        )  # MANUAL
        assert gs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink2.MAV_RESULT_ACCEPTED
        armed_wall = time.monotonic()
        _wait(
            lambda: sum(a for w, a, _ in gs.heartbeats if w > armed_wall) >= 3,
            10,
            "three armed HEARTBEATs",
            h,
        )
        assert gs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == mavlink2.MAV_RESULT_ACCEPTED
        quiet_from = time.monotonic()
        _wait(lambda: sum(not a for w, a, _ in gs.heartbeats if w > quiet_from) >= 3, 10, "disarmed again", h)
        # from a HEARTBEAT's period after the arm: the companion knows by then
        heard_armed = shared.since(armed_wall + 1.5)
    assert all(len(p.times_s) == 1 for p in shared.since(disarmed_wall)), "parked shares only, on the floor"
    assert heard_armed == [], f"{len(heard_armed)} parked shares after someone else armed the vehicle"


def _kill_companion_and_land(h: FlightHarness, gs: GroundStation) -> tuple[float, np.ndarray, float]:
    """SIGKILL the companion; wait for the vehicle's AUTO.LAND and disarm.

    Returns (killed at, landed at, landed time)."""
    h.companion.send_signal(signal.SIGKILL)
    h.companion.wait(5)
    killed_at, killed_wall = h.truth.times_s[-1], time.monotonic()
    _wait(
        lambda: any(m == AUTO_LAND and a for w, a, m in gs.heartbeats if w > killed_wall), 20, "AUTO.LAND", h
    )
    _wait(lambda: gs.disarmed_since(killed_wall), 30, "the vehicle disarmed", h)
    return killed_at, np.array(h.truth.positions_m[-1]), h.truth.times_s[-1]


def test_a_ground_station_beside_the_companion_each_sees_only_its_own_acks(tmp_path):
    """Two peers on the vehicle, as behind mavlink-router: while the companion arms and flies, a
    ground station is refused a disarm in the air, three times. Every COMMAND_ACK goes to both;
    each peer takes only those addressed to it: the companion's flight goes on, untroubled by
    the ground station's refusals of the very command it uses to arm."""
    with _harness(tmp_path) as h, GroundStation(("127.0.0.1", h.vehicle_port)) as gs:
        assert h.upload(h.data)["accepted"]
        _wait(lambda: (h.progress.state.get("position_m") or [0, 0, 0])[2] > 0.5, 30, "the climb", h)
        refused = [gs.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) for _ in range(3)]
        assert h.wait_for_goal(60)
    summary = h.summary({"accepted": True})
    assert summary["goal_reached"] and summary["collisions"] == 0 and summary["vehicle_failsafes"] == 0
    assert all(ack.result == mavlink2.MAV_RESULT_DENIED for ack in refused)
    theirs = {(a.command, a.target_system, a.target_component, a.result) for a in gs.foreign_acks}
    accepted = mavlink2.MAV_RESULT_ACCEPTED
    assert {
        (mavlink2.MAV_CMD_DO_SET_MODE, 1, 191, accepted),
        (mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, 191, accepted),
    } <= theirs
    assert "command_failed" not in summary["events"]


def test_companion_killed_vehicle_lands_and_new_companion_waits_for_a_mission(tmp_path):
    # --lockstep-wait 0.02: a dead companion answers no frame; silent for SILENT_S it is given up, and
    # 20 ms of wall per frame from there keeps the test short (a live one, however slow, is waited for)
    with (
        _harness(tmp_path, sim_args=("--lockstep-wait", "0.02")) as h,
        GroundStation(("127.0.0.1", h.vehicle_port)) as gs,
    ):
        assert h.upload(h.data)["accepted"]
        # Killed while hovering at the goal, 1.3 m up: the simulated AUTO.LAND levels and descends
        # and brakes: killing it at speed is the next test's story.
        _wait(lambda: _events(h, "goal_reached"), 60, "the goal", h)
        killed_at, landed_at, landed_time = _kill_companion_and_land(h, gs)
        # A new companion: it connects and stays idle; the vehicle stays disarmed until a new mission
        h.restart_companion()
        _reconnect(h)
        _wait(
            lambda: h.progress.state.get("phase") == "idle" and h.progress.state.get("time", 0) > landed_time,
            20,
            "the new companion's telemetry",
            h,
        )
        t_idle = time.monotonic()
        time.sleep(1.0)
        assert not any(a for w, a, _ in gs.heartbeats if w > t_idle - 1.0), "armed without a mission"
        assert h.progress.state["phase"] == "idle"
        back = [[*h.mission.goal[:2].tolist(), 0.0]] + h.data["path"][1:][::-1]  # 3-Window back, from floor
        reply = h.upload({**h.data, "name": "3-window-back", "path": back})
        assert reply["accepted"], reply
        _wait(lambda: len(_events(h, "goal_reached")) >= 2, 40, "the second companion's goal", h)
        at_goal = _truth_at(h, _events(h, "goal_reached")[1]["vehicle_time_s"])
    sim = _sim_summary(h)
    _report(
        "companion killed",
        landed_after_s=landed_time - killed_at,
        landed_at_m=landed_at,
        drift_m=np.linalg.norm(landed_at[:2] - h.mission.goal[:2]),
        vehicle_failsafes=sim["failsafes"],
        collisions=sim["collisions"],
        min_clearance_m=sim["min_clearance_m"],
        back_at_m=at_goal,
    )
    assert sim["failsafes"] == 1 and sim["collisions"] == 0, sim
    assert landed_at[2] < 0.05 and np.linalg.norm(landed_at[:2] - h.mission.goal[:2]) < 0.5, landed_at
    assert landed_time - killed_at < 8.0  # 0.5 s loss timeout + 1.3 m at 0.5 m/s + land detection
    assert np.linalg.norm(at_goal - back[-1]) < 0.3, at_goal  # flown back by the new companion
    # the new companion armed only after its mission was accepted (the mission's events, in order;
    # an "autopilot" event comes when a companion first hears the vehicle, before or after the
    # monitor's subscription)
    lifecycle = {"mission_accepted", "armed", "goal_reached"}
    events = [e["event"] for e in h.progress.events if e["event"] in lifecycle]
    assert events == ["mission_accepted", "armed", "goal_reached"] * 2
    assert h.companions[0].returncode == -signal.SIGKILL


def test_companion_killed_at_speed_vehicle_failsafe_avoids_walls(tmp_path):
    with (
        _harness(tmp_path, sim_args=("--lockstep-wait", "0.02")) as h,
        GroundStation(("127.0.0.1", h.vehicle_port)) as gs,
    ):
        assert h.upload(h.data)["accepted"]
        _wait(lambda: _truth_x(h) < 8.7, 60, "the vehicle on its way to the first window", h)
        killed_at, landed_at, landed_time = _kill_companion_and_land(h, gs)
    sim, summary = _sim_summary(h), h.summary({"accepted": True})
    assert not summary["goal_reached"]
    assert summary["why_not_reached"].startswith("the companion stopped early (exit -9)"), summary
    _report(
        "companion killed at speed",
        landed_at_m=landed_at,
        landed_after_s=landed_time - killed_at,
        collisions=sim["collisions"],
        collision_events=sim["collision_events"],
        min_clearance_m=sim["min_clearance_m"],
    )
    assert sim["collisions"] == 0


def _reconnect(h: FlightHarness) -> None:
    """Close the harness's Zenoh client session and open a new one, with the same subscriptions."""
    h.disconnect_zenoh()
    h.connect_zenoh()


def test_packet_loss_and_jitter_3window_completes(tmp_path):
    proxies: list[UdpFaultProxy] = []

    def relay(vehicle):
        proxies.append(UdpFaultProxy(vehicle, loss=0.10, jitter_s=0.050, seed=6).__enter__())
        return proxies[0].port

    try:
        # a lost setpoint stalls a lock-step vehicle until it repeats the frame (0.25 s of wall
        # time) and the companion answers it again: no frame is stepped unanswered, so the flight
        # is the same on a loaded machine; the goal's wall-time limit is a give-up
        with _harness(tmp_path, proxy=relay) as h:
            assert h.upload(h.data)["accepted"]
            assert h.wait_for_goal(timeout_s=300)
        s, clock = h.summary({"accepted": True}), _sim_summary(h)["clock"]
        again = json.loads((h.run_dir / "companion-summary.json").read_text())["frames_answered_again"]
    finally:
        for p in proxies:
            p.__exit__()
    c = proxies[0].counters
    _report(
        "loss 10% + jitter 50 ms",
        proxy=vars(c),
        sim_time_s=s["sim_time_s"],
        wall_time_s=s["wall_time_s"],
        time_to_goal_s=s["time_to_goal_s"],
        min_clearance_m=s["min_clearance_m"],
        collisions=s["collisions"],
        companion_failsafes=s["failsafes"],
        frames_resent=clock["frames_resent"],
        frames_answered_again=again,
    )
    assert c.dropped > 0.07 * (c.forwarded + c.dropped) and c.reordered > 50, c
    # every lost answer recovered by a repeat and an answer again, none by stepping on without one
    assert clock["frames_resent"] > 0 and again > 0 and clock["frames_waited_out"] <= 1, (clock, again)
    assert s["collisions"] == 0 and s["goal_reached"] and s["vehicle_failsafes"] == 0, s
    assert s["min_clearance_m"] > 0.0


def _setpoints_answer_newest_frame(tlog) -> tuple[int, int]:
    """(setpoints, violations): each SET_ATTITUDE_TARGET sent must carry the time of the newest
    camera frame received before it (or, for a frame without a camera message, its IMU time)."""
    log = mavutil.mavlink_connection(str(tlog), robust_parsing=True)
    newest_cam = newest_imu = -1
    sent = bad = 0
    while (m := log.recv_match()) is not None:
        kind = m.get_type()
        if kind == "LANDING_TARGET":
            newest_cam = -(-m.time_usec // 1000)
        elif kind == "HIGHRES_IMU":
            newest_imu = -(-m.time_usec // 1000)
        elif kind == "SET_ATTITUDE_TARGET":
            sent += 1
            bad += m.time_boot_ms not in (newest_cam, newest_imu)
    return sent, bad


def test_cpu_starvation_skips_and_counts_never_sends_stale(tmp_path):
    with _harness(tmp_path, lockstep=False) as h:
        tel = Telemetry(h)
        assert h.upload(h.data)["accepted"]
        _wait(lambda: h.progress.state.get("phase") == "flying" and _truth_x(h) < 8.6, 30, "flying", h)
        for _ in range(6):
            h.companion.send_signal(signal.SIGSTOP)
            time.sleep(0.15)
            h.companion.send_signal(signal.SIGCONT)
            time.sleep(0.5)
        assert h.wait_for_goal(timeout_s=40)
    s = h.summary({"accepted": True})
    comp = json.loads((h.run_dir / "companion-summary.json").read_text())
    assert comp["skipped_frames"] >= 6 * 3, comp  # ~4 frames queue up in each 150 ms stop
    assert max(x["skipped_frames"] for x in tel.samples) >= 6 * 3  # and telemetry reports them
    sent, bad = _setpoints_answer_newest_frame(h.run_dir / "flight.tlog")
    _report(
        "cpu starvation",
        skipped_frames=comp["skipped_frames"],
        overruns=comp["overruns"],
        cycle_ms_p99=comp["cycle_ms_p99"],
        setpoints=sent,
        stale_setpoints=bad,
        collisions=s["collisions"],
        min_clearance_m=s["min_clearance_m"],
        vehicle_failsafes=s["vehicle_failsafes"],
    )
    assert sent > 200 and bad == 0, (sent, bad)
    assert s["collisions"] == 0 and s["goal_reached"] and s["vehicle_failsafes"] == 0, s


def test_zenoh_client_gone_and_back_flight_continues(tmp_path):
    with _harness(tmp_path) as h:
        reply = h.upload(h.data)
        assert reply["accepted"]
        _wait(lambda: _truth_x(h) < 8.8, 60, "flying", h)
        h.disconnect_zenoh()  # the ground station's Zenoh peer is gone
        gone_at = h.truth.times_s[-1]
        _wait(lambda: h.truth.times_s[-1] > gone_at + 1.0, 20, "the flight going on", h)
        h.progress.state = {}
        h.connect_zenoh()
        _wait(lambda: h.progress.state.get("time", 0) > gone_at + 1.0, 20, "telemetry on the new session", h)
        assert h.progress.state["mission_id"] == reply["mission_id"]
        resumed_at = h.progress.state["time"]
        # the goal_reached event may fall in the gap (events are not stored); the state says it too
        _wait(lambda: h.progress.state.get("goal_reached"), 60, "the goal (telemetry on the new session)", h)
        final_m = _truth_at(h, h.progress.state["time"])
    s = h.summary(reply)
    miss_m = float(np.linalg.norm(final_m - h.mission.goal))
    _report(
        "zenoh client gone",
        telemetry_resumed_at_s=resumed_at,
        gone_at_s=gone_at,
        collisions=s["collisions"],
        time_to_goal_s=s["time_to_goal_s"],
        true_distance_to_goal_m=miss_m,
    )
    assert s["collisions"] == 0 and s["vehicle_failsafes"] == 0 and s["time_to_goal_s"] is not None, s
    assert miss_m < h.mission.goal_tolerance_m, final_m  # flown to the goal, judged on truth
