"""MAVLink 2 signing over real UDP: the real simulator server and the real companion VehicleLink.

Who may command the vehicle: with a key, only frames signed with it and newer than the last of
their stream. Key files: format, permissions, and `lqgo keygen`.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest
from commanding import accepted
from pymavlink.dialects.v20 import common as mavlink2
from serving import served
from waiting import wait_until

from companion import cli
from companion.link import ARM_COMMAND, DISARM_COMMAND, LinkConfig, LinkTimeout, VehicleLink
from companion.mavlink.ids import COMPANION_COMPONENT_ID
from companion.mavlink.signing import (
    SigningKeyError,
    SigningMAVLink,
    SigningState,
    load_key_file,
    wall_clock_timestamp,
    write_key_file,
)
from companion.models.quadrotor import QuadrotorParams
from companion.tools.harness import HarnessConfig, fly_end_to_end
from sim_vehicle.config import ServerConfig
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.server import SimVehicleServer

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
PARAMS = QuadrotorParams()
HOVER = PARAMS.hover_thrust_n / PARAMS.max_thrust_n


# ----- the key file and `lqgo keygen` -------------------------------------------------------
def test_keygen_writes_an_owner_only_hex_key(tmp_path: Path, capsys) -> None:
    path = tmp_path / "key"
    assert cli.main(["keygen", str(path)]) == 0
    assert os.stat(path).st_mode & 0o777 == 0o600
    text = path.read_text()
    assert len(text) == 65 and text.endswith("\n") and bytes.fromhex(text[:-1]) == load_key_file(path)
    assert "--signing-key" in capsys.readouterr().out
    other = tmp_path / "other"
    cli.main(["keygen", str(other)])
    assert load_key_file(other) != load_key_file(path)  # random, not a constant


def test_keygen_refuses_to_overwrite_without_force(tmp_path: Path, capsys) -> None:
    path = tmp_path / "key"
    first = write_key_file(path)
    assert cli.main(["keygen", str(path)]) == 2
    assert "already exists" in capsys.readouterr().err and load_key_file(path) == first
    assert cli.main(["keygen", str(path), "--force"]) == 0
    assert load_key_file(path) != first and os.stat(path).st_mode & 0o777 == 0o600


@pytest.mark.parametrize(
    "content, mode, message",
    [
        (None, 0o600, "does not exist"),
        ("ab" * 32 + "\n", 0o644, "chmod 600"),
        ("ab" * 32 + "\n", 0o640, "group or others"),
        ("ab" * 31 + "\n", 0o600, "64 hexadecimal"),
        ("zz" * 32, 0o600, "64 hexadecimal"),
        ("ab" * 32 + "\n\n", 0o600, "64 hexadecimal"),
        ("00" * 32 + "\n", 0o600, "all-zero"),
    ],
)
def test_bad_key_files_are_refused_with_the_reason(tmp_path: Path, content, mode, message) -> None:
    path = tmp_path / "key"
    if content is not None:
        path.write_text(content)
        path.chmod(mode)
    with pytest.raises(SigningKeyError, match=message):
        load_key_file(path)


def test_a_key_without_newline_loads(tmp_path: Path) -> None:
    path = tmp_path / "key"
    path.write_text(KEY.hex().upper())
    path.chmod(0o600)
    assert load_key_file(path) == KEY


def test_sim_and_companion_refuse_a_bad_key_file(tmp_path: Path, capsys) -> None:
    path = tmp_path / "key"
    path.write_text(KEY.hex())
    path.chmod(0o644)
    assert cli.main(["sim", "--port", "0", "--signing-key", str(path)]) == 2
    assert "chmod 600" in capsys.readouterr().err
    assert (
        cli.main(["companion", "--vehicle-port", "9", "--world-from-mission", "--signing-key", str(path)])
        == 2
    )
    assert "chmod 600" in capsys.readouterr().err
    assert cli.main(["fly", "3-window", "--out", str(tmp_path), "--signing-key", str(tmp_path / "nope")]) == 2
    assert "lqgo keygen" in capsys.readouterr().err


# ----- over UDP -------------------------------------------------------------------------------
@contextlib.contextmanager
def signed_vehicle(key: bytes | None = KEY) -> Iterator[SimVehicleServer]:
    """A landed, disarmed, noise-free simulator in real time on a free port, in a thread."""
    sim = QuadrotorSim(PARAMS, None, PhysicsConfig(noise_scale=0.0, seed=1))
    with served(SimVehicleServer(sim, ServerConfig(port=0, signing_key=key))) as server:
        yield server


class Intruder:
    """A peer on its own UDP port that sends hand-made frames as system 1 component 191."""

    def __init__(self, server: SimVehicleServer, key: bytes | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.address = server.address
        self.mav = SigningMAVLink(None, 1, COMPANION_COMPONENT_ID, SigningState(key) if key else None)

    def send(self, msg: mavlink2.MAVLink_message) -> bytes:
        frame = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(frame, self.address)
        return frame

    def replay(self, frame: bytes) -> None:
        self.sock.sendto(frame, self.address)

    def arm(self) -> bytes:
        return self.send(
            self.mav.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        )

    def full_thrust(self) -> bytes:
        return self.send(self.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 1.0))

    def acks(self, wait_s: float = 0.3) -> list[mavlink2.MAVLink_message]:
        """COMMAND_ACKs received (the vehicle streams to every peer, so also others')."""
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        self.sock.settimeout(0.05)
        acks, deadline = [], time.monotonic() + wait_s
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                continue
            acks += [m for m in parser.parse_buffer(data) or [] if m.get_type() == "COMMAND_ACK"]
        return acks

    def close(self) -> None:
        self.sock.close()


def climb(link: VehicleLink, seconds: float) -> None:
    """Stream level setpoints slightly above hover thrust for ``seconds`` of camera frames."""
    end = None
    while True:
        for item in link.poll(0.1):
            if hasattr(item, "rho_rad"):
                end = end if end is not None else item.time_s + seconds
                link.send_setpoint(np.zeros(3), HOVER + 0.05, item.time_boot_ms)
                if item.time_s >= end:
                    return


@pytest.mark.slow
def test_signed_companion_arms_and_flies(tmp_path: Path) -> None:
    with (
        signed_vehicle() as server,
        VehicleLink(LinkConfig(vehicle_port=server.address[1], signing_key=KEY)) as link,
    ):
        link.connect(3.0)
        climb(link, 0.3)
        accepted(link, *link.dialect.rate_mode_command)  # each an AssertionError if refused
        accepted(link, *ARM_COMMAND)
        climb(link, 1.0)
        assert server.sim.state[2] > 0.05  # airborne (paper frame z up)
        counters = server.link.counters
        assert counters.unsigned == counters.bad_signature == counters.replayed == 0
        assert link.counters.unsigned == link.counters.bad_signature == link.counters.replayed == 0
        assert link.counters.messages_accepted > 0


BAD_SIGNERS = [(None, "unsigned"), (OTHER_KEY, "bad_signature")]  # (key, the counter that counts its frames)


@pytest.mark.parametrize("key, counter", BAD_SIGNERS, ids=["unsigned", "wrong-key"])
def test_unsigned_or_wrongly_signed_commands_are_rejected_and_counted(key, counter) -> None:
    with signed_vehicle() as server:
        intruder = Intruder(server, key)
        try:
            for _ in range(5):
                intruder.arm()
                intruder.full_thrust()
            assert wait_until(lambda: getattr(server.link.counters, counter) == 10)
            assert intruder.acks() == []  # not even answered
        finally:
            intruder.close()
        assert not server.autopilot.armed and server.sim.landed
        assert server.autopilot.mode.name == "MANUAL"
        summary = server.summary()
        assert summary.packets[counter] == 10 and summary.packets["dropped"] >= 10
        assert summary.sim_time_s > 0 and server.sim.state[2] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.slow
def test_a_captured_signed_arm_command_replayed_is_rejected(tmp_path: Path) -> None:
    """The companion's own signed ARM, read back from its tlog and replayed from another port."""
    tlog = tmp_path / "flight.tlog"
    with signed_vehicle() as server:
        with VehicleLink(LinkConfig(vehicle_port=server.address[1], signing_key=KEY, tlog_path=tlog)) as link:
            link.connect(3.0)
            accepted(link, *ARM_COMMAND)
            assert server.autopilot.armed
            accepted(link, *DISARM_COMMAND)
            assert not server.autopilot.armed
        arm_frame = next(frame for frame in tlog_frames(tlog) if is_arm(frame))
        intruder = Intruder(server)
        try:
            for _ in range(3):
                intruder.replay(arm_frame)
            assert wait_until(lambda: server.link.counters.replayed == 3)
        finally:
            intruder.close()
        assert not server.autopilot.armed


@pytest.mark.slow
def test_a_forged_future_timestamp_does_not_lock_the_companion_out() -> None:
    """pymavlink alone records a frame's timestamp before checking its signature."""
    with signed_vehicle() as server:
        forger = SigningMAVLink(None, 1, COMPANION_COMPONENT_ID, SigningState(OTHER_KEY))
        forger.signing.timestamp = wall_clock_timestamp(time.time() + 10 * 365 * 86400)  # ten years ahead
        intruder = Intruder(server)
        try:
            intruder.replay(
                forger.command_long_encode(
                    1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0
                ).pack(forger)
            )
            assert wait_until(lambda: server.link.counters.bad_signature == 1)
        finally:
            intruder.close()
        with VehicleLink(LinkConfig(vehicle_port=server.address[1], signing_key=KEY)) as link:
            link.connect(3.0)
            accepted(
                link, *ARM_COMMAND
            )  # accepted: the forged timestamp did not advance the companion's stream
        assert server.link.counters.replayed == 0


@pytest.mark.slow
def test_a_verified_frame_far_in_the_future_is_refused_and_never_adopted() -> None:
    """A key holder whose clock is a year ahead (or a replayed frame from one) would, if adopted,
    make every correctly clocked frame after it a replay; it is refused as ``future`` instead."""
    with signed_vehicle() as server:
        ahead = SigningMAVLink(None, 1, COMPANION_COMPONENT_ID, SigningState(KEY))
        ahead.signing.timestamp = wall_clock_timestamp(time.time() + 365 * 86400)
        intruder = Intruder(server)
        try:
            arm = ahead.command_long_encode(1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[0] * 6)
            intruder.replay(arm.pack(ahead))
            assert wait_until(lambda: server.link.counters.future == 1)
        finally:
            intruder.close()
        assert not server.autopilot.armed and server.link.counters.replayed == 0
        with VehicleLink(LinkConfig(vehicle_port=server.address[1], signing_key=KEY)) as link:
            link.connect(3.0)
            accepted(
                link, *ARM_COMMAND
            )  # accepted: the future timestamp was not adopted by the vehicle's clock
            assert server.autopilot.armed
        assert server.link.counters.replayed == 0


def test_a_frame_up_to_a_minute_ahead_is_accepted() -> None:
    """Clocks disagree a little: 59 s ahead is within the spec's one-minute window."""
    state = SigningState(KEY)
    sender = SigningMAVLink(None, 1, COMPANION_COMPONENT_ID, SigningState(KEY))
    sender.signing.timestamp = wall_clock_timestamp(time.time() + 59)
    receiver = SigningMAVLink(None, 2, 1, state)
    frame = sender.heartbeat_encode(18, 8, 0, 0, 0).pack(sender)
    assert [m.get_type() for m in receiver.parse_buffer(frame)] == ["HEARTBEAT"]


def test_unsigned_heartbeats_are_accepted_so_a_keyless_monitor_can_watch() -> None:
    with signed_vehicle() as server:
        intruder = Intruder(server)
        try:
            intruder.send(
                intruder.mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            )
            assert wait_until(lambda: intruder.mav.srcSystem in server.heartbeats_heard)
            assert server.link.counters.unsigned == 0
        finally:
            intruder.close()


def test_the_companion_rejects_telemetry_not_signed() -> None:
    with signed_vehicle(None) as server:  # an unsigned vehicle streams to anyone who speaks
        with VehicleLink(LinkConfig(vehicle_port=server.address[1], signing_key=KEY)) as link:
            with pytest.raises(LinkTimeout, match="no HEARTBEAT"):
                link.connect(0.5)
            assert link.counters.unsigned > 10 and link.counters.messages_accepted == 0


def test_a_vehicle_with_another_key_does_not_even_stream_to_the_companion() -> None:
    """Neither side proves the other's key: the vehicle counts the companion's frames as badly
    signed and never makes it a peer, so not one datagram comes back."""
    with signed_vehicle(OTHER_KEY) as server:
        with VehicleLink(LinkConfig(vehicle_port=server.address[1], signing_key=KEY)) as link:
            with pytest.raises(LinkTimeout, match="no HEARTBEAT"):
                link.connect(0.5)
            assert link.counters.datagrams_received == 0
        assert server.link.counters.bad_signature >= 1 and server.link.peers == []


def tlog_frames(path: Path) -> Iterator[bytes]:
    """The datagrams of a tlog (8-byte big-endian microseconds, then the frame; one frame per datagram)."""
    data = path.read_bytes()
    offset = 0
    while offset < len(data):
        offset += 8  # the timestamp
        length = 12 + data[offset + 1] + (13 if data[offset + 2] & mavlink2.MAVLINK_IFLAG_SIGNED else 0)
        yield data[offset : offset + length]
        offset += length


def is_arm(frame: bytes) -> bool:
    parser = mavlink2.MAVLink(None)
    msgs = parser.parse_buffer(frame) or []
    return any(
        m.get_type() == "COMMAND_LONG"
        and m.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
        and m.param1 == 1
        for m in msgs
    )


# ----- end to end -----------------------------------------------------------------------------
@pytest.mark.slow
def test_signed_flight_reaches_the_goal(tmp_path: Path) -> None:
    key = tmp_path / "mavlink.key"
    write_key_file(key)
    summary = fly_end_to_end("3-window", HarnessConfig(out_dir=tmp_path, quiet=True, signing_key=key))
    assert summary["mission_accepted"] and summary["goal_reached"] and summary["collisions"] == 0, summary
    sim_packets = json.loads(Path(summary["run_dir"], "sim-summary.json").read_text())["packets"]
    assert sim_packets["unsigned"] == sim_packets["bad_signature"] == sim_packets["replayed"] == 0
