"""A flight of the companion daemon (companion.daemon.Companion, on a thread of the test) against
a simulator server (tests/serving.py, another thread), over real UDP and a real Zenoh session:
the mission uploaded as a ground station uploads it, the daemon's events collected."""

from __future__ import annotations

import argparse
import socket
import threading
import time
from pathlib import Path
from typing import Any

from serving import served

from companion.link import LinkConfig
from companion.models.quadrotor import QuadrotorParams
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
    params: QuadrotorParams | None = None,
    tlog: Path | None = None,
    timeout_s: float = 180.0,
) -> tuple[dict[str, Any], list[dict[str, Any]], int]:
    """Fly ``data`` (the mission's JSON) with the daemon (the vehicle model ``params``, default the
    paper's) until goal_reached or ``timeout_s`` (wall): (its summary, its events, the
    simulator's collisions)."""
    from companion.daemon import Companion, CompanionConfig
    from mission.zenoh_config import ZenohSettings
    from mission.zenoh_io import open_session, subscribe_events, upload_mission

    endpoint = f"tcp/127.0.0.1:{_free_tcp_port()}"
    events: list[dict[str, Any]] = []
    with served(server):
        config = CompanionConfig(
            link=LinkConfig(vehicle_port=server.address[1], tlog_path=tlog),
            zenoh=ZenohSettings.server(endpoint),
            world=mission.world,
        )
        companion = Companion(config, params)
        stop, summary = threading.Event(), {}
        thread = threading.Thread(target=lambda: summary.update(companion.run(stop)))
        thread.start()
        session = open_session(ZenohSettings.client(endpoint))
        subscriber = subscribe_events(session, mission.vehicle, events.append)
        try:
            deadline = time.monotonic() + 60.0
            while not _uploaded(session, upload_mission, mission, data):
                assert time.monotonic() < deadline and thread.is_alive(), "the daemon never took the mission"
            deadline = time.monotonic() + timeout_s
            while not any(e.get("event") == "goal_reached" for e in list(events)):
                assert thread.is_alive(), "the daemon's loop ended"
                if time.monotonic() > deadline:
                    break
                time.sleep(0.05)
        finally:
            subscriber.undeclare()
            session.close()
            stop.set()
            thread.join(30.0)
            companion.close()
        return summary, events, server.sim.collision_count


def _uploaded(session: Any, upload_mission: Any, mission: Mission, data: dict[str, Any]) -> bool:
    try:
        return bool(upload_mission(session, mission.vehicle, data, timeout_s=2.0)["accepted"])
    except TimeoutError:
        return False
