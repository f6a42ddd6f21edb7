"""``--slow-core N`` (companion.tools.rehearsal): the companion shares one core with N - 1 busy
processes. What it does to timings is measured in docs/benchmarks.md, not asserted here."""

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
