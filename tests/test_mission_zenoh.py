"""Mission upload, current mission, telemetry and events over real Zenoh sessions on loopback."""

import json
import math
import socket
import threading
import time
from contextlib import closing

import numpy as np
import pytest
from waiting import wait_until

from mission.examples import example_mission
from mission.schema import MAX_PAYLOAD_BYTES, Mission
from mission.zenoh_config import ZenohSettings, ZenohSetupError, mission_key
from mission.zenoh_io import (
    MissionServer,
    TelemetryPublisher,
    current_mission,
    open_session,
    subscribe_events,
    subscribe_telemetry,
    upload_mission,
)


def free_endpoint() -> str:
    with closing(socket.socket()) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class FakeCompanion:
    """A companion reduced to its mission handling: what it accepted, what it flies."""

    def __init__(self, endpoint: str, vehicle_id: int = 1, refuse: bool = False) -> None:
        self.session = open_session(ZenohSettings.server(endpoint))
        self.accepted: list[Mission] = []
        self.refuse = refuse
        self.publisher = TelemetryPublisher(self.session, vehicle_id)
        self.server = MissionServer(  # no rate limit here: it has a test of its own
            self.session,
            vehicle_id,
            self.take,
            self.flying,
            self.publisher,
            uploads_per_s=1e3,
            upload_burst=1000,
        )

    def take(self, mission: Mission) -> None:
        if self.refuse:
            raise RuntimeError("landing, try again later")
        self.accepted.append(mission)

    def flying(self) -> Mission | None:
        return self.accepted[-1] if self.accepted else None

    def close(self) -> None:
        self.server.close()
        self.session.close()


@pytest.fixture
def endpoint() -> str:
    return free_endpoint()


@pytest.fixture
def companion(endpoint):
    c = FakeCompanion(endpoint)
    yield c
    c.close()


@pytest.fixture
def client(endpoint):
    s = open_session(ZenohSettings.client(endpoint))
    yield s
    s.close()


def test_upload_is_accepted_and_becomes_current(companion, client):
    assert current_mission(client, 1, 3.0) == {"schema_version": 1, "mission_id": None, "mission": None}
    reply = upload_mission(client, 1, example_mission("s-maze"), timeout_s=3.0)
    assert reply["accepted"] is True and reply["problems"] == [] and reply["schema_version"] == 1
    assert [m.name for m in companion.accepted] == ["s-maze"]
    assert reply["mission_id"] == companion.accepted[0].mission_id
    current = current_mission(client, 1, 3.0)
    assert current["mission_id"] == reply["mission_id"] and current["mission"]["name"] == "s-maze"


def _bad_missions() -> dict[str, object]:
    def edited(edit):
        m = example_mission("3-window")
        edit(m)
        return m

    return {
        "garbage": b"\x00\xff not json",
        "malformed": b'{"version": 1, "path": [',
        "not an object": b"[1, 2, 3]",
        "nan": edited(lambda m: m["path"][3].__setitem__(2, math.nan)),
        "through a wall": edited(
            lambda m: m.update(path=[[9.2, 2.5, 0.0], [9.2, 2.5, 1.0], [1.0, 2.5, 1.0]])
        ),
        "wrong types": edited(lambda m: m.update(p_bar="low", path="east")),
        "unknown version": edited(lambda m: m.update(version=99)),
        "huge path": edited(lambda m: m.update(path=[[5.0, 2.5, 1.0]] * 2_000)),  # under the transport limit
        "too many bytes": b" " * (MAX_PAYLOAD_BYTES + 10),
        "empty": b"",
        "other vehicle": edited(lambda m: m.update(vehicle=7)),
    }


def test_bad_missions_are_rejected_and_the_flying_one_stays(companion, client):
    assert upload_mission(client, 1, example_mission("3-window"), 3.0)["accepted"]
    flying = companion.flying()
    bad = _bad_missions()
    for label, payload in bad.items():
        reply = upload_mission(client, 1, payload, 3.0)
        assert reply["accepted"] is False and reply["mission_id"] is None, label
        assert reply["schema_version"] == 1, label
        assert reply["problems"] and all(isinstance(p, str) for p in reply["problems"]), label
    assert companion.server.rejected == len(bad) and companion.server.accepted == 1
    assert companion.flying() is flying and current_mission(client, 1, 3.0)["mission_id"] == flying.mission_id
    reply = upload_mission(client, 1, bad["other vehicle"], 3.0)
    assert reply["problems"] == ["vehicle: the mission is for vehicle 7, this is vehicle 1"]


@pytest.mark.slow
def test_a_companion_that_refuses_rejects_with_its_reason(endpoint, client):
    companion = FakeCompanion(endpoint, refuse=True)
    try:
        reply = upload_mission(client, 1, example_mission("3-window"), 3.0)
    finally:
        companion.close()
    assert reply["accepted"] is False
    assert reply["problems"] == [
        "mission: the companion could not take it (RuntimeError: landing, try again later)"
    ]


