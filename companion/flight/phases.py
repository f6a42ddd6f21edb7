"""The flight's phases and the transitions between them (one table: :data:`TRANSITIONS`)."""

from __future__ import annotations

import enum


class Phase(enum.Enum):
    IDLE = "idle"  # no mission: nothing is commanded
    STARTING = "starting"  # streaming setpoints before OFFBOARD + arm
    FLYING = "flying"
    AT_GOAL = "at_goal"  # hovering at the goal
    HOLDING = "holding"  # camera lost: holding position on IMU dead reckoning, then descending
    LANDED = "landed"  # the camera-loss failsafe landed and disarmed the vehicle; waits for a mission
    TAKEN_OVER = "taken_over"  # the vehicle left OFFBOARD or disarmed in the air (its own failsafe, a pilot)

    @property
    def airborne(self) -> bool:
        """The companion is flying the vehicle (its setpoints are in force)."""
        return self in _AIRBORNE

    @property
    def waiting(self) -> bool:
        """No mission under the companion's control: a new one starts from the floor."""
        return self in (Phase.IDLE, Phase.LANDED, Phase.TAKEN_OVER)


_AIRBORNE = frozenset((Phase.FLYING, Phase.AT_GOAL, Phase.HOLDING))

# phase -> the phases it may go to (FlightCore.enter checks every transition against it)
TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    Phase.IDLE: frozenset({Phase.STARTING}),  # a mission accepted, the vehicle on the floor
    Phase.STARTING: frozenset({Phase.FLYING, Phase.TAKEN_OVER}),  # armed in OFFBOARD
    Phase.FLYING: frozenset({Phase.FLYING, Phase.AT_GOAL, Phase.HOLDING, Phase.TAKEN_OVER}),
    Phase.AT_GOAL: frozenset({Phase.FLYING, Phase.HOLDING, Phase.TAKEN_OVER}),  # a new mission, camera loss
    Phase.HOLDING: frozenset({Phase.FLYING, Phase.LANDED, Phase.TAKEN_OVER}),  # camera back, disarmed
    Phase.LANDED: frozenset({Phase.STARTING}),
    Phase.TAKEN_OVER: frozenset({Phase.STARTING}),
}


class IllegalTransition(RuntimeError):
    """A transition the table does not allow: a bug in the core."""
