"""The daemon stops promptly when told (docs/fault-tolerance.md, "Stopping"): ``lqgo companion``
sent SIGINT while its prewarm process builds a mission's models exits, and leaves no child behind."""

from __future__ import annotations

from pathlib import Path

import pytest
from daemon_flight import SUMMARY, alive, running_companion, sim_server
from waiting import wait_until

from mission.examples import example_mission, load_example

pytestmark = pytest.mark.slow

MISSION_NAME = "s-maze"  # 261 cells along its path: its prewarm runs for a while after acceptance


def _children(pid: int) -> set[int]:
    """The live child processes of ``pid`` (Linux: /proc/PID/task/*/children)."""
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        found.update(int(child) for child in (task / "children").read_text().split())
    return found


def _cmdline(pid: int) -> str:
    return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")


def test_sigint_during_the_prewarm_stops_the_daemon_and_its_prewarm_process(tmp_path):
    """SIGINT as soon as the mission is accepted (its prewarm under way): the daemon writes its
    summary and exits (the test's give-up, STOP_GIVE_UP_S, detects a hang: its timing is no
    claim), and its prewarm process is already gone when it has exited (the daemon's close ends
    it: PrewarmWorker.close); the spawn context's resource tracker ends with it."""
    mission, data = load_example(MISSION_NAME), example_mission(MISSION_NAME)
    world = Path(__file__).resolve().parents[1] / "mission" / "data" / f"{MISSION_NAME}.json"
    with running_companion(sim_server(world, mission), mission, data, tmp_path) as (companion, _):
        children = _children(companion.pid)
        prewarm = {pid for pid in children if "spawn_main" in _cmdline(pid)}
        assert len(prewarm) == 1, {pid: _cmdline(pid) for pid in children}
    # running_companion's exit sent SIGINT and waited for the process to exit
    assert companion.returncode == 0, (tmp_path / "companion.log").read_text()[-2000:]
    log = (tmp_path / "companion.log").read_text()
    assert "companion: stopped; " in log and (tmp_path / SUMMARY).exists()
    assert not any(alive(pid) for pid in prewarm), f"prewarm process {prewarm} outlived the daemon"
    assert wait_until(lambda: not any(alive(pid) for pid in children), 30.0), {
        pid: _cmdline(pid) for pid in children if alive(pid)
    }
