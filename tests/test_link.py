"""The companion's MAVLink link against a tiny fake vehicle: real UDP datagrams on 127.0.0.1.

The fake vehicle is a pymavlink encoder per source (autopilot sys 1 comp 1, camera sys 1 comp 100,
and the ones the companion must ignore) behind one real UDP socket on a free port; a thread
streams frames (ATTITUDE, HIGHRES_IMU x2, LANDING_TARGET), answers COMMAND_LONG and TIMESYNC,
and records what the companion sent.
"""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from commanding import poll_for_result, result_of
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion import link as L
from companion.mavlink.autopilots import PX4
from companion.mavlink.ids import px4_mode_name
from companion.models.quadrotor import CAMERA_COMPONENTS, IMU_COMPONENTS

# The known vehicle state of every streamed frame (wire frames: NED / FRD).
ROLL, PITCH, YAW = 0.1, -0.2, 0.7
RATES_FRD = (0.05, -0.1, 0.3)
ACCEL_FRD = (0.3, -0.4, -9.7)
MAG_FRD = (0.2, 0.05, 0.43)
GYRO_FRD = (0.01, 0.02, -0.03)
ALTITUDE_M = 1.25
B = (0.25, -0.4)
RHO_RAD = 0.0125
CAMERA_PERIOD_S = 0.01  # the fake camera's frame period: faster than 30 Hz, so tests stay short


class _Sink:
    """pymavlink's file: collects one packed frame."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


class FakeVehicle:
    def __init__(
        self, ack_results: tuple[int, ...] = (mavlink2.MAV_RESULT_ACCEPTED,), answer_commands: bool = True
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.port = self.sock.getsockname()[1]
        self.ack_results, self.answer_commands = ack_results, answer_commands  # COMMAND_ACKs per command
        self.sink = _Sink()
        self.autopilot = self._encoder(1, 1)
        self.camera = self._encoder(1, 100)
        self.received: list[mavlink2.MAVLink_message] = []
        self.extra: list[bytes] = []  # raw datagrams to send once, before the next frame
        self.camera_on = True  # False: frames without their LANDING_TARGET (the camera lost)
        self.peer: tuple[str, int] | None = None
        self.frame = 0
        self._stop = threading.Event()
        self._parser = mavlink2.MAVLink(None)
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _encoder(self, system: int, component: int) -> mavlink2.MAVLink:
        return mavlink2.MAVLink(self.sink, srcSystem=system, srcComponent=component)

    def pack(self, mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message) -> bytes:
        mav.send(msg)
        return self.sink.frames.pop()

    def __enter__(self) -> FakeVehicle:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()

    def _run(self) -> None:
        next_frame = time.monotonic()
        while not self._stop.is_set():
            try:
                data, self.peer = self.sock.recvfrom(65535)
                for msg in self._parser.parse_buffer(data) or []:
                    self.received.append(msg)
                    self._answer(msg)
            except socket.timeout:
                pass
            if self.peer is not None and time.monotonic() >= next_frame:
                next_frame += CAMERA_PERIOD_S
                self._stream_frame()

    def _answer(self, msg: mavlink2.MAVLink_message) -> None:
        if msg.get_type() == "COMMAND_LONG" and self.answer_commands:
            for result in self.ack_results:
                self._send(
                    self.autopilot.command_ack_encode(
                        msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
        elif msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
            self._send(self.autopilot.timesync_encode(time.monotonic_ns() + 2_000_000_000, msg.ts1))

    def _send(self, msg: mavlink2.MAVLink_message, mav: mavlink2.MAVLink | None = None) -> None:
        self.sock.sendto(self.pack(mav or self.autopilot, msg), self.peer)

    def _stream_frame(self) -> None:
        while self.extra:
            self.sock.sendto(self.extra.pop(0), self.peer)
        t_us = 1_000_000 + self.frame * 33_333
        self.frame += 1
        ap = self.autopilot
        base_mode = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        self._send(
            ap.heartbeat_encode(
                mavlink2.MAV_TYPE_QUADROTOR,
                mavlink2.MAV_AUTOPILOT_PX4,
                base_mode,
                6 << 16,
                mavlink2.MAV_STATE_ACTIVE,
            )
        )
        self._send(ap.attitude_encode(t_us // 1000, ROLL, PITCH, YAW, *RATES_FRD))
        for dt_us in (-16_667, 0):
            self._send(
                ap.highres_imu_encode(
                    t_us + dt_us, *ACCEL_FRD, *GYRO_FRD, *MAG_FRD, 0.0, 0.0, ALTITUDE_M, 20.0, 0x1FFF
                )
            )
        if not self.camera_on:
            return
        self._send(
            self.camera.landing_target_encode(
                t_us,
                0,
                mavlink2.MAV_FRAME_LOCAL_NED,
                math.atan(B[0]),
                math.atan(B[1]),
                0.0,
                2 * RHO_RAD,
                2 * RHO_RAD,
            ),
            self.camera,
        )

    def received_of(self, kind: str) -> list[mavlink2.MAVLink_message]:
        return [m for m in list(self.received) if m.get_type() == kind]


def _link(vehicle_port: int, **kw: object) -> L.VehicleLink:
    return L.VehicleLink(L.LinkConfig(vehicle_port=vehicle_port, **kw))


def _poll_until(link: L.VehicleLink, predicate, timeout_s: float = 2.0) -> list:
    items, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        items += link.poll(0.02)
        if predicate(items):
            return items
    raise AssertionError(f"condition not met within {timeout_s} s; got {len(items)} items")


def _camera_frame(vehicle: "FakeVehicle", time_usec: float, angle_rad: float = 0.1) -> bytes:
    """A LANDING_TARGET from the vehicle's camera component at ``time_usec``."""
    target = vehicle.camera.landing_target_encode(
        time_usec, 0, mavlink2.MAV_FRAME_LOCAL_NED, angle_rad, angle_rad, 0.0, 0.02, 0.02
    )
    return vehicle.pack(vehicle.camera, target)


