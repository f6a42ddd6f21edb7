"""A fleet of simulated vehicles in one world, one process: ``lqgo sim --vehicles N``.

Vehicle k (1-based) is MAVLink system k on UDP port ``--port + k - 1``, a full
:class:`~sim_vehicle.server.SimVehicleServer` of its own (autopilot, streams, ground truth), flying
seed ``--seed + FLEET_SEED_STRIDE * (k - 1)``. All step together: a frame is simulated for every
vehicle at once, when every vehicle's clock is ready (in lock-step: when each vehicle's companion
has answered the frame, or, with ``--lockstep-wait``, that long has passed since), so their times agree and a
vehicle's prediction means the same instant to every other. After each frame the vehicles' true
positions are checked against each other at every truth sample (python-fcl,
:class:`~sim_vehicle.physics.collision.VehicleContacts`); a contact is announced to both vehicles
as a CRITICAL STATUSTEXT from the ground-truth component and counted in the summary.
"""

from __future__ import annotations

import select
import threading
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from companion.jsonsafe import dumps
from companion.models import quadrotor as quad
from sim_vehicle.physics.collision import VehicleContacts
from sim_vehicle.server import MAX_SELECT_S, SimVehicleServer


class FleetServer:
    """N vehicle servers stepped together, with their true contacts (module docstring)."""

    def __init__(self, servers: list[SimVehicleServer]) -> None:
        if not servers:
            raise ValueError("a fleet needs at least one vehicle")
        self.servers = servers
        self.contacts = VehicleContacts([s.sim.params.robot_radius_m for s in servers])
        self._wall_start = time.monotonic()

    def run(self, stop: threading.Event | None = None, duration_s: float | None = None) -> dict[str, Any]:
        """Serve until ``stop`` is set or ``duration_s`` of simulated time has passed."""
        stop = stop or threading.Event()
        self._wall_start = time.monotonic()
        for server in self.servers:  # one clock for the fleet: every vehicle due at the same instant
            server.restart_clock(self._wall_start)
        lead = self.servers[0].sim
        while not stop.is_set() and (duration_s is None or lead.time_s < duration_s - 1e-9):
            wake = min(s.wake_at() for s in self.servers)
            timeout = min(max(wake - time.monotonic(), 0.0), MAX_SELECT_S)
            select.select([sock for s in self.servers for sock in s.sockets], [], [], timeout)
            self.poll()
        return self.summary()

    def poll(self) -> None:
        now = time.monotonic()
        for server in self.servers:
            server.receive(now)
        if all(server.frame_due(now) for server in self.servers):
            results = [server.step_frame(now) for server in self.servers]
            for samples in zip(*(r.truth for r in results)):
                positions = np.array([sample.state[quad.P] for sample in samples])
                for a, b in self.contacts.check(samples[0].time_s, positions):
                    self._announce(a, b, samples[0].time_s, positions)
        else:
            for server in self.servers:
                server.resend_if_due(now)
        for server in self.servers:
            server.send_wall_streams()

    def _announce(self, a: int, b: int, time_s: float, positions: np.ndarray) -> None:
        for me, other in ((a, b), (b, a)):
            p = positions[me]
            self.servers[me].announce_truth(
                f"COLLISION with vehicle {other + 1} t={time_s:.2f}s p=({p[0]:.2f},{p[1]:.2f},{p[2]:.2f})"
            )

    def summary(self) -> dict[str, Any]:
        """Every vehicle's run summary and the fleet's contacts (``--summary-json``)."""
        separation = self.contacts.min_separation_m
        vehicles = [s.summary() for s in self.servers]
        return {
            "schema_version": 1,
            "vehicles": [
                {"vehicle": s.config.system_id, **asdict(v)} for s, v in zip(self.servers, vehicles)
            ],
            "collisions": sum(v.collisions for v in vehicles) + self.contacts.collisions,
            "inter_vehicle_collisions": self.contacts.collisions,
            "inter_vehicle_events": list(self.contacts.events),
            "min_separation_m": None if np.isinf(separation) else separation,
            "sim_time_s": self.servers[0].sim.time_s,
            "wall_time_s": time.monotonic() - self._wall_start,
        }

    def close(self) -> None:
        for server in self.servers:
            server.close()


def write_summary(summary: dict[str, Any], path: str | Path) -> None:
    Path(path).write_text(dumps(summary, indent=2) + "\n")
