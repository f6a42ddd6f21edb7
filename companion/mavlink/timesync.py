"""TIMESYNC (111): the vehicle's clock as seen from the companion's."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ClockSync:
    """offset = vehicle clock - local monotonic clock, exponentially filtered (gain ``gain``);
    round trips slower than ``max_rtt_s`` are not used."""

    gain: float
    max_rtt_s: float
    offset_s: float | None = None
    rtt_s: float | None = None

    def add(self, local_sent_ns: int, vehicle_ns: int, local_received_ns: int) -> None:
        rtt_s = (local_received_ns - local_sent_ns) * 1e-9
        if not 0.0 <= rtt_s <= self.max_rtt_s:
            return
        sample_s = (vehicle_ns - (local_sent_ns + local_received_ns) / 2) * 1e-9
        self.rtt_s = rtt_s
        if self.offset_s is None:
            self.offset_s = sample_s
        else:
            self.offset_s += self.gain * (sample_s - self.offset_s)
