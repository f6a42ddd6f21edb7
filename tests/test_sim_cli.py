"""`sim-vehicle` / `lqgo sim` as a user runs it: banner with the address, Ctrl-C, summary JSON."""

import json
import math
import re
import signal
import subprocess
import sys

import pytest

from companion.cli import build_parser
from sim_vehicle.client import SimClient


def test_lqgo_has_the_sim_subcommand():
    args = build_parser().parse_args(["sim", "--lockstep", "--noise-scale", "2", "--seed", "4"])
    assert args.func.__module__ == "sim_vehicle.cli" and args.lockstep and args.noise_scale == 2.0


def test_unset_flags_keep_the_configs_defaults():
    from sim_vehicle.autopilot import Px4Autopilot
    from sim_vehicle.cli import build_server
    from sim_vehicle.config import ServerConfig
    from sim_vehicle.physics import PhysicsConfig

    server = build_server(build_parser().parse_args(["sim", "--port", "0"]))
    try:
        assert server.config == ServerConfig(port=0)
        assert server.sim.config == PhysicsConfig()
        assert server.autopilot.loss_timeout_s == Px4Autopilot(server.sim.params).loss_timeout_s
    finally:
        server.close()
    given = [
        "--host",
        "127.0.0.2",
        "--lockstep-wait",
        "0.5",
        "--start",
        "2",
        "3",
        "--start-yaw",
        "90",
        "--seed",
        "4",
        "--noise-scale",
        "0",
    ]
    server = build_server(build_parser().parse_args(["sim", "--port", "0", *given]))
    try:
        assert (server.config.host, server.config.lockstep_wait_s) == ("127.0.0.2", 0.5)
        assert server.sim.config.start_enu_m == (2.0, 3.0)
        assert abs(server.sim.config.start_yaw_rad - math.pi / 2) < 1e-12
        assert (server.sim.config.seed, server.sim.config.noise_scale) == (4, 0.0)
    finally:
        server.close()


@pytest.mark.slow
def test_prints_where_it_listens_and_stops_cleanly_on_ctrl_c(tmp_path):
    summary = tmp_path / "summary.json"
    world = tmp_path / "world.json"
    sphere = {"type": "sphere", "center": [5, 2.5, 1], "radius": 0.5}
    world.write_text(json.dumps({"world": {"obstacles": [sphere]}}))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim_vehicle.cli",
            "--port",
            "0",
            "--world",
            str(world),
            "--summary-json",
            str(summary),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        first = proc.stdout.readline()
        match = re.search(r"udp 127\.0\.0\.1:(\d+)", first)
        assert match, first
        with SimClient(("127.0.0.1", int(match.group(1)))) as client:
            assert client.wait("HEARTBEAT", 5.0).type == 2  # MAV_TYPE_QUADROTOR
            client.send_bytes(b"not mavlink")
            client.wait("ATTITUDE", 2.0)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0
    assert "stopped at t=" in out and "summary written" in out
    data = json.loads(summary.read_text())
    assert data["schema_version"] == 1 and data["collisions"] == 0 and data["packets"]["malformed"] == 1
    # landed at the default start (1, 1, 0): centre distance |(4, 1.5, 1)|, minus both radii
    assert abs(data["min_clearance_m"] - (math.dist((5, 2.5, 1), (1, 1, 0)) - 0.5 - 0.25)) < 1e-6


@pytest.mark.slow
def test_bad_world_file_is_reported(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "sim_vehicle.cli", "--port", "0", "--world", str(tmp_path / "missing.json")],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert proc.returncode == 2 and "cannot start" in proc.stderr


@pytest.mark.slow
def test_a_fleet_is_n_vehicles_on_the_ports_they_bound_with_their_own_seeds(tmp_path):
    """lqgo sim --vehicles 3 --port 0 --port-fd FD: systems 1-3, each on a port it bound and said
    (as the fleet harness starts it; with --port P they are P, P + 1, P + 2), seeds 0, 1000, 2000,
    starts 1.5 m apart; the fleet summary lists each; a --start count that fits no vehicle count is
    refused with the reason."""
    from companion.tools.processes import start_saying_ports

    out = tmp_path / "fleet.json"
    cmd = [sys.executable, "-m", "companion.cli", "sim", "--vehicles", "3", "--port", "0"]
    flags = ["--start", "1", "1", "--duration", "0.2", "--summary-json", str(out)]
    sim, ports = start_saying_ports(lambda fd: [*cmd, *flags, "--port-fd", str(fd)], tmp_path / "sim.log")
    assert sim.wait(timeout=60) == 0  # it stops itself after its --duration (a give-up here)
    stdout = (tmp_path / "sim.log").read_text()
    assert len(set(ports)) == 3 and all(port > 0 for port in ports)
    assert f"udp 127.0.0.1:{ports[0]}  (system 1:" in stdout
    assert f"vehicle 3: udp 127.0.0.1:{ports[2]}, seed 2000, landed at (4, 1) m" in stdout
    summary = json.loads(out.read_text())
    assert [v["vehicle"] for v in summary["vehicles"]] == [1, 2, 3]
    assert [v["seed"] for v in summary["vehicles"]] == [0, 1000, 2000]
    assert summary["inter_vehicle_collisions"] == 0 and summary["min_separation_m"] > 0.9
    bad = subprocess.run(
        [*cmd, "--start", "1", "1", "--start", "2", "2"], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "--start given 2 times for --vehicles 3" in bad.stderr
