"""Prewarm in a process of its own: the models along a mission's path, built ahead of the vehicle.

A cell's model (A, B, H, the Kalman refinement and the closed-loop prediction of Eq. 22-24) costs
milliseconds of numpy, and the control cycle must not wait for one (docs/benchmarks.md). Built in
a thread of the daemon, it shared the interpreter's lock with the 30 Hz loop: on a slow or loaded
core, each time the cycle gave the lock up (every BLAS call does) it could wait a whole switch
interval to get it back, and under SCHED_FIFO a busy worker thread of the same priority kept the
loop off its core altogether (the vehicle's offboard-loss failsafe fired in a rehearsal).
Here the worker is a separate process at a lower priority (normal policy, ``PREWARM_NICE``): it
has its own interpreter, and the kernel runs it only when the loop leaves the core free. It gets
the controller's :class:`~companion.control.quadrotor_lqg.LqgSetup` (the inputs and the reference
Kalman solution), so it builds each cell bit for bit as the loop would; the cells come back in
path order, a few at first and more per task after, and are adopted into the controller's cache on the
executor's result thread (a cell the loop built first meanwhile is kept). The daemon starts the
process and that thread (:meth:`PrewarmWorker.spawn`) after it has switched to SCHED_FIFO: the
thread keeps the policy (below the loop, above other load: it holds the interpreter's lock while
it unpickles), the process drops it at once (``_lower_priority``).
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import multiprocessing.connection
import multiprocessing.process
import os
import signal
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from functools import partial

import numpy as np

from companion.control.controller import LqgObstacleController
from companion.control.quadrotor_lqg import Key, LinearizationError, LqgSetup, QuadrotorLqg
from companion.lqg import LinearGaussianModel

PREWARM_FIRST_CHUNK = 4  # cells in the first task: they arrive within milliseconds
# each next task twice the last, up to this: few tasks to queue, in path order, and a task's models
# (~85 KB each) unpickled in a millisecond or two on the executor's thread, which holds the GIL meanwhile
PREWARM_MAX_CHUNK = 8
PREWARM_NICE = 10  # the worker's niceness: the control loop (and, SCHED_FIFO or not, its frames) first
# Stopping (PrewarmWorker.close): the worker told to go (SIGTERM) has PREWARM_TERM_GRACE_S (wall) to
# be gone, then is killed (SIGKILL); the executor's result thread, which the interpreter's exit joins
# without a bound, then has PREWARM_REAP_S to see it gone and end. A close waits at most
# 2 * PREWARM_TERM_GRACE_S + PREWARM_REAP_S (9 s): the prewarm's part of the daemon's stop
# (docs/fault-tolerance.md)
PREWARM_TERM_GRACE_S = 2.0
PREWARM_REAP_S = 5.0

_log = logging.getLogger(__name__)
Built = tuple[Key, LinearGaussianModel | None, str | None]  # (cell, its model or None, why it failed)

_PR_SET_PDEATHSIG = 1  # linux/prctl.h
_WORKER_LQG: dict[int, QuadrotorLqg] = {}  # in the worker: the newest mission's, by its chain's generation


def _lower_priority() -> None:
    """The worker's initializer: the normal policy (a SCHED_FIFO daemon's children inherit its),
    ``PREWARM_NICE``, Ctrl-C ignored (a terminal sends SIGINT to the daemon's whole process group:
    the daemon stops, and it ends the worker) and, on Linux, death with its daemon: a companion
    killed (SIGKILL, a crash) leaves no worker behind holding its memory."""
    if hasattr(os, "sched_setscheduler"):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.nice(PREWARM_NICE)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()


def _die_with_parent() -> None:
    """prctl(PR_SET_PDEATHSIG, SIGTERM), then exit if the parent is already gone (Linux; elsewhere
    a no-op: the executor's queue breaks and the worker ends on the daemon's next task)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:
        os._exit(0)


