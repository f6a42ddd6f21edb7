"""No cache miss in flight (docs/benchmarks.md): the models along a mission's guiding path are
built ahead of need, and a cell's model is the same whoever builds it, in whatever order."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from daemon_flight import alive
from waiting import wait_until

from companion.control.controller import LqgObstacleController
from companion.models import wind as air
from companion.tools.inprocess import params_for
from mission.examples import load_example

MISSION = load_example("3-window")
PARAMS = params_for(MISSION)


@pytest.mark.slow
def test_a_prewarmed_flight_meets_no_cache_miss(three_window_in_process):
    controller = LqgObstacleController(MISSION, PARAMS)
    built = controller.prewarm()
    assert built == len(controller.cells_along_path(0.0)) - 1  # all but the start's, built at once
    _, cycles = three_window_in_process  # MISSION flown with seed 0, shared (tests/conftest.py)
    visited = [c.x_hat for c in cycles]
    misses = controller.lqg.misses
    for x_hat in visited:
        controller.lqg.model_for(x_hat)
    assert controller.lqg.misses == misses and len(visited) > 100


@pytest.mark.slow
def test_a_cell_is_the_same_model_whoever_builds_it():
    warm, cold = LqgObstacleController(MISSION, PARAMS), LqgObstacleController(MISSION, PARAMS)
    warm.prewarm()
    point = warm.path_point(0.6 * warm.path_length_m)
    x = air.hover_state(point, 0.0, PARAMS, warm.lqg.config.wind)
    (K_warm, P_warm), (K_cold, P_cold) = (c.lqg.model_for(x)[0].kalman for c in (warm, cold))
    np.testing.assert_array_equal(K_warm, K_cold)  # built in another order: bit for bit the same
    np.testing.assert_array_equal(P_warm, P_cold)


def test_a_prewarm_stops_when_told():
    controller = LqgObstacleController(MISSION, PARAMS)
    stop = threading.Event()
    stop.set()
    assert controller.prewarm(stop=stop) == 0 and controller.lqg.prewarmed == 0


@pytest.mark.slow
def test_the_prewarm_process_builds_the_cells_bit_for_bit_and_they_are_adopted():
    """The daemon's prewarm (companion.control.prewarm): a low-priority process of its own builds
    every cell along the path, and each one adopted is the model the loop would have built."""
    from companion.control.prewarm import PREWARM_NICE, PrewarmWorker

    controller, worker = LqgObstacleController(MISSION, PARAMS), PrewarmWorker()
    try:
        queued = worker.start(
            controller, [k for k in controller.cells_along_path(0.0) if not controller.lqg.known(k)]
        )
        assert queued == len(controller.cells_along_path(0.0)) - 1  # the start's is built already
        assert worker.wait(120)  # each task's cells are adopted before the next is submitted
        (pid,) = worker._pool._processes
        own = os.getpriority(os.PRIO_PROCESS, 0)  # the worker's is relative to it (nice -n 10 pytest)
        assert os.getpriority(os.PRIO_PROCESS, pid) == min(own + PREWARM_NICE, 19)
        assert os.sched_getscheduler(pid) == os.SCHED_OTHER
    finally:
        worker.close()
    assert controller.lqg.prewarmed == queued
    misses = controller.lqg.misses  # the start's, built with the controller
    local = LqgObstacleController(MISSION, PARAMS)
    x = air.hover_state(local.path_point(0.6 * local.path_length_m), 0.0, PARAMS, local.lqg.config.wind)
    (adopted, _), (built, _) = controller.lqg.model_for(x), local.lqg.model_for(x)
    assert controller.lqg.misses == misses and local.lqg.misses == 2  # the adopted one was there
    for a, b in zip(adopted.kalman + adopted.lqr, built.kalman + built.lqr):
        np.testing.assert_array_equal(a, b)
    pa, pb = (m.prediction(local.prediction_times) for m in (adopted, built))
    np.testing.assert_array_equal(pa.CF, pb.CF)
    np.testing.assert_array_equal(pa.CW, pb.CW)


@pytest.mark.slow
def test_a_new_mission_drops_the_cells_not_built_yet():
    """The first mission's chain ends with its task under way (its first, PREWARM_FIRST_CHUNK
    cells at most); the second's cells are all built."""
    from companion.control.prewarm import PREWARM_FIRST_CHUNK, PrewarmWorker

    worker = PrewarmWorker()
    try:
        first, second = LqgObstacleController(MISSION, PARAMS), LqgObstacleController(MISSION, PARAMS)
        worker.start(first, first.cells_along_path(0.0))
        queued = worker.start(second, second.cells_along_path(0.0))
        assert worker.wait(120)
    finally:
        worker.close()
    assert first.lqg.prewarmed <= PREWARM_FIRST_CHUNK < len(first.cells_along_path(0.0))
    assert second.lqg.prewarmed == queued - 1  # all but the start's cell, built with the controller


