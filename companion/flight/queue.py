"""A mission that waits to start (``mission_queued``): why it waits, since when, and whether it is
dropped (``mission_dropped``: it waited too long, or someone else armed the vehicle meanwhile)."""

from __future__ import annotations

from companion.flight.actions import Event
from companion.flight.config import QUEUE_EXPIRY_S
from companion.mavlink.measurements import VehicleStatus
from mission.schema import Mission


class MissionQueue:
    """The one mission that waits, by id, and the reason last announced."""

    def __init__(self) -> None:
        self._queued: tuple[str, str] | None = None  # (mission id, reason) a mission_queued announced
        self._since_s: float | None = None  # vehicle time the waiting mission was first queued
        self._armed_by_others = False  # the vehicle was armed (not by the companion) while it waited

    @property
    def waiting(self) -> bool:
        return self._queued is not None

    def clear(self) -> None:
        """The mission started, or was dropped."""
        self._queued = self._since_s = None

    def on_status(self, was: VehicleStatus | None, status: VehicleStatus) -> None:
        """A HEARTBEAT: armed while a mission waited is armed by someone else, not the companion."""
        if self._queued is not None and status.armed and was is not None and not was.armed:
            self._armed_by_others = True

    def drop_reason(self, mission: Mission, time_s: float) -> str | None:
        """Why the queued ``mission`` is dropped at vehicle time ``time_s``, or None."""
        if self._queued is None or self._queued[0] != mission.mission_id:
            return None
        if self._armed_by_others:
            return "someone else armed the vehicle while the mission waited: upload it again"
        if time_s - self._since_s > QUEUE_EXPIRY_S:
            return f"it waited over {QUEUE_EXPIRY_S:g} s to start: upload it again"
        return None

    def queue(self, mission: Mission, reason: str, time_s: float) -> Event | None:
        """``mission`` waits for ``reason``: its ``mission_queued`` event, once per reason."""
        if self._queued is None or self._queued[0] != mission.mission_id:
            self._since_s, self._armed_by_others = time_s, False
        if self._queued == (mission.mission_id, reason):
            return None
        self._queued = (mission.mission_id, reason)
        return Event("mission_queued", {"mission_id": mission.mission_id, "reason": reason})