def test_events_and_telemetry(companion, client):
    events, states = [], []
    subs = [subscribe_events(client, 1, events.append), subscribe_telemetry(client, 1, states.append)]
    time.sleep(0.2)  # let the subscriptions reach the companion
    upload_mission(client, 1, example_mission("3-window"), 3.0)
    upload_mission(client, 1, b"{}", 3.0)
    companion.publisher.state(
        {
            "mode": "OFFBOARD",
            "position_m": np.array([1.0, 2.0, 0.5]),
            "clearance_m": math.inf,
            "cycle_ms": np.float32(12.5),
        }
    )
    assert wait_until(lambda: len(events) == 2 and states)
    assert events[0]["event"] == "mission_accepted" and events[0]["name"] == "3-window"
    assert events[1]["event"] == "mission_rejected"
    assert events[1]["problems"][0].startswith("version: missing")
    assert all(
        e["schema_version"] == 1 and isinstance(e["time"], float) and "schema" not in e for e in events
    )
    state = states[0]
    assert state["schema_version"] == 1 and state["position_m"] == [1.0, 2.0, 0.5] and "schema" not in state
    assert state["clearance_m"] is None and state["cycle_ms"] == 12.5 and "time" in state
    for s in subs:
        s.undeclare()


def test_no_companion_times_out_naming_key_and_endpoint(endpoint, client):
    start = time.monotonic()
    expected = (
        r"no companion answered on lqgo/1/mission within 0.3 s "
        rf"\(peer, connecting to {endpoint}; not connected"
    )
    with pytest.raises(TimeoutError, match=expected):
        upload_mission(client, 1, example_mission("3-window"), timeout_s=0.3)
    assert time.monotonic() - start < 1.0
    with pytest.raises(TimeoutError, match="lqgo/1/mission/current"):
        current_mission(client, 1, timeout_s=0.1)


@pytest.mark.slow
def test_client_started_before_the_companion(endpoint, client):
    result = {}

    def upload() -> None:
        result.update(upload_mission(client, 1, example_mission("s-maze"), 8.0))

    thread = threading.Thread(target=upload)
    thread.start()
    time.sleep(0.3)
    companion = FakeCompanion(endpoint)
    try:
        thread.join(10)
        assert result["accepted"] is True and len(companion.accepted) == 1  # delivered once, not per retry
    finally:
        companion.close()


def test_config_file_is_the_base_and_flags_override(tmp_path, endpoint):
    file = tmp_path / "zenoh.json5"
    file.write_text(
        f'{{ // JSON5, as Zenoh reads it\n mode: "peer", listen: {{ endpoints: ["{endpoint}"] }} }}'
    )
    config = ZenohSettings(config_file=str(file)).to_config()
    assert json.loads(config.get_json("listen/endpoints")) == [endpoint]
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False  # filled in: the file is silent
    other = free_endpoint()
    overridden = ZenohSettings(listen=(other,), config_file=str(file)).to_config()
    assert json.loads(overridden.get_json("listen/endpoints")) == [other]
    default = ZenohSettings().to_config()
    assert json.loads(default.get_json("mode")) == "peer"
    assert json.loads(default.get_json("listen/endpoints")) == []  # not Zenoh's tcp/[::]:0
    session = open_session(ZenohSettings(config_file=str(file)))
    client = open_session(ZenohSettings.client(endpoint))
    try:
        MissionServer(session, 1, lambda m: None, lambda: None)
        assert upload_mission(client, 1, example_mission("l-corridor"), 3.0)["accepted"]
    finally:
        client.close()
        session.close()


def test_a_session_that_will_not_open_raises_one_error_naming_the_endpoints(tmp_path, endpoint):
    expected = r"^cannot open the Zenoh session \(peer, connecting to nonsense\): Endpoints must be"
    with pytest.raises(ZenohSetupError, match=expected):
        open_session(ZenohSettings.client("nonsense"))
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        in_use = rf"\(peer, listening on {busy}\): .*Address already in use"
        with pytest.raises(ZenohSetupError, match=in_use):
            open_session(ZenohSettings.server(busy))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    for config_file in (bad, tmp_path / "missing.json5"):
        with pytest.raises(ZenohSetupError, match=rf"\(peer, config {config_file}\): ") as raised:
            open_session(ZenohSettings(config_file=str(config_file)))
        assert raised.value.settings.config_file == str(config_file) and ".rs:" not in str(raised.value)


# ---------------------------------------------------------------------------------------------
# The command line against a companion (in-process, real sessions)

from companion.cli import main  # noqa: E402


