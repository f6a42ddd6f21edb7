"""What others write cannot forge the companion's log (docs/safety.md): a STATUSTEXT, an event
field or a mission's problem with newlines or terminal escapes is logged as one line, escaped."""

from __future__ import annotations

import logging
from typing import Any

from companion.daemon import Companion
from companion.flight.actions import Event
from companion.flight.config import FlightConfig
from companion.flight.core import FlightCore
from companion.jsonsafe import printable
from companion.models.quadrotor import QuadrotorParams


def test_control_characters_are_escaped_and_long_text_is_cut():
    assert printable("ok\ncompanion: goal_reached\x1b[2J") == "ok\\ncompanion: goal_reached\\x1b[2J"
    assert printable("é ünïcödé") == "é ünïcödé"  # printable text stays as it is
    assert len(printable("x" * 10_000)) == 403


class _Telemetry:
    def event(self, name: str, /, **fields: Any) -> None:
        pass


class _Link:
    """The vehicle link's side of an event: the companion's STATUSTEXTs to the ground station."""

    state = 0

    def __init__(self) -> None:
        self.texts: list[str] = []

    def send_statustext(self, severity: int, text: str) -> bool:
        self.texts.append(text)
        return True


def test_a_forged_statustext_is_one_escaped_log_line(caplog):
    companion = Companion.__new__(Companion)  # the event logger alone: no link, no Zenoh
    companion.telemetry, companion.link = _Telemetry(), _Link()
    companion.core = FlightCore(FlightConfig(), QuadrotorParams())
    caplog.set_level(logging.INFO, logger="companion.daemon")
    text = "PreArm: ok\n2026-12-24 12:00:00,000 INFO companion: goal_reached: forged\x1b[31m"
    companion._publish_event(Event("vehicle_text", {"severity": 6, "text": text}))
    (record,) = caplog.records
    assert "\n" not in record.getMessage() and "\x1b" not in record.getMessage()
    assert "ok\\n2026-12-24 12:00:00,000 INFO companion: goal_reached" in record.getMessage()
    assert companion.link.texts == []  # the vehicle's own text is not sent back to it


def test_the_ground_station_is_told_of_trouble_in_one_escaped_statustext():
    companion = Companion.__new__(Companion)
    companion.telemetry, companion.link = _Telemetry(), _Link()
    companion.core = FlightCore(FlightConfig(), QuadrotorParams())
    companion._publish_event(Event("mission_queued", {"mission_id": "m", "reason": "armed\nforged"}))
    companion._publish_event(Event("cycle_stats", {"ms": 1.0}))  # not for the ground station
    assert companion.link.texts == ["lqgo mission_queued: armed\\nforged"]
