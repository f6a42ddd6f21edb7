"""The link cannot be captured and recovers by itself (docs/safety.md): ``udpin`` adopts only a
sender whose frames are the vehicle's (a garbage datagram at start-up blinds nothing), finds a
vehicle whose source port changed, a TCP link reconnects after its peer closes, and a tlog that
cannot be written costs the log, never the flight. Real UDP and TCP sockets on 127.0.0.1, the
project's simulator as the vehicle."""

from __future__ import annotations

import logging
import socket
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from serving import served

from companion.link import ImuMeasurement, LinkConfig, VehicleLink
from companion.mavlink.transport import TcpClient
from companion.models import quadrotor as quad
from companion.tools.harness import free_port
from sim_vehicle.config import ServerConfig
from sim_vehicle.physics import PhysicsConfig, QuadrotorSim
from sim_vehicle.server import SimVehicleServer


def _vehicle(serve: str) -> SimVehicleServer:
    """The simulator, real time, also serving ``serve`` (a udpout to the companion, or a tcp server)."""
    sim = QuadrotorSim(quad.QuadrotorParams(), None, PhysicsConfig(seed=2))
    return SimVehicleServer(sim, ServerConfig(port=0, serve=(serve,)))


def _imu_within(link: VehicleLink, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(isinstance(item, ImuMeasurement) for item in link.poll(0.1)):
            return True
    return False


@pytest.mark.slow
def test_udpin_adopts_the_vehicle_not_the_first_sender() -> None:
    port = free_port(socket.SOCK_DGRAM)
    with VehicleLink(LinkConfig(vehicle=f"udpin:127.0.0.1:{port}")) as link:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as intruder:
            intruder.sendto(b"\xfd\x09garbage at start-up", ("127.0.0.1", port))
            other = mavlink2.MAVLink(None, srcSystem=9, srcComponent=1)  # well formed, another system
            intruder.sendto(other.heartbeat_encode(2, 12, 0, 0, 4).pack(other), ("127.0.0.1", port))
            with served(_vehicle(f"udpout:127.0.0.1:{port}")):
                streams = link.connect(10.0)  # before: the garbage's sender was "the vehicle"
                assert streams.status.armed is False and _imu_within(link, 2.0)
    assert link.counters.other_address >= 2


@pytest.mark.slow
def test_udpin_finds_a_vehicle_whose_source_port_changed() -> None:
    port = free_port(socket.SOCK_DGRAM)
    with VehicleLink(LinkConfig(vehicle=f"udpin:127.0.0.1:{port}", readopt_after_s=0.5)) as link:
        with served(_vehicle(f"udpout:127.0.0.1:{port}")):
            link.connect(10.0)
        with served(_vehicle(f"udpout:127.0.0.1:{port}")):  # restarted: a new source port
            assert _imu_within(link, 5.0)  # before: dropped as another address, for good


@pytest.mark.slow
def test_a_tcp_link_reconnects_after_its_peer_closes(caplog) -> None:
    port = free_port(socket.SOCK_STREAM)
    caplog.set_level(logging.WARNING, logger="companion.mavlink.transport")
    with served(_vehicle(f"tcp:127.0.0.1:{port}")):
        link = VehicleLink(LinkConfig(vehicle=f"tcp:127.0.0.1:{port}"))
        link.connect(10.0)
    with link:
        for _ in range(10):
            link.poll(0.1)  # what was on its way, then nothing: the peer is gone, and nothing raised
        with served(_vehicle(f"tcp:127.0.0.1:{port}")):
            assert _imu_within(link, 10.0)  # before: every poll raised ConnectionError, for good
    assert "lost" in caplog.text and "reconnected (reconnect 1)" in caplog.text


@pytest.mark.slow
def test_a_tlog_that_cannot_be_written_costs_the_log_not_the_link(tmp_path: Path) -> None:
    full = Path("/dev/full")  # every write fails: ENOSPC, as a full disk
    with served(_vehicle("udpout:127.0.0.1:9")) as server:  # (its extra link unused here)
        config = LinkConfig(vehicle_port=server.address[1], tlog_path=full)
        with VehicleLink(config) as link:
            link.connect(10.0)
            assert _imu_within(link, 2.0)
    assert link.counters.tlog_errors > 0


def test_a_refused_tcp_connect_says_so_after_its_timeout() -> None:
    port = free_port(socket.SOCK_STREAM)  # nothing listens there
    with pytest.raises(ConnectionRefusedError, match=rf"TCP 127\.0\.0\.1:{port} refused the connection"):
        TcpClient("127.0.0.1", port, connect_timeout_s=0.3)  # before: AttributeError from close()
