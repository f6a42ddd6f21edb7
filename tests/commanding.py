"""Commands in the tests, through the link's one command channel as the flight core sends them:
``VehicleLink.start_command``, then ``poll`` (never longer than 50 ms a call, as the control loop
polls) until its CommandResult comes."""

from __future__ import annotations

import time

from companion.link import CommandResult, Item, VehicleLink


def poll_for_result(link: VehicleLink, timeout_s: float = 5.0) -> tuple[CommandResult, list[Item]]:
    """Poll until a CommandResult comes: (it, every item polled meanwhile)."""
    deadline, seen = time.monotonic() + timeout_s, []
    while time.monotonic() < deadline:
        items = link.poll(0.05)
        seen += items
        results = [i for i in items if isinstance(i, CommandResult)]
        if results:
            return results[0], seen
    raise AssertionError(f"no CommandResult within {timeout_s:g} s")


def result_of(link: VehicleLink, command: int, *params: float) -> tuple[CommandResult, list[Item]]:
    """Send ``command`` and poll until its CommandResult: (it, every item polled meanwhile)."""
    link.start_command(command, *params)
    return poll_for_result(link)


def accepted(link: VehicleLink, command: int, *params: float) -> None:
    """Send ``command``; AssertionError naming the result unless the vehicle accepts it."""
    result, _ = result_of(link, command, *params)
    assert result.accepted, result.describe()
