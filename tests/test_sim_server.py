"""The simulated vehicle over a real UDP socket: streams, commands, flight, failsafe, robustness.

Each test runs its own server on a free port in a thread. Flights use lock-step and no noise,
so they are deterministic and run faster than real time.
"""

from __future__ import annotations

import contextlib
import math
import struct
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from companion.geometry import Box
from companion.mavlink.ids import CAMERA_COMPONENT_ID, TRUTH_COMPONENT_ID
from companion.models import quadrotor as quad
from mission.world import World
from sim_vehicle.client import Frame, SimClient
from sim_vehicle.config import ServerConfig
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.server import SimVehicleServer

PRM = quad.QuadrotorParams()
HOVER = PRM.hover_thrust_n / PRM.max_thrust_n  # normalized hover thrust (0.5)
OFFBOARD, AUTO, LAND = 6, 4, 6


@contextlib.contextmanager
def vehicle(
    world: World | None = None,
    lockstep: bool = True,
    wait_s: float = 0.05,
    noise: float = 0.0,
    autopilot: str = "px4",
):
    sim = QuadrotorSim(PRM, world, PhysicsConfig(noise_scale=noise, seed=1))
    config = ServerConfig(port=0, lockstep=lockstep, lockstep_wait_s=wait_s, autopilot=autopilot)
    server = SimVehicleServer(sim, config)
    stop = threading.Event()
    thread = threading.Thread(target=server.run, args=(stop,), daemon=True)
    thread.start()
    client = SimClient(server.address)
    try:
        yield server, client
    finally:
        stop.set()
        thread.join(5.0)
        client.close()
        server.close()
    assert not thread.is_alive()


def truth_altitude(frame: Frame) -> tuple[float, float]:
    """(height m, climb rate m/s) from the frame's ground-truth LOCAL_POSITION_NED."""
    pos = frame.of_type("LOCAL_POSITION_NED")[-1]
    return -pos.z, -pos.vz


def altitude_hold(target_m: float):
    """A PD on truth altitude, level: for tests only (the companion flies on estimates)."""

    def control(frame: Frame) -> tuple[tuple[float, float, float], float]:
        h, climb = truth_altitude(frame)
        return (0.0, 0.0, 0.0), float(np.clip(HOVER + 0.1 * (target_m - h) - 0.1 * climb, 0.0, 1.0))

    return control


def fly(client: SimClient, frames: int, control) -> list[Frame]:
    """Answer ``frames`` lock-step frames with control(frame) -> (rates FRD, thrust)."""
    flown = []
    for _ in range(frames):
        frame = client.next_frame()
        rates, thrust = control(frame)
        client.send_rates(frame.time_boot_ms, rates, thrust)
        flown.append(frame)
    return flown


def take_off(client: SimClient, height_m: float = 1.0, seconds: float = 6.0) -> list[Frame]:
    fly(client, 3, lambda f: ((0, 0, 0), 0.0))  # a live setpoint stream first, as PX4 requires
    assert client.set_mode(OFFBOARD).result == mavlink2.MAV_RESULT_ACCEPTED
    assert client.arm().result == mavlink2.MAV_RESULT_ACCEPTED
    return fly(client, round(seconds * 30), altitude_hold(height_m))


@pytest.mark.slow
def test_pymavlink_sees_a_px4_quadrotor_heartbeat():
    with vehicle(lockstep=False) as (server, _):
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{server.address[1]}", source_system=255)
        try:
            conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = conn.wait_heartbeat(timeout=5)
            assert hb is not None and hb.type == mavlink2.MAV_TYPE_QUADROTOR
            assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
            assert hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4 and conn.flightmode == "MANUAL"
            assert hb.get_header().mlen and conn.WIRE_PROTOCOL_VERSION == "2.0"
        finally:
            conn.close()


