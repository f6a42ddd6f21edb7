"""What the flight core asks its runner to do, besides sending the input: commands to the
autopilot, events to publish (and log), the prediction to share with the other vehicles."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Union

from companion.control.neighbours import SharedPrediction


@dataclass(frozen=True)
class Command:
    """A COMMAND_LONG to send without waiting: ``name`` ("OFFBOARD", "GUIDED_NOGPS", "arm",
    "disarm") and (command id, param1, ...). Its result comes back as a CommandResult."""

    name: str
    command: tuple[float, ...]


@dataclass(frozen=True)
class Event:
    """An event to publish (``lqgo/<id>/events``) with its fields; ``line``, when given, is the log
    line the runner writes for it (else one line of its fields), at ``level``."""

    name: str
    fields: dict[str, Any] = field(default_factory=dict)
    line: str | None = None
    level: int = logging.INFO


@dataclass(frozen=True)
class Share:
    """This vehicle's prediction, to publish before the setpoint (``lqgo/<id>/prediction``)."""

    prediction: SharedPrediction


Action = Union[Command, Event, Share]