def _build_cells(generation: int, setup: LqgSetup | None, keys: list[Key], times: np.ndarray) -> list[Built]:
    """In the worker: the models of ``keys`` (with their predictions over ``times``) for the
    mission of chain ``generation``, whose first task brought its ``setup`` (the later ones None:
    the tasks run in order, on the one process)."""
    lqg = _WORKER_LQG.get(generation)
    if lqg is None:
        if setup is None:
            raise RuntimeError(f"prewarm task for an unknown mission (chain {generation})")
        _WORKER_LQG.clear()
        lqg = _WORKER_LQG[generation] = QuadrotorLqg.from_setup(setup)
    built: list[Built] = []
    for key in keys:
        try:
            built.append((key, lqg.build_cell(key, times), None))
        except LinearizationError as exc:
            built.append((key, None, str(exc)))
    return built


@dataclass(frozen=True)
class _Chain:
    """One mission's prewarm: its cells, submitted a task at a time, each next one from the last
    one's done callback, while ``generation`` is still the worker's."""

    generation: int  # also the worker's key for the mission (one worker process per PrewarmWorker)
    lqg: QuadrotorLqg
    setup: LqgSetup
    keys: list[Key]
    times: np.ndarray


class PrewarmWorker:
    """One low-priority process that builds the flying mission's cells (started by :meth:`spawn`,
    or on first use).

    A mission's cells go as a chain of tasks, one in the executor at a time, each submitted by the
    last one's done callback: a new mission (or :meth:`close`) ends the chain after the task under
    way, and no future is ever cancelled. (When its process dies, Python 3.11's executor sets an
    exception on every future it still holds: on a cancelled one that raises InvalidStateError,
    which ends the executor's result thread with a traceback.)"""

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._generation = 0  # the current mission's chain; a chain of an older one stops
        self._idle = threading.Event()  # no chain of the current mission left to run
        self._idle.set()
        self._lock = threading.RLock()  # missions may be accepted on more than one thread; a done
        # callback may run at once, on the submitting thread
        self._closed = False

    def spawn(self) -> None:
        """Start the worker process (and the executor's result thread) now, not at the first mission:
        a daemon under SCHED_FIFO calls this with its threads at the loop's priority less one, so
        the process's start-up (its imports, about a second) never runs ahead of the loop, and the
        result thread stays below it too."""
        if self._pool is None:
            context = multiprocessing.get_context("spawn")  # no copy of the daemon's threads or sockets
            self._pool = ProcessPoolExecutor(1, mp_context=context, initializer=_lower_priority)
        self._pool.submit(os.getpid)  # starts the process (raises BrokenProcessPool if it died)

    def start(self, controller: LqgObstacleController, cells: list[Key]) -> int:
        """Stop building the last mission's cells (after its task under way); build ``cells`` of
        ``controller`` (its ``cells_along_path``, worked out off the loop), in order, at most its
        prewarm limit. A cell known by then is not rebuilt when it comes back. The cells queued."""
        lqg = controller.lqg
        keys = cells[: lqg.prewarm_limit]
        with self._lock:
            self._generation += 1
            if not keys or self._closed:
                self._idle.set()
                return 0
            try:
                self.spawn()
            except BrokenProcessPool:  # the worker died: a new one
                self._shutdown()
                self.spawn()
            chain = _Chain(self._generation, lqg, lqg.worker_setup(), keys, controller.prediction_times)
            self._idle.clear()
            try:
                self._submit(chain, 0, PREWARM_FIRST_CHUNK)
            except BaseException:  # the worker died since spawn(): no chain (the daemon logs it)
                self._idle.set()
                raise
        return len(keys)

    def wait(self, timeout_s: float) -> bool:
        """Wait until the current mission's cells are all built (or its chain ended); False on timeout."""
        return self._idle.wait(timeout_s)

    def close(self) -> None:
        """Stop for good (no later :meth:`start` builds), in bounded time: the process ended (a task
        under way is not waited for: killed if SIGTERM has not ended it within
        ``PREWARM_TERM_GRACE_S``) and the executor's result thread gone, or at most
        ``PREWARM_REAP_S`` waited for (a warning says which is left). The waiting is done outside
        the lock: the result thread's last callbacks take it."""
        with self._lock:
            self._closed = True
            self._generation += 1
            pool = self._shutdown()
        if pool is not None:
            _reap(pool)

    def _submit(self, chain: _Chain, start: int, size: int) -> None:
        """The task of ``chain.keys[start:start + size]`` (the mission's setup pickled with the first
        task only); its done callback adopts its cells and submits the next, twice the size, up to
        ``PREWARM_MAX_CHUNK``. Under ``_lock``."""
        first = chain.setup if start == 0 else None
        keys = chain.keys[start : start + size]
        future = self._pool.submit(_build_cells, chain.generation, first, keys, chain.times)
        future.add_done_callback(partial(self._done, chain, start + size, min(2 * size, PREWARM_MAX_CHUNK)))

    def _done(self, chain: _Chain, start: int, size: int, future: Future) -> None:
        """A task of ``chain`` ended (on the executor's result thread): its cells into the cache, then
        the next task while the chain is current and this one succeeded."""
        try:
            ok = _adopt(chain.lqg, future)
        except Exception as exc:  # a cell the cache would not take: the chain ends, the cycle builds it
            _log.warning("companion: prewarm cells not adopted: %s: %s", type(exc).__name__, exc)
            ok = False
        with self._lock:
            if chain.generation != self._generation:
                return  # a newer mission's chain (or close) owns _idle
            if ok and start < len(chain.keys) and self._pool is not None:
                try:
                    self._submit(chain, start, size)
                    return
                except (BrokenProcessPool, RuntimeError):  # the worker died, or the pool was shut down
                    pass
            self._idle.set()

    def _shutdown(self) -> _Stopping | None:
        """Tell the process to end now (SIGTERM) and let the executor go, without waiting: a task
        under way is not waited for (the interpreter's exit would wait for it, and a daemon asked to
        stop must stop). What is left to wait for (:func:`_reap`), if there was a pool."""
        pool, self._pool = self._pool, None
        self._idle.set()
        if pool is None:
            return None
        # no public way to these in Python 3.11 (shutdown() drops both)
        stopping = _Stopping(list((pool._processes or {}).values()), pool._executor_manager_thread)
        # The result pipe's write end in this process (the executor never writes to it, and spawns
        # no worker after shutdown): while it is open, a worker killed halfway through sending its
        # cells (~85 KB each, through a 64 KB pipe) leaves the result thread in recv() for ever,
        # and the interpreter's exit with it. Closed, the worker's death is an end of file there.
        if pool._result_queue is not None:
            pool._result_queue._writer.close()
        for process in stopping.processes:
            process.terminate()  # its task fails (BrokenProcessPool), quietly (_adopt)
        pool.shutdown(wait=False)
        return stopping