@pytest.mark.slow
def test_streams_at_their_rates_in_real_time():
    expected = {
        ("HEARTBEAT", 1): 1.0,
        ("SYS_STATUS", 1): 1.0,
        ("ATTITUDE", 1): 30.0,
        ("HIGHRES_IMU", 1): 60.0,
        ("LANDING_TARGET", CAMERA_COMPONENT_ID): 30.0,
        ("LOCAL_POSITION_NED", TRUTH_COMPONENT_ID): 30.0,
        ("NAMED_VALUE_INT", TRUTH_COMPONENT_ID): 1.0,
    }
    arrivals: dict[tuple[str, int], list[float]] = {k: [] for k in expected}
    with vehicle(lockstep=False) as (_, client):
        end = time.monotonic() + 4.5
        while (left := end - time.monotonic()) > 0:
            msg = client.receive(left)
            if msg is not None and (key := (msg.get_type(), msg.get_srcComponent())) in arrivals:
                arrivals[key].append(time.monotonic())
                assert key != ("LANDING_TARGET", 1)
    for key, rate_hz in expected.items():
        t = arrivals[key]
        assert len(t) >= 3, key
        measured = (len(t) - 1) / (t[-1] - t[0])
        assert measured == pytest.approx(rate_hz, rel=0.2), key


@pytest.mark.slow
def test_arm_disarm_and_offboard_needs_a_setpoint_stream():
    with vehicle() as (_, client):
        denied = client.set_mode(OFFBOARD)
        assert denied.result == mavlink2.MAV_RESULT_DENIED
        reason = client.wait(lambda m: m.get_type() == "STATUSTEXT" and "OFFBOARD" in m.text)
        assert "setpoint" in reason.text.lower() or "SET_ATTITUDE_TARGET" in reason.text
        assert client.arm().result == mavlink2.MAV_RESULT_ACCEPTED
        hb = client.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 3.0)
        assert hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        assert client.arm(False).result == mavlink2.MAV_RESULT_ACCEPTED
        assert client.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 3, 0).result == mavlink2.MAV_RESULT_DENIED
        assert client.command(mavlink2.MAV_CMD_NAV_TAKEOFF).result == mavlink2.MAV_RESULT_DENIED  # disarmed
        assert client.command(mavlink2.MAV_CMD_DO_REPOSITION).result == mavlink2.MAV_RESULT_UNSUPPORTED


@pytest.mark.slow
def test_hover_thrust_holds_altitude_for_10_s():
    with vehicle() as (_, client):
        take_off(client, 1.0, seconds=8.0)
        frames = fly(client, 300, lambda f: ((0, 0, 0), HOVER))
        heights = np.array([truth_altitude(f)[0] for f in frames])
        assert heights[0] == pytest.approx(1.0, abs=0.05)
        assert np.ptp(heights) < 0.05
        assert frames[-1].time_boot_ms - frames[0].time_boot_ms == pytest.approx(299 / 30 * 1000, abs=1)
        # still answering frames (a lock-step vehicle steps on after 50 ms of silence, and would fly
        # its offboard-loss failsafe), until a HEARTBEAT (1 Hz of wall time) comes with one
        beats: list = []
        deadline = time.monotonic() + 3.0
        while not beats and time.monotonic() < deadline:
            frame = fly(client, 1, lambda f: ((0, 0, 0), HOVER))[0]
            beats = [m for m in frame.of_type("HEARTBEAT") if m.get_srcComponent() == 1]
        assert beats, "no HEARTBEAT within 3 s"
        hb = beats[0]
        assert (
            hb.custom_mode >> 16
        ) & 0xFF == OFFBOARD and hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED


def test_rate_step_follows_the_first_order_response():
    step = (0.5, -0.3, 0.2)  # FRD rad/s
    with vehicle() as (_, client):
        take_off(client, 1.0, seconds=4.0)
        frames = fly(client, 6, lambda f: (step, HOVER))  # the step holds from the first answered frame
        frames.append(client.next_frame())
    start = frames[0].time_boot_ms
    attitudes = [a for f in frames[1:] for a in f.of_type("ATTITUDE")]
    assert len(attitudes) == 6
    for att in attitudes:
        t = round((att.time_boot_ms - start) / 1000.0 * 240) / 240  # back onto the 240 Hz grid
        expected = np.array(step) * (1 - math.exp(-PRM.k_w * t))
        np.testing.assert_allclose([att.rollspeed, att.pitchspeed, att.yawspeed], expected, atol=2e-3)