@pytest.mark.slow
def test_a_worker_ended_right_after_a_new_mission_breaks_no_thread(monkeypatch):
    """A mission replaced and the daemon stopping at once, ten times over; then the prewarm process
    killed (the OOM killer, say): no thread of the daemon dies of it (Python 3.11's executor raised
    InvalidStateError on its result thread for the replaced mission's cancelled futures, about one
    time in five), and the next mission gets a new process that builds its cells."""
    from concurrent.futures.process import _ExecutorManagerThread

    from companion.control.prewarm import PrewarmWorker

    broken: list[BaseException] = []
    monkeypatch.setattr(threading, "excepthook", lambda args: broken.append(args.exc_value))
    controllers = [LqgObstacleController(MISSION, PARAMS) for _ in range(3)]
    before = set(threading.enumerate())
    for _ in range(10):
        worker = PrewarmWorker()
        worker.start(controllers[0], controllers[0].cells_along_path(0.0))
        worker.start(controllers[1], controllers[1].cells_along_path(0.0))
        worker.close()
    worker = PrewarmWorker()
    try:
        worker.start(controllers[0], controllers[0].cells_along_path(0.0))
        worker.start(controllers[1], controllers[1].cells_along_path(0.0))
        (pid,) = worker._pool._processes
        os.kill(pid, signal.SIGKILL)
        assert worker.wait(30)  # the chain ends with the process
        queued = worker.start(controllers[2], controllers[2].cells_along_path(0.0))
        assert worker.wait(120)
        assert pid not in worker._pool._processes
    finally:
        worker.close()
    # the closed executors' result threads see their processes end, and end
    ours = [t for t in threading.enumerate() if isinstance(t, _ExecutorManagerThread) and t not in before]
    assert wait_until(lambda: not any(t.isalive() for t in ours), 30)
    assert not broken, broken
    assert controllers[2].lqg.prewarmed == queued - 1


@pytest.mark.slow
def test_the_prewarm_process_dies_with_a_killed_daemon():
    """A daemon killed outright (SIGKILL: no close) leaves no prewarm process behind (Linux)."""
    script = (
        "import os, sys\n"
        "from companion.control.prewarm import PrewarmWorker\n"
        "w = PrewarmWorker(); w.spawn()\n"
        "print(w._pool.submit(os.getpid).result(30), flush=True)\n"
        "os.kill(os.getpid(), 9)\n"
    )
    daemon = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert daemon.returncode == -signal.SIGKILL, daemon.stderr
    worker = int(daemon.stdout.split()[-1])
    assert wait_until(lambda: not alive(worker), 5.0), f"prewarm process {worker} outlived its daemon"


@pytest.mark.slow
def test_close_kills_a_worker_that_sigterm_does_not_end_and_leaves_no_thread():
    """A worker mid-build that SIGTERM does not end (here: told to ignore it, as a process in
    uninterruptible sleep holds it off) is killed by close, and when close returns the process is
    gone and so is the executor's result thread, which the interpreter's exit joins without a
    bound: nothing is left for a stopping daemon to wait on. (Before, close only sent SIGTERM:
    this worker outlived it, and the exit waited for it for ever.)"""
    from companion.control.prewarm import PrewarmWorker

    controller, worker = LqgObstacleController(MISSION, PARAMS), PrewarmWorker()
    try:
        worker.spawn()
        worker._pool.submit(signal.signal, signal.SIGTERM, signal.SIG_IGN).result(120)
        assert worker.start(controller, controller.cells_along_path(0.0)) > 0
        (pid,) = worker._pool._processes
        manager = worker._pool._executor_manager_thread
    finally:
        worker.close()
    assert not alive(pid), f"prewarm process {pid} outlived close"
    assert not manager.is_alive()
    assert worker.start(controller, controller.cells_along_path(0.0)) == 0  # closed for good


@pytest.mark.slow
def test_close_during_a_result_half_sent_leaves_no_thread_waiting_on_it():
    """The daemon stopped while the worker sends a task's cells back (a loaded machine: a chunk's
    models, ~680 KB, go through the 64 KB pipe as fast as a nice-10 process is given CPU): the
    worker is killed halfway through, and the executor's result thread, blocked reading the rest,
    must see an end of file, not wait for ever (the interpreter's exit joins it). Here the half-sent
    result is a large one, the worker stopped (SIGSTOP) once it has written part of it."""
    from companion.control.prewarm import PrewarmWorker

    size = 400_000_000  # bytes: long enough to write that the worker is caught in the middle
    worker = PrewarmWorker()
    try:
        worker.spawn()
        (pid,) = worker._pool._processes
        manager = worker._pool._executor_manager_thread
        written = _written(pid)
        worker._pool.submit(bytes, size)  # a zero-filled result, sent back through the pipe
        deadline = time.monotonic() + 120.0  # a give-up, not a timing claim
        while not _writing(pid) and time.monotonic() < deadline:
            pass  # no sleep: the worker is caught in its write (the pipe full for a moment)
        os.kill(pid, signal.SIGSTOP)  # the write returns what it has sent, and the worker stops
        assert wait_until(lambda: _written(pid) > written, 30)
        assert _written(pid) < written + size  # caught halfway
    finally:
        worker.close()
    assert not alive(pid)
    assert not manager.is_alive(), "the result thread still waits for the rest of a dead worker's result"


def _writing(pid: int) -> bool:
    """Whether process ``pid`` waits in write(2) (Linux x86-64: /proc/PID/syscall, number 1)."""
    return Path(f"/proc/{pid}/syscall").read_text().split(" ", 1)[0] == "1"


def _written(pid: int) -> int:
    """Bytes process ``pid`` has written so far (Linux: /proc/PID/io, wchar)."""
    fields = dict(line.split(": ") for line in Path(f"/proc/{pid}/io").read_text().splitlines())
    return int(fields["wchar"])
