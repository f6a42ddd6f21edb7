"""Rehearse a slow companion computer on a fast machine: one core, shared (``--slow-core N``).

The companion (for ``lqgo bench``: this process; for ``lqgo soak``: the companion's process) is
pinned to one core, and N - 1 busy processes are pinned to the same core at the same niceness.
Linux's scheduler shares a core evenly between runnable processes, so the companion gets about
1/N of it: its work takes about N times as long in wall time, and it is preempted in the middle
of cycles as on a loaded small board. Everything else (the simulator, a test runner) is kept off
that core. A companion-class board is some 4x slower per core than a desktop (docs/benchmarks.md),
so ``--slow-core 4`` rehearses one. Linux only (``os.sched_setaffinity``).

The calibration unit (``lqgo bench``) is a 10th percentile of a 20 us workload, which mostly runs
between preemptions: it stays the core's speed while the cycle's tail grows with the competition,
which is what a rehearsal is to show.
"""

from __future__ import annotations

import multiprocessing
import os
from dataclasses import dataclass, field


def _spin() -> None:
    """A competitor: busy until terminated (pinned by :meth:`SlowCore.start`)."""
    while True:
        pass


@dataclass
class SlowCore:
    """``share`` - 1 competitors on ``core`` while started; :meth:`pin` puts a process there and
    :meth:`keep_off` moves one to the other cores."""

    share: int
    core: int = field(default_factory=lambda: max(os.sched_getaffinity(0)))
    _spinners: list[multiprocessing.Process] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.share < 1:
            raise ValueError(f"--slow-core needs a share of at least 1, got {self.share}")

    @property
    def other_cores(self) -> set[int]:
        """Every allowed core but the rehearsed one (all of them on a one-core machine)."""
        return (os.sched_getaffinity(0) - {self.core}) or {self.core}

    def start(self) -> "SlowCore":
        context = multiprocessing.get_context("spawn")  # no copy of this process's state in them
        for _ in range(self.share - 1):
            spinner = context.Process(target=_spin, daemon=True)
            spinner.start()
            os.sched_setaffinity(spinner.pid, {self.core})
            self._spinners.append(spinner)
        return self

    def pin(self, pid: int = 0) -> None:
        """Pin process ``pid`` (0: this one) to the rehearsed core."""
        os.sched_setaffinity(pid, {self.core})

    def keep_off(self, pid: int = 0) -> None:
        """Keep process ``pid`` (0: this one) off the rehearsed core."""
        os.sched_setaffinity(pid, self.other_cores)

    def stop(self) -> None:
        for spinner in self._spinners:
            spinner.terminate()
        for spinner in self._spinners:
            spinner.join(5.0)
        self._spinners.clear()

    def __enter__(self) -> "SlowCore":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
