"""A fleet end to end: ``lqgo sim --vehicles N`` (the fleet's world and starts) and one ``lqgo
companion --vehicle-id k`` per vehicle as separate processes, real MAVLink 2 over UDP (vehicle k
on the simulator's port + k - 1) and real Zenoh sessions, each mission uploaded as a user would:
what ``lqgo fly FLEET`` drives.

The companions are Zenoh peers on loopback: companion k listens on its own port and connects to
companion 1's, and the peers find each other through it (gossip) to share their predictions; the
ground station's session (a peer too) connects to every companion. Flying across machines, the
companions meet through a router instead (mission/zenoh/fleet-router.json5, docs/zenoh.md).
"""

from __future__ import annotations

import socket
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from companion.flight.verdict import Verdict, depth_from_clearance, fleet_verdict_of, verdict_of
from companion.jsonsafe import dumps
from companion.models.airframe import load_airframe
from companion.tools.flight_summary import why_not_reached
from companion.tools.harness import HarnessConfig, Progress, with_vehicle_radius
from companion.tools.launch import CompanionArgs, SimArgs
from companion.tools.plots import fleet_figures
from companion.tools.processes import (
    early_exits,
    free_port,
    read_json,
    start_process,
    start_saying_ports,
    stop_processes,
)
from companion.tools.truth import TruthRecorder
from mission.fleets import fleet_missions
from mission.zenoh_config import ZenohSettings
from mission.zenoh_io import open_session, subscribe_events, upload_mission
from sim_vehicle.physics.collision import surface_gaps


def fly_fleet_end_to_end(name: str, config: HarnessConfig) -> dict[str, Any]:
    """Fly shipped fleet ``name`` end to end; the summary (also in run_dir/summary.json)."""
    missions = fleet_missions(name)
    airframe = load_airframe(config.airframe)
    noise = missions[0].noise_scale if config.noise_scale is None else config.noise_scale
    say = (lambda *a: None) if config.quiet else (lambda *a: print(*a, flush=True))
    run_dir = config.out_dir / f"{name}-noise{noise:g}-seed{config.seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    datas = [with_vehicle_radius({**m.to_dict(), "noise_scale": noise}, airframe) for m in missions]
    radius_m = datas[0]["world"]["robot_radius_m"]
    world_file = run_dir / "world.json"
    world_file.write_text(dumps(datas[0]["world"], indent=2))
    zenoh = [f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}" for _ in missions]
    say(
        f"lqgo fly {name}: {len(missions)} vehicles, noise x{noise:g}, seed {config.seed}, lock-step; "
        f"logs and figures in {run_dir}/"
    )
    # the simulator binds a port per vehicle (--port 0) and says them: none picked and released
    sim, ports = start_saying_ports(
        lambda fd: _sim_command(missions, world_file, fd, noise, run_dir, config), run_dir / "sim.log"
    )
    truths = [TruthRecorder(("127.0.0.1", port)) for port in ports]
    for truth in truths:
        truth.start()
    companions = [
        start_process(
            _companion_command(k, ports[k - 1], zenoh, world_file, run_dir, config),
            run_dir / f"companion-{k}.log",
        )
        for k in range(1, len(missions) + 1)
    ]
    session = open_session(replace(ZenohSettings(), connect=tuple(zenoh)))
    progress = [Progress() for _ in missions]
    subs = [subscribe_events(session, k, p.on_event) for k, p in enumerate(progress, start=1)]
    try:
        replies = [_upload(session, k, data, companions[k - 1]) for k, data in enumerate(datas, start=1)]
        accepted = all(r.get("accepted") for r in replies)
        say(f"missions: {sum(bool(r.get('accepted')) for r in replies)} of {len(replies)} accepted")
        timed_out = accepted and _wait_all(
            progress, [sim, *companions], config.timeout_s, config.hover_after_goal_s, say
        )
    finally:
        # before they are stopped: which ended on their own (the simulator's stops every vehicle)
        sim_early = early_exits([("simulator", sim, "sim.log")], run_dir)
        stopped_early = [
            sim_early + early_exits([(f"companion {k}", c, f"companion-{k}.log")], run_dir)
            for k, c in enumerate(companions, start=1)
        ]
        for sub in subs:
            sub.undeclare()
        session.close()
        exits = stop_processes(sim, *companions)
        for truth in truths:
            truth.stop()
    ended = Ended(exits, stopped_early, progress, config.timeout_s if timed_out else None)
    return _summary(name, missions, run_dir, replies, truths, ended, config, noise, radius_m)


