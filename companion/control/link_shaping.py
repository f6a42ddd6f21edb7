"""A radio link between vehicles, shaped as netem shapes one: every prediction a vehicle receives
reaches it ``delay_s`` of vehicle time after it arrived (was sent, in process), or, with
probability ``loss``, never; in vehicle time, so that a lock-step flight stays the same for its
seed.

Loss is one Bernoulli draw per prediction per receiver, from a generator of the receiver's own
(seeded by the seed and the receiver's id): what one vehicle loses is independent of what the
others lose, and a flight draws the same losses whenever it is flown again. The delay line is a
first-in first-out queue per receiver (a constant delay keeps the order of arrival), released
when the receiver's clock reaches the arrival time plus the delay. ``LinkShaping()`` (no delay, no
loss) delivers every prediction at once.

The in-process fleet shapes every link with it (``companion.tools.fleet_link.PredictionLink``),
and ``lqgo companion --delay-ms --loss`` the predictions one daemon receives over Zenoh (the
rehearsal of a slow, lossy radio on the real path; docs/zenoh.md).
"""

from __future__ import annotations

import contextlib
import queue
from collections import deque
from dataclasses import dataclass
from typing import Iterator

import numpy as np

LOSS_SEED_TAG = 0x4C4F5353  # "LOSS": keeps the loss draws apart from every other stream of the seed
TIME_TOLERANCE_S = 1e-9  # a prediction due "now" within float rounding of the lock-step clock is due
HEARD_KEPT = 4096  # predictions heard and not yet shaped (HeardPredictions): a flood beyond is dropped


class LinkShapingError(ValueError):
    """A delay or loss that no link has."""


@dataclass(frozen=True)
class LinkShaping:
    """Every link's ``delay_s`` (s of vehicle time, >= 0) and ``loss`` (the fraction of predictions
    lost, each receiver on its own, in [0, 1])."""

    delay_s: float = 0.0
    loss: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise LinkShapingError(f"delay must be a finite number of seconds >= 0, not {self.delay_s!r}")
        if not 0.0 <= self.loss <= 1.0:
            raise LinkShapingError(f"loss must be a fraction in [0, 1], not {self.loss!r}")

    @property
    def shaped(self) -> bool:
        """Delays or loses anything at all."""
        return self.delay_s > 0.0 or self.loss > 0.0

    def to_dict(self) -> dict[str, float]:
        """As the statistics name it: ``delay_ms`` and ``loss`` (a fraction)."""
        return {"delay_ms": 1e3 * self.delay_s, "loss": self.loss}


@dataclass(frozen=True)
class Delivery:
    """One prediction on its way: the sender's id, the wire bytes, and when the receiver gets them
    (vehicle time, s)."""

    sender: int | None
    payload: bytes
    due_s: float


class ShapedInbox:
    """What one receiver gets of the predictions that reach it (module docstring): ``put`` one on
    its way (or loses it), ``due`` hands what has arrived by the receiver's clock. Counts ``sent``
    (put), ``lost`` and ``delivered``. Not thread-safe: one thread puts and takes."""

    def __init__(self, shaping: LinkShaping, receiver: int, seed: int) -> None:
        self.shaping = shaping
        self._queue: deque[Delivery] = deque()
        self._loss_rng = np.random.default_rng([LOSS_SEED_TAG, seed, receiver])
        self.sent = self.lost = self.delivered = 0

    def put(self, sender: int | None, payload: bytes, now_s: float) -> None:
        """A prediction of vehicle ``sender`` arrives at vehicle time ``now_s``."""
        self.sent += 1
        if self._loss_rng.random() < self.shaping.loss:
            self.lost += 1
        else:
            self._queue.append(Delivery(sender, payload, now_s + self.shaping.delay_s))

    def due(self, now_s: float) -> Iterator[Delivery]:
        """What has reached the receiver by its vehicle time ``now_s``, in the order it arrived."""
        queue = self._queue
        while queue and queue[0].due_s <= now_s + TIME_TOLERANCE_S:
            self.delivered += 1
            yield queue.popleft()

    def counts(self) -> dict[str, int]:
        """``sent``, ``lost`` and ``delivered`` (what is still on its way at the end is neither)."""
        return {"sent": self.sent, "lost": self.lost, "delivered": self.delivered}


class HeardPredictions:
    """A :class:`ShapedInbox` fed from a transport's thread (``lqgo companion --delay-ms --loss``):
    ``hear`` queues a prediction from any thread (dropped when ``HEARD_KEPT`` wait already: a
    flood, or a loop that stalled, as a radio drops them too); the receiver's loop ``deliver``s,
    putting those heard on their way at its vehicle clock and handing what is due. Before the
    receiver has a clock (None) those heard are dropped (the next cycle's are as good)."""

    def __init__(self, shaping: LinkShaping, receiver: int, seed: int = 0) -> None:
        self.inbox = ShapedInbox(shaping, receiver, seed)
        self._heard: queue.Queue[tuple[bytes, int | None]] = queue.Queue(maxsize=HEARD_KEPT)

    def hear(self, payload: bytes, sender: int | None) -> None:
        with contextlib.suppress(queue.Full):
            self._heard.put_nowait((payload, sender))

    def deliver(self, now_s: float | None) -> Iterator[Delivery]:
        """The predictions due by vehicle time ``now_s``, after those heard since are put on their way."""
        while not self._heard.empty():
            payload, sender = self._heard.get_nowait()
            if now_s is not None:
                self.inbox.put(sender, payload, now_s)
        if now_s is not None:
            yield from self.inbox.due(now_s)
