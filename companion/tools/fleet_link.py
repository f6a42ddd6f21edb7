"""The radio between a fleet's vehicles, shaped: every prediction a vehicle shares reaches each
other vehicle ``delay_s`` of vehicle time later, or, with probability ``loss``, never (netem's
``delay`` and ``loss`` on every link, in vehicle time so that a flight stays the same for its seed).

Loss is one Bernoulli draw per prediction per receiver, from a generator of the receiver's own
(seeded by the fleet's seed and the receiver's id): what one vehicle loses is independent of what
the others lose, and a flight draws the same losses whenever it is flown again. The delay line is a
first-in first-out queue per receiver (a constant delay keeps the order of sending), released when
the receiver's clock reaches the sending time plus the delay. ``LinkShaping()`` (no delay, no loss)
delivers every prediction at once, as the unshaped exchange did.
"""

from __future__ import annotations

import argparse
from collections import deque
from dataclasses import dataclass
from typing import Iterable, Iterator

import numpy as np

LOSS_SEED_TAG = 0x4C4F5353  # "LOSS": keeps the loss draws apart from every other stream of the seed
TIME_TOLERANCE_S = 1e-9  # a prediction due "now" within float rounding of the lock-step clock is due


@dataclass(frozen=True)
class LinkShaping:
    """Every link's ``delay_s`` (s of vehicle time, >= 0) and ``loss`` (the fraction of predictions
    lost, each receiver on its own, in [0, 1])."""

    delay_s: float = 0.0
    loss: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.delay_s) and self.delay_s >= 0.0):
            raise ValueError(f"delay must be a finite number of seconds >= 0, not {self.delay_s!r}")
        if not 0.0 <= self.loss <= 1.0:
            raise ValueError(f"loss must be a fraction in [0, 1], not {self.loss!r}")

    def to_dict(self) -> dict[str, float]:
        """As the statistics name it: ``delay_ms`` and ``loss`` (a fraction)."""
        return {"delay_ms": 1e3 * self.delay_s, "loss": self.loss}


@dataclass(frozen=True)
class Delivery:
    """One prediction on its way: the sender's id, the wire bytes, and when the receiver gets them
    (vehicle time, s)."""

    sender: int
    payload: bytes
    due_s: float


class PredictionLink:
    """The fleet's shaped links (module docstring) between the vehicles ``vehicle_ids``. ``send``
    puts a prediction on the way to every other vehicle (or loses it); ``receive`` hands one
    receiver what has arrived by its clock. Counts ``sent`` (per receiver: one prediction to N - 1
    receivers counts N - 1), ``lost`` and ``delivered``."""

    def __init__(self, shaping: LinkShaping, vehicle_ids: Iterable[int], seed: int) -> None:
        self.shaping = shaping
        ids = list(vehicle_ids)
        self._queues: dict[int, deque[Delivery]] = {k: deque() for k in ids}
        self._loss_rngs = {k: np.random.default_rng([LOSS_SEED_TAG, seed, k]) for k in ids}
        self.sent = self.lost = self.delivered = 0

    def send(self, sender: int, payload: bytes, sent_s: float) -> None:
        """Vehicle ``sender`` shares ``payload`` at vehicle time ``sent_s``."""
        due_s = sent_s + self.shaping.delay_s
        for receiver, queue in self._queues.items():
            if receiver == sender:
                continue
            self.sent += 1
            if self._loss_rngs[receiver].random() < self.shaping.loss:
                self.lost += 1
            else:
                queue.append(Delivery(sender, payload, due_s))

    def receive(self, receiver: int, now_s: float) -> Iterator[Delivery]:
        """What has reached ``receiver`` by its vehicle time ``now_s``, in the order sent."""
        queue = self._queues[receiver]
        while queue and queue[0].due_s <= now_s + TIME_TOLERANCE_S:
            self.delivered += 1
            yield queue.popleft()

    def counts(self) -> dict[str, int]:
        """``sent``, ``lost`` and ``delivered`` (what is still on its way at the end is neither)."""
        return {"sent": self.sent, "lost": self.lost, "delivered": self.delivered}


def add_link_shaping_arguments(parser: argparse.ArgumentParser) -> None:
    """``--delay-ms`` and ``--loss``: the fleet's predictions delayed and lost (LinkShaping)."""
    parser.add_argument(
        "--delay-ms",
        type=float,
        default=0.0,
        help="fleets: every prediction reaches the other vehicles this much vehicle time later (ms)",
    )
    parser.add_argument(
        "--loss",
        type=float,
        default=0.0,
        help="fleets: the fraction of predictions lost, drawn per prediction per receiver (seeded)",
    )


def link_shaping_from(args: argparse.Namespace) -> LinkShaping:
    """The shaping ``--delay-ms`` and ``--loss`` ask for."""
    return LinkShaping(delay_s=args.delay_ms / 1e3, loss=args.loss)