def test_connect_succeeds_and_reports_the_streams() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        streams = link.connect(timeout_s=2.0)
        assert streams.status.armed and streams.status.mode == "OFFBOARD"
        assert link.status == streams.status
        hb = vehicle.received_of("HEARTBEAT")[0]
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
        assert hb.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER
        assert hb.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
        assert all(m.get_msgbuf()[0] == 0xFD for m in vehicle.received)  # MAVLink 2 framing


def test_connect_times_out_with_a_clear_message() -> None:
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    port = silent.getsockname()[1]
    with silent, _link(port) as link:
        start = time.monotonic()
        with pytest.raises(L.LinkTimeout, match=rf"HEARTBEAT.*udpout:127\.0\.0\.1:{port}.*nothing at all"):
            link.connect(timeout_s=0.3)
        assert time.monotonic() - start < 1.0
        assert silent.recv(1024)[0] == 0xFD  # the companion spoke first


def test_measurements_arrive_in_paper_frames() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        s = link.connect(timeout_s=2.0)
    R_expected = frames.attitude_ned_frd_to_enu_flu(frames.matrix_from_euler(ROLL, PITCH, YAW))
    np.testing.assert_allclose(s.attitude.R_enu_flu, R_expected)
    # Heading: NED yaw 0.7 from north clockwise is ENU pi/2 - 0.7 from east counter-clockwise.
    assert s.attitude.yaw_rad == pytest.approx(math.pi / 2 - YAW, abs=0.05)
    np.testing.assert_allclose(s.attitude.rates_flu_radps, [RATES_FRD[0], -RATES_FRD[1], -RATES_FRD[2]])
    np.testing.assert_allclose(s.imu.accel_flu_mps2, [ACCEL_FRD[0], -ACCEL_FRD[1], -ACCEL_FRD[2]], rtol=1e-6)
    np.testing.assert_allclose(s.imu.mag_flu_gauss, [MAG_FRD[0], -MAG_FRD[1], -MAG_FRD[2]], rtol=1e-6)
    np.testing.assert_allclose(s.imu.gyro_flu_radps, [GYRO_FRD[0], -GYRO_FRD[1], -GYRO_FRD[2]], rtol=1e-6)
    assert s.imu.altitude_m == pytest.approx(ALTITUDE_M)
    np.testing.assert_allclose(s.camera.b, B, rtol=1e-6)
    assert s.camera.rho_rad == pytest.approx(RHO_RAD)
    assert s.camera.time_usec % 33_333 == 1_000_000 % 33_333
    assert s.camera.time_boot_ms * 1000 >= s.camera.time_usec > (s.camera.time_boot_ms - 1) * 1000
    z, idx = s.camera.observation()
    np.testing.assert_array_equal(idx, CAMERA_COMPONENTS)
    np.testing.assert_allclose(z, [*B, RHO_RAD], rtol=1e-6)
    z, idx = s.imu.observation()
    np.testing.assert_array_equal(idx, IMU_COMPONENTS)
    assert z[-1] == pytest.approx(ALTITUDE_M) and z.shape == (10,)


