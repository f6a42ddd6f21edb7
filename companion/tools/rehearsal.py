"""Rehearse a slow companion computer on a fast machine: one core, 1/N of it (``--slow-core N``).

The companion (for ``lqgo bench``: this process; for ``lqgo soak``: the companion's process) is
pinned to one core and gets about 1/N of it, two ways (``--slow-core-by``):

* ``load`` (default): N - 1 busy processes are pinned to the same core at the same niceness.
  Linux's scheduler shares a core evenly between runnable processes, so the companion's work
  takes about N times as long, and it is preempted in the middle of cycles for tens of
  milliseconds, as on a board that other programs load. A companion under SCHED_FIFO
  (``--realtime-priority``) runs ahead of them: this then rehearses the load, not the slowness.
* ``quota``: the kernel's CPU bandwidth control gives the companion's cgroup 1/N of the core:
  1 ms in every N ms (``cpu.cfs_quota_us``; 1 ms is the kernel's smallest quota) and, for a
  SCHED_FIFO companion (cgroup v1 with real-time group scheduling), 1/N of every millisecond
  (``cpu.rt_runtime_us``); cgroup v2's ``cpu.max`` does the first and limits no SCHED_FIFO task.
  Its work takes about N times as long, evenly: a CPU N times slower, with waits of at most N - 1
  ms (under 1 ms under SCHED_FIFO) instead of a loaded core's tens. Needs root.

Everything else (the simulator, a test runner) is kept off that core. A companion-class board
is some 4x slower per core than a desktop (docs/benchmarks.md), so ``--slow-core 4`` rehearses
one. Linux only (``os.sched_setaffinity``, cgroups).
"""

from __future__ import annotations

import multiprocessing
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

METHODS: tuple[str, ...] = ("load", "quota")
_REMOVE_ATTEMPTS, _REMOVE_PAUSE_S = 40, 0.05  # how long a cgroup's removal waits for its last process
RT_PERIOD_US = 1000  # a SCHED_FIFO companion's bandwidth period (cgroup v1's cpu.rt_period_us)
CFS_MIN_QUOTA_US = 1000  # the kernel's smallest CFS quota: a normal one's period is share times it
_CGROUP_ROOT = Path("/sys/fs/cgroup")


class RehearsalError(RuntimeError):
    """The rehearsal cannot be set up here (no permission, no cgroup CPU controller)."""


def _spin() -> None:
    """A competitor: busy until terminated (pinned by :meth:`SlowCore.start`)."""
    while True:
        pass


