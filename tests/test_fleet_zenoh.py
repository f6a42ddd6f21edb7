"""A fleet over real Zenoh through the shipped fleet router, over TLS with the shipped access-control
lists (mission/zenoh/fleet-router.json5, fleet-vehicle.json5; certificates from the shipped
make-certs.sh --vehicles): a real `lqgo router` process, the vehicles' sessions opened with the
shipped vehicle config and each vehicle's own certificate. Each vehicle hears every other's
prediction and never its own; a malformed one is refused and counted, never raised; a vehicle's
certificate cannot put another vehicle's prediction nor upload a mission, the operator's can.

Nothing here waits for something not to happen: what must be dropped is sent before a marker on
the same session and route, and checked once the marker has arrived (Zenoh keeps one session's
messages of one priority in order)."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from companion.control.neighbours import NeighbourTable, SharedPrediction
from companion.tools.harness import free_port
from mission.examples import example_mission
from mission.fleet_acl import SHIPPED_VEHICLES, router_access_control, vehicle_access_control
from mission.schema import Mission
from mission.zenoh_config import ZenohSettings, mission_key, prediction_key
from mission.zenoh_io import MissionServer, PredictionExchange, current_mission, open_session, upload_mission
from tests.waiting import wait_until

ZENOH = Path(__file__).resolve().parents[1] / "mission" / "zenoh"
pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")


def _prediction(vehicle: int, time_s: float) -> SharedPrediction:
    times = np.array([0.0, 0.2, 0.4])
    mean = np.array([[1.0 * vehicle, 2.0, 1.2]] * 3)
    return SharedPrediction(vehicle, time_s, 0.25, times, mean, np.repeat(0.01 * np.eye(3)[None], 3, axis=0))


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """certs/ of a fleet of three (CA, router, vehicle-1..3, operator, viewer), and one directory
    per host: vehicle-K/certs holds the CA and that vehicle's own key, as vehicle.pem/.key."""
    root = tmp_path_factory.mktemp("fleet-tls")
    subprocess.run(
        ["sh", str(ZENOH / "make-certs.sh"), "--vehicles", "3", str(root / "certs")],
        check=True,
        capture_output=True,
    )
    for k in (1, 2, 3):
        host = root / f"vehicle-{k}" / "certs"
        host.mkdir(parents=True)
        shutil.copy(root / "certs" / "ca.pem", host / "ca.pem")
        for ext in ("pem", "key"):
            shutil.copy(root / "certs" / f"vehicle-{k}.{ext}", host / f"vehicle.{ext}")
    return root


@pytest.fixture(scope="module")
def router(lab: Path) -> Iterator[str]:
    endpoint = f"tls/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    cmd = [
        sys.executable,
        "-m",
        "companion.cli",
        "router",
        "--zenoh-config",
        str(ZENOH / "fleet-router.json5"),
    ]
    proc = subprocess.Popen([*cmd, "--listen", endpoint], stdout=subprocess.PIPE, text=True, cwd=lab)
    try:
        assert "lqgo router: Zenoh router" in proc.stdout.readline()
        yield endpoint
    finally:
        proc.terminate()
        assert proc.wait(10) == 0  # SIGTERM stops it cleanly


def _session(lab: Path, host: str, config: str, router_endpoint: str):
    """A session opened in ``lab/host`` (where its certs/ are) from ``config`` (a shipped one's name)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(lab / host)
        return open_session(ZenohSettings(connect=(router_endpoint,), config_file=str(ZENOH / config)))


class Vehicle:
    """A vehicle's Zenoh side: its prediction exchange and mission queryables, on its own certificate."""

    def __init__(self, lab: Path, router_endpoint: str, vehicle: int) -> None:
        self.session = _session(lab, f"vehicle-{vehicle}", "fleet-vehicle.json5", router_endpoint)
        self.table = NeighbourTable(vehicle)
        self.heard: list[tuple[bytes, int | None]] = []  # every payload that came, with its key's vehicle

        def offer(payload: bytes, sender: int | None) -> None:
            self.heard.append((payload, sender))
            self.table.offer(payload, sender)

        self.exchange = PredictionExchange(self.session, vehicle, offer)
        self.accepted: list[Mission] = []
        self.server = MissionServer(
            self.session, vehicle, self.accepted.append, lambda: self.accepted[-1] if self.accepted else None
        )

    def close(self) -> None:
        self.server.close()
        self.exchange.close()
        self.session.close()


@pytest.fixture(scope="module")
def fleet(lab: Path, router: str) -> Iterator[list[Vehicle]]:
    vehicles = [Vehicle(lab, router, k) for k in (1, 2, 3)]
    try:
        yield vehicles
    finally:
        for v in vehicles:
            v.close()


def test_the_shipped_router_list_is_the_generated_one():
    """One home for the lists: mission/fleet_acl.py; the shipped files are its output."""
    import zenoh

    for name, acl in (
        ("fleet-router.json5", router_access_control(SHIPPED_VEHICLES)),
        ("fleet-vehicle.json5", vehicle_access_control()),
    ):
        generated = zenoh.Config()
        generated.insert_json5("access_control", json.dumps(acl))  # as Zenoh reads it (unset fields: null)
        shipped = zenoh.Config.from_file(str(ZENOH / name))
        assert json.loads(shipped.get_json("access_control")) == json.loads(
            generated.get_json("access_control")
        )