def test_frame_order_imu_before_camera() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        items = _poll_until(link, lambda it: sum(isinstance(i, L.CameraMeasurement) for i in it) >= 3)
    kinds = [type(i) for i in items if isinstance(i, (L.ImuMeasurement, L.CameraMeasurement))]
    cam = kinds.index(L.CameraMeasurement, kinds.index(L.CameraMeasurement) + 1)  # a whole frame before it
    assert kinds[cam - 2 : cam] == [L.ImuMeasurement, L.ImuMeasurement]


def test_setpoint_on_the_wire() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        link.send_setpoint(np.array([0.1, -0.2, 0.3]), 0.55, time_boot_ms=1234)
        u_paper = np.array([0.4, 0.5, -0.6, 4.9])  # w* FLU, phi* N
        link.send_input(u_paper, time_boot_ms=1267, max_thrust_n=9.8)
        _poll_until(link, lambda _: len(vehicle.received_of("SET_ATTITUDE_TARGET")) >= 2)
        first, second = vehicle.received_of("SET_ATTITUDE_TARGET")[:2]
        with pytest.raises(ValueError, match="thrust in 0..1"):
            link.send_setpoint(np.zeros(3), math.nan, 0)
    assert (first.target_system, first.target_component, first.type_mask) == (1, 1, 128)
    assert (first.get_srcSystem(), first.get_srcComponent(), first.time_boot_ms) == (1, 191, 1234)
    np.testing.assert_allclose(
        [first.body_roll_rate, first.body_pitch_rate, first.body_yaw_rate], [0.1, -0.2, 0.3], rtol=1e-6
    )
    assert first.thrust == pytest.approx(0.55)
    np.testing.assert_allclose(
        [second.body_roll_rate, second.body_pitch_rate, second.body_yaw_rate], [0.4, -0.5, 0.6], rtol=1e-6
    )
    assert second.thrust == pytest.approx(0.5) and second.time_boot_ms == 1267


def test_arm_and_offboard_end_in_accepted_results_the_other_items_kept() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        time.sleep(5 * CAMERA_PERIOD_S)  # frames queue up in the socket ahead of the ACK
        arm, seen = result_of(link, *L.ARM_COMMAND)
        assert arm == L.CommandResult(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_RESULT_ACCEPTED)
        assert any(isinstance(i, L.CameraMeasurement) for i in seen)  # delivered beside the result
        mode, _ = result_of(link, *PX4.rate_mode_command)
        assert mode == L.CommandResult(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_RESULT_ACCEPTED)
        assert result_of(link, *L.DISARM_COMMAND)[0].accepted
    arm_cmd, mode_cmd, disarm_cmd = vehicle.received_of("COMMAND_LONG")[:3]
    assert (arm_cmd.command, arm_cmd.param1) == (400, 1.0)
    assert (arm_cmd.target_system, arm_cmd.target_component) == (1, 1)
    assert (mode_cmd.command, mode_cmd.param1, mode_cmd.param2) == (176, 1.0, 6.0)
    assert (disarm_cmd.command, disarm_cmd.param1) == (400, 0.0)


REFUSALS = [
    mavlink2.MAV_RESULT_DENIED,
    mavlink2.MAV_RESULT_TEMPORARILY_REJECTED,
    mavlink2.MAV_RESULT_FAILED,
    mavlink2.MAV_RESULT_UNSUPPORTED,
]