@pytest.mark.slow
def test_stopping_setpoints_triggers_the_failsafe_then_lands_and_disarms():
    with vehicle(wait_s=0.01) as (server, client):
        last_setpoint_ms = take_off(client, 1.0, seconds=3.0)[-1].time_boot_ms
        failsafe_ms = None
        for _ in range(200):  # no more setpoints: frames advance on the lock-step wait
            msg = client.receive(1.0)
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT" and "Failsafe" in msg.text:
                failsafe_ms = client.wait("HIGHRES_IMU").time_usec / 1000 - 1000 / 60
                break
        assert failsafe_ms is not None
        assert failsafe_ms - last_setpoint_ms <= (0.5 + 0.1) * 1000
        client.wait(lambda m: m.get_type() == "STATUSTEXT" and "disarmed" in m.text, 20.0)
        hb = client.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, 3.0)
        assert not hb.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        assert (hb.custom_mode >> 16) & 0xFF == AUTO and hb.custom_mode >> 24 == LAND
        pos = client.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED")
        assert pos.z == 0.0
        summary = server.summary()
    assert summary.failsafes == 1 and summary.collisions == 0


@pytest.mark.slow
def test_a_box_in_the_path_is_a_counted_collision():
    box = Box([0.5, 0.5, 0.8], [1.5, 1.5, 1.0])  # right above the start point (1, 1)
    with vehicle(World(obstacles=(box,))) as (server, client):
        take_off(client, 1.0, seconds=3.0)
        report = client.wait(lambda m: m.get_type() == "NAMED_VALUE_INT" and m.name == "COLLIDE", 5.0)
        assert report.get_srcComponent() == TRUTH_COMPONENT_ID
        summary = server.summary()
    assert report.value == 1 == summary.collisions
    assert summary.min_clearance_m < 0
    assert summary.collision_events[0]["position_enu_m"][2] == pytest.approx(
        0.8 - PRM.robot_radius_m, abs=0.02
    )


@pytest.mark.slow
def test_garbage_and_invalid_setpoints_are_dropped_and_counted():
    rogue = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)

    def packet(msg) -> bytes:
        return bytes(msg.pack(rogue))

    valid = packet(rogue.heartbeat_encode(6, 8, 0, 0, 0))
    bad_crc = valid[:-1] + bytes([valid[-1] ^ 0xFF])
    unknown = bytes([0xFD, 1, 0, 0, 0, 1, 191, 0xDE, 0xBC, 0x0A, 0x42, 0x00, 0x00])
    with vehicle() as (server, client):
        take_off(client, 1.0, seconds=6.0)

        def hover_amid_garbage(frame: Frame):
            t = frame.time_boot_ms
            for data in (
                b"\x00garbage\xff" * 5,
                bad_crc,
                unknown,
                valid[:7],
                bytes(range(256)),
                packet(rogue.set_attitude_target_encode(t, 7, 1, 128, [1, 0, 0, 0], 0, 0, 0, 1.0)),
                packet(rogue.set_attitude_target_encode(t, 1, 1, 128, [1, 0, 0, 0], math.nan, 0, 0, 0.5)),
                packet(rogue.set_attitude_target_encode(t, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, math.nan)),
                packet(rogue.set_attitude_target_encode(t, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 1.5)),
                packet(rogue.set_attitude_target_encode(t, 1, 1, 0, [1, 0, 0, 0], 0, 0, 0, 1.0)),
                packet(rogue.command_long_encode(1, 1, 400, 0, math.nan, 0, 0, 0, 0, 0, 0)),
            ):
                client.send_bytes(data)
            return (0, 0, 0), HOVER

        before = truth_altitude(fly(client, 1, lambda f: ((0, 0, 0), HOVER))[0])[0]
        frames = fly(client, 60, hover_amid_garbage)
        after = truth_altitude(client.next_frame())[0]
        c = server.link.counters
        assert after == pytest.approx(before, abs=0.01)
        assert all(
            a.rollspeed == a.pitchspeed == a.yawspeed == 0.0 for f in frames for a in f.of_type("ATTITUDE")
        )
        assert c.bad_crc >= 60 and c.unknown_msgid >= 60 and c.malformed >= 120
        assert c.wrong_target >= 60 and c.invalid_field >= 5 * 60
        client.wait("SYS_STATUS", 3.0)  # may have been sent before the last garbage was read
        sys_status = client.wait("SYS_STATUS", 3.0)
        assert sys_status.errors_comm == min(c.dropped, 0xFFFF) and sys_status.errors_comm >= 400
        assert client.arm().result == mavlink2.MAV_RESULT_ACCEPTED  # still answering


