"""What the flight core keeps for reporting: faults (and when to report them), what happened (the
summary's flight fields), and a mission accepted for the core to start."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import LqgObstacleController
from companion.control.failsafe import DescentColumns
from companion.control.quadrotor_lqg import Key

Array = NDArray[np.float64]


@dataclass(frozen=True)
class AcceptedMission:
    """A mission accepted (on Zenoh's thread, or by an in-process runner), with what the cycle needs
    worked out there, never in a cycle: its controller (first model and gains) and the camera-loss
    failsafe's descent columns (``failsafe.clear_columns``). ``accepted_s`` is when, on the
    runner's clock (the daemon's: wall monotonic)."""

    controller: LqgObstacleController
    columns: DescentColumns
    first_cells: tuple[Key, ...] = ()  # the models its first stretch needs (queued first to prewarm)
    accepted_s: float = 0.0

    def warm(self, now_s: float, wait_s: float) -> bool:
        """Its first stretch's models are built (by the prewarm process), or ``wait_s`` has passed
        since it was accepted: a mission swapped in at a hover may start."""
        lqg = self.controller.lqg
        return now_s - self.accepted_s >= wait_s or all(lqg.known(key) for key in self.first_cells)


@dataclass
class FaultLog:
    """Faults and when to report them: the first of an episode (faults with no good cycle between
    them), one of a new kind, else at most every ``report_every_s``."""

    report_every_s: float
    count: int = 0  # all faults, every episode
    episodes: int = 0
    _since_s: float | None = None  # when the current episode began (None: none under way)
    _in_episode: int = 0
    _kind: str | None = None
    _reported_s: float = -math.inf

    def fault(self, kind: str, time_s: float) -> bool:
        """Count a fault of ``kind`` (what tells faults apart for reporting, e.g. its stage and
        exception type) at ``time_s``; True if it is to be reported now."""
        self.count += 1
        if self._since_s is None:
            self._since_s, self._in_episode = time_s, 0
            self.episodes += 1
        self._in_episode += 1
        due = kind != self._kind or time_s - self._reported_s >= self.report_every_s
        if due:
            self._kind, self._reported_s = kind, time_s
        return due

    def recover(self, time_s: float) -> tuple[int, float] | None:
        """End the current episode, if one is under way: (its faults, its duration in s)."""
        if self._since_s is None:
            return None
        episode = (self._in_episode, time_s - self._since_s)
        self._since_s, self._kind, self._reported_s = None, None, -math.inf
        return episode


@dataclass
class FlightLog:
    """What happened, for the summary."""

    mission_id: str | None = None
    # vehicle time the flying mission started: at arming, or when it was swapped in in the air
    started_time_s: float | None = None
    goal_time_s: float | None = None
    failsafes: int = 0
    collisions_reported: int = 0
    status_texts: list[str] = field(default_factory=list)
    # vehicle time a mission first waited to start (mission_queued), None: none waited
    queued_time_s: float | None = None
    # the estimate inside an obstacle grown by the vehicle's radius: episodes, and the least clearance (m)
    estimate_contacts: int = 0
    estimate_min_clearance_m: float = math.inf
