"""A child that binds its own port (port 0) and says which, instead of a port picked and released
by its parent (another process could take it in between): ``lqgo sim --port 0 --port-fd FD`` and
companion.tools.processes.start_saying_port, the harness's way to start the simulator. The wait
is on a pipe: the child's line or its exit ends it, and a child that says nothing is stopped."""

from __future__ import annotations

import socket
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.tools.harness import FlightHarness, HarnessConfig
from companion.tools.launch import SimArgs
from companion.tools.processes import start_saying_port, stop_processes
from mission.examples import resolve_mission

HEARD_WITHIN_S = 30.0  # wall: a give-up for the simulator's first HEARTBEAT


def _heartbeat_from(port: int) -> mavlink2.MAVLink_heartbeat_message:
    """A ground station's HEARTBEAT to 127.0.0.1:``port`` (the simulator streams to whoever sends it
    one), and the first HEARTBEAT heard back from that port."""
    mav = mavlink2.MAVLink(None, 255, 190)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.settimeout(HEARD_WITHIN_S)
        beat = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        gcs.sendto(beat.pack(mav), ("127.0.0.1", port))
        while True:
            data, sender = gcs.recvfrom(65536)
            heard = [m for m in mav.parse_buffer(data) or [] if m.get_type() == "HEARTBEAT"]
            if heard:
                assert sender == ("127.0.0.1", port)
                return heard[0]


@pytest.mark.slow
def test_the_simulator_binds_a_free_port_and_says_which(tmp_path: Path) -> None:
    args = SimArgs(port=0, autopilot="ardupilot")
    sim, port = start_saying_port(lambda fd: replace(args, port_fd=fd).to_argv(), tmp_path / "sim.log")
    try:
        assert port > 0 and sim.poll() is None
        heartbeat = _heartbeat_from(port)
        assert heartbeat.get_srcSystem() == 1 and heartbeat.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
    finally:
        assert stop_processes(sim) == [0]
    assert f"MAVLink 2 on udp 127.0.0.1:{port} " in (tmp_path / "sim.log").read_text()


@pytest.mark.slow
def test_a_simulator_that_cannot_start_says_why_instead_of_a_port(tmp_path: Path) -> None:
    args = SimArgs(port=0, extra=("--world", "/nonexistent/world.json"))
    with pytest.raises(OSError, match="said no port \\(exit 2\\)") as raised:
        start_saying_port(lambda fd: replace(args, port_fd=fd).to_argv(), tmp_path / "sim.log")
    assert "sim_vehicle: cannot start:" in str(raised.value)


def test_a_child_that_never_says_is_stopped_at_the_give_up(tmp_path: Path) -> None:
    silent = [sys.executable, "-c", "import time; time.sleep(600)"]
    with pytest.raises(OSError, match="said no port \\(none in 0.5 s: stopped\\); its log .*silent.log"):
        start_saying_port(lambda fd: silent, tmp_path / "silent.log", give_up_s=0.5)


@pytest.mark.slow
def test_the_flight_harness_hands_its_companion_the_port_its_simulator_said(tmp_path: Path) -> None:
    """``lqgo fly``'s harness starts ``lqgo sim --port 0`` and gives the companion (and its truth
    recorder) the port the simulator bound: no port picked and released."""
    mission, data = resolve_mission("3-window")
    with FlightHarness(mission, data, HarnessConfig(out_dir=tmp_path, quiet=True, record=False)) as h:
        sim_argv = Path(f"/proc/{h.sim.pid}/cmdline").read_bytes().split(b"\0")
        companion_argv = Path(f"/proc/{h.companion.pid}/cmdline").read_bytes().split(b"\0")
        banner = (h.run_dir / "sim.log").read_text()
    assert sim_argv[sim_argv.index(b"--port") + 1] == b"0"
    assert f"MAVLink 2 on udp 127.0.0.1:{h.vehicle_port} " in banner
    assert companion_argv[companion_argv.index(b"--vehicle-port") + 1] == str(h.vehicle_port).encode()
