"""Predictions between vehicles over real Zenoh: through the shipped fleet router (a real
`lqgo router` process, the vehicles' sessions opened with the shipped fleet-vehicle config), each
vehicle hears every other's prediction and never its own, and a malformed one is refused and
counted, never raised."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.control.neighbours import NeighbourTable, SharedPrediction
from companion.tools.harness import free_port
from mission.zenoh_config import ZenohSettings, prediction_key
from mission.zenoh_io import PredictionExchange, open_session
from tests.waiting import wait_until

ZENOH = Path(__file__).resolve().parents[1] / "mission" / "zenoh"


def _prediction(vehicle: int, time_s: float) -> SharedPrediction:
    times = np.array([0.0, 0.2, 0.4])
    mean = np.array([[1.0 * vehicle, 2.0, 1.2]] * 3)
    return SharedPrediction(vehicle, time_s, 0.25, times, mean, np.repeat(0.01 * np.eye(3)[None], 3, axis=0))


@pytest.fixture
def router():
    port = free_port(socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{port}"
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "router",
        "--zenoh-config",
        str(ZENOH / "fleet-router.json5"),
    ]
    proc = subprocess.Popen([*cmd, "--listen", endpoint], stdout=subprocess.PIPE, text=True)
    try:
        assert "lqgo router: Zenoh router" in proc.stdout.readline()
        yield endpoint
    finally:
        proc.terminate()
        assert proc.wait(10) == 0  # SIGTERM stops it cleanly


def _vehicle(router_endpoint: str, vehicle: int):
    settings = ZenohSettings(
        connect=(router_endpoint,),
        listen=(f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}",),
        config_file=str(ZENOH / "fleet-vehicle.json5"),
    )
    session = open_session(settings)
    table = NeighbourTable(vehicle)
    return session, table, PredictionExchange(session, vehicle, table.offer)


def test_vehicles_hear_each_other_through_the_router(router):
    fleet = [_vehicle(router, k) for k in (1, 2, 3)]
    try:
        expected = {k: [j for j in (1, 2, 3) if j != k] for k in (1, 2, 3)}

        def everyone_heard() -> bool:  # each shares every "cycle", as the daemon does
            for k, (_, _, exchange) in enumerate(fleet, start=1):
                exchange.share(_prediction(k, 10.0 + k).to_json())
            return all(
                [n.vehicle for n in t.snapshot()] == expected[k] for k, (_, t, _) in enumerate(fleet, 1)
            )

        assert wait_until(everyone_heard, 15.0), [t.snapshot() for _, t, _ in fleet]
        for k, (_, table, _) in enumerate(fleet, start=1):
            assert [n.time_s for n in table.snapshot()] == [10.0 + j for j in expected[k]]
        session, table, _ = fleet[0]
        session.put(prediction_key(7), b'{"version": 1, "vehicle": 7}')  # a broken sender
        assert wait_until(lambda: fleet[1][1].rejected == 1, 10.0)
        assert "time_s must be a finite number" in fleet[1][1].last_problem
        assert 7 not in [n.vehicle for n in fleet[1][1].snapshot()]
    finally:
        for session, _, exchange in fleet:
            exchange.close()
            session.close()
