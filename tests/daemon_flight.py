"""A flight of the companion daemon (``lqgo companion``, a process) against a simulator server in
the test's process (tests/serving.py: its personality and streams within the test's reach), over
real UDP and a real Zenoh session: the mission uploaded as a ground station uploads it, the
daemon's events collected."""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from serving import served

from companion.tools.harness import free_port
from companion.tools.launch import CompanionArgs
from mission.schema import Mission
from sim_vehicle import cli as sim_cli
from sim_vehicle.server import SimVehicleServer

SUMMARY = "companion-summary.json"  # the daemon's --summary-json, in the flight's folder


def sim_server(world: Path, mission: Mission, *flags: str) -> SimVehicleServer:
    """``lqgo sim --world W --start X Y --lockstep FLAGS`` in this process."""
    parser = argparse.ArgumentParser()
    sim_cli.add_arguments(parser)
    start = [f"{mission.start[0]:g}", f"{mission.start[1]:g}"]
    argv = ["--world", str(world), "--port", "0", "--seed", "0", "--start", *start, "--lockstep", *flags]
    return sim_cli.build_server(parser.parse_args(argv))


STOP_GIVE_UP_S = 60.0  # wall s from SIGINT to exit before a hung daemon is killed (and the test fails)


@contextlib.contextmanager
def running_companion(
    server: SimVehicleServer, mission: Mission, data: dict[str, Any], folder: Path, *flags: str
) -> Iterator[tuple[subprocess.Popen, list[dict[str, Any]]]]:
    """``lqgo companion --world W FLAGS`` (a process of its own) against ``server``, ``data`` (the
    mission's JSON) uploaded and accepted: (the process, its events so far, growing) for the
    block; then stopped (SIGINT: :func:`stop`). ``folder`` holds the world file, its log and its
    summary (``companion-summary.json``)."""
    from mission.zenoh_config import ZenohSettings
    from mission.zenoh_io import open_session, subscribe_events, upload_mission

    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    world = folder / "world.json"
    world.write_text(json.dumps(data))
    events: list[dict[str, Any]] = []
    with served(server):
        args = CompanionArgs(
            world=world,
            vehicle_port=server.address[1],
            listen=endpoint,
            summary_json=folder / SUMMARY,
            extra=tuple(flags),
        )
        with (folder / "companion.log").open("w") as log:
            companion = subprocess.Popen(args.to_argv(), stdout=log, stderr=subprocess.STDOUT)
        session = open_session(ZenohSettings.client(endpoint))
        subscriber = subscribe_events(session, mission.vehicle, events.append)
        try:
            deadline = time.monotonic() + 180.0  # a give-up: a loaded machine starts a daemon slowly
            while not _uploaded(session, upload_mission, mission, data):
                assert time.monotonic() < deadline and companion.poll() is None, (
                    "the daemon never took the mission"
                )
            yield companion, events
        finally:
            subscriber.undeclare()
            session.close()
            stop(companion)


def fly(
    server: SimVehicleServer,
    mission: Mission,
    data: dict[str, Any],
    folder: Path,
    *flags: str,
    timeout_s: float = 600.0,  # wall: a give-up (the flight is lock-step, its result the same)
) -> tuple[dict[str, Any], list[dict[str, Any]], int]:
    """Fly ``data`` (the mission's JSON) with ``lqgo companion --world W FLAGS``
    (:func:`running_companion`) until goal_reached or ``timeout_s`` (wall), then stop it (SIGINT):
    (its summary, its events, the simulator's collisions)."""
    with running_companion(server, mission, data, folder, *flags) as (companion, events):
        deadline = time.monotonic() + timeout_s
        while not any(e.get("event") == "goal_reached" for e in list(events)):
            assert companion.poll() is None, (
                f"the companion exited: {(folder / 'companion.log').read_text()[-2000:]}"
            )
            if time.monotonic() > deadline:
                break
            time.sleep(0.05)
    return json.loads((folder / SUMMARY).read_text()), events, server.sim.collision_count


def stop(companion: subprocess.Popen) -> None:
    """SIGINT, as a service manager or Ctrl-C stops the daemon, and wait for it to exit. A daemon
    not gone ``STOP_GIVE_UP_S`` later is hung (its stop is bounded: docs/fault-tolerance.md): it
    is killed and the test fails."""
    if companion.poll() is not None:
        return
    companion.send_signal(signal.SIGINT)
    try:
        companion.wait(STOP_GIVE_UP_S)
    except subprocess.TimeoutExpired:
        companion.kill()
        companion.wait(10.0)
        raise AssertionError(f"the companion did not exit within {STOP_GIVE_UP_S:.0f} s of SIGINT") from None


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (Linux): a zombie, exited and waiting to be reaped, does not."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _uploaded(session: Any, upload_mission: Any, mission: Mission, data: dict[str, Any]) -> bool:
    try:
        return bool(upload_mission(session, mission.vehicle, data, timeout_s=2.0)["accepted"])
    except TimeoutError:
        return False
