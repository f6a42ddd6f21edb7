"""A flight of the companion daemon (``lqgo companion``, a process) against a simulator server in
the test's process (tests/serving.py: its personality and streams within the test's reach), over
real UDP and a real Zenoh session: the mission uploaded as a ground station uploads it, the
daemon's events collected."""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from serving import served

from mission.schema import Mission
from sim_vehicle import cli as sim_cli
from sim_vehicle.server import SimVehicleServer


def sim_server(world: Path, mission: Mission, *flags: str) -> SimVehicleServer:
    """``lqgo sim --world W --start X Y --lockstep FLAGS`` in this process."""
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    start = [f"{mission.start[0]:g}", f"{mission.start[1]:g}"]
    argv = ["--world", str(world), "--port", "0", "--seed", "0", "--start", *start, "--lockstep", *flags]
    return sim_cli.build_server(parser.parse_args(argv))


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly(
    server: SimVehicleServer,
    mission: Mission,
    data: dict[str, Any],
    folder: Path,
    *flags: str,
    timeout_s: float = 180.0,
) -> tuple[dict[str, Any], list[dict[str, Any]], int]:
    """Fly ``data`` (the mission's JSON) with ``lqgo companion --world W FLAGS`` (a process of its
    own) until goal_reached or ``timeout_s`` (wall), then stop it (SIGINT): (its summary, its
    events, the simulator's collisions). ``folder`` holds the world file, its log and summary."""
    from mission.zenoh_config import ZenohSettings
    from mission.zenoh_io import open_session, subscribe_events, upload_mission

    endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
    world, summary_path = folder / "world.json", folder / "companion-summary.json"
    world.write_text(json.dumps(data))
    events: list[dict[str, Any]] = []
    with served(server):
        command = [
            sys.executable,
            "-m",
            "companion.cli",
            "companion",
            "--vehicle-port",
            str(server.address[1]),
        ]
        command += ["--world", str(world), "--listen", endpoint, "--summary-json", str(summary_path), *flags]
        with (folder / "companion.log").open("w") as log:
            companion = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
        session = open_session(ZenohSettings.client(endpoint))
        subscriber = subscribe_events(session, mission.vehicle, events.append)
        try:
            deadline = time.monotonic() + 60.0
            while not _uploaded(session, upload_mission, mission, data):
                assert time.monotonic() < deadline and companion.poll() is None, (
                    "the daemon never took the mission"
                )
            deadline = time.monotonic() + timeout_s
            while not any(e.get("event") == "goal_reached" for e in list(events)):
                assert companion.poll() is None, (
                    f"the companion exited: {(folder / 'companion.log').read_text()[-2000:]}"
                )
                if time.monotonic() > deadline:
                    break
                time.sleep(0.05)
        finally:
            subscriber.undeclare()
            session.close()
            _stop(companion, summary_path)
        return json.loads(summary_path.read_text()), events, server.sim.collision_count


def _stop(companion: subprocess.Popen, summary_path: Path) -> None:
    """SIGINT, then wait for its summary; a process still there 10 s after writing it (its prewarm
    pool finishing a chunk of models on a loaded machine) is killed: the flight is over."""
    if companion.poll() is not None:
        return
    companion.send_signal(signal.SIGINT)
    deadline = time.monotonic() + 60.0
    while not summary_path.exists() and companion.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    try:
        companion.wait(10.0)
    except subprocess.TimeoutExpired:
        companion.kill()
        companion.wait(10.0)


def _uploaded(session: Any, upload_mission: Any, mission: Mission, data: dict[str, Any]) -> bool:
    try:
        return bool(upload_mission(session, mission.vehicle, data, timeout_s=2.0)["accepted"])
    except TimeoutError:
        return False
