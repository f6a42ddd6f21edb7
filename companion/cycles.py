"""The control cycles' accounting: their timing (:class:`CycleStats`, constant memory) and each
overrun as data (:class:`Overrun`): the daemon logs an overrun as one line and keeps the newest in
its summary (``overrun_log``), and ``lqgo soak`` reads them from the summary, never by parsing the
log (docs/faults.md). One record, two renderings: :meth:`Overrun.line` and :meth:`Overrun.record`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import asdict, dataclass, field

import numpy as np

_EDGES_MS = np.geomspace(1e-3, 1e4, 1401)  # cycle-time histogram bin edges (ms)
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


@dataclass
class CycleStats:
    """Timing of the control cycles (ms) and the deadline counters, in constant memory and time:
    whole-run percentiles come from log-spaced histograms (bins 1.2 % wide), so a long flight
    neither grows the daemon nor slows its statistics (docs/faults.md, soak)."""

    overruns: int = 0  # cycles longer than one frame (their setpoint was not sent)
    skipped_frames: int = 0  # camera frames superseded by a newer one before they were acted on
    # frames overtaken by the next one within a cycle shorter than a frame: the vehicle's stream came
    # bunched, not the companion late (their setpoint was not sent either)
    bunched_frames: int = 0
    # setpoints sent again for a frame the vehicle repeated (a lock-step vehicle whose answer was lost)
    frames_answered_again: int = 0
    count: int = 0
    # the newest overruns (companion.cycles; the summary's overrun_log, read by lqgo soak)
    overrun_log: deque[Overrun] = field(default_factory=lambda: deque(maxlen=OVERRUN_LOG_SIZE))
    last_ms: float | None = None
    max_ms: float = float("nan")
    _cycle_hist: np.ndarray = field(default_factory=lambda: np.zeros(len(_EDGES_MS) + 1, dtype=np.int64))
    _ekf_hist: np.ndarray = field(default_factory=lambda: np.zeros(len(_EDGES_MS) + 1, dtype=np.int64))

    def add(self, ekf_ms: float, cycle_ms: float) -> None:
        self.count += 1
        self.last_ms = cycle_ms
        self.max_ms = cycle_ms if self.count == 1 else max(self.max_ms, cycle_ms)
        self._cycle_hist[np.searchsorted(_EDGES_MS, cycle_ms)] += 1
        self._ekf_hist[np.searchsorted(_EDGES_MS, ekf_ms)] += 1

    def percentile(self, q: float, of_ekf: bool = False) -> float:
        """The q-th percentile of the cycle (or EKF) times so far: its bin's geometric centre."""
        if not self.count:
            return float("nan")
        hist = self._ekf_hist if of_ekf else self._cycle_hist
        k = int(np.searchsorted(np.cumsum(hist), q / 100.0 * self.count))
        value = float(
            _EDGES_MS[0]
            if k == 0
            else _EDGES_MS[-1]
            if k >= len(_EDGES_MS)
            else np.sqrt(_EDGES_MS[k - 1] * _EDGES_MS[k])
        )
        return value if of_ekf else min(value, self.max_ms)