def test_set_message_interval_changes_a_stream_rate():
    with vehicle() as (_, client):
        ack = client.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 100_000)
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
        assert (
            client.command(
                mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1
            ).result
            == mavlink2.MAV_RESULT_ACCEPTED
        )
        too_fast = client.command(
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, 1000
        )
        assert too_fast.result == mavlink2.MAV_RESULT_DENIED
        client.command(mavlink2.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE)
        frames = fly(client, 61, lambda f: ((0, 0, 0), 0.0))[1:]
    times = [a.time_boot_ms for f in frames for a in f.of_type("ATTITUDE")]
    assert len(times) == 20 and set(np.diff(times)) <= {100}
    assert not any(f.of_type("LOCAL_POSITION_NED") for f in frames)
    assert len([m for f in frames for m in f.of_type("HIGHRES_IMU")]) == 120


def test_params_and_timesync():
    with vehicle() as (server, client):
        client.send(client.mav.param_request_list_encode(1, 1))
        values = [client.wait("PARAM_VALUE") for _ in range(6)]
        assert [v.param_id for v in values] == [
            "COM_OF_LOSS_T",
            "COM_OBL_RC_ACT",
            "MIS_TAKEOFF_ALT",
            "MPC_THR_HOVER",
            "NAV_RCL_ACT",
            "SIM_NOISE_SCALE",
        ]
        assert {v.param_count for v in values} == {6} and [v.param_index for v in values] == list(range(6))
        assert values[3].param_value == pytest.approx(0.5)  # the paper airframe hovers at half thrust
        client.send(
            client.mav.param_set_encode(1, 1, b"SIM_NOISE_SCALE", 2.0, mavlink2.MAV_PARAM_TYPE_REAL32)
        )
        assert client.wait("PARAM_VALUE").param_value == 2.0
        client.send(client.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", -1.0, mavlink2.MAV_PARAM_TYPE_REAL32))
        assert client.wait("PARAM_VALUE").param_value == pytest.approx(0.5)
        client.send(client.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
        assert client.wait("PARAM_VALUE").param_index == 0
        client.send(client.mav.timesync_encode(0, 123456))
        sync = client.wait("TIMESYNC")
        assert sync.ts1 == 123456 and sync.tc1 >= 0
        assert server.sim.noise_scale == 2.0 and server.autopilot.loss_timeout_s == 0.5


# ----- who the vehicle streams to ------------------------------------------------------------
def _heartbeat(signing=None) -> bytes:
    from companion.mavlink.signing import SigningMAVLink

    mav = SigningMAVLink(None, 1, 191, signing)
    beat = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    return bytes(beat.pack(mav))


def _senders(n: int) -> list:
    import socket

    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    return socks


def _received(link, expected: int) -> None:
    deadline = time.monotonic() + 2.0
    while link.counters.received < expected and time.monotonic() < deadline:
        link.receive(time.monotonic())
        time.sleep(0.005)


def test_only_a_source_of_a_valid_frame_becomes_a_peer_and_their_number_is_capped():
    from sim_vehicle.link import UdpLink

    link = UdpLink("127.0.0.1", 0, 1, 1, max_peers=3)
    socks = _senders(6)
    try:
        garbage, *valid = socks
        garbage.sendto(b"\x00garbage\xff" * 4, link.address)
        garbage.sendto(_heartbeat()[:-1] + b"\x00", link.address)  # bad CRC
        _received(link, 2)
        assert link.peers == [] and link.counters.dropped == 2  # garbage never makes a peer
        for s in valid:
            s.sendto(_heartbeat(), link.address)
        _received(link, 7)
        assert sorted(link.peers) == sorted(s.getsockname() for s in valid[:3])
        assert link.counters.peers_refused == 2
    finally:
        for s in socks:
            s.close()
        link.close()


def test_with_signing_only_a_verified_frame_makes_a_peer():
    from companion.mavlink.signing import SigningState
    from sim_vehicle.link import UdpLink

    key, other = bytes(range(1, 33)), bytes(range(101, 133))
    link = UdpLink("127.0.0.1", 0, 1, 1, signing=SigningState(key, allow_unsigned=frozenset({0})))
    unsigned, wrong_key, signed = socks = _senders(3)
    try:
        unsigned.sendto(_heartbeat(), link.address)  # accepted (a keyless monitor), not streamed to
        wrong_key.sendto(_heartbeat(SigningState(other)), link.address)
        _received(link, 2)
        assert link.peers == [] and link.counters.bad_signature == 1
        signed.sendto(_heartbeat(SigningState(key)), link.address)
        _received(link, 3)
        assert link.peers == [signed.getsockname()]
    finally:
        for s in socks:
            s.close()
        link.close()


# ----- PX4 behaviour stock clients rely on (docs/wire-protocol.md) ---------------------------
def _int32_bytes(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def test_an_int32_parameter_travels_bytewise_and_a_value_outside_its_set_is_refused():
    """COM_OBL_RC_ACT as PX4 sends it: INT32, its bytes in the float (MAVSDK's get_param_int)."""
    with vehicle() as (server, client):
        client.send(client.mav.param_request_read_encode(1, 1, b"COM_OBL_RC_ACT", -1))
        value = client.wait("PARAM_VALUE")
        assert value.param_type == mavlink2.MAV_PARAM_TYPE_INT32 and value.param_value == _int32_bytes(4)
        client.send(
            client.mav.param_set_encode(
                1, 1, b"COM_OBL_RC_ACT", _int32_bytes(5), mavlink2.MAV_PARAM_TYPE_INT32
            )
        )
        assert client.wait("PARAM_VALUE").param_value == _int32_bytes(5)
        client.send(
            client.mav.param_set_encode(
                1, 1, b"COM_OBL_RC_ACT", _int32_bytes(3), mavlink2.MAV_PARAM_TYPE_INT32
            )
        )
        assert "one of 0, 4, 5" in client.wait("STATUSTEXT").text  # the reason, then the value in force
        assert client.wait("PARAM_VALUE").param_value == _int32_bytes(5)  # Return is not implemented
        client.send(client.mav.param_set_encode(1, 1, b"COM_OBL_RC_ACT", 4.0, mavlink2.MAV_PARAM_TYPE_REAL32))
        assert client.wait("PARAM_VALUE").param_value == _int32_bytes(5)  # typed wrong: refused
        assert int(server.autopilot.loss_action) == 5


@pytest.mark.slow
def test_autopilot_version_and_the_landed_state_on_request():
    with vehicle() as (_, client):
        state = client.wait("EXTENDED_SYS_STATE", 3.0)  # streamed at 1 Hz
        assert state.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
        ack = client.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
        version = client.wait("AUTOPILOT_VERSION")
        assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert not version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT  # no missions here
        ack = client.command(mavlink2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED and client.wait("AUTOPILOT_VERSION")
        unknown = client.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, 9999)
        assert unknown.result == mavlink2.MAV_RESULT_UNSUPPORTED


def _beating(client: SimClient, match, timeout_s: float = 5.0, expect: bool = True):
    """client.wait(match), sending the 1 Hz HEARTBEAT a ground station sends meanwhile (the vehicle
    streams to peers heard within 5 s); ``expect=False``: just listen for ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        client.heartbeat()
        try:
            return client.wait(match, min(1.0, left))
        except TimeoutError:
            continue
    if expect:
        raise TimeoutError(f"no matching message within {timeout_s} s")
    return None


def _landed_state(client: SimClient, state: int) -> None:
    """Wait (3 s, heartbeating) for an EXTENDED_SYS_STATE with ``state``."""
    _beating(client, lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == state, 3.0)


@pytest.mark.slow
def test_set_mode_takeoff_hold_and_land_as_a_ground_station_flies_them():
    """SET_MODE (message 11) to HOLD, arm, NAV_TAKEOFF to 1.2 m, hold there, NAV_LAND: the vehicle
    flies each on its own estimate, the HEARTBEAT says the mode, EXTENDED_SYS_STATE the landed
    state, and it ends on the floor, disarmed."""
    hold = (4 << 16) | (3 << 24)
    with vehicle(lockstep=False) as (server, client):
        client.send(client.mav.set_mode_encode(1, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, hold))
        ack = client.wait(
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink2.MAV_CMD_DO_SET_MODE
        )
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
        _beating(client, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == hold, 3.0)
        assert client.arm().result == mavlink2.MAV_RESULT_ACCEPTED
        takeoff = client.command(mavlink2.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, 1.2)
        assert takeoff.result == mavlink2.MAV_RESULT_ACCEPTED
        _landed_state(client, mavlink2.MAV_LANDED_STATE_TAKEOFF)
        _beating(client, lambda m: m.get_type() == "STATUSTEXT" and "Takeoff complete" in m.text, 10.0)
        _landed_state(client, mavlink2.MAV_LANDED_STATE_IN_AIR)
        _beating(client, lambda m: False, 2.0, expect=False)
        assert abs(server.sim.state[2] - 1.2) < 0.15 and not server.sim.landed
        assert client.command(mavlink2.MAV_CMD_NAV_LAND).result == mavlink2.MAV_RESULT_ACCEPTED
        _landed_state(client, mavlink2.MAV_LANDED_STATE_LANDING)
        _beating(client, lambda m: m.get_type() == "STATUSTEXT" and "landed, disarmed" in m.text, 10.0)
        _landed_state(client, mavlink2.MAV_LANDED_STATE_ON_GROUND)
        assert not server.autopilot.armed and server.sim.landed and server.autopilot.failsafe_count == 0


def _ack_of(client: SimClient, command: int) -> mavlink2.MAVLink_message:
    return client.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)


@pytest.mark.slow
def test_the_ardupilot_personality_speaks_as_arducopter():
    """HEARTBEAT (pymavlink names ArduCopter's mode), DO_SET_MODE by mode number, SET_MODE
    acknowledged as "command 11", C-cast integer parameters, AUTOPILOT_VERSION, a NAK for MAVFTP."""
    with vehicle(lockstep=False, autopilot="ardupilot") as (server, client):
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{server.address[1]}", source_system=255)
        try:
            conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = conn.wait_heartbeat(timeout=5)
            assert hb.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA and conn.flightmode == "STABILIZE"
        finally:
            conn.close()
        guided_nogps = client.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 20)
        assert guided_nogps.result == mavlink2.MAV_RESULT_ACCEPTED
        client.send(client.mav.set_mode_encode(1, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4))
        assert _ack_of(client, mavlink2.MAVLINK_MSG_ID_SET_MODE).result == mavlink2.MAV_RESULT_ACCEPTED
        assert _beating(client, lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == 4, 3.0)
        assert client.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 6).result == mavlink2.MAV_RESULT_DENIED  # RTL
        client.send(client.mav.param_request_read_encode(1, 1, b"GUID_OPTIONS", -1))
        value = client.wait("PARAM_VALUE")
        assert value.param_type == mavlink2.MAV_PARAM_TYPE_INT32 and value.param_value == 0.0
        client.send(client.mav.param_set_encode(1, 1, b"GUID_OPTIONS", 8.0, mavlink2.MAV_PARAM_TYPE_REAL32))
        assert client.wait("PARAM_VALUE").param_value == 8.0 and server.autopilot.guided_options == 8
        client.send(client.mav.param_set_encode(1, 1, b"FS_GCS_ENABLE", 3.0, mavlink2.MAV_PARAM_TYPE_INT8))
        assert "one of 0, 5" in client.wait("STATUSTEXT").text
        client.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        version = client.wait("AUTOPILOT_VERSION")
        assert version.capabilities & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        assert version.flight_sw_version >> 24 == 4
        request = bytes([7, 0, 0, 4, 0, 0, 0, 0]) + bytes(4) + b"@PARAM/param.pck"  # OpenFileRO
        client.send(client.mav.file_transfer_protocol_encode(0, 1, 1, list(request.ljust(251, b"\0"))))
        nak = bytes(client.wait("FILE_TRANSFER_PROTOCOL").payload)
        assert (nak[0], nak[3], nak[5], nak[12]) == (
            8,
            129,
            4,
            7,
        )  # seq + 1, NAK of OpenFileRO, UnknownCommand


def test_arducopter_flies_guided_nogps_rates_and_thrust_and_lands():
    with vehicle(autopilot="ardupilot") as (server, client):
        client.send(client.mav.param_set_encode(1, 1, b"GUID_OPTIONS", 8.0, mavlink2.MAV_PARAM_TYPE_INT32))
        client.wait("PARAM_VALUE")
        assert client.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 20).result == mavlink2.MAV_RESULT_ACCEPTED
        assert client.arm().result == mavlink2.MAV_RESULT_ACCEPTED
        frames = fly(client, 6 * 30, altitude_hold(1.0))
        assert truth_altitude(frames[-1])[0] == pytest.approx(1.0, abs=0.1)
        assert client.command(mavlink2.MAV_CMD_NAV_LAND).result == mavlink2.MAV_RESULT_ACCEPTED
        fly(client, 5 * 30, altitude_hold(1.0))  # setpoints go on: LAND ignores them
        assert server.sim.landed and not server.autopilot.armed and server.autopilot.failsafe_count == 0


def test_the_lockstep_gate_waits_for_the_answer_and_gives_up_only_a_silent_companion():
    """By default a frame nobody answers is sent again every RESEND_S, never stepped, however long
    the companion takes (a loaded machine flies the same flight). With --lockstep-wait S a companion
    that answers late is still waited for; one silent for SILENT_S (no setpoint at all: dead) is
    given up, and a frame is then stepped every S (its vehicle's own failsafe meets it) until any
    setpoint comes again. The wall times are the gate's inputs here, not waited for."""
    from sim_vehicle.clock import RESEND_S, SILENT_S, LockstepGate

    waits, steps = LockstepGate(None, 0.0), LockstepGate(0.02, 0.0)
    for gate in (waits, steps):
        gate.frame_stepped(0.0, 33)
        gate.on_setpoint(33, 0.0)  # the first frame answered: the flight has started
        assert gate.ready(0.0)
        gate.frame_stepped(0.0, 66)
    for now in (0.1, RESEND_S, 10.0, 3600.0):
        assert not waits.ready(now)
    assert not waits.resend_due(0.5 * RESEND_S) and waits.resend_due(RESEND_S)
    waits.frame_resent(RESEND_S)
    assert not waits.resend_due(1.5 * RESEND_S) and waits.resend_due(2.0 * RESEND_S)
    waits.on_setpoint(66, 2.0 * RESEND_S)
    assert waits.ready(2.0 * RESEND_S)
    # late, not dead: 0.9 s for an answer (45 times S) and the frame is still waited for
    assert not steps.ready(0.9) and steps.resend_due(RESEND_S)
    steps.on_setpoint(66, 0.9)
    assert steps.ready(0.9)
    steps.frame_stepped(0.9, 99)
    # then silent: given up SILENT_S after its last setpoint, a frame every S from there
    assert not steps.ready(0.9 + SILENT_S - 0.01) and steps.deadline() == pytest.approx(
        min(0.9 + RESEND_S, 0.9 + SILENT_S)
    )
    assert steps.ready(0.9 + SILENT_S) and not steps.resend_due(0.9 + SILENT_S)
    steps.frame_stepped(0.9 + SILENT_S, 132)
    assert not steps.ready(0.9 + SILENT_S + 0.01) and steps.ready(0.9 + SILENT_S + 0.02)
    steps.on_setpoint(99, 2.0)  # back (a new companion's first answer, to an older frame): waited for again
    assert not steps.ready(2.5) and steps.resend_due(2.5)
    assert (steps.frames_answered, steps.frames_waited_out) == (2, 2)  # the first frame: sent unasked
