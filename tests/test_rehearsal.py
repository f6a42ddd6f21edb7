"""``--slow-core N`` (companion.tools.rehearsal): the companion shares one core with N - 1 busy
processes, or gets 1/N of it under a CPU quota. What it does to timings is measured in
docs/benchmarks.md, not asserted here."""

from __future__ import annotations

import os

import pytest

from companion.tools.rehearsal import SlowCore


def test_the_rehearsed_core_is_shared_with_busy_competitors_and_freed_after():
    allowed = os.sched_getaffinity(0)
    try:
        with SlowCore(3) as slow:
            spinners = list(slow._spinners)
            assert len(spinners) == 2 and all(s.is_alive() for s in spinners)
            assert all(os.sched_getaffinity(s.pid) == {slow.core} for s in spinners)
            slow.pin()
            assert os.sched_getaffinity(0) == {slow.core}
            os.sched_setaffinity(0, allowed)
            slow.keep_off()
            assert os.sched_getaffinity(0) == slow.other_cores
            assert slow.core not in os.sched_getaffinity(0) or len(allowed) == 1
        assert not any(s.is_alive() for s in spinners)
    finally:
        os.sched_setaffinity(0, allowed)


def test_a_share_below_one_is_refused():
    with pytest.raises(ValueError, match="at least 1"):
        SlowCore(0)


def _quota_or_skip(share: int) -> SlowCore:
    from companion.tools.rehearsal import RehearsalError

    try:
        return SlowCore(share, "quota").start()
    except RehearsalError as exc:
        pytest.skip(str(exc))


def test_the_quota_gives_the_pinned_process_its_share_and_is_removed_after():
    """``--slow-core-by quota``: this process, pinned, joins a cgroup limited to 1/N of a core (1 ms
    in N ms; for SCHED_FIFO 1/N of every ms), and leaves it, deleted, on stop."""
    from companion.tools.rehearsal import CFS_MIN_QUOTA_US, RT_PERIOD_US

    allowed = os.sched_getaffinity(0)
    slow = _quota_or_skip(4)
    group = slow._quota.path
    try:
        slow.pin()
        assert os.sched_getaffinity(0) == {slow.core}
        assert str(os.getpid()) in (group / "cgroup.procs").read_text().split()
        if slow._quota.version == 1:
            assert int((group / "cpu.cfs_period_us").read_text()) == 4 * CFS_MIN_QUOTA_US
            assert int((group / "cpu.cfs_quota_us").read_text()) == CFS_MIN_QUOTA_US
            if (group / "cpu.rt_runtime_us").exists():
                assert int((group / "cpu.rt_runtime_us").read_text()) == RT_PERIOD_US // 4
        else:
            assert (group / "cpu.max").read_text().split() == [
                str(CFS_MIN_QUOTA_US),
                str(4 * CFS_MIN_QUOTA_US),
            ]
    finally:
        slow.stop()
        os.sched_setaffinity(0, allowed)
    assert not group.exists()
    assert not slow._spinners  # a quota, no competitors


def test_an_unknown_method_is_refused():
    with pytest.raises(ValueError, match="load, quota"):
        SlowCore(2, "nice")
