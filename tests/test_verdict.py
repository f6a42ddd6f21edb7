"""A flight's verdict (companion.flight.verdict): SUCCESS only for the goal reached with no contact,
otherwise what went wrong first, in the words and the machine-readable form every tool prints."""

from __future__ import annotations

import pytest

from companion.flight.verdict import (
    VERDICTS,
    Outcome,
    Verdict,
    depth_from_clearance,
    fleet_verdict_of,
    in_process_verdict,
    verdict_counts,
    verdict_of,
)

WHY = "no goal_reached within the 0.3 s (wall) the harness waited (--timeout)"


@pytest.mark.parametrize(
    "goal_reached, contacts, depth_m, why, failsafes, outcome, detail",
    [
        (True, 0, None, None, 0, Outcome.SUCCESS, "SUCCESS"),
        # the flight: at the goal, through the walls on the way
        (True, 7, 0.325, None, 0, Outcome.COLLIDED, "COLLIDED (7 contacts, 0.325 m deep)"),
        (False, 1, None, WHY, 1, Outcome.COLLIDED, "COLLIDED (1 contact)"),  # a contact comes first
        (False, 0, None, WHY, 0, Outcome.GOAL_NOT_REACHED, f"GOAL NOT REACHED ({WHY})"),
        (False, 0, None, None, 0, Outcome.GOAL_NOT_REACHED, "GOAL NOT REACHED"),
        (
            False,
            0,
            None,
            "failsafe: camera lost, hold, then descend",
            2,
            Outcome.FAILSAFE,
            "FAILSAFE (camera lost, hold, then descend)",
        ),
        (True, 0, None, None, 1, Outcome.SUCCESS, "SUCCESS"),  # a failsafe it came back from
    ],
)
def test_the_verdict_says_what_went_wrong_first(
    goal_reached, contacts, depth_m, why, failsafes, outcome, detail
):
    verdict = verdict_of(goal_reached, contacts, depth_m, why, failsafes)
    assert verdict == Verdict(outcome, detail)
    assert verdict.to_dict() == {"verdict": outcome.value, "verdict_detail": detail}
    assert verdict.success == (outcome is Outcome.SUCCESS)


def test_the_machine_readable_verdicts_are_the_documented_four():
    assert VERDICTS == ("SUCCESS", "COLLIDED", "FAILSAFE", "GOAL_NOT_REACHED")


def test_the_depth_is_the_deepest_negative_clearance_or_separation():
    assert depth_from_clearance(-0.325) == 0.325
    assert depth_from_clearance(0.12, None, -0.05, float("inf"), -0.01) == 0.05
    assert depth_from_clearance(0.12) is None and depth_from_clearance(None) is None
    assert depth_from_clearance() is None


def test_a_fleet_says_how_many_missed_and_why_the_first_did():
    fleet = fleet_verdict_of([True, False, False], [None, WHY, "other"], contacts=0)
    assert fleet.detail == f"GOAL NOT REACHED (2 of 3 vehicles not at their goals; vehicle 2: {WHY})"
    assert fleet_verdict_of([True, True], [None, None], contacts=0).success
    collided = fleet_verdict_of([True, True], [None, None], contacts=3, depth_m=0.02)
    assert collided.detail == "COLLIDED (3 contacts, 0.020 m deep)"


@pytest.mark.parametrize(
    "fields, detail",
    [
        ((True, 0, 0.12, "goal_reached", 0.05), "SUCCESS"),
        ((True, 2, -0.04, "collided", 0.05), "COLLIDED (2 contacts, 0.040 m deep)"),
        (
            (False, 0, 0.1, "timeout", None),
            "GOAL NOT REACHED (the controller did not declare the goal before the flight's time ran out)",
        ),
        (
            (False, 0, 0.1, "goal_missed", 0.412),
            "GOAL NOT REACHED (declared at the goal 0.412 m from it in truth, outside its tolerance)",
        ),
    ],
)
def test_an_in_process_flight_is_judged_from_its_score(fields, detail):
    assert in_process_verdict(*fields).detail == detail


def test_the_counts_name_every_verdict_in_order():
    verdicts = [verdict_of(True, 0), verdict_of(True, 2), verdict_of(True, 0)]
    assert verdict_counts(verdicts) == {"SUCCESS": 2, "COLLIDED": 1, "FAILSAFE": 0, "GOAL_NOT_REACHED": 0}
    assert list(verdict_counts([])) == list(VERDICTS)
