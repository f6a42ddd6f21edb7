"""Bad MAVLink input on both sides, over real loopback UDP: at least 100,000 datagrams per side.

The simulator (a real ``SimVehicleServer`` in a thread, landed and disarmed) and the companion's
real ``VehicleLink`` (fed by a fake vehicle socket) get random bytes, truncated, bit-flipped and
bad-CRC copies of valid frames, valid frames with NaN/inf/out-of-range fields, frames for or from
the wrong system/component, and, with a signing key, unsigned, wrongly signed and replayed
frames. Every category is generated two ways from the same code: seeded ``random`` (the bulk)
and hypothesis (``st.data()``, which explores and shrinks). Afterwards: the process/link is alive
and still answers, every datagram is counted under the reason expected for it, and nothing
reached the vehicle (state bit for bit as before) or the companion (no item delivered).

Flow control: datagrams go out in chunks; after each chunk the sender waits until the receiver
has processed it (the simulator answers a TIMESYNC sent last; the link's datagram counter), so
the kernel's socket buffer never overflows and the counts are exact.
"""

from __future__ import annotations

import math
import random
import socket
import threading
import time
from dataclasses import dataclass, fields
from typing import Callable, Iterator, Protocol, Sequence, TypeVar

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from companion.link import LinkConfig, VehicleLink
from companion.mavlink.ids import (
    AUTOPILOT_COMPONENT_ID,
    COMPANION_COMPONENT_ID,
    TYPE_MASK_ATTITUDE_IGNORED,
    VEHICLE_SYSTEM_ID,
)
from companion.mavlink.signing import SigningMAVLink, SigningState
from companion.models.quadrotor import QuadrotorParams
from sim_vehicle.config import ServerConfig
from sim_vehicle.link import PacketCounters
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.server import SimVehicleServer

KEY = bytes(range(1, 33))
WRONG_KEY = bytes(range(64, 96))
SEEDED_PER_SIDE = 86_000  # + the hypothesis batches (>= 14,000 per side): >= 100,000 per side
HYPOTHESIS_EXAMPLES = 70
HYPOTHESIS_BATCH = (200, 260)
FUZZ_SETTINGS = settings(  # each hypothesis test: half the examples
    max_examples=HYPOTHESIS_EXAMPLES // 2,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[
        HealthCheck.function_scoped_fixture,
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
    ],
)
T = TypeVar("T")
Datagram = tuple[bytes, "str | None"]  # bytes, and the counter that must count it (None: any drop)
DELIVERED = {"vehicle": 0, "companion": 0}  # fuzzed datagrams sent to each side


# ----- randomness: one interface over random.Random and hypothesis ----------------------------
class Draw(Protocol):
    def integer(self, lo: int, hi: int) -> int: ...
    def pick(self, options: Sequence[T]) -> T: ...
    def blob(self, max_size: int) -> bytes: ...
    def bad_thrust(self) -> float: ...


class SeededDraw:
    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)

    def integer(self, lo: int, hi: int) -> int:
        return self.rng.randint(lo, hi)

    def pick(self, options: Sequence[T]) -> T:
        return options[self.rng.randrange(len(options))]

    def blob(self, max_size: int) -> bytes:
        return self.rng.randbytes(self.rng.randint(1, max_size))

    def bad_thrust(self) -> float:
        return self.pick(
            [math.nan, math.inf, -math.inf, self.rng.uniform(1.001, 3e38), -self.rng.uniform(1e-3, 3e38)]
        )


class HypothesisDraw:
    def __init__(self, data: st.DataObject) -> None:
        self.data = data

    def integer(self, lo: int, hi: int) -> int:
        return self.data.draw(st.integers(lo, hi))

    def pick(self, options: Sequence[T]) -> T:
        return self.data.draw(st.sampled_from(options))

    def blob(self, max_size: int) -> bytes:
        return self.data.draw(st.binary(min_size=1, max_size=max_size))

    def bad_thrust(self) -> float:
        return self.data.draw(
            st.one_of(
                st.sampled_from([math.nan, math.inf, -math.inf]),
                st.floats(1.001, 3e38),
                st.floats(-3e38, -1e-3),
            )
        )