@pytest.mark.parametrize("result", REFUSALS, ids=lambda r: mavlink2.enums["MAV_RESULT"][r].name)
def test_a_refused_command_ends_in_a_result_naming_the_command_and_the_result(result: int) -> None:
    name = mavlink2.enums["MAV_RESULT"][result].name
    with FakeVehicle(ack_results=(result,)) as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        for command in (L.ARM_COMMAND, PX4.rate_mode_command, L.DISARM_COMMAND):
            refused, _ = result_of(link, *command)
            assert refused == L.CommandResult(int(command[0]), result) and not refused.accepted
            assert refused.describe() == f"{mavlink2.enums['MAV_CMD'][int(command[0])].name}: {name}"
    assert [m.confirmation for m in vehicle.received_of("COMMAND_LONG")] == [0, 0, 0]  # an answer: no retry


def test_in_progress_is_not_an_answer_the_final_ack_is() -> None:
    in_progress = mavlink2.MAV_RESULT_IN_PROGRESS
    with (
        FakeVehicle(ack_results=(in_progress, mavlink2.MAV_RESULT_ACCEPTED)) as vehicle,
        _link(vehicle.port) as link,
    ):
        link.connect(timeout_s=2.0)
        assert result_of(link, *L.ARM_COMMAND)[0].accepted
        vehicle.ack_results = (in_progress, mavlink2.MAV_RESULT_DENIED)
        refused, _ = result_of(link, *L.DISARM_COMMAND)
        assert refused.describe() == "MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_DENIED"
    assert [m.confirmation for m in vehicle.received_of("COMMAND_LONG")] == [0, 0]  # no resend: in progress


def test_a_command_started_without_waiting_ends_in_a_result_poll_delivers() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        start = time.perf_counter()
        link.start_command(*L.ARM_COMMAND)
        assert time.perf_counter() - start < 0.01  # sent, not awaited
        result, _ = poll_for_result(link)
        assert result == L.CommandResult(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, mavlink2.MAV_RESULT_ACCEPTED)
        assert result.accepted
        vehicle.ack_results = (mavlink2.MAV_RESULT_IN_PROGRESS, mavlink2.MAV_RESULT_DENIED)
        link.start_command(*PX4.rate_mode_command)
        refused, _ = poll_for_result(link)
        assert not refused.accepted and refused.describe() == "MAV_CMD_DO_SET_MODE: MAV_RESULT_DENIED"


def test_a_command_started_without_an_answer_is_resent_then_ends_without_a_result() -> None:
    with (
        FakeVehicle(answer_commands=False) as vehicle,
        _link(vehicle.port, command_timeout_s=0.1, command_retries=2) as link,
    ):
        link.connect(timeout_s=2.0)
        link.start_command(*L.DISARM_COMMAND)
        result, _ = poll_for_result(link)
        assert result == L.CommandResult(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, None)
        assert result.describe() == "no COMMAND_ACK for MAV_CMD_COMPONENT_ARM_DISARM"
    assert [m.confirmation for m in vehicle.received_of("COMMAND_LONG")] == [0, 1, 2]


def test_garbage_and_non_finite_fields_are_counted_and_ignored() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        future_us = 1_000_000 + (vehicle.frame + 30) * 33_333  # 1 s ahead of the stream: not stale, no jump
        good = _camera_frame(vehicle, future_us, 0.1)
        bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
        nan_imu = vehicle.pack(
            vehicle.autopilot,
            vehicle.autopilot.highres_imu_encode(7, math.nan, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1.0, 20.0, 0),
        )
        inf_camera = vehicle.pack(
            vehicle.camera,
            vehicle.camera.landing_target_encode(
                9, 0, mavlink2.MAV_FRAME_LOCAL_NED, math.inf, 0.1, 0.0, 0.02, 0.02
            ),
        )
        vehicle.extra += [b"\x00garbage\x01\x02", bad_crc, good[:10], nan_imu, inf_camera, good]
        items = _poll_until(link, lambda it: any(getattr(i, "time_usec", None) == future_us for i in it))
    assert link.counters.malformed >= 3 and link.counters.non_finite == 2
    assert not any(getattr(i, "time_usec", None) in (7, 9) for i in items)
    assert all(np.all(np.isfinite(i.observation()[0])) for i in items if hasattr(i, "observation"))


def test_repeated_and_replayed_measurements_are_dropped() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        old = _camera_frame(vehicle, 1_000_000, 0.3)
        vehicle.extra += [old, old]
        items = _poll_until(link, lambda it: link.counters.stale >= 2)
    assert not any(isinstance(i, L.CameraMeasurement) and i.time_usec == 1_000_000 for i in items)


