"""The flight core's fault reports: a cycle flown as a hold because it failed (``controller_fault``),
the first good cycle after (``controller_recovered``) and the EKF's resets (``ekf_reset``), each
counted and reported at most as often as :class:`companion.flight.records.FaultLog` allows."""

from __future__ import annotations

import logging

from companion.estimation.ekf import EKF, EkfReset
from companion.flight.actions import Event
from companion.flight.records import FaultLog


def _kind_of(reason: str) -> str:
    """The exception type a ``describe_fault`` reason starts with."""
    return reason.split(":", 1)[0]


class FaultReports:
    """The faults (``faults``: cycles flown as a hold because they failed) and the EKF's resets,
    and the events that report them when due."""

    def __init__(self, report_every_s: float) -> None:
        self.faults = FaultLog(report_every_s)
        self._ekf_resets = FaultLog(report_every_s)  # for rate-limiting their reports

    def fault(
        self, stage: str, reason: str, action: str, time_s: float, mission_id: str | None
    ) -> Event | None:
        """Count a failed cycle; its ``controller_fault`` event when due (FaultLog), else None."""
        faults = self.faults
        if not faults.fault(f"{stage} {_kind_of(reason)}", time_s):
            return None
        return Event(
            "controller_fault",
            {
                "stage": stage,
                "reason": reason,
                "action": action,
                "count": faults.count,
                "mission_id": mission_id,
                "vehicle_time_s": round(time_s, 3),
            },
            f"companion: controller fault {faults.count} at t={time_s:.3f} s ({stage}): {reason}; {action}",
            logging.WARNING,
        )

    def recovered(self, time_s: float, mission_id: str | None) -> Event | None:
        """A cycle succeeded: the end of a fault episode, if one was under way (``controller_recovered``)."""
        episode = self.faults.recover(time_s)
        if episode is None:
            return None
        cycles, after_s = episode
        return Event(
            "controller_recovered",
            {
                "faulty_cycles": cycles,
                "after_s": round(after_s, 3),
                "count": self.faults.count,
                "mission_id": mission_id,
                "vehicle_time_s": round(time_s, 3),
            },
            f"companion: controller recovered after {cycles} faulty cycles ({after_s:.3f} s)",
            logging.WARNING,
        )

    def ekf_resets(self, ekf: EKF | None, mission_id: str | None) -> list[Event]:
        """The ``ekf_reset`` events due for the EKF's resets since the last call."""
        resets = ekf.take_resets() if ekf is not None else ()
        return [
            _ekf_reset(reset, ekf, mission_id)
            for reset in resets
            if self._ekf_resets.fault(f"{reset.group} {reset.cause}", reset.time_s)
        ]


def _ekf_reset(reset: EkfReset, ekf: EKF, mission_id: str | None) -> Event:
    return Event(
        "ekf_reset",
        {
            "group": reset.group,
            "cause": reset.cause,
            "gated_in_row": reset.gated_in_row,
            "nis": round(reset.nis, 3),  # NaN (not computed) is published as null
            "nis_mean": round(reset.nis_mean, 3),
            "count": ekf.counters.resets,
            "mission_id": mission_id,
            "vehicle_time_s": round(reset.time_s, 3),
        },
        f"companion: {reset.describe()} (reset {ekf.counters.resets})",
        logging.WARNING,
    )