NON_FINITE = (math.nan, math.inf, -math.inf)


# ----- mutations of valid frames (either side) ------------------------------------------------
def truncated(d: Draw, frame: bytes) -> bytes:
    return frame[: d.integer(1, len(frame) - 1)]


def bit_flipped(d: Draw, frame: bytes) -> bytes:
    """1 to 3 distinct bits flipped (a CRC-16 catches every such error; a signature too)."""
    data = bytearray(frame)
    for bit in {d.integer(0, 8 * len(data) - 1) for _ in range(d.integer(1, 3))}:
        data[bit // 8] ^= 1 << (bit % 8)
    return bytes(data)


def bad_crc(d: Draw, frame: bytes) -> bytes:
    data = bytearray(frame)
    crc_at = len(data) - 2 - (13 if data[0] == 0xFD and data[2] & mavlink2.MAVLINK_IFLAG_SIGNED else 0)
    data[crc_at + d.integer(0, 1)] ^= d.integer(1, 255)
    return bytes(data)


class Packer:
    """Packs messages as one (system, component), optionally signed."""

    def __init__(self, system: int, component: int, key: bytes | None = None) -> None:
        self.mav = SigningMAVLink(None, system, component, SigningState(key) if key else None)

    def __call__(self, build: Callable[[mavlink2.MAVLink], mavlink2.MAVLink_message]) -> bytes:
        frame = bytes(build(self.mav).pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame


# ----- what a companion (or an attacker) sends the simulator ----------------------------------
AUTOPILOT = (VEHICLE_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)


def setpoint(
    mav: mavlink2.MAVLink,
    rates=(0.0, 0.0, 0.0),
    thrust: float = 0.5,
    target=AUTOPILOT,
    mask: int = TYPE_MASK_ATTITUDE_IGNORED,
):
    return mav.set_attitude_target_encode(0, *target, mask, [1, 0, 0, 0], *rates, thrust)


def command(mav: mavlink2.MAVLink, cmd: int, p1: float, p2: float = 0.0, target=AUTOPILOT):
    return mav.command_long_encode(*target, cmd, 0, p1, p2, 0, 0, 0, 0, 0)


VALID_TO_VEHICLE: tuple[Callable[[mavlink2.MAVLink], mavlink2.MAVLink_message], ...] = (
    lambda m: setpoint(m, thrust=0.9),
    lambda m: command(m, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1),
    lambda m: command(m, mavlink2.MAV_CMD_DO_SET_MODE, 1, 6),
    lambda m: m.param_set_encode(1, 1, b"COM_OF_LOSS_T", 60.0, mavlink2.MAV_PARAM_TYPE_REAL32),
)


def invalid_to_vehicle(d: Draw, mav: mavlink2.MAVLink) -> mavlink2.MAVLink_message:
    """A well-formed frame for the autopilot whose fields the vehicle must refuse (invalid_field)."""
    kind = d.integer(0, 4)
    if kind == 0:
        rates = [0.0, 0.0, 0.0]
        rates[d.integer(0, 2)] = d.pick(NON_FINITE)
        return setpoint(mav, tuple(rates))
    if kind == 1:
        return setpoint(mav, thrust=d.bad_thrust())
    if kind == 2:  # attitude used, or rates/thrust ignored
        return setpoint(mav, mask=d.pick([0, 1, 2, 4, 64, 128 | 1, 128 | 64, 255]))
    if kind == 3:
        return command(mav, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, d.pick([*NON_FINITE, 2.0, -1.0, 1e30]))
    return command(mav, mavlink2.MAV_CMD_DO_SET_MODE, d.pick([*NON_FINITE, 0.0]), 6)


def wrong_target(d: Draw, mav: mavlink2.MAVLink) -> mavlink2.MAVLink_message:
    target = d.pick([(d.integer(2, 255), d.pick([0, 1])), (d.pick([0, 1]), d.integer(2, 255))])
    return d.pick(
        [
            lambda: setpoint(mav, thrust=0.9, target=target),
            lambda: command(mav, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=target),
        ]
    )()


@dataclass
class VehicleFuzz:
    """Datagram factory for the simulator; ``key`` set: the vehicle verifies signatures."""

    key: bytes | None
    replayable: list[bytes]  # legitimately signed frames already delivered (the sync frames)

    def __post_init__(self) -> None:
        self.good = Packer(1, COMPANION_COMPONENT_ID, self.key)  # the real companion's frames
        self.plain = Packer(1, COMPANION_COMPONENT_ID)
        self.forger = Packer(1, COMPANION_COMPONENT_ID, WRONG_KEY)

    def datagram(self, d: Draw) -> Datagram:
        kind = d.integer(0, 9 if self.key else 6)
        if kind <= 1:
            return d.blob(280), None
        valid = self.good(d.pick(VALID_TO_VEHICLE))
        if kind == 2:
            return truncated(d, valid), "malformed"
        if kind == 3:
            return bit_flipped(d, valid), None
        if kind == 4:
            return bad_crc(d, valid), "bad_crc"
        unsigned = "unsigned" if self.key else None
        if kind == 5:
            return self.plain(lambda m: invalid_to_vehicle(d, m)), unsigned or "invalid_field"
        if kind == 6:
            return self.plain(lambda m: wrong_target(d, m)), unsigned or "wrong_target"
        if kind == 7:
            return self.plain(d.pick(VALID_TO_VEHICLE)), "unsigned"
        if kind == 8:
            return self.forger(d.pick(VALID_TO_VEHICLE)), "bad_signature"
        return self.replayable[d.integer(0, 1 << 20) % len(self.replayable)], "replayed"  # the pool grows


class SimTarget:
    """The simulator in a thread, and a sender that keeps in step with it through TIMESYNC."""

    CHUNK = 400

    def __init__(self, key: bytes | None) -> None:
        sim = QuadrotorSim(QuadrotorParams(), None, PhysicsConfig(noise_scale=0.0, seed=3))
        self.server = SimVehicleServer(sim, ServerConfig(port=0, lockstep=True, signing_key=key))
        self.server.link.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.server.run, args=(self.stop,), daemon=True)
        self.thread.start()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.fuzz = VehicleFuzz(key, replayable=[])
        self.expected = {f.name: 0 for f in fields(PacketCounters)}
        self.key = key
        self.sent = 0
        self.syncs = 0
        self.sync()

    def deliver(self, datagrams: list[Datagram]) -> None:
        for start in range(0, len(datagrams), self.CHUNK):
            for data, counter in datagrams[start : start + self.CHUNK]:
                self.sock.sendto(data, self.server.address)
                if counter is not None:
                    self.expected[counter] += 1
            self.sent += len(datagrams[start : start + self.CHUNK])
            DELIVERED["vehicle"] += len(datagrams[start : start + self.CHUNK])
            self.sync()

    def sync(self) -> None:
        """Send a valid (signed, if keyed) TIMESYNC and wait for its answer: all before it is processed."""
        self.syncs += 1
        token = self.syncs
        frame = self.fuzz.good(lambda m: m.timesync_encode(0, token))
        self.sock.sendto(frame, self.server.address)
        self.fuzz.replayable.append(frame)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                continue
            if data[0] == 0xFD and data[7:10] == b"\x6f\x00\x00":  # a TIMESYNC: parse it
                for msg in mavlink2.MAVLink(None).parse_buffer(data) or []:
                    if msg.get_type() == "TIMESYNC" and msg.ts1 == token:
                        return
        raise AssertionError(f"the simulator did not answer TIMESYNC {token}: alive={self.thread.is_alive()}")

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5.0)
        self.sock.close()
        self.server.close()