def test_other_systems_and_components_are_ignored() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        other_system = vehicle._encoder(2, 1)
        truth = vehicle._encoder(1, 42)  # a ground-truth monitor stream
        for mav in (other_system, truth):
            vehicle.extra.append(
                vehicle.pack(mav, mav.highres_imu_encode(11, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 99.0, 20.0, 0))
            )
            vehicle.extra.append(
                vehicle.pack(
                    mav,
                    mav.landing_target_encode(11, 0, mavlink2.MAV_FRAME_LOCAL_NED, 0.1, 0.1, 0.0, 0.02, 0.02),
                )
            )
            vehicle.extra.append(
                vehicle.pack(
                    mav,
                    mav.heartbeat_encode(
                        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 4 << 16, 0
                    ),
                )
            )
        ignored_before = link.counters.ignored
        items = _poll_until(link, lambda it: sum(isinstance(i, L.CameraMeasurement) for i in it) >= 3)
    assert link.counters.ignored - ignored_before >= 6
    assert not any(getattr(i, "time_usec", None) == 11 for i in items)
    assert all(s.mode == "OFFBOARD" for s in items if isinstance(s, L.VehicleStatus))


def test_timesync_estimates_the_clock_offset() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port, timesync_period_s=0.02) as link:
        link.connect(timeout_s=2.0)
        _poll_until(link, lambda _: link.clock_offset_s is not None)
    assert link.clock_offset_s == pytest.approx(2.0, abs=0.01)  # the fake vehicle runs 2 s ahead


def test_px4_mode_names() -> None:
    assert px4_mode_name(6 << 16) == "OFFBOARD"
    assert px4_mode_name((4 << 16) | (6 << 24)) == "AUTO.LAND"
    assert px4_mode_name(3 << 16) == "POSCTL"


@pytest.mark.slow
def test_tlog_is_readable_by_mavlogdump(tmp_path: Path) -> None:
    tlog = tmp_path / "link.tlog"
    with FakeVehicle() as vehicle, _link(vehicle.port, tlog_path=tlog) as link:
        streams = link.connect(timeout_s=2.0)
        link.send_setpoint(np.array([0.1, 0.0, 0.0]), 0.5, streams.camera.time_boot_ms)
        _poll_until(link, lambda _: bool(vehicle.received_of("SET_ATTITUDE_TARGET")))
    mavlogdump = Path(sys.executable).parent / "mavlogdump.py"
    types = "HEARTBEAT,SET_ATTITUDE_TARGET,LANDING_TARGET"
    out = subprocess.run(
        [sys.executable, str(mavlogdump), "--types", types, str(tlog)],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    ).stdout
    assert "SET_ATTITUDE_TARGET" in out and "LANDING_TARGET" in out
    assert f"HEARTBEAT {{type : {mavlink2.MAV_TYPE_ONBOARD_CONTROLLER}," in out  # our own, sent


