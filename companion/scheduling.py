"""Real-time scheduling for the companion daemon (Linux): its control cycle before other load.

On a companion board the daemon shares its cores with whatever else runs there (a video
pipeline, a logger, ROS): under Linux's default policy, SCHED_OTHER, a runnable daemon waits its
turn behind them, and a 30 Hz cycle that waits tens of milliseconds misses its frame (an overrun;
docs/benchmarks.md measured 37 in 27 minutes on a rehearsed loaded core). Under SCHED_FIFO the
daemon runs as soon as it is runnable, ahead of every SCHED_OTHER task, as PX4's Linux build runs
its own tasks. The daemon only computes when a frame arrives and otherwise blocks on its link, so
it takes little of a core; the kernel's real-time throttling (``kernel.sched_rt_runtime_us``, 95 %
of every second by default) still leaves the rest to others should it ever spin.

The daemon's thread that runs the loop gets priority P and every other thread P - 1: the process
is switched to P - 1 before its threads start (Zenoh's; they inherit it), and the loop's thread is
raised to P when the loop starts. On a shared core a runnable loop then preempts them at once,
and one of them holding the interpreter's lock gives it up at its next check (at equal priority
a busy thread would keep the core, and the lock with it, until it blocked: a mission being
accepted, whose checks take tens of milliseconds, held the loop up for a frame in a rehearsal).
Needs CAP_SYS_NICE (root, ``setcap cap_sys_nice+ep`` on the interpreter, or systemd's
``CPUSchedulingPolicy=fifo``, ``LimitRTPRIO=``): without it the daemon says so and runs as before.
"""

from __future__ import annotations

import os

REALTIME_PRIORITY_RANGE = (2, 99)  # the loop's SCHED_FIFO priority; the other threads run one lower


def check_priority(priority: int) -> int:
    """``priority`` if it is a loop priority (2-99: SCHED_FIFO's 1-99, one left below it for the
    other threads), else ValueError."""
    lo, hi = REALTIME_PRIORITY_RANGE
    if not lo <= priority <= hi:
        raise ValueError(f"a real-time priority is {lo} to {hi}, got {priority}")
    return priority


def enter_realtime(priority: int) -> str:
    """Run this process, and every thread it starts from now on, under SCHED_FIFO at ``priority`` - 1
    (:func:`promote_loop` then raises the loop's thread to ``priority``). Returns how it is
    scheduled: ``"SCHED_FIFO <priority>"``, or ``"normal (...)"`` with why not (no permission,
    not Linux)."""
    check_priority(priority)
    if not hasattr(os, "sched_setscheduler"):
        return "normal (SCHED_FIFO needs Linux)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority - 1))
    except PermissionError:
        return "normal (SCHED_FIFO refused: needs CAP_SYS_NICE, e.g. root or LimitRTPRIO)"
    except OSError as exc:
        return f"normal (SCHED_FIFO refused: {exc.strerror or exc})"
    return f"SCHED_FIFO {priority}"


def promote_loop(priority: int) -> None:
    """Raise the calling thread (the loop's), already under SCHED_FIFO at ``priority`` - 1, to
    ``priority``: above the process's other threads."""
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(check_priority(priority)))


def realtime_args(priority: int | None) -> tuple[str, ...]:
    """The ``lqgo companion`` options that ask for ``priority`` (none for None)."""
    return () if priority is None else ("--realtime-priority", str(check_priority(priority)))