def _sim_command(
    missions: list, world_file: Path, port_fd: int, noise: float, run_dir: Path, config: HarnessConfig
) -> list[str]:
    return SimArgs(
        world=world_file,
        vehicles=len(missions),
        starts=tuple((m.start[0], m.start[1]) for m in missions),
        port=0,
        port_fd=port_fd,
        noise_scale=noise,
        seed=config.seed,
        physics=config.physics,
        airframe=config.airframe,
        yaw_deg=config.yaw_deg,
        lockstep=True,
        summary_json=run_dir / "sim-summary.json",
    ).to_argv()


def _companion_command(
    k: int, vehicle_port: int, zenoh: list[str], world_file: Path, run_dir: Path, config: HarnessConfig
) -> list[str]:
    return CompanionArgs(
        world=world_file,
        vehicle_port=vehicle_port,
        vehicle_id=k,
        listen=zenoh[k - 1],
        connect=zenoh[0] if k > 1 else None,
        constraint=config.constraint,
        airframe=config.airframe,
        summary_json=run_dir / f"companion-{k}-summary.json",
        tlog=run_dir / f"flight-{k}.tlog",
        extra=tuple(config.companion_args),
    ).to_argv()


def _upload(
    session: Any, k: int, data: dict[str, Any], companion: Any, wait_s: float = 30.0
) -> dict[str, Any]:
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return upload_mission(session, k, data, timeout_s=2.0)
        except TimeoutError as exc:
            if companion.poll() is not None or time.monotonic() > deadline:
                return {"accepted": False, "problems": [f"no companion {k} answered: {exc}"]}


def _wait_all(progress: list[Progress], procs: list[Any], timeout_s: float, hover_s: float, say) -> bool:
    """Until every vehicle has reported its goal and hovered ``hover_s`` (wall s) after the last,
    or a process ends; whether ``timeout_s`` ran out first."""
    deadline, last_line, all_at = time.monotonic() + timeout_s, 0.0, None
    while all(p.poll() is None for p in procs):
        if time.monotonic() >= deadline:
            return True
        if all(p.goal.is_set() for p in progress):
            all_at = all_at or time.monotonic()
            if time.monotonic() - all_at >= hover_s:
                return False
        if time.monotonic() - last_line > 2.0:
            say(f"  at goal: {sum(p.goal.is_set() for p in progress)} of {len(progress)}")
            last_line = time.monotonic()
        time.sleep(0.05)
    return False


@dataclass(frozen=True)
class Ended:
    """How the fleet's flight ended: the exit codes (simulator first), per vehicle what stopped
    early (:func:`~companion.tools.processes.early_exits`), its events, and the wait's timeout if it
    ran out."""

    exits: list[int]
    stopped_early: list[list[str]]
    progress: list[Progress]
    timed_out_s: float | None


