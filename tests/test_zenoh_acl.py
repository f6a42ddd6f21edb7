"""Zenoh TLS + access control with the shipped configs (mission/zenoh/*.json5) on loopback.

Certificates are made at test time by the shipped ``mission/zenoh/make-certs.sh`` (the openssl
command; the ``cryptography`` package is not installed here). The companion side is a real
Zenoh session with the mission queryables and the telemetry publisher, opened from
``companion-tls-acl.json5``; tools open ``operator.json5`` / ``viewer.json5`` or a variant.
The shipped files name their certificates relative to the working directory, so the tests run
in a temporary directory holding ``certs/``.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from companion.tools.harness import free_port
from mission.examples import example_mission
from mission.schema import Mission
from mission.zenoh_config import ZenohSettings
from mission.zenoh_io import (
    PREDICTIONS_KEY,
    MissionServer,
    PredictionExchange,
    TelemetryPublisher,
    current_mission,
    open_session,
    subscribe_telemetry,
    upload_mission,
)

CONFIGS = Path(__file__).resolve().parents[1] / "mission" / "zenoh"
pytestmark = pytest.mark.skipif(
    shutil.which("openssl") is None, reason="needs the openssl command for test certificates"
)


def free_tls_endpoint() -> str:
    return f"tls/127.0.0.1:{free_port(socket.SOCK_STREAM)}"


def make_certs(directory: Path, *names: str) -> None:
    subprocess.run(
        ["sh", str(CONFIGS / "make-certs.sh"), str(directory), *names], check=True, capture_output=True
    )


class SecureCompanion:
    """The companion's Zenoh side (mission queryables, telemetry at 20 Hz) from the shipped TLS+ACL config."""

    def __init__(self, endpoint: str) -> None:
        settings = ZenohSettings(listen=(endpoint,), config_file=str(CONFIGS / "companion-tls-acl.json5"))
        self.session = open_session(settings)
        self.accepted: list[Mission] = []
        self.heard: list[bytes] = []  # other vehicles' predictions that came through
        self.predictions = PredictionExchange(
            self.session, 1, lambda payload, _sender: self.heard.append(payload)
        )
        self.publisher = TelemetryPublisher(self.session, 1)
        self.server = MissionServer(  # no rate limit: the fuzz must reach the validator every time
            self.session,
            1,
            self.accepted.append,
            lambda: self.accepted[-1] if self.accepted else None,
            uploads_per_s=1e3,
            upload_burst=1000,
            operator_only=settings.operator_only_uploads(1),
        )
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, daemon=True)
        self._thread.start()

    def _publish(self) -> None:
        while not self._stop.wait(0.05):
            self.publisher.state({"mode": "MANUAL", "armed": False})
            self.predictions.share(b"vehicle 1's prediction")

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.server.close()
        self.predictions.close()
        self.publisher.close()
        self.session.close()


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory with certs/ (CA + companion, operator, viewer, vehicle-2) and rogue/ (another
    CA's "operator")."""
    root = tmp_path_factory.mktemp("zenoh-tls")
    make_certs(root / "certs", "companion", "operator", "viewer", "vehicle-2")
    make_certs(root / "rogue", "operator")
    return root


@pytest.fixture(scope="module")
def companion(lab: Path) -> Iterator[tuple[SecureCompanion, str]]:
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(lab)
        endpoint = free_tls_endpoint()
        c = SecureCompanion(endpoint)
        try:
            yield c, endpoint
        finally:
            c.close()


def tool_config(lab: Path, base: str, **tls: str | None) -> str:
    """The shipped tool config ``base`` with some TLS settings replaced (None: unset), as a new file."""
    import zenoh

    config = zenoh.Config.from_file(str(CONFIGS / base))
    for key, value in tls.items():
        config.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    path = lab / f"{base}-{len(list(lab.glob('*.json5')))}.json5"
    path.write_text(str(config))  # the whole config as JSON (JSON5 reads it)
    return str(path)


def attempt(lab: Path, endpoint: str, config_file: str, timeout_s: float = 2.0) -> dict[str, object]:
    """What a tool with ``config_file`` manages: upload, current mission, telemetry samples."""
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(lab)
        session = open_session(ZenohSettings(connect=(endpoint,), config_file=config_file))
    samples: list[dict] = []
    outcome: dict[str, object] = {}
    try:
        subscriber = subscribe_telemetry(session, 1, samples.append)
        try:
            outcome["upload"] = upload_mission(session, 1, example_mission("3-window"), timeout_s=timeout_s)
        except TimeoutError as exc:
            outcome["upload"] = exc
        try:
            outcome["current"] = current_mission(session, 1, timeout_s=timeout_s)
        except TimeoutError as exc:
            outcome["current"] = exc
        deadline = time.monotonic() + timeout_s
        while not samples and time.monotonic() < deadline:
            time.sleep(0.02)
        outcome["telemetry"] = len(samples)
        subscriber.undeclare()
    finally:
        session.close()
    return outcome


@pytest.mark.slow
def test_operator_uploads_and_reads(lab, companion):
    server, endpoint = companion
    before = len(server.accepted)
    outcome = attempt(lab, endpoint, str(CONFIGS / "operator.json5"))
    assert outcome["upload"]["accepted"] is True, outcome
    assert len(server.accepted) == before + 1
    assert outcome["current"]["mission"]["name"] == "3-window"
    assert outcome["telemetry"] > 0


@pytest.mark.slow
def test_viewer_reads_but_cannot_upload(lab, companion):
    server, endpoint = companion
    before_accepted, before_rejected = len(server.accepted), server.server.rejected
    outcome = attempt(lab, endpoint, str(CONFIGS / "viewer.json5"))
    assert isinstance(outcome["upload"], TimeoutError)  # the ACL hides the queryable and drops the query
    assert "connected to 1 other Zenoh node" in str(outcome["upload"])  # connected, just not allowed
    assert len(server.accepted) == before_accepted and server.server.rejected == before_rejected
    assert "mission" in outcome["current"]  # the current mission and telemetry are for everybody
    assert outcome["telemetry"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("who", ["rogue CA", "no certificate"])
def test_without_a_certificate_of_the_ca_nothing_connects(lab, companion, who):
    """A self-made "operator" certificate (another CA), or none at all: the TLS handshake fails."""
    server, endpoint = companion
    if who == "rogue CA":
        config = tool_config(
            lab,
            "operator.json5",
            connect_certificate="rogue/operator.pem",
            connect_private_key="rogue/operator.key",
        )
    else:
        config = tool_config(lab, "operator.json5", connect_certificate=None, connect_private_key=None)
    before = len(server.accepted)
    outcome = attempt(lab, endpoint, config, timeout_s=1.0)
    assert isinstance(outcome["upload"], TimeoutError)
    assert "not connected to any other Zenoh node" in str(outcome["upload"])
    assert outcome["telemetry"] == 0 and len(server.accepted) == before


@pytest.fixture(scope="module")
def operator_session(lab: Path, companion):
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(lab)
        config_file = str(CONFIGS / "operator.json5")
        session = open_session(ZenohSettings(connect=(companion[1],), config_file=config_file))
    yield session
    session.close()


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    payload=st.one_of(
        st.binary(min_size=1, max_size=300),
        st.recursive(
            st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
            lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
            max_leaves=12,
        ).map(lambda v: json.dumps(v).encode()),
        st.sampled_from(["waypoints", "world", "schema", "vehicle", "noise_scale"]).flatmap(
            lambda key: st.one_of(st.none(), st.floats(), st.text(max_size=5), st.integers()).map(
                lambda v: json.dumps({**example_mission("3-window"), key: v}).encode()
            )
        ),
    )
)
def test_fuzzed_uploads_through_the_secure_queryable_leave_the_flying_mission(
    companion, operator_session, payload
):
    """Bad input through the real (TLS + ACL) queryable: rejected with problems listed, never accepted."""
    server, _ = companion
    if not server.accepted:
        assert upload_mission(operator_session, 1, example_mission("3-window"), timeout_s=3.0)["accepted"]
    flying = server.accepted[-1]
    reply = upload_mission(operator_session, 1, payload, timeout_s=3.0)
    if reply["accepted"]:  # a mutation may leave a valid mission (e.g. another noise level)
        server.accepted.pop()
        return
    assert reply["problems"] and all(isinstance(p, str) and p for p in reply["problems"])
    assert server.accepted[-1] is flying


@pytest.mark.slow
def test_a_client_certificate_cannot_pose_as_the_companion(lab):
    """make-certs.sh gives the tools client certificates (clientAuth only): a stolen operator key
    listening as the companion fails the operator's TLS handshake (it asks for serverAuth)."""
    impostor_config = tool_config(
        lab,
        "companion-tls-acl.json5",
        listen_certificate="certs/operator.pem",
        listen_private_key="certs/operator.key",
    )
    endpoint = free_tls_endpoint()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(lab)
        impostor = open_session(ZenohSettings(listen=(endpoint,), config_file=impostor_config))
    taken: list[Mission] = []
    server = MissionServer(impostor, 1, taken.append, lambda: None)
    try:
        outcome = attempt(lab, endpoint, str(CONFIGS / "operator.json5"), timeout_s=1.0)
    finally:
        server.close()
        impostor.close()
    assert isinstance(outcome["upload"], TimeoutError) and taken == []


@pytest.mark.parametrize("who", ["vehicle-2", "viewer", "operator"])
def test_nobody_puts_predictions_into_a_single_companion(lab, companion, who):
    """A single companion (companion-tls-acl.json5) takes no prediction from anyone (a fleet meets
    through its router, where vehicle-K may put only its own: tests/test_fleet_zenoh.py), and every
    certificate reads its own. Event-driven: the forged put is sent before a current-mission query
    on the same link, so it would have arrived before the query's answer."""
    server, endpoint = companion
    config = tool_config(
        lab, "operator.json5", connect_certificate=f"certs/{who}.pem", connect_private_key=f"certs/{who}.key"
    )
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(lab)
        session = open_session(ZenohSettings(connect=(endpoint,), config_file=config))
    read = threading.Event()
    payload = f"{who}'s prediction".encode()
    try:
        subscriber = session.declare_subscriber(
            PREDICTIONS_KEY,
            lambda s: read.set() if s.payload.to_bytes() == b"vehicle 1's prediction" else None,
        )
        assert read.wait(30.0)  # this companion's own prediction reaches every reader
        session.put("lqgo/2/prediction", payload)
        assert "mission" in current_mission(session, 1, timeout_s=10.0)
        subscriber.undeclare()
    finally:
        session.close()
    assert payload not in server.heard


def test_the_operator_takes_a_vehicle_in_the_air_over_tls(lab, companion, operator_session):
    """Over TLS + the ACL the uploads are the operator's: a take_over_airborne mission is accepted
    (over plain loopback it is refused: tests/test_mission_acceptance.py)."""
    server, _ = companion
    assert server.server.operator_only
    mission = {**example_mission("3-window"), "take_over_airborne": True}
    assert upload_mission(operator_session, 1, mission, timeout_s=10.0)["accepted"] is True
    assert server.accepted[-1].take_over_airborne
