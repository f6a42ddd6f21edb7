"""Mission acceptance over real Zenoh on loopback: off Zenoh's callback thread (a second query is
answered while an acceptance is still running), one at a time, bounded work (a mission too costly
to accept is rejected before any of it is done, by count of distances, not by a clock), the rate
limits (uploads and current-mission queries, apart), the current mission serialized once per
mission, and take_over_airborne only over the operator's certificate."""

from __future__ import annotations

import json
import socket
import threading
from typing import Iterator

import pytest

from companion.acceptance import ACCEPT_BUDGET, acceptance_evaluations, check_acceptance_budget
from companion.control.controller import LqgObstacleController
from companion.control.failsafe import FailsafeConfig, clear_columns
from companion.control.neighbours import keep_right_path
from companion.geometry import ObstacleUnion
from companion.models.quadrotor import QuadrotorParams
from mission.examples import example_mission, example_names, load_example
from mission.schema import Mission, MissionError, parse_mission
from mission.zenoh_config import ZenohSettings, current_mission_key, mission_key
from mission.zenoh_io import (
    TAKE_OVER_REFUSED,
    MissionServer,
    TokenBucket,
    current_mission,
    open_session,
    upload_mission,
)
from tests.test_mission_zenoh import free_endpoint

STEP_M = FailsafeConfig(4.0, 1.0).search_step_m


