"""Imported before every test module: ``companion`` first, so that its BLAS setting holds before a
test module imports numpy (as the ``lqgo`` command has it).

The suite runs on two pytest-xdist workers (``python3 tasks.py test``: ``--dist loadgroup``); the
tests that start the real autopilot firmware share its instances' fixed ports (ArduCopter's TCP
5760 + 10 i, PX4's 4560 + i and 14540 + i), so they are one group, run by one worker in turn;
a module whose tests add up to one check runs on one worker too (SERIAL_GROUPS)."""

import pytest

import companion  # noqa: F401

# a test file's name prefix -> its xdist group: the firmware's ports; the fuzz's volume, counted
# across its tests in one process (test_at_least_100000_datagrams_per_side)
SERIAL_GROUPS = {"test_firmware_": "firmware", "test_fuzz_mavlink": "fuzz-mavlink"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        for prefix, group in SERIAL_GROUPS.items():
            if item.path.name.startswith(prefix):
                item.add_marker(pytest.mark.xdist_group(group))
