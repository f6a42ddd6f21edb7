"""The harnesses' child processes: loopback ports to hand them (or a child that binds its own and
says which), starting each with its log, stopping them together, reading the summaries they leave,
and saying which ended early and why."""

from __future__ import annotations

import json
import os
import random
import select
import signal
import socket
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

# Loopback ports a harness hands its children: below Linux's ephemeral range (32768-60999), where the
# kernel takes the source ports of outgoing connections, so none can take a port between its pick and
# the child's bind (one did, under two test workers: bind(0)'s ports are ephemeral ones)
HARNESS_PORTS = range(20000, 32768)
PORT_GIVE_UP_S = 180.0  # wall s for a child to say its port: a give-up (a loaded machine starts one slowly)


def free_port(kind: int, attempts: int = 200) -> int:
    """A loopback port of socket ``kind`` free now, at random in ``HARNESS_PORTS`` (picked and
    released: the child binds it)."""
    pick = random.SystemRandom()
    for _ in range(attempts):
        port = pick.choice(HARNESS_PORTS)
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise OSError(f"no free loopback port in {HARNESS_PORTS.start}-{HARNESS_PORTS.stop - 1}")


def start_process(cmd: list[str], log: Path, pass_fds: tuple[int, ...] = ()) -> subprocess.Popen:
    handle = log.open("w")
    return subprocess.Popen(
        cmd,
        stdout=handle,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        pass_fds=pass_fds,
    )


def start_saying_port(
    cmd_for: Callable[[int], list[str]], log: Path, give_up_s: float = PORT_GIVE_UP_S
) -> tuple[subprocess.Popen, int]:
    """:func:`start_saying_ports` for a child of one port: (the process, its port)."""
    proc, ports = start_saying_ports(cmd_for, log, give_up_s)
    if len(ports) == 1:
        return proc, ports[0]
    stop_processes(proc)
    raise OSError(f"the child said {len(ports)} ports, not one; its log {log}")


def start_saying_ports(
    cmd_for: Callable[[int], list[str]], log: Path, give_up_s: float = PORT_GIVE_UP_S
) -> tuple[subprocess.Popen, list[int]]:
    """Start ``cmd_for(fd)``, a child that binds port 0 (one per vehicle) and writes the ports it
    got, spaced, and a newline to file descriptor ``fd`` (``lqgo sim --port 0 --port-fd FD``),
    and wait on that pipe: the child's line, or its exit (the pipe's end), ends the wait;
    ``give_up_s`` of wall time is a give-up. (The process, its ports); OSError, the child
    stopped, when it said none."""
    read_fd, write_fd = os.pipe()
    with os.fdopen(read_fd) as pipe:
        try:
            proc = start_process(cmd_for(write_fd), log, pass_fds=(write_fd,))
        finally:
            os.close(write_fd)  # the child's copy is the pipe's only writer: its exit is the end
        ready = bool(select.select([pipe], [], [], give_up_s)[0])
        said = pipe.readline().strip() if ready else ""
    if said and all(word.isdigit() for word in said.split()):
        return proc, [int(word) for word in said.split()]
    stop_processes(proc)  # one that closed the pipe unsaid is exiting; one still silent is stopped
    why = f"exit {proc.returncode}" if ready else f"none in {give_up_s:g} s: stopped"
    lines = log.read_text(errors="replace").strip().splitlines() or ["(no output)"]
    raise OSError(f"the child said no port ({why}); its log {log}: {lines[-1]}")


def stop_processes(*procs: subprocess.Popen, timeout_s: float = 10.0) -> list[int]:
    """SIGINT every process at once, then wait for each (killed after ``timeout_s``): the
    simulator is stopped together with its companion, so it never outlives it long enough to
    fly the offboard-loss failsafe (0.5 s of vehicle time) on the way out."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return [proc.returncode for proc in procs]


def read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def early_exits(procs: list[tuple[str, subprocess.Popen, str]], run_dir: Path) -> list[str]:
    """For each (name, process, log file in ``run_dir``) that has ended, a line with its exit code
    and its log's last line (why): called before the harness stops them."""
    lines = []
    for name, proc, log in procs:
        if proc.poll() is None:
            continue
        text = (run_dir / log).read_text(errors="replace").strip().splitlines() or ["(no output)"]
        lines.append(f"the {name} stopped early (exit {proc.returncode}): {text[-1]}")
    return lines
