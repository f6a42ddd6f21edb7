"""When the next camera period is simulated: paced to the wall clock, or in lock-step.

Physics time is kept apart from wall time: the simulator steps a frame whenever its frame clock
says ``ready``; the clocks below only decide when.

- :class:`RealTimePacer`: frame k is due at wall time start + k / frame rate. If the process
  falls more than ``max_lag_s`` behind (stopped in a debugger, overloaded), it resynchronises
  instead of racing to catch up, and counts the slip.
- :class:`LockstepGate`: the next frame is due as soon as a SET_ATTITUDE_TARGET answers the
  current frame (its time_boot_ms >= the frame's time_boot_ms). By default it waits for that
  answer however long it takes, so a loaded machine flies the same flight as an idle one; the
  current frame's messages are sent again every ``RESEND_S`` of wall time without an answer (same
  timestamps: a frame lost on the way is delivered, a duplicate is the companion's to drop).
  A companion answers a repeated frame again (its setpoint may have been the datagram lost).
  With ``wait_s`` (``--lockstep-wait S``, for a test of a companion that dies) the gate gives the
  companion up once no setpoint at all has come for ``SILENT_S`` of wall time, and then steps a
  frame every ``wait_s``, so the vehicle's own failsafe sees a dead companion; a companion that is
  alive but slow (a loaded machine) answers within that and flies the same flight as on an idle
  one. Any setpoint ends the give-up. Until the first setpoint ever arrives, time does not advance
  at all: the first frame is sent again every ``RESEND_S`` so a client can connect, and
  a flight then starts at the same simulated time, with the same noise, however long the client
  took: runs are reproducible.
"""

from __future__ import annotations

from typing import Protocol


class FrameClock(Protocol):
    def deadline(self) -> float:
        """Wall time (time.monotonic) by which the next frame is due at the latest."""

    def ready(self, now: float) -> bool: ...

    def frame_stepped(self, now: float, frame_time_boot_ms: int) -> None:
        """A frame was simulated; its last messages carry ``frame_time_boot_ms``."""

    def on_setpoint(self, time_boot_ms: int, now: float) -> None:
        """A setpoint answering the frame at ``time_boot_ms`` arrived at wall time ``now``."""

    def resend_due(self, now: float) -> bool:
        """True when the current frame should be sent again instead of stepping a new one."""

    def frame_resent(self, now: float) -> None: ...

    @property
    def holding(self) -> bool:
        """Time is held at the first frame (no setpoint has come yet)."""

    def stats(self) -> dict[str, object]:
        """Counters for the run summary."""


class RealTimePacer:
    """Frames paced to the wall clock at ``period_s``."""

    def __init__(self, period_s: float, start: float, max_lag_s: float = 0.5) -> None:
        self.period_s = period_s
        self.max_lag_s = max_lag_s
        self.slips = 0
        self._next = start + period_s

    def deadline(self) -> float:
        return self._next

    def ready(self, now: float) -> bool:
        return now >= self._next

    def frame_stepped(self, now: float, frame_time_boot_ms: int) -> None:
        self._next += self.period_s
        if now - self._next > self.max_lag_s:
            self.slips += 1
            self._next = now + self.period_s

    def on_setpoint(self, time_boot_ms: int, now: float) -> None:
        """Setpoints do not pace a real-time vehicle."""

    def resend_due(self, now: float) -> bool:
        return False

    def frame_resent(self, now: float) -> None:
        """A real-time vehicle never repeats a frame."""

    @property
    def holding(self) -> bool:
        return False

    def stats(self) -> dict[str, object]:
        return {"clock": "realtime", "slips": self.slips}


RESEND_S = 0.25  # wall time between repeats of a frame nobody has answered (LockstepGate)
# wall time without any setpoint after which a gate with ``wait_s`` gives the companion up: far
# beyond a loaded machine's answer (a 2-core machine at a load of 10 answers within 0.2 s)
SILENT_S = 1.0


class LockstepGate:
    """Frames advanced by the companion's answers; with ``wait_s``, also every ``wait_s`` once the
    companion has been silent for ``SILENT_S`` (module docstring)."""

    def __init__(self, wait_s: float | None, start: float) -> None:
        self.wait_s = wait_s
        self.frames_answered = 0
        self.frames_waited_out = 0
        self._frame_ms = 0
        self._answered = False
        self._started = False  # no setpoint yet: hold time, repeat the current frame
        self._last_step = start
        self._last_setpoint = start  # wall time of the newest setpoint, answering or not
        self.frames_resent = 0

    def deadline(self) -> float:
        resend = self._last_step + RESEND_S
        if self.wait_s is None or not self._started:
            return resend
        return min(resend, max(self._last_step + self.wait_s, self._last_setpoint + SILENT_S))

    def ready(self, now: float) -> bool:
        return self._answered or self._given_up(now)

    def _given_up(self, now: float) -> bool:
        """The companion silent for SILENT_S (with ``wait_s``), and ``wait_s`` since the last step."""
        if self.wait_s is None or not self._started:
            return False
        return now >= self._last_setpoint + SILENT_S and now >= self._last_step + self.wait_s

    def resend_due(self, now: float) -> bool:
        return not self._answered and not self._given_up(now) and now >= self._last_step + RESEND_S

    def frame_resent(self, now: float) -> None:
        self.frames_resent += 1
        self._last_step = now

    @property
    def holding(self) -> bool:
        return not self._started

    def frame_stepped(self, now: float, frame_time_boot_ms: int) -> None:
        if self._answered:
            self.frames_answered += 1
        else:
            self.frames_waited_out += 1
        self._frame_ms = frame_time_boot_ms
        self._answered = False
        self._last_step = now

    def on_setpoint(self, time_boot_ms: int, now: float) -> None:
        self._started = True
        self._last_setpoint = now
        if time_boot_ms >= self._frame_ms:
            self._answered = True

    def stats(self) -> dict[str, object]:
        return {
            "clock": "lockstep",
            "frames_answered": self.frames_answered,
            "frames_waited_out": self.frames_waited_out,
            "frames_resent": self.frames_resent,
        }