@pytest.mark.slow
def test_vehicles_hear_each_other_through_the_router(fleet):
    expected = {k: [j for j in (1, 2, 3) if j != k] for k in (1, 2, 3)}

    def everyone_heard() -> bool:  # each shares every "cycle", as the daemon does
        for k, v in enumerate(fleet, start=1):
            v.exchange.share(_prediction(k, 10.0 + k).to_json())
        return all([n.vehicle for n in v.table.snapshot()] == expected[k] for k, v in enumerate(fleet, 1))

    assert wait_until(everyone_heard, 15.0), [v.table.snapshot() for v in fleet]
    for k, v in enumerate(fleet, start=1):
        assert [n.time_s for n in v.table.snapshot()] == [10.0 + j for j in expected[k]]
    rejected = fleet[1].table.rejected
    fleet[0].session.put(
        prediction_key(1), b'{"version": 1, "vehicle": 1}'
    )  # a broken sender, on its own key
    assert wait_until(lambda: fleet[1].table.rejected == rejected + 1, 10.0)
    assert "time_s must be a finite number" in fleet[1].table.last_problem


def _heard_after_marker(
    sender, listener: Vehicle, forged_key: str, own_key: str
) -> list[tuple[bytes, int | None]]:
    """``sender`` puts a forged payload on ``forged_key`` and then a marker on ``own_key``, until a
    marker reaches ``listener``; then once more with a fresh marker: what ``listener`` heard of the
    forged ones by then (the route to it was up before the last forged put)."""
    for round_ in ("first", "second"):
        marker = f"marker {round_}".encode()

        def arrived(marker: bytes = marker) -> bool:
            sender.put(forged_key, b"forged")
            sender.put(own_key, marker)
            return any(payload == marker for payload, _ in listener.heard)

        assert wait_until(arrived, 15.0), listener.heard
    return [(payload, who) for payload, who in listener.heard if payload == b"forged"]


@pytest.mark.slow
def test_a_vehicle_certificate_cannot_put_another_vehicles_prediction(fleet):
    """vehicle-2 may put lqgo/2/prediction (its marker arrives at vehicle 1), never lqgo/3/prediction:
    the router's list drops it, so it cannot hold vehicle 1 for vehicle 3 or hide vehicle 3."""
    assert _heard_after_marker(fleet[1].session, fleet[0], prediction_key(3), prediction_key(2)) == []


@pytest.mark.slow
def test_a_viewer_cannot_put_predictions(lab, router, fleet):
    """A viewer's certificate puts nothing: its forged prediction never reaches vehicle 1. Its
    current-mission query is answered (a viewer reads): answered before the put, the viewer knew
    vehicle 1's subscription (declared before the queryable); answered after it, the put, sent
    first on the same link, would have been delivered."""
    viewer = _session(lab, ".", "viewer.json5", router)
    try:
        assert "mission" in current_mission(viewer, 1, timeout_s=10.0)
        viewer.put(prediction_key(2), b"forged")
        assert "mission" in current_mission(viewer, 1, timeout_s=10.0)
    finally:
        viewer.close()
    assert all(payload != b"forged" for payload, _ in fleet[0].heard)


def _impostor(lab: Path, router_endpoint: str, vehicle: int):
    """A tool session holding vehicle ``vehicle``'s key (stolen), with a config of its own making:
    the shipped operator.json5 with that certificate."""
    import zenoh

    config = zenoh.Config.from_file(str(ZENOH / "operator.json5"))
    for key, value in (("connect_certificate", "pem"), ("connect_private_key", "key")):
        config.insert_json5(f"transport/link/tls/{key}", json.dumps(f"certs/vehicle-{vehicle}.{value}"))
    path = lab / f"impostor-{vehicle}.json5"
    path.write_text(str(config))
    return _session(lab, ".", str(path), router_endpoint)


@pytest.mark.slow
def test_only_the_operator_uploads_through_the_router(lab, router, fleet):
    """The operator's upload to vehicle 1 is accepted; a session with vehicle 2's key (its put of
    its own prediction reaches vehicle 1: it is connected and routed) is not even told the upload
    queryable exists: its get ends with no reply and vehicle 1's counters stay."""
    target = fleet[0]
    operator = _session(lab, ".", "operator.json5", router)
    try:
        reply = upload_mission(operator, 1, example_mission("3-window"), timeout_s=15.0)
    finally:
        operator.close()
    assert reply["accepted"] is True and [m.name for m in target.accepted] == ["3-window"]
    intruder = _impostor(lab, router, 2)
    try:

        def routed() -> bool:
            intruder.put(prediction_key(2), b"impostor marker")
            return any(payload == b"impostor marker" for payload, _ in target.heard)

        assert wait_until(routed, 15.0)
        before = (target.server.accepted, target.server.rejected, target.server.rate_limited)
        payload = json.dumps({**example_mission("3-window"), "name": "hijack"}).encode()
        replies = list(intruder.get(mission_key(1), payload=payload, timeout=10.0))
    finally:
        intruder.close()
    assert replies == []
    assert (target.server.accepted, target.server.rejected, target.server.rate_limited) == before
    assert [m.name for m in target.accepted] == ["3-window"]
