"""The vehicle's clock as the link sees it: which measurements are new, which are stale, and when
the vehicle's clock restarted (a reboot) or jumped for good. Pure: no sockets, no parser.

A measurement not after the last of its stream is stale (a repeat or a replay); one more than
``max_time_jump_s`` ahead of the vehicle's clock (the newest stamp of any stream: a camera back
after a gap is on time) is dropped as a jump. Vehicle time more than ``reboot_backstep_s`` behind
its stream's last is a reboot once ``confirm_frames`` measurements in a row agree on the new
timeline (one replayed old frame is only stale); a forward jump that many frames confirm is the
vehicle's new time. Both restart the stamps and give a VehicleReboot; so does a HEARTBEAT saying
MAV_STATE_BOOT after one that did not.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.measurements import Item, VehicleReboot


@dataclass
class StampCounts:
    stale: int = 0
    time_jump: int = 0
    reboots: int = 0


@dataclass
class StampFilter:
    """The vehicle's clock, from its measurements' stamps (module docstring)."""

    max_time_jump_s: float
    reboot_backstep_s: float
    confirm_frames: int
    counts: StampCounts = field(default_factory=StampCounts)
    _last: dict[type, int] = field(default_factory=dict)  # newest stamp per stream (its own unit)
    _odd: dict[type, list[int]] = field(default_factory=dict)  # consecutive odd stamps (us) per stream
    _vehicle_us: int | None = None  # the vehicle's clock: the newest stamp of any stream (us)
    _system_status: int | None = None  # the autopilot's last HEARTBEAT system_status

    def admit(self, item: Item) -> Item | None:
        """``item`` if it is new on the vehicle's clock (or has no stamp), a VehicleReboot if it
        confirms a new timeline, else None (counted stale or a jump)."""
        stamp, us_per_unit = getattr(item, "time_usec", None), 1
        if stamp is None:
            stamp, us_per_unit = getattr(item, "time_boot_ms", None), 1000
        if stamp is None:
            return item
        stream, last = type(item), self._last.get(type(item))
        stamp_us = stamp * us_per_unit
        behind = last is not None and stamp_us < last * us_per_unit - self.reboot_backstep_s * 1e6
        ahead = self._vehicle_us is not None and stamp_us > self._vehicle_us + self.max_time_jump_s * 1e6
        if not (behind or ahead):
            self._odd.pop(stream, None)
            if last is not None and stamp <= last:
                self.counts.stale += 1
                return None
            self._last[stream] = stamp
            self._vehicle_us = max(self._vehicle_us or 0, stamp_us)
            return item
        odd = self._odd.setdefault(stream, [])
        if odd and not 0 < stamp_us - odd[-1] <= self.max_time_jump_s * 1e6:
            odd.clear()  # not one new timeline: start counting again
        odd.append(stamp_us)
        if len(odd) < self.confirm_frames:
            if behind:
                self.counts.stale += 1
            else:
                self.counts.time_jump += 1
            return None
        return self._restart({stream: stamp}, stamp_us, "reboot" if behind else "jump")

    def booted(self, system_status: int) -> VehicleReboot | None:
        """A HEARTBEAT's system_status: MAV_STATE_BOOT after one that was not, the autopilot rebooted
        (the stamps restart now, before its new clock's first measurement is taken as stale)."""
        was, self._system_status = self._system_status, system_status
        if system_status != mavlink2.MAV_STATE_BOOT or was in (None, mavlink2.MAV_STATE_BOOT):
            return None
        return self._restart({}, None, "boot")

    def _restart(self, last: dict[type, int], vehicle_us: int | None, cause: str) -> VehicleReboot:
        """Every stream starts over on the vehicle's new clock (``last``: what is known of it,
        ``vehicle_us`` its time or None), counted; the VehicleReboot that says so."""
        self._last, self._vehicle_us = last, vehicle_us
        self._odd.clear()
        self.counts.reboots += 1
        return VehicleReboot(int(vehicle_us or 0), cause)