def test_the_tlog_is_bounded_and_rotates_keeping_one_old_file(tmp_path: Path) -> None:
    from companion.link import Tlog

    path = tmp_path / "flight.tlog"
    log = Tlog(path, max_bytes=1000)
    for k in range(100):  # 100 records of 8 + 42 bytes: 5000 bytes in all
        log.write(bytes([k % 256]) * 42)
    log.close()
    old = path.with_name("flight.tlog.1")
    assert path.stat().st_size <= 1000 and old.stat().st_size == 1000  # 20 whole records each
    records = [old.read_bytes()[i : i + 50] for i in range(0, 1000, 50)]
    assert all(r[8:] == r[8:9] * 42 for r in records)  # whole records, none split across files
    assert path.read_bytes()[8] == (100 - path.stat().st_size // 50) % 256  # the newest ones


def test_one_frame_with_a_huge_timestamp_does_not_make_the_rest_stale() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        huge = _camera_frame(vehicle, 10**12, 0.1)
        vehicle.extra.append(huge)
        _poll_until(link, lambda _: link.counters.time_jump == 1)
        later = _poll_until(link, lambda items: sum(isinstance(i, L.CameraMeasurement) for i in items) >= 5)
        assert all(i.time_usec < 10**12 for i in later if isinstance(i, L.CameraMeasurement))
        assert link.counters.stale == 0 and link.counters.reboots == 0


def test_a_vehicle_reboot_restarts_the_stamps_and_is_reported() -> None:
    """The vehicle's time goes back (it rebooted): the link says so once three frames agree, and
    delivers the new clock's measurements instead of dropping them as stale for ever."""
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        _poll_until(link, lambda _: vehicle.frame > 60, timeout_s=5.0)  # 2 s of vehicle time
        vehicle.frame = 0  # back to t = 1 s
        items = _poll_until(link, lambda items: any(isinstance(i, L.VehicleReboot) for i in items))
        (reboot,) = [i for i in items if isinstance(i, L.VehicleReboot)]
        assert reboot.cause == "reboot" and reboot.time_usec < 1_200_000
        after = _poll_until(link, lambda items: sum(isinstance(i, L.ImuMeasurement) for i in items) >= 3)
        assert all(i.time_usec < 2_000_000 for i in after if isinstance(i, L.ImuMeasurement))  # the new clock
        assert link.counters.reboots == 1


@pytest.mark.slow
def test_a_camera_back_after_a_long_gap_is_on_time_not_a_clock_jump() -> None:
    """The IMU went on while the camera was off for 3 s: its next frame is 3 s after its last,
    but on the vehicle's clock; it is delivered, and nothing restarts."""
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        vehicle.camera_on = False
        _poll_until(link, lambda _: vehicle.frame > 100, timeout_s=6.0)  # 3 s of vehicle time
        vehicle.camera_on = True
        _poll_until(link, lambda items: any(isinstance(i, L.CameraMeasurement) for i in items))
        assert (link.counters.time_jump, link.counters.reboots, link.counters.stale) == (0, 0, 0)


def test_a_boot_heartbeat_after_an_active_one_is_a_reboot() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        boot = vehicle.autopilot.heartbeat_encode(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, mavlink2.MAV_STATE_BOOT
        )
        vehicle.extra.append(vehicle.pack(vehicle.autopilot, boot))
        items = _poll_until(link, lambda items: any(isinstance(i, L.VehicleReboot) for i in items))
        assert [i for i in items if isinstance(i, L.VehicleReboot)] == [L.VehicleReboot(0, "boot")]
        assert link.counters.reboots == 1


def test_only_the_vehicles_address_is_read() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(timeout_s=2.0)
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            frame = vehicle.pack(vehicle.autopilot, vehicle.autopilot.statustext_encode(2, b"spoofed"))
            other.sendto(frame, link.local_address)
            items = _poll_until(link, lambda _: link.counters.other_address == 1)
        finally:
            other.close()
        assert not any(isinstance(i, L.StatusText) for i in items)


@pytest.mark.slow
def test_the_companion_tells_the_ground_station_in_statustext_at_a_bounded_rate() -> None:
    with FakeVehicle() as vehicle, _link(vehicle.port) as link:
        link.connect(2.0)
        assert link.send_statustext(mavlink2.MAV_SEVERITY_WARNING, "lqgo failsafe: camera lost" + "x" * 60)
        assert not link.send_statustext(mavlink2.MAV_SEVERITY_INFO, "lqgo armed")  # within the rate
        link.state = mavlink2.MAV_STATE_CRITICAL
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and not any(m.get_type() == "STATUSTEXT" for m in vehicle.received):
            link.poll(0.05)
        texts = [m for m in vehicle.received if m.get_type() == "STATUSTEXT"]
        assert [(t.severity, t.text) for t in texts] == [(4, ("lqgo failsafe: camera lost" + "x" * 60)[:50])]
        assert texts[0].get_srcComponent() == 191 and link.counters.statustext_dropped == 1

        def critical() -> bool:  # the next HEARTBEAT (1 Hz) carries the state
            link.poll(0.05)
            return any(
                m.get_type() == "HEARTBEAT" and m.system_status == mavlink2.MAV_STATE_CRITICAL
                for m in vehicle.received
            )

        deadline = time.monotonic() + 5.0
        while not critical():
            assert time.monotonic() < deadline, "no HEARTBEAT with MAV_STATE_CRITICAL"