@pytest.fixture
def mission_file(tmp_path):
    def write(name: str = "3-window", **changes) -> str:
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({**example_mission(name), **changes}))
        return str(path)

    return write


@pytest.mark.slow
def test_cli_upload_and_show(companion, endpoint, mission_file, capsys):
    assert main(["mission", "show", "--connect", endpoint]) == 0
    assert capsys.readouterr().out.strip() == "null"
    assert main(["mission", "upload", mission_file(), "--connect", endpoint]) == 0
    out = capsys.readouterr().out
    assert out.startswith("accepted by vehicle 1: mission '3-window', id ")
    assert main(["mission", "show", "--connect", endpoint]) == 0
    shown = capsys.readouterr()
    assert json.loads(shown.out) == companion.flying().to_dict()
    assert "vehicle 1 is flying mission '3-window'" in shown.err


def test_cli_upload_rejected_invalid_and_unanswered(companion, endpoint, mission_file, capsys):
    assert main(["mission", "upload", mission_file(vehicle=2), "--connect", endpoint, "--vehicle", "1"]) == 1
    rejected = "rejected by vehicle 1:\n  - vehicle: the mission is for vehicle 2, this is vehicle 1"
    assert rejected in capsys.readouterr().err
    assert main(["mission", "upload", mission_file(p_bar=3), "--connect", endpoint]) == 1
    err = capsys.readouterr().err
    assert "p_bar: 3 is out of range (expected in [1e-06, 1])" in err and err.rstrip().endswith(
        "not uploaded."
    )
    unanswered = ["--vehicle", "9", "--timeout", "0.3"]
    assert main(["mission", "upload", mission_file(), "--connect", endpoint, *unanswered]) == 3
    assert "not uploaded: no companion answered on lqgo/9/mission within 0.3 s" in capsys.readouterr().err
    assert main(["mission", "upload", mission_file(), "--connect", "nonsense"]) == 3
    cannot_open = "cannot open the Zenoh session (peer, connecting to nonsense): Endpoints must be"
    assert cannot_open in capsys.readouterr().err
    assert companion.accepted == [] and companion.server.rejected == 1


def test_cli_monitor_once(companion, endpoint, capsys):
    stop = threading.Event()

    def fly():
        while not stop.is_set():
            companion.publisher.state(
                {
                    "mode": "OFFBOARD",
                    "armed": True,
                    "position_m": [9.2, 2.5, 0.9],
                    "path_param_m": 3.0,
                    "path_length_m": 12.0,
                    "cycle_ms": 14.0,
                }
            )
            time.sleep(0.05)

    thread = threading.Thread(target=fly)
    thread.start()
    try:
        assert main(["monitor", "--once", "--connect", endpoint, "--timeout", "3"]) == 0
    finally:
        stop.set()
        thread.join()
    frame = capsys.readouterr().out
    assert "mode        OFFBOARD" in frame and "armed      yes" in frame and "(25%)" in frame
    assert "\x1b[" not in frame  # --once prints plain text


def test_cli_monitor_without_telemetry(endpoint, capsys):
    assert main(["monitor", "--once", "--connect", endpoint, "--timeout", "0.2"]) == 1
    assert "no telemetry on lqgo/1/telemetry/state within 0.2 s" in capsys.readouterr().err


@pytest.mark.slow
def test_a_payload_over_the_transport_limit_never_reaches_the_validator(companion, client):
    """Zenoh's own limit (transport/link/rx/max_message_size, 1.1 MB) refuses it before it is
    buffered whole: no reply, nothing counted, and the session goes on working."""
    huge = b"{" + b" " * 1_500_000 + b"}"
    replies = list(client.get(mission_key(1), payload=huge, timeout=2.0))
    assert all(r.ok is None for r in replies)  # no answer from the queryable, at most a timeout
    assert companion.server.rejected == 0 and companion.server.accepted == 0
    assert upload_mission(client, 1, example_mission("3-window"), 3.0)["accepted"]


def test_listen_may_not_replace_a_tls_endpoint_of_the_config_file(tmp_path):
    file = tmp_path / "tls.json5"
    file.write_text('{listen: {endpoints: ["tls/127.0.0.1:7447"]}}')
    settings = ZenohSettings(listen=("tcp/127.0.0.1:7447",), config_file=str(file))
    with pytest.raises(
        ZenohSetupError, match="would replace the config file's TLS endpoint tls/127.0.0.1:7447"
    ):
        open_session(settings)
    tls = ZenohSettings(listen=("tls/127.0.0.1:7448",), config_file=str(file)).to_config()
    assert json.loads(tls.get_json("listen/endpoints")) == ["tls/127.0.0.1:7448"]
    assert json.loads(tls.get_json("transport/link/rx/max_message_size")) == 1_100_000
