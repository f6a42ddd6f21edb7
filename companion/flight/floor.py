"""Whether the vehicle sits on the floor: the one "landed" fact of the flight core, from the two
things that say so, the autopilot's land detector (EXTENDED_SYS_STATE, where it sends one) and the
companion's own estimate once it has settled (:class:`companion.control.failsafe.FailsafeConfig`'s
``settled`` and ``on_floor``). A mission's start from the floor and the setpoints that answer
frames at rest both read it (:class:`companion.flight.core.FlightCore`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink2

from companion.control.failsafe import FailsafeConfig

# EXTENDED_SYS_STATE.landed_state values that say nothing of the floor
_UNKNOWN = (None, mavlink2.MAV_LANDED_STATE_UNDEFINED)


@dataclass(frozen=True)
class Landed:
    """What is known of the vehicle being on the floor, by each witness: True on it, False off
    it, None unknown (no land detector heard; the estimate still settling after its first fix,
    as uncertain as the filter's prior)."""

    detector: bool | None
    estimate: bool | None

    @classmethod
    def of(
        cls, landed_state: int | None, config: FailsafeConfig, x: NDArray[np.float64], P: NDArray[np.float64]
    ) -> "Landed":
        detector = None if landed_state in _UNKNOWN else landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND
        return cls(detector, config.on_floor(x) if config.settled(P) else None)

    def airborne(self, armed: bool) -> bool:
        """Off the floor: where the land detector says, else the settled estimate, else (just
        started) wherever the vehicle is ``armed``."""
        on_floor = self.estimate if self.detector is None else self.detector
        return armed if on_floor is None else not on_floor

    def problem(self, on_autopilot: bool, take_over: str) -> str | None:
        """Why the vehicle is not known to be on the floor, or None if it is: the land detector,
        where the autopilot sends one, must not say otherwise, and the estimate must have settled
        on the floor. Flying on the camera, the companion's own estimate decides (so a flight is
        the same whenever the autopilot's once-a-second landed state arrives); flying on the
        autopilot's estimate (``on_autopilot``), whose floor is the autopilot's, its land detector
        does. ``take_over``: the hint that ends a reason the upload could override."""
        if self.detector is False:
            return f"the autopilot says the vehicle is not on the ground{take_over}"
        if on_autopilot and self.detector:
            return None  # flying on the autopilot's estimate: its land detector is the authority
        if self.estimate is None:
            return "the estimate is settling after its first fix: it starts once its altitude is known"
        if not self.estimate:
            return f"the vehicle is off the floor: it starts once it has landed and disarmed{take_over}"
        return None
