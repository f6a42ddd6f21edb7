"""The ground truth as a ground station records it: the simulator's truth stream over MAVLink/UDP
(LOCAL_POSITION_NED and WIND_COV from the truth component, which the companion never sees; the
contacts' count in NAMED_VALUE_INT), for the harnesses' summaries and figures."""

from __future__ import annotations

import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion import frames
from companion.mavlink.ids import GCS_COMPONENT_ID, GCS_SYSTEM_ID, TRUTH_COMPONENT_ID
from companion.mavlink.signing import SigningMAVLink, SigningState


@dataclass
class TruthRecorder:
    """A ground-station-style listener: the simulator's truth stream over MAVLink/UDP. With a
    signing ``key`` it signs its HEARTBEATs (a signed vehicle streams only to verified peers) and
    verifies what it reads."""

    address: tuple[str, int]
    key: bytes | None = None
    times_s: list[float] = field(default_factory=list)
    positions_m: list[list[float]] = field(default_factory=list)
    wind_times_s: list[float] = field(default_factory=list)
    winds_enu_mps: list[list[float]] = field(default_factory=list)  # the true wind at the vehicle
    collisions: int = 0
    # called with (vehicle time s, position m, world frame) for each truth sample, on its thread
    on_position: Callable[[float, list[float]], None] | None = None
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="truth", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)

    def write_csv(self, path: Path) -> None:
        """The recorded truth: time_s, x, y, z (paper frame, m)."""
        rows = [f"{t:.4f},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f}" for t, p in zip(self.times_s, self.positions_m)]
        path.write_text("time_s,x_m,y_m,z_m\n" + "\n".join(rows) + "\n")

    def wind_series(self) -> tuple[np.ndarray, np.ndarray]:
        """The true wind: (times_s (n,), winds_enu_mps (n, 3)) in time order."""
        times_s = np.array(self.wind_times_s)
        order = np.argsort(times_s, kind="stable")
        return times_s[order], np.array(self.winds_enu_mps).reshape(-1, 3)[order]

    def _run(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.2)
        signing = None if self.key is None else SigningState(self.key)
        mav = SigningMAVLink(None, GCS_SYSTEM_ID, GCS_COMPONENT_ID, signing)
        mav.robust_parsing = True
        next_beat = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_beat:  # the simulator streams to whoever spoke lately
                beat = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                sock.sendto(beat.pack(mav), self.address)
                next_beat = time.monotonic() + 1.0
            try:
                data = sock.recv(65536)
            except socket.timeout:
                continue
            for msg in mav.parse_buffer(data) or []:
                if msg.get_srcComponent() != TRUTH_COMPONENT_ID:
                    continue
                if msg.get_type() == "LOCAL_POSITION_NED":
                    time_s, position_m = (
                        msg.time_boot_ms * 1e-3,
                        frames.ned_to_enu(np.array([msg.x, msg.y, msg.z])),
                    )
                    self.times_s.append(time_s)
                    self.positions_m.append(position_m.tolist())
                    if self.on_position is not None:
                        self._report_position(time_s, position_m)
                elif msg.get_type() == "WIND_COV":
                    self.wind_times_s.append(msg.time_usec * 1e-6)
                    wind_ned = np.array([msg.wind_x, msg.wind_y, msg.wind_z])
                    self.winds_enu_mps.append(frames.ned_to_enu(wind_ned).tolist())
                elif msg.get_type() == "NAMED_VALUE_INT":
                    self.collisions = max(self.collisions, int(msg.value))
        sock.close()

    def _report_position(self, time_s: float, position_m: np.ndarray) -> None:
        """Hand a sample to ``on_position``; one that raises is dropped for the rest of the flight
        (said once), and the truth goes on being recorded: the flight's score never depends on it."""
        try:
            self.on_position(time_s, position_m)
        except Exception as exc:
            print(
                f"truth: {self.on_position} failed ({type(exc).__name__}: {exc}); not called again",
                file=sys.stderr,
            )
            self.on_position = None