@pytest.fixture(scope="module", params=[None, KEY], ids=["unsigned", "signed"])
def sim_target(request) -> Iterator[SimTarget]:
    target = SimTarget(request.param)
    snapshot = vehicle_snapshot(target.server)
    yield target
    try:
        assert_vehicle_untouched(target, snapshot)
    finally:
        target.close()


def vehicle_snapshot(server: SimVehicleServer) -> dict[str, object]:
    return {
        "state": server.sim.state.copy(),
        "armed": server.autopilot.armed,
        "mode": server.autopilot.mode,
        "failsafes": server.autopilot.failsafe_count,
        "params": [p.get() for p in server.params.params],
        "landed": server.sim.landed,
    }


def assert_vehicle_untouched(target: SimTarget, before: dict[str, object]) -> None:
    target.sync()  # still alive and answering
    after = vehicle_snapshot(target.server)
    assert np.array_equal(after.pop("state"), before.pop("state"))
    assert after == before and after["landed"] and not after["armed"]
    assert_counts(target)


def assert_counts(target: SimTarget) -> None:
    """Every datagram counted under its reason; only the sync TIMESYNCs were acted on."""
    c, expected = target.server.link.counters, target.expected
    for name, n in expected.items():  # random bytes and bit flips may add to any drop counter
        assert getattr(c, name) >= n, name
    if target.key:  # nothing unsigned or forged got as far as the field checks; every replay caught
        exact, never = ("replayed",), ("invalid_field", "wrong_target")
    else:
        exact, never = ("invalid_field", "wrong_target"), ("unsigned", "bad_signature", "replayed")
    assert {n: getattr(c, n) for n in exact} == {n: expected[n] for n in exact}
    assert all(getattr(c, n) == 0 for n in never), c
    assert c.received - c.dropped - c.unhandled == target.syncs
    assert c.received >= target.sent + target.syncs  # every datagram was counted at least once


