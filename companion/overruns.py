"""An overrun of the control cycle as data: the daemon logs it as one line and keeps the newest in
its summary (``overrun_log``), and ``lqgo soak`` reads them from the summary, never by parsing the
log (docs/faults.md). One record, two renderings: :meth:`Overrun.line` and :meth:`Overrun.record`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

OVERRUN_LOG_SIZE = 1000  # the newest overruns the summary keeps (a count of the older ones beside)
OVERRUN_LINE = (
    "companion: overrun: %.1f ms since the frame was received, %.1f ms of them computing (EKF %.1f ms, "
    "relinearization %.1f ms, selection %.1f ms, cycle %.1f ms; garbage collector pauses since the last "
    "cycle %.1f ms)"
)


@dataclass(frozen=True)
class Overrun:
    """A cycle still running when the next frame came, and where its time went (ms): ``late_ms``
    since the frame was received, ``computing_ms`` of them on the loop's CPU clock (the rest it was
    held off its core or waited for the interpreter's lock), the EKF's, the relinearization's, the
    selection's and the whole cycle's, and the garbage collector's pauses since the last cycle.
    ``time``: UNIX s, when it was found."""

    time: float
    late_ms: float
    computing_ms: float
    ekf_ms: float
    relinearize_ms: float
    select_ms: float
    cycle_ms: float
    gc_ms: float

    def line(self) -> str:
        """The log line."""
        return OVERRUN_LINE % (
            self.late_ms,
            self.computing_ms,
            self.ekf_ms,
            self.relinearize_ms,
            self.select_ms,
            self.cycle_ms,
            self.gc_ms,
        )

    def record(self) -> dict[str, float]:
        """The summary's entry: the fields, ms to 0.1 (as the line), the time to the millisecond."""
        return {k: round(v, 3 if k == "time" else 1) for k, v in asdict(self).items()}