@dataclass
class CpuQuota:
    """A cgroup whose processes get ``1 / share`` of a CPU: 1 ms in every ``share`` ms for normal
    processes, 1/share of every ms for SCHED_FIFO ones (cgroup v1's ``cpu`` controller, its
    real-time bandwidth included), or the first alone (cgroup v2's ``cpu.max``)."""

    share: int
    path: Path | None = None
    version: int = 0

    def create(self) -> "CpuQuota":
        cfs_period_us = CFS_MIN_QUOTA_US * self.share
        v1 = _v1_cpu_controller()
        try:
            if v1 is not None:
                self.path, self.version = v1 / f"lqgo-slow-core-{os.getpid()}", 1
                self.path.mkdir(exist_ok=True)
                self._write("cpu.cfs_period_us", cfs_period_us)
                self._write("cpu.cfs_quota_us", CFS_MIN_QUOTA_US)
                if (self.path / "cpu.rt_runtime_us").exists():  # a SCHED_FIFO companion's share
                    self._write("cpu.rt_period_us", RT_PERIOD_US)
                    self._write("cpu.rt_runtime_us", RT_PERIOD_US // self.share)
            elif "cpu" in _read(_CGROUP_ROOT / "cgroup.controllers").split():
                (_CGROUP_ROOT / "cgroup.subtree_control").write_text("+cpu")
                self.path, self.version = _CGROUP_ROOT / f"lqgo-slow-core-{os.getpid()}", 2
                self.path.mkdir(exist_ok=True)
                self._write("cpu.max", f"{CFS_MIN_QUOTA_US} {cfs_period_us}")
            else:
                raise RehearsalError("--slow-core-by quota: no cgroup CPU controller on this machine")
        except OSError as exc:
            self.remove()
            raise RehearsalError(
                f"--slow-core-by quota: cannot set up a CPU quota ({exc.strerror or exc}); it needs root "
                "and a cgroup CPU controller; --slow-core-by load needs neither"
            ) from exc
        return self

    def join(self, pid: int) -> None:
        """Put process ``pid`` (0: this one), every thread of it, under the quota."""
        self._write("cgroup.procs", pid or os.getpid())

    def remove(self) -> None:
        """Move what is left back to the parent and delete the cgroup."""
        if self.path is None or not self.path.exists():
            return
        for pid in _read(self.path / "cgroup.procs").split():
            try:
                (self.path.parent / "cgroup.procs").write_text(pid)
            except OSError:  # exited meanwhile
                pass
        for _ in range(_REMOVE_ATTEMPTS):  # a process still exiting keeps the cgroup busy a moment
            try:
                self.path.rmdir()
                return
            except OSError:
                time.sleep(_REMOVE_PAUSE_S)
        warnings.warn(f"rehearsal: could not remove {self.path} (remove it by hand: rmdir)", stacklevel=2)

    def _write(self, name: str, value: object) -> None:
        assert self.path is not None
        (self.path / name).write_text(str(value))


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:
        return ""


def _v1_cpu_controller() -> Path | None:
    """Where cgroup v1's ``cpu`` controller is mounted, if it is."""
    for line in _read(Path("/proc/mounts")).splitlines():
        fields = line.split()
        if len(fields) >= 4 and fields[2] == "cgroup" and "cpu" in fields[3].split(","):
            return Path(fields[1])
    return None


@dataclass
class SlowCore:
    """1/``share`` of ``core`` for the processes :meth:`pin` puts there, by ``method`` (``load``:
    ``share`` - 1 competitors; ``quota``: a CPU quota), while started; :meth:`keep_off` moves a
    process to the other cores."""

    share: int
    method: str = "load"
    core: int = field(default_factory=lambda: max(os.sched_getaffinity(0)))
    _spinners: list[multiprocessing.Process] = field(default_factory=list)
    _quota: CpuQuota | None = None

    def __post_init__(self) -> None:
        if self.share < 1:
            raise ValueError(f"--slow-core needs a share of at least 1, got {self.share}")
        if self.method not in METHODS:
            raise ValueError(f"--slow-core-by is one of {', '.join(METHODS)}, got {self.method!r}")

    @property
    def other_cores(self) -> set[int]:
        """Every allowed core but the rehearsed one (all of them on a one-core machine)."""
        return (os.sched_getaffinity(0) - {self.core}) or {self.core}

    def start(self) -> "SlowCore":
        if self.share == 1:
            return self
        if self.method == "quota":
            self._quota = CpuQuota(self.share).create()
            return self
        context = multiprocessing.get_context("spawn")  # no copy of this process's state in them
        for _ in range(self.share - 1):
            spinner = context.Process(target=_spin, daemon=True)
            spinner.start()
            os.sched_setaffinity(spinner.pid, {self.core})
            self._spinners.append(spinner)
        return self

    def pin(self, pid: int = 0) -> None:
        """Give process ``pid`` (0: this one) the rehearsed core's share: pinned there, and under the
        quota."""
        os.sched_setaffinity(pid, {self.core})
        if self._quota is not None:
            self._quota.join(pid)

    def keep_off(self, pid: int = 0) -> None:
        """Keep process ``pid`` (0: this one) off the rehearsed core."""
        os.sched_setaffinity(pid, self.other_cores)

    def stop(self) -> None:
        for spinner in self._spinners:
            spinner.terminate()
        for spinner in self._spinners:
            spinner.join(5.0)
        self._spinners.clear()
        if self._quota is not None:
            self._quota.remove()
            self._quota = None

    def __enter__(self) -> "SlowCore":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
