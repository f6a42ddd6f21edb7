"""The companion's one command channel to the autopilot: COMMAND_LONG sent without waiting.

``CommandChannel.start`` sends a command and returns at once; the link's ``poll`` hands every item
it receives to ``results``, which puts a ``CommandResult`` after the final COMMAND_ACK of a
command under way (IN_PROGRESS is not final), and ``timeouts`` resends a command whose attempt
went unanswered for ``timeout_s`` (COMMAND_LONG's confirmation field counts the attempts), up to
``retries`` times, then ends it in a CommandResult without a result. The control cycle never
waits for an ACK. Times on the caller's monotonic clock (ns).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.measurements import CommandAck, CommandResult, Item

COMMAND_LONG_PARAMS = 7


def padded(params: tuple[float, ...] | list[float]) -> list[float]:
    """COMMAND_LONG's seven parameters: ``params`` as floats, the rest 0."""
    if len(params) > COMMAND_LONG_PARAMS:
        raise ValueError(f"COMMAND_LONG takes {COMMAND_LONG_PARAMS} parameters, not {len(params)}")
    return [float(v) for v in params] + [0.0] * (COMMAND_LONG_PARAMS - len(params))


@dataclass
class _Outstanding:
    """A command whose final ACK has not come yet."""

    params: list[float]
    confirmation: int  # the attempt now under way (COMMAND_LONG's confirmation field)
    deadline_ns: int


# send(command, confirmation, seven params): one COMMAND_LONG to the autopilot
Sender = Callable[[int, int, list[float]], None]


class CommandChannel:
    """Commands under way, by MAV_CMD id (one of each at a time: a new one replaces the old)."""

    def __init__(self, send: Sender, clock_ns: Callable[[], int], timeout_s: float, retries: int) -> None:
        self._send, self._clock_ns = send, clock_ns
        self.timeout_s, self.retries = timeout_s, retries
        self._outstanding: dict[int, _Outstanding] = {}

    def __bool__(self) -> bool:
        """A command is under way."""
        return bool(self._outstanding)

    def start(self, command: int, *params: float) -> None:
        """Send ``command`` with ``params`` (the rest 0) and return at once."""
        self._outstanding[command] = self._attempt(command, padded(params), 0)

    def results(self, items: list[Item]) -> list[Item]:
        """``items`` with a CommandResult after each final COMMAND_ACK of a command under way."""
        out: list[Item] = []
        for item in items:
            out.append(item)
            final = isinstance(item, CommandAck) and item.result != mavlink2.MAV_RESULT_IN_PROGRESS
            if final and self._outstanding.pop(item.command, None) is not None:
                out.append(CommandResult(item.command, item.result))
        return out

    def timeouts(self) -> list[Item]:
        """Resend the commands whose attempt timed out; a CommandResult (no result) for those out
        of attempts."""
        now_ns, ended = self._clock_ns(), []
        for command, attempt in list(self._outstanding.items()):
            if now_ns < attempt.deadline_ns:
                continue
            if attempt.confirmation < self.retries:
                self._outstanding[command] = self._attempt(command, attempt.params, attempt.confirmation + 1)
            else:
                del self._outstanding[command]
                ended.append(CommandResult(command, None))
        return ended

    def _attempt(self, command: int, params: list[float], confirmation: int) -> _Outstanding:
        self._send(command, confirmation, params)
        return _Outstanding(params, confirmation, self._clock_ns() + int(self.timeout_s * 1e9))