@dataclass(frozen=True)
class _Stopping:
    """An executor let go: its worker processes and its result thread (None if it never started)."""

    processes: list[multiprocessing.process.BaseProcess]
    manager: threading.Thread | None


def _reap(stopping: _Stopping) -> None:
    """Wait, bounded, for an executor let go to be gone: each process ``PREWARM_TERM_GRACE_S`` after
    its SIGTERM, then SIGKILL (which a process stopped or starved of CPU cannot hold off) and as
    long again; then the result thread ``PREWARM_REAP_S`` (it reaps the process and fails the
    futures it held). Only the process's exit is waited on (its sentinel): the result thread is the
    one that reaps it. A warning names what is still there after that."""
    for process in stopping.processes:
        if not multiprocessing.connection.wait([process.sentinel], PREWARM_TERM_GRACE_S):
            _log.warning("companion: prewarm process %s still there after SIGTERM: killed", process.pid)
            process.kill()
            if not multiprocessing.connection.wait([process.sentinel], PREWARM_TERM_GRACE_S):
                _log.warning("companion: prewarm process %s still there after SIGKILL", process.pid)
    if stopping.manager is not None:
        stopping.manager.join(PREWARM_REAP_S)
        if stopping.manager.is_alive():
            _log.warning("companion: the prewarm executor's thread still runs after close")


def _adopt(lqg: QuadrotorLqg, future: Future) -> bool:
    """A task's cells into the cache (on the executor's thread); whether it succeeded. A failed task
    is only a lost head start: the cycle builds what it needs."""
    exc = future.exception()
    if isinstance(exc, BrokenProcessPool):  # the worker ended (closed, or died: the next start makes one)
        return False
    if exc is not None:
        _log.warning("companion: prewarm task failed: %s: %s", type(exc).__name__, exc)
        return False
    for key, model, failure in future.result():
        lqg.adopt(key, model, failure)
    return True
