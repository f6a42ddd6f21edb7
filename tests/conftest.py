"""Imported before every test module: ``companion`` first, so that its BLAS setting holds before a
test module imports numpy (as the ``lqgo`` command has it).

The suite runs on two pytest-xdist workers (``python3 tasks.py test``: ``--dist loadgroup``); the
tests that start the real autopilot firmware share its instances' fixed ports (ArduCopter's TCP
5760 + 10 i, PX4's 4560 + i and 14540 + i), so they are one group, run by one worker in turn;
a module whose tests add up to one check runs on one worker too (SERIAL_GROUPS).

A flight that several tests assert on is flown once per worker by a session fixture below
(tests/shared_flights.py); the tests that take one such fixture are its xdist group, so one
worker flies it for all of them (SHARED_FLIGHTS)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import pytest

import companion  # noqa: F401

if TYPE_CHECKING:  # the flights' modules are imported by the fixtures, when a test takes one
    from shared_flights import EndToEndFlights, MonitoredFlight

    from companion.tools.inprocess import CycleRecord, FlightResult

# a test file's name prefix -> its xdist group: the firmware's ports; the fuzz's volume, counted
# across its tests in one process (test_at_least_100000_datagrams_per_side)
SERIAL_GROUPS = {"test_firmware_": "firmware", "test_fuzz_mavlink": "fuzz-mavlink"}
# the session fixtures whose flight several tests share; each is the xdist group of the tests that
# take it (a test takes at most one)
SHARED_FLIGHTS = ("three_window_flight", "three_window_in_process", "end_to_end")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        for prefix, group in SERIAL_GROUPS.items():
            if item.path.name.startswith(prefix):
                item.add_marker(pytest.mark.xdist_group(group))
        shared = next((name for name in SHARED_FLIGHTS if name in getattr(item, "fixturenames", ())), None)
        if shared:
            item.add_marker(pytest.mark.xdist_group(shared))


@pytest.fixture(scope="session")
def three_window_flight(tmp_path_factory: pytest.TempPathFactory) -> MonitoredFlight:
    """3-Window end to end with ``lqgo monitor --record`` beside it (shared_flights.MonitoredFlight)."""
    from shared_flights import three_window_with_a_monitor

    return three_window_with_a_monitor(tmp_path_factory.mktemp("3-window"))


@pytest.fixture(scope="session")
def three_window_in_process() -> tuple[FlightResult, tuple[CycleRecord, ...]]:
    """3-Window in process, seed 0: (its FlightResult, its CycleRecords)."""
    from shared_flights import three_window_in_process as fly

    return fly()


@pytest.fixture(scope="session")
def end_to_end(tmp_path_factory: pytest.TempPathFactory) -> EndToEndFlights:
    """``fly_end_to_end`` once per mission and configuration (shared_flights.EndToEndFlights)."""
    from shared_flights import EndToEndFlights

    return EndToEndFlights(lambda: tmp_path_factory.mktemp("flight"))