def _summary(
    name: str,
    missions: list,
    run_dir: Path,
    replies: list[dict[str, Any]],
    truths: list[TruthRecorder],
    ended: Ended,
    config: HarnessConfig,
    noise: float,
    radius_m: float,
) -> dict[str, Any]:
    sim_s = read_json(run_dir / "sim-summary.json")
    per_sim = {v["vehicle"]: v for v in sim_s.get("vehicles", [])}
    vehicles = []
    for k, (mission, truth, reply) in enumerate(zip(missions, truths, replies), start=1):
        comp = read_json(run_dir / f"companion-{k}-summary.json")
        truth.write_csv(run_dir / f"truth-{k}.csv")
        final = truth.positions_m[-1] if truth.positions_m else None
        off_m = None if final is None else float(np.linalg.norm(np.array(final) - mission.goal))
        reached = bool(comp.get("goal_reached")) and off_m is not None and off_m < mission.goal_tolerance_m
        truth_problem = (
            "no ground truth from the simulator"
            if off_m is None
            else f"ended {off_m:.3f} m from its goal in truth (tolerance {mission.goal_tolerance_m:g} m)"
        )
        progress = ended.progress[k - 1]
        timed_out_s = None if progress.goal.is_set() else ended.timed_out_s  # the wait ran out on it
        why = None
        if not reached:
            why = why_not_reached(
                reply, ended.stopped_early[k - 1], progress.events, timed_out_s, comp, truth_problem
            )
        collisions, clearance_m = (per_sim.get(k, {}).get(key) for key in ("collisions", "min_clearance_m"))
        failsafes = progress.failsafes()
        verdict = verdict_of(reached, collisions or 0, depth_from_clearance(clearance_m), why, failsafes)
        vehicles.append(
            {
                "vehicle": k,
                **verdict.to_dict(),
                "mission_accepted": bool(reply.get("accepted")),
                "goal_reached": reached,
                "why_not_reached": why,
                "time_to_goal_s": comp.get("time_to_goal_s"),
                "collisions": collisions,
                "min_clearance_m": clearance_m,
                "failsafes": failsafes,
                "cycle_ms_median": comp.get("cycle_ms_median"),
                "cycle_ms_p99": comp.get("cycle_ms_p99"),
                "overruns": comp.get("overruns"),
                "neighbours": comp.get("neighbours"),
                "truth_csv": str(run_dir / f"truth-{k}.csv"),
            }
        )
    times, traces = _aligned(truths)
    separation = surface_gaps(traces, np.full(len(truths), radius_m)).min(axis=-1, initial=np.inf)
    figures = fleet_figures(name, missions, times, traces, separation, run_dir) if len(times) else []
    summary = {
        **_fleet_verdict(vehicles, sim_s).to_dict(),
        "mission": name,
        "noise_scale": noise,
        "seed": config.seed,
        "lockstep": True,
        "goal_reached": all(v["goal_reached"] for v in vehicles),
        "collisions": sim_s.get("collisions"),
        "inter_vehicle_collisions": sim_s.get("inter_vehicle_collisions"),
        "min_separation_m": sim_s.get("min_separation_m"),
        "inter_vehicle_events": sim_s.get("inter_vehicle_events"),
        "sim_time_s": sim_s.get("sim_time_s"),
        "wall_time_s": sim_s.get("wall_time_s"),
        "sim_exit": ended.exits[0],
        "companion_exits": ended.exits[1:],
        "vehicles": vehicles,
        "run_dir": str(run_dir),
        "figures": [str(p) for p in figures],
    }
    (run_dir / "summary.json").write_text(dumps(summary, indent=2))
    return summary


def _fleet_verdict(vehicles: list[dict[str, Any]], sim_s: dict[str, Any]) -> Verdict:
    """The fleet's verdict: every contact the simulator counted (walls and between vehicles), the
    deepest of the vehicles' clearances and their separation."""
    clearances = [v["min_clearance_m"] for v in vehicles] + [sim_s.get("min_separation_m")]
    return fleet_verdict_of(
        [v["goal_reached"] for v in vehicles],
        [v["why_not_reached"] for v in vehicles],
        sim_s.get("collisions") or 0,
        depth_from_clearance(*clearances),
        sum(v["failsafes"] for v in vehicles),
    )


def _aligned(truths: list[TruthRecorder]) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle times every recorder heard (the fleet steps together: the same stamps) and every
    vehicle's position then (n, N, 3)."""
    by_time = [dict(zip(t.times_s, t.positions_m)) for t in truths]
    common = sorted(set.intersection(*(set(d) for d in by_time))) if by_time else []
    if not common:
        return np.zeros(0), np.zeros((0, len(truths), 3))
    return np.array(common), np.array([[d[t] for d in by_time] for t in common])