@pytest.mark.slow
def test_seeded_fuzz_into_the_simulator(sim_target: SimTarget) -> None:
    d = SeededDraw(20240601 + (sim_target.key is not None))
    started = time.monotonic()
    sim_target.deliver([sim_target.fuzz.datagram(d) for _ in range(SEEDED_PER_SIDE // 2)])
    assert time.monotonic() - started < 30.0
    assert_counts(sim_target)


@pytest.mark.slow
@FUZZ_SETTINGS
@given(data=st.data())
def test_hypothesis_fuzz_into_the_simulator(sim_target: SimTarget, data: st.DataObject) -> None:
    d = HypothesisDraw(data)
    sim_target.deliver([sim_target.fuzz.datagram(d) for _ in range(d.integer(*HYPOTHESIS_BATCH))])
    assert_counts(sim_target)
    assert not sim_target.server.autopilot.armed and sim_target.server.sim.landed


# ----- what a vehicle (or an attacker) sends the companion ------------------------------------
def attitude(mav: mavlink2.MAVLink, t_ms: int, value: float = 0.01):
    return mav.attitude_encode(t_ms, value, 0.0, 0.0, 0.0, 0.0, 0.0)


def imu(mav: mavlink2.MAVLink, t_us: int, value: float = 0.0):
    return mav.highres_imu_encode(t_us, 0, 0, -9.8, value, 0, 0, 0.2, 0, 0.4, 0, 0, 0, 1.0, 0x9FF)


def camera(mav: mavlink2.MAVLink, t_us: int, value: float = 0.01):
    return mav.landing_target_encode(t_us, 0, mavlink2.MAV_FRAME_LOCAL_ENU, value, 0.0, 0.0, 0.05, 0.05)


def heartbeat(mav: mavlink2.MAVLink, *_: object):
    base_mode = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
    return mav.heartbeat_encode(
        mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, base_mode, 6 << 16, mavlink2.MAV_STATE_ACTIVE
    )


@dataclass
class CompanionFuzz:
    """Datagram factory for the companion's link; ``key`` set: the link verifies signatures."""

    key: bytes | None
    baseline: list[bytes]  # the legitimate frames delivered first (time BASE): replayed below
    BASE_US = 10_000_000

    def __post_init__(self) -> None:
        self.autopilot = Packer(1, 1, self.key)
        self.camera = Packer(1, 100, self.key)
        self.plain_autopilot, self.plain_camera = Packer(1, 1), Packer(1, 100)
        self.forger = Packer(1, 1, WRONG_KEY)

    def legitimate(self, t_us: int) -> list[bytes]:
        return [
            self.autopilot(heartbeat),
            self.autopilot(lambda m: attitude(m, t_us // 1000)),
            self.autopilot(lambda m: imu(m, t_us)),
            self.camera(lambda m: camera(m, t_us)),
        ]

    def valid(self, d: Draw) -> bytes:
        t_us = self.BASE_US + d.integer(1, 10**9)
        return d.pick(
            [
                lambda: self.autopilot(lambda m: attitude(m, t_us // 1000)),
                lambda: self.autopilot(lambda m: imu(m, t_us)),
                lambda: self.camera(lambda m: camera(m, t_us)),
            ]
        )()

    def datagram(self, d: Draw) -> Datagram:
        kind = d.integer(0, 9 if self.key else 7)
        if kind <= 1:
            return d.blob(280), None
        if kind == 2:
            return truncated(d, self.valid(d)), "malformed"
        if kind == 3:
            return bit_flipped(d, self.valid(d)), None
        if kind == 4:
            return bad_crc(d, self.valid(d)), "malformed"
        unsigned = "unsigned" if self.key else None
        t_us = self.BASE_US + d.integer(1, 10**9)
        if kind == 5:  # NaN/inf in a field the companion uses
            bad = d.pick(NON_FINITE)
            frame = d.pick(
                [
                    lambda: self.plain_autopilot(lambda m: attitude(m, t_us // 1000, bad)),
                    lambda: self.plain_autopilot(lambda m: imu(m, t_us, bad)),
                    lambda: self.plain_camera(lambda m: camera(m, t_us, bad)),
                ]
            )()
            return frame, unsigned or "non_finite"
        if kind == 6:  # another system, another component, or the wrong component for the message
            other = Packer(d.pick([2, d.integer(3, 255)]), d.pick([1, 100]))
            wrong_comp = Packer(1, d.pick([0, 25, 191, d.integer(101, 255)]))
            return d.pick(
                [
                    lambda: other(lambda m: camera(m, t_us)),
                    lambda: wrong_comp(heartbeat),
                    lambda: self.plain_autopilot(lambda m: camera(m, t_us)),
                ]
            )(), unsigned or "ignored"
        if kind == 7:  # a replay of what the vehicle sent (unsigned: an old measurement)
            stamped = self.baseline[1:] if not self.key else self.baseline
            return stamped[d.integer(0, len(stamped) - 1)], "replayed" if self.key else "stale"
        if kind == 8:
            return self.plain_autopilot(heartbeat), "unsigned"
        return self.forger(heartbeat), "bad_signature"


class LinkTarget:
    """The companion's real VehicleLink and a fake vehicle socket feeding it."""

    CHUNK = 64  # fits the link's default socket buffer

    def __init__(self, key: bytes | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.link = VehicleLink(LinkConfig(vehicle_port=self.sock.getsockname()[1], signing_key=key))
        self.key = key
        self.fuzz = CompanionFuzz(key, baseline=[])
        self.expected = {f.name: 0 for f in fields(type(self.link.counters))}
        self.sent = 0
        self.fuzz.baseline = self.fuzz.legitimate(CompanionFuzz.BASE_US)
        self.baseline_items = self.deliver([(frame, "messages_accepted") for frame in self.fuzz.baseline])
        self.status = self.link.status

    def deliver(self, datagrams: list[Datagram]) -> list[object]:
        items: list[object] = []
        for start in range(0, len(datagrams), self.CHUNK):
            chunk = datagrams[start : start + self.CHUNK]
            for data, counter in chunk:
                self.sock.sendto(data, self.link.local_address)
                if counter is not None:
                    self.expected[counter] += 1
            self.sent += len(chunk)
            DELIVERED["companion"] += len(chunk)
            deadline = time.monotonic() + 5.0
            while self.link.counters.datagrams_received < self.sent:
                items += self.link.poll(0.05)
                assert time.monotonic() < deadline, "the link stopped reading"
        return items

    def close(self) -> None:
        self.link.close()
        self.sock.close()


@pytest.fixture(scope="module", params=[None, KEY], ids=["unsigned", "signed"])
def link_target(request) -> Iterator[LinkTarget]:
    target = LinkTarget(request.param)
    assert len(target.baseline_items) == 4  # the legitimate frames got through
    yield target
    try:
        assert_link_counts(target)
        # still working: a vehicle clock far ahead (2^40 us) is taken once three frames confirm it
        # (LinkConfig.clock_confirm_frames), then its frames are delivered
        deliveries = [
            target.deliver([(frame, None) for frame in target.fuzz.legitimate(2**40 + k * 33_333)])
            for k in range(4)
        ]
        assert [type(i).__name__ for i in deliveries[2]].count("VehicleReboot") == 1
        assert len(deliveries[3]) == 4
    finally:
        target.close()


def assert_link_counts(target: LinkTarget) -> None:
    c, expected = target.link.counters, target.expected
    for name, n in expected.items():
        assert getattr(c, name) >= n, name
    # (random bytes and bit flips also add to malformed, unsigned, bad_signature and ignored:
    # the link counts unknown message ids as ignored)
    exact = ("replayed", "non_finite", "stale") if target.key else ("non_finite", "stale")
    assert {n: getattr(c, n) for n in exact} == {n: expected[n] for n in exact}
    assert c.messages_accepted == expected["messages_accepted"]  # nothing of the fuzz was delivered
    assert c.datagrams_received == target.sent
    if not target.key:
        assert c.unsigned == c.bad_signature == c.replayed == 0
    assert target.link.status == target.status  # no forged HEARTBEAT changed what the companion believes


def link_fuzz(target: LinkTarget, d: Draw, n: int) -> None:
    items = target.deliver([target.fuzz.datagram(d) for _ in range(n)])
    assert items == []
    assert_link_counts(target)


@pytest.mark.slow
def test_seeded_fuzz_into_the_companion_link(link_target: LinkTarget) -> None:
    started = time.monotonic()
    link_fuzz(link_target, SeededDraw(7 + (link_target.key is not None)), SEEDED_PER_SIDE // 2)
    assert time.monotonic() - started < 30.0


@pytest.mark.slow
@FUZZ_SETTINGS
@given(data=st.data())
def test_hypothesis_fuzz_into_the_companion_link(link_target: LinkTarget, data: st.DataObject) -> None:
    d = HypothesisDraw(data)
    link_fuzz(link_target, d, d.integer(*HYPOTHESIS_BATCH))


def test_at_least_100000_datagrams_per_side() -> None:
    """Last in the file: the fuzz volume the issue asks for, per side (both key settings together;
    run the whole file, a -k selection sends less)."""
    if not all(DELIVERED.values()):
        pytest.skip("the fuzz tests of one side were not selected")
    assert DELIVERED["vehicle"] >= 100_000 and DELIVERED["companion"] >= 100_000, DELIVERED
