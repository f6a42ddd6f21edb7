"""Flights that more than one test asserts on, flown once per pytest process (one xdist worker):
the session fixtures in tests/conftest.py hand each test the same flight, and put the tests that
take one fixture in one xdist group, so that they run on the worker that flew it. A shared
flight's summary, cycles and run folder are read by its tests, never changed."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

from waiting import wait_until

from companion.tools.harness import FlightHarness, HarnessConfig, fly_end_to_end
from companion.tools.inprocess import CycleRecord, FlightResult, fly_in_process
from mission.examples import load_example, resolve_mission


class MonitoredFlight(NamedTuple):
    summary: dict[str, Any]
    run_dir: Path
    monitor_rrd: Path
    monitor_err: str


def three_window_with_a_monitor(out: Path) -> MonitoredFlight:
    """3-Window flown end to end as ``lqgo fly 3-window`` flies it (seed 0, the mission's noise, the
    paper physics, its recording on), with `lqgo monitor --record` beside it."""
    mission, data = resolve_mission("3-window")
    harness = FlightHarness(mission, {**data, "noise_scale": 1.0}, HarnessConfig(out_dir=out, quiet=True))
    monitor_rrd = out / "monitor.rrd"
    with harness:
        monitor = subprocess.Popen(
            [sys.executable, "-m", "companion.cli", "monitor", "--connect", harness.endpoint, "--record"]
            + [str(monitor_rrd), "--timeout", "60"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            # the monitor is up (its recording open) before the flight starts: a fresh venv's first
            # import of Rerun takes seconds, longer than a lock-step flight
            assert wait_until(monitor_rrd.exists, 60.0), monitor.stderr
            time.sleep(1.0)  # and subscribed
            reply = harness.upload(harness.data)
            assert harness.wait_for_goal(120.0), "no goal"
            monitor.send_signal(signal.SIGTERM)  # as a service manager stops it (Ctrl-C: the same)
            _, monitor_err = monitor.communicate(timeout=30)
        finally:
            monitor.kill()
    summary = harness.summary(reply)
    return MonitoredFlight(summary, Path(summary["run_dir"]), monitor_rrd, monitor_err)


def three_window_in_process() -> tuple[FlightResult, tuple[CycleRecord, ...]]:
    """3-Window flown in process with seed 0 and the default controller: its result and every cycle
    its observer saw (the observer only reads: the flight is the one flown without it)."""
    cycles: list[CycleRecord] = []
    result = fly_in_process(load_example("3-window"), seed=0, observer=cycles.append)
    return result, tuple(cycles)


class EndToEndFlights:
    """``fly_end_to_end(mission, config)``, flown once per mission and config (``config.out_dir``
    aside: each flight gets a folder of ``new_folder``'s) in this process: the same summary to
    every test that asks for the same flight."""

    def __init__(self, new_folder: Callable[[], Path]) -> None:
        self._new_folder = new_folder
        self._flown: dict[tuple[str, HarnessConfig], dict[str, Any]] = {}

    def __call__(self, mission: str, config: HarnessConfig) -> dict[str, Any]:
        key = (mission, replace(config, out_dir=Path()))
        if key not in self._flown:
            self._flown[key] = fly_end_to_end(mission, replace(config, out_dir=self._new_folder()))
        return self._flown[key]