def zigzag(legs: int, obstacles: int) -> dict:
    """A valid mission: a zig-zag of ``legs`` 2 m legs, 2 m up, beside ``obstacles`` 1 m boxes."""
    mission = example_mission("3-window")
    mission["world"]["bounds"] = {"lo": [0, 0, 0], "hi": [1000, 1000, 3]}
    mission["world"]["obstacles"] = [
        {
            "type": "box",
            "lo": [100 + 3 * (i % 60), 500 + 3 * (i // 60), 0],
            "hi": [101 + 3 * (i % 60), 501 + 3 * (i // 60), 2],
        }
        for i in range(obstacles)
    ]
    mission["path"] = [[1.0, 1.0, 0.0]] + [[1.0 + 2 * (j % 2), 1.0 + 0.5 * j, 2.0] for j in range(legs)]
    return mission


def _parsed(data: dict) -> Mission:
    mission, problems = parse_mission(data)
    assert mission is not None, problems
    return mission


# ----- the budget ----------------------------------------------------------------------------


class Counting(ObstacleUnion):
    """An obstacle union that counts the point-to-obstacle distances asked of it."""

    evaluations = 0

    def signed_distance(self, points):  # type: ignore[override]
        result = super().signed_distance(points)
        Counting.evaluations += len(result) * len(self.obstacles)
        return result


@pytest.mark.parametrize("name", [n for n in example_names() if load_example(n).dim == 3])
def test_the_count_bounds_what_acceptance_computes(name):
    """The bound is an upper bound: the descent columns and the keep-right lane of each example
    compute at most what acceptance_evaluations says, and every example is well inside the budget."""
    mission = load_example(name)
    controller = LqgObstacleController(mission, QuadrotorParams())
    Counting.evaluations = 0
    counted = Counting.of(controller.obstacles.obstacles, dim=3)
    keep_right_path(controller.guide, counted, controller.config.neighbours.keep_right_m)
    controller.obstacles = counted
    clear_columns(controller, FailsafeConfig(4.0, 1.0))
    assert Counting.evaluations <= acceptance_evaluations(mission, STEP_M)
    assert acceptance_evaluations(mission, STEP_M) < ACCEPT_BUDGET / 10


def test_a_worst_case_mission_is_rejected_before_any_work_with_the_count():
    """A valid 999-leg zig-zag among 256 obstacles (gigabytes of descent columns) is refused by
    count: the message names the distances and the budget; an 8-leg one among as many is taken."""
    worst = _parsed(zigzag(999, 256))
    with pytest.raises(MissionError) as refused:
        check_acceptance_budget(worst, STEP_M)
    (problem,) = refused.value.problems
    assert "too costly to accept" in problem and f"{ACCEPT_BUDGET:,}" in problem
    assert f"{acceptance_evaluations(worst, STEP_M):,}" in problem
    check_acceptance_budget(_parsed(zigzag(8, 256)), STEP_M)  # inside: no error


# ----- off the Zenoh thread, one at a time, rate limits ----------------------------------------


class Gate:
    """An on_accept that blocks until opened: an acceptance that takes as long as the test wants."""

    def __init__(self) -> None:
        self.entered, self.open = threading.Event(), threading.Event()
        self.accepted: list[Mission] = []
        self.inside = 0
        self.most_inside = 0
        self.threads: list[str] = []  # where each acceptance ran

    def __call__(self, mission: Mission) -> None:
        self.threads.append(threading.current_thread().name)
        self.inside += 1
        self.most_inside = max(self.most_inside, self.inside)
        self.entered.set()
        assert self.open.wait(30.0)
        self.inside -= 1
        self.accepted.append(mission)

    def current(self) -> Mission | None:
        return self.accepted[-1] if self.accepted else None


@pytest.fixture
def sessions() -> Iterator[tuple]:
    endpoint = free_endpoint()
    server = open_session(ZenohSettings.server(endpoint))
    client = open_session(ZenohSettings.client(endpoint))
    yield server, client
    client.close()
    server.close()


def _payload(name: str = "3-window", **fields) -> bytes:
    return json.dumps({**example_mission(name), **fields}).encode()


def test_acceptance_runs_on_the_servers_worker_and_queries_are_answered_meanwhile(sessions):
    """The upload callback only queues the query: the acceptance runs on the server's own worker
    thread (never one of Zenoh's), a current-mission query is answered while it is held, and the
    upload's own reply comes when the acceptance ends."""
    server_session, client = sessions
    gate = Gate()
    server = MissionServer(server_session, 1, gate, gate.current)
    try:
        assert current_mission(client, 1, 10.0)["mission"] is None  # the queryables are known here
        pending = client.get(mission_key(1), payload=_payload(), timeout=30.0)  # replies come later
        assert gate.entered.wait(30.0)
        replies = list(client.get(current_mission_key(1), timeout=30.0))
        assert len(replies) == 1 and json.loads(replies[0].ok.payload.to_string())["mission"] is None
        gate.open.set()
        (reply,) = list(pending)
        assert json.loads(reply.ok.payload.to_string())["accepted"] is True
        assert gate.threads == ["mission-accept"]
    finally:
        gate.open.set()
        server.close()


def test_one_acceptance_at_a_time_and_a_full_queue_is_told_at_once(sessions):
    """With one upload being accepted and ``max_waiting`` queued, the next is rejected at once as
    busy; the queued one is accepted after the first, never beside it."""
    server_session, client = sessions
    gate = Gate()
    server = MissionServer(server_session, 1, gate, gate.current, max_waiting=1)
    try:
        assert current_mission(client, 1, 10.0)["mission"] is None  # the queryables are known here
        first = client.get(mission_key(1), payload=_payload(), timeout=30.0)
        assert gate.entered.wait(30.0)
        second = client.get(mission_key(1), payload=_payload(name="s-maze"), timeout=30.0)
        (busy,) = list(client.get(mission_key(1), payload=_payload(name="open-field"), timeout=30.0))
        answer = json.loads(busy.ok.payload.to_string())
        assert answer["accepted"] is False and "still checking 1 uploads" in answer["problems"][0]
        assert server.busy == 1
        gate.open.set()
        verdicts = [json.loads(r.ok.payload.to_string())["accepted"] for r in [*first, *second]]
        assert verdicts == [True, True]
        assert [m.name for m in gate.accepted] == ["3-window", "s-maze"] and gate.most_inside == 1
    finally:
        gate.open.set()
        server.close()


def test_the_upload_bucket_is_one_for_every_peer_and_current_queries_have_their_own(sessions):
    """Uploads: ``upload_burst`` then refused unread, whichever session sends (Zenoh tells the
    queryable nothing of the sender that the sender cannot invent); current-mission queries drain
    their own bucket and never the uploads'."""
    server_session, client = sessions
    taken: list[Mission] = []
    server = MissionServer(
        server_session,
        1,
        taken.append,
        lambda: None,
        uploads_per_s=1e-6,
        upload_burst=2,
        currents_per_s=1e-6,
        current_burst=3,
    )
    try:
        answers = [current_mission(client, 1, 10.0) for _ in range(4)]
        assert [("error" in a) for a in answers] == [False, False, False, True]
        assert "too many current-mission queries" in answers[3]["error"]
        replies = [upload_mission(client, 1, example_mission("3-window"), 10.0) for _ in range(3)]
        assert [r["accepted"] for r in replies] == [True, True, False]
        assert replies[2]["problems"][0].startswith("mission: too many uploads; retry in")
        assert server.rate_limited == 2 and len(taken) == 2  # the third upload was not even read
    finally:
        server.close()


def test_a_token_bucket_refills_at_its_rate():
    clock = [100.0]
    bucket = TokenBucket(2.0, 3, clock=lambda: clock[0])
    assert [bucket.take() for _ in range(4)] == [0.0, 0.0, 0.0, pytest.approx(0.5)]
    clock[0] += 0.5  # one token back
    assert bucket.take() == 0.0 and bucket.take() == pytest.approx(0.5)


def test_the_current_mission_is_serialized_once_per_mission(sessions, monkeypatch):
    server_session, client = sessions
    flying = [_parsed(example_mission("3-window"))]
    server = MissionServer(server_session, 1, flying.append, lambda: flying[-1])
    calls = []
    to_dict = Mission.to_dict
    monkeypatch.setattr(Mission, "to_dict", lambda self: calls.append(self.name) or to_dict(self))
    try:
        for _ in range(5):
            assert current_mission(client, 1, 10.0)["mission"]["name"] == "3-window"
        once = len(calls)
        assert 0 < once <= 2  # its id and its reply, once
        flying.append(_parsed(example_mission("s-maze")))
        assert current_mission(client, 1, 10.0)["mission"]["name"] == "s-maze"
        assert len(calls) > once
    finally:
        server.close()


def test_take_over_airborne_needs_the_operators_certificate(sessions):
    """Over plain loopback (nobody's certificate) a take_over_airborne upload is rejected with the
    reason; the same server told its uploads are the operator's takes it."""
    server_session, client = sessions
    taken: list[Mission] = []
    plain = MissionServer(server_session, 1, taken.append, lambda: None)
    try:
        reply = upload_mission(client, 1, {**example_mission("3-window"), "take_over_airborne": True}, 10.0)
    finally:
        plain.close()
    assert reply["accepted"] is False and reply["problems"] == [TAKE_OVER_REFUSED] and taken == []
    trusted = MissionServer(server_session, 1, taken.append, lambda: None, operator_only=True)
    try:
        reply = upload_mission(client, 1, {**example_mission("3-window"), "take_over_airborne": True}, 10.0)
    finally:
        trusted.close()
    assert reply["accepted"] is True and taken[0].take_over_airborne


# ----- the daemon's accept lock ------------------------------------------------------------------


@pytest.mark.slow
def test_two_acceptances_at_once_are_one_after_the_other_in_the_daemon(monkeypatch):
    """--world-from-mission's check-then-act: mission A (the map plus a box) is held inside its
    acceptance, after its world check; mission B (the map without A's box) is accepted meanwhile
    on another thread. Under the accept lock B is checked against A's world, so it is refused, and
    the pending mission, its prewarm and the known world are all A's. (Without the lock B was
    checked against the old map and accepted: the pending mission B's, the map B's.)"""
    import companion.daemon as daemon
    from companion.daemon import Companion, CompanionConfig
    from companion.link import LinkConfig
    from companion.tools.harness import free_port

    base = example_mission("3-window")
    box = {"type": "box", "lo": [9.5, 4.5, 2.5], "hi": [9.8, 4.8, 2.8]}  # off the path
    a = _parsed(
        {**base, "name": "A", "world": {**base["world"], "obstacles": [*base["world"]["obstacles"], box]}}
    )
    b = _parsed({**base, "name": "B"})
    b_checked = threading.Event()
    real_problems, real_columns = daemon.world_problems, daemon.clear_columns

    def world_problems(known, world):
        if threading.current_thread().name == "B":
            b_checked.set()
        return real_problems(known, world)

    def clear_columns(controller, config):
        if controller.mission.name == "A":
            b_checked.wait(2.0)  # let B run its check, if nothing holds it back
        return real_columns(controller, config)

    monkeypatch.setattr(daemon, "world_problems", world_problems)
    monkeypatch.setattr(daemon, "clear_columns", clear_columns)
    config = CompanionConfig(
        link=LinkConfig(vehicle_port=free_port(socket.SOCK_DGRAM)),
        zenoh=ZenohSettings.server(free_endpoint()),
        world=b.world,
        world_from_mission=True,
    )
    companion = Companion(config)
    outcome: dict[str, object] = {}

    def accept(mission: Mission) -> None:
        try:
            companion._accept(mission)
            outcome[mission.name] = "accepted"
        except MissionError as exc:
            outcome[mission.name] = exc.problems

    try:
        threads = [threading.Thread(target=accept, args=(m,), name=m.name) for m in (a, b)]
        threads[0].start()
        while not companion._accepting.locked():  # A is inside its acceptance
            threading.Event().wait(0.001)
        threads[1].start()
        for t in threads:
            t.join()
        assert outcome["A"] == "accepted"
        assert outcome["B"] != "accepted" and any("obstacle" in p for p in outcome["B"]), outcome
        assert companion._pending.controller.mission.name == "A"
        assert companion._known_world is a.world
    finally:
        companion.close()
