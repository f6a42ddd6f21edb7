"""Real-time scheduling for the companion daemon (Linux): its control cycle before other load.

On a companion board the daemon shares its cores with whatever else runs there (a video
pipeline, a logger, ROS): under Linux's default policy, SCHED_OTHER, a runnable daemon waits its
turn behind them, and a 30 Hz cycle that waits tens of milliseconds misses its frame (an overrun;
docs/benchmarks.md measured 37 in 27 minutes on a rehearsed loaded core). Under SCHED_FIFO the
daemon runs as soon as it is runnable, ahead of every SCHED_OTHER task, as PX4's Linux build runs
its own tasks. The daemon only computes when a frame arrives and otherwise blocks on its link, so
it takes little of a core; the kernel's real-time throttling (``kernel.sched_rt_runtime_us``, 95 %
of every second by default) still leaves the rest to others should it ever spin.

The whole process is switched before its threads start (Zenoh's, the prewarm worker): they all
inherit the policy, so none of them can hold the interpreter's lock while preempted by other
load. Needs CAP_SYS_NICE (root, ``setcap cap_sys_nice+ep`` on the interpreter, or systemd's
``CPUSchedulingPolicy=fifo``, ``LimitRTPRIO=``): without it the daemon says so and runs as before.
"""

from __future__ import annotations

import os

REALTIME_PRIORITY_RANGE = (1, 99)  # SCHED_FIFO's priorities on Linux


def check_priority(priority: int) -> int:
    """``priority`` if it is a SCHED_FIFO priority (1-99), else ValueError."""
    lo, hi = REALTIME_PRIORITY_RANGE
    if not lo <= priority <= hi:
        raise ValueError(f"a real-time priority is {lo} to {hi}, got {priority}")
    return priority


def enter_realtime(priority: int) -> str:
    """Run this process, and every thread it starts from now on, under SCHED_FIFO at ``priority``.
    Returns how it is scheduled: ``"SCHED_FIFO <priority>"``, or ``"normal (...)"`` with why not
    (no permission, not Linux)."""
    check_priority(priority)
    if not hasattr(os, "sched_setscheduler"):
        return "normal (SCHED_FIFO needs Linux)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return "normal (SCHED_FIFO refused: needs CAP_SYS_NICE, e.g. root or LimitRTPRIO)"
    except OSError as exc:
        return f"normal (SCHED_FIFO refused: {exc.strerror or exc})"
    return f"SCHED_FIFO {priority}"


def realtime_args(priority: int | None) -> tuple[str, ...]:
    """The ``lqgo companion`` options that ask for ``priority`` (none for None)."""
    return () if priority is None else ("--realtime-priority", str(check_priority(priority)))
