"""Any MAVLink link, as MAVProxy and MAVSDK take it (docs/wire-protocol.md, "Connections"):
``lqgo companion --vehicle udpout|udpin|tcp|serial:...`` against ``lqgo sim --serve ...``, flown
end to end; and UDP to a non-loopback address, which used to fail with EINVAL."""

from __future__ import annotations

import os
import select
import socket
import threading
import tty
from contextlib import contextmanager
from typing import Iterator

import pytest

from companion.cli import main
from companion.mavlink.transport import Endpoint, EndpointError, parse_endpoint
from companion.tools.harness import FlightHarness, HarnessConfig, free_port
from mission.examples import resolve_mission

MISSION, DATA = resolve_mission("3-window")


@pytest.mark.parametrize(
    "text, endpoint",
    [
        ("udpout:127.0.0.1:14560", Endpoint("udpout", "127.0.0.1", 14560)),
        ("udpin:0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("tcp:localhost:5760", Endpoint("tcp", "localhost", 5760)),
        ("serial:/dev/ttyAMA0:921600", Endpoint("serial", "/dev/ttyAMA0", 921600)),
    ],
)
def test_connection_strings_parse_and_print_back(text, endpoint):
    assert parse_endpoint(text) == endpoint and str(endpoint) == text


@pytest.mark.parametrize(
    "text", ["udp:1.2.3.4:5", "serial:/dev/ttyS0", "tcp::5760", "udpout:h:70000", "14560"]
)
def test_a_bad_connection_string_says_what_is_expected(text):
    with pytest.raises(EndpointError, match="expected udpout:HOST:PORT|port 70000"):
        parse_endpoint(text)


def test_the_companion_refuses_a_bad_vehicle_argument_in_one_line(capsys):
    assert main(["companion", "--world-from-mission", "--vehicle", "com3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("companion: cannot start: 'com3' is not a MAVLink connection: expected udpout:")
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_serial_port_that_cannot_be_opened_is_named(capsys):
    assert main(["companion", "--world-from-mission", "--vehicle", "serial:/dev/no-such-uart:57600"]) == 2
    err = capsys.readouterr().err
    assert "cannot open serial port /dev/no-such-uart" in err and "Traceback" not in err


@contextmanager
def pty_pair() -> Iterator[tuple[str, str]]:
    """Two pseudo-terminals joined back to back (a null-modem cable): bytes written to one's
    device come out of the other's. Yields the two device paths."""
    ends = [os.openpty() for _ in range(2)]
    for _, slave in ends:
        tty.setraw(slave)
    masters = [master for master, _ in ends]
    stop = threading.Event()

    def bridge() -> None:
        while not stop.is_set():
            ready, _, _ = select.select(masters, [], [], 0.05)
            for fd in ready:
                try:
                    data = os.read(fd, 65536)
                except OSError:  # no process has the other end open yet
                    continue
                os.write(masters[1 - masters.index(fd)], data)

    thread = threading.Thread(target=bridge, daemon=True)
    thread.start()
    try:
        yield os.ttyname(ends[0][1]), os.ttyname(ends[1][1])
    finally:
        stop.set()
        thread.join(2.0)
        for master, slave in ends:
            os.close(master)
            os.close(slave)


def _fly(tmp_path, sim_args: tuple[str, ...], companion_args: tuple[str, ...]) -> dict:
    config = HarnessConfig(out_dir=tmp_path, quiet=True, sim_args=sim_args, companion_args=companion_args)
    with FlightHarness(MISSION, DATA, config) as h:
        assert h.upload(h.data)["accepted"]
        assert h.wait_for_goal(timeout_s=90)
    return h.summary({"accepted": True})


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["serial", "tcp", "udpin"])
def test_3window_flies_over_each_kind_of_link(tmp_path, kind):
    """The simulator serves the link beside its UDP port (which the harness's truth listener
    uses); the companion reaches it over that link only."""
    if kind == "serial":
        with pty_pair() as (vehicle_uart, companion_uart):
            summary = _fly(
                tmp_path,
                ("--serve", f"serial:{vehicle_uart}:921600"),
                ("--vehicle", f"serial:{companion_uart}:921600"),
            )
    else:
        port = free_port(socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM)
        serve = f"tcp:127.0.0.1:{port}" if kind == "tcp" else f"udpout:127.0.0.1:{port}"
        summary = _fly(tmp_path, ("--serve", serve), ("--vehicle", f"{kind}:127.0.0.1:{port}"))
    assert summary["goal_reached"] and summary["collisions"] == 0, summary


def _lan_address() -> str | None:
    """An IPv4 address of this machine that is not the loopback (the interface a default route
    would use; no packet is sent), or None."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect(("10.255.255.255", 1))
        address = probe.getsockname()[0]
    except OSError:
        return None
    finally:
        probe.close()
    return None if address.startswith("127.") else address


@pytest.mark.slow
def test_udp_to_a_non_loopback_address_flies(tmp_path):
    """Before: the companion's socket was bound to 127.0.0.1, so sending to a LAN address failed
    with EINVAL and the daemon died."""
    address = _lan_address()
    if address is None:
        pytest.skip("this machine has no non-loopback IPv4 address")
    summary = _fly(tmp_path, ("--host", "0.0.0.0"), ("--vehicle-host", address))
    assert summary["goal_reached"] and summary["collisions"] == 0, summary
