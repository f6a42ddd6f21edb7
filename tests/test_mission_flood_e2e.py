"""End to end (the simulator and the companion as processes, real MAVLink 2 and Zenoh): a flying
companion keeps flying through a maximal valid mission (refused by the acceptance budget, before
any of its work), a take_over_airborne mission over plain loopback (refused: not the operator's
certificate) and a flood of current-mission queries; the flying mission stays and reaches its goal."""

from __future__ import annotations

import pytest

from companion.tools.harness import FlightHarness, HarnessConfig
from mission.examples import resolve_mission
from mission.zenoh_io import TAKE_OVER_REFUSED, current_mission
from tests.test_mission_acceptance import zigzag

pytestmark = pytest.mark.slow


def test_a_flying_companion_keeps_flying_through_a_maximal_mission_and_a_query_flood(tmp_path):
    mission, data = resolve_mission("3-window")
    with FlightHarness(mission, data, HarnessConfig(out_dir=tmp_path, quiet=True)) as h:
        reply = h.upload(data)
        assert reply["accepted"], reply
        worst = h.upload(zigzag(999, 256))  # valid, 2 km among 256 obstacles: gigabytes if built
        assert worst["accepted"] is False and "too costly to accept" in worst["problems"][0], worst
        take_over = h.upload({**data, "name": "take over", "take_over_airborne": True})
        assert take_over["accepted"] is False and take_over["problems"] == [TAKE_OVER_REFUSED]
        answers = [current_mission(h.session, mission.vehicle) for _ in range(60)]  # over its burst
        assert {a["mission_id"] for a in answers if "error" not in a} == {reply["mission_id"]}
        assert any("too many current-mission queries" in a.get("error", "") for a in answers)
        assert h.wait_for_goal(timeout_s=120)
    summary = h.summary(reply)
    assert summary["goal_reached"] and summary["collisions"] == 0, summary
    assert summary["events"].count("mission_rejected") == 2, summary
