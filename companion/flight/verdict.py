"""A flight's verdict: what happened, in one word and one line, stated first and the same in the
text, the JSON and the exit code of ``lqgo fly``, and counted by ``lqgo batch`` and ``lqgo campaign``.

``SUCCESS`` only for the goal reached with no contact; otherwise what went wrong first: a contact
(``COLLIDED``, whatever happened after it), else the goal not reached because the companion failed
safe (``FAILSAFE``), else for any other reason (``GOAL_NOT_REACHED``). The machine-readable form is
stable: ``verdict`` is one of :data:`VERDICTS` and ``verdict_detail`` the line a person reads,
``COLLIDED (7 contacts, 0.325 m deep)``, ``GOAL NOT REACHED (why)`` (docs/results.md, "What a
flight says"). Plain values in, so every tool judges the same way: :func:`verdict_of` for one
vehicle, :func:`fleet_verdict_of` for a fleet, :func:`in_process_verdict` for an in-process
flight's score (``lqgo batch``, the campaign's rows).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass


class Outcome(enum.Enum):
    """The verdict's word; its value is the JSON's ``verdict``."""

    SUCCESS = "SUCCESS"
    COLLIDED = "COLLIDED"
    FAILSAFE = "FAILSAFE"
    GOAL_NOT_REACHED = "GOAL_NOT_REACHED"

    @property
    def label(self) -> str:
        """As a person reads it: ``GOAL NOT REACHED``."""
        return self.value.replace("_", " ")


VERDICTS: tuple[str, ...] = tuple(o.value for o in Outcome)


@dataclass(frozen=True)
class Verdict:
    """A flight's verdict: its ``outcome`` and the line that says it (``detail``)."""

    outcome: Outcome
    detail: str

    @property
    def success(self) -> bool:
        return self.outcome is Outcome.SUCCESS

    def to_dict(self) -> dict[str, str]:
        """The JSON's ``verdict`` and ``verdict_detail``."""
        return {"verdict": self.outcome.value, "verdict_detail": self.detail}


def verdict_of(
    goal_reached: bool,
    contacts: int,
    depth_m: float | None = None,
    why_not_reached: str | None = None,
    failsafes: int = 0,
) -> Verdict:
    """The verdict of one flight: ``contacts`` true contacts with obstacles (or other vehicles),
    ``depth_m`` the deepest (m, positive; None: not known), why the goal was not reached if it was
    not, and the companion's ``failsafes`` (events heard)."""
    if contacts > 0:
        deep = f", {depth_m:.3f} m deep" if depth_m is not None and depth_m > 0.0 else ""
        return Verdict(Outcome.COLLIDED, f"COLLIDED ({contacts} contact{'s' * (contacts != 1)}{deep})")
    if goal_reached:
        return Verdict(Outcome.SUCCESS, Outcome.SUCCESS.value)
    outcome = Outcome.FAILSAFE if failsafes > 0 else Outcome.GOAL_NOT_REACHED
    why = (why_not_reached or "").removeprefix("failsafe: ")  # the word already says it
    return Verdict(outcome, f"{outcome.label} ({why})" if why else outcome.label)


def fleet_verdict_of(
    goal_reached: Sequence[bool],
    whys: Sequence[str | None],
    contacts: int,
    depth_m: float | None = None,
    failsafes: int = 0,
) -> Verdict:
    """A fleet's verdict over its vehicles (vehicle k's ``goal_reached[k - 1]``, ``whys[k - 1]``):
    ``contacts`` of every kind, between vehicles included, and ``depth_m`` the deepest; not at the
    goal says how many vehicles are not and why for the first of them."""
    missing = [k for k, reached in enumerate(goal_reached, start=1) if not reached]
    why = None
    if missing:
        first = missing[0]
        why = f"{len(missing)} of {len(goal_reached)} vehicles not at their goals; vehicle {first}"
        why += f": {whys[first - 1]}" if whys[first - 1] else ""
    return verdict_of(not missing, contacts, depth_m, why, failsafes)


def depth_from_clearance(*clearances_m: float | None) -> float | None:
    """How deep the deepest contact went (m, positive) from minimum clearances or separations (m,
    negative in contact; None or infinite: none measured); None without a negative one."""
    known = [c for c in clearances_m if c is not None and math.isfinite(c)]
    deepest = min(known, default=0.0)
    return -deepest if deepest < 0.0 else None


def in_process_verdict(
    goal_reached: bool,
    collisions: int,
    min_clearance_m: float | None,
    status: str,
    true_distance_at_goal_m: float | None = None,
    failsafes: int = 0,
) -> Verdict:
    """The verdict of an in-process flight's score (FlightResult's fields, ``status`` as its
    string value); ``failsafes``: the companion's failsafe episodes (a camera lost on purpose,
    ``lqgo batch --camera-lost-after``)."""
    why = in_process_why(status, true_distance_at_goal_m)
    return verdict_of(goal_reached, collisions, depth_from_clearance(min_clearance_m), why, failsafes)


def in_process_why(status: str, true_distance_at_goal_m: float | None) -> str | None:
    """Why an in-process flight of ``status`` (FlightStatus's value) did not reach its goal."""
    if status == "timeout":
        return "the controller did not declare the goal before the flight's time ran out"
    if status == "landed":
        return "the camera-loss failsafe landed and disarmed the vehicle"
    if status == "goal_missed":
        off = "" if true_distance_at_goal_m is None else f" {true_distance_at_goal_m:.3f} m from it"
        return f"declared at the goal{off} in truth, outside its tolerance"
    return None


def verdict_counts(verdicts: Iterable[Verdict]) -> dict[str, int]:
    """How many of each verdict, every one of :data:`VERDICTS` present (0 for none), in that order."""
    counts = dict.fromkeys(VERDICTS, 0)
    for verdict in verdicts:
        counts[verdict.outcome.value] += 1
    return counts
