"""The radio between a fleet's vehicles in process, shaped on every link
(:mod:`companion.control.link_shaping`: netem's ``delay`` and ``loss`` in vehicle time), and the
flags that ask for it."""

from __future__ import annotations

import argparse
from typing import Iterable, Iterator

from companion.control.link_shaping import Delivery, LinkShaping, ShapedInbox

__all__ = ["LinkShaping", "PredictionLink", "add_link_shaping_arguments", "link_shaping_from"]


class PredictionLink:
    """The fleet's shaped links between the vehicles ``vehicle_ids``: an inbox per receiver.
    ``send`` puts a prediction on the way to every other vehicle (or loses it); ``receive`` hands
    one receiver what has arrived by its clock. Counts ``sent`` (per receiver: one prediction to
    N - 1 receivers counts N - 1), ``lost`` and ``delivered``."""

    def __init__(self, shaping: LinkShaping, vehicle_ids: Iterable[int], seed: int) -> None:
        self.shaping = shaping
        self._inboxes = {k: ShapedInbox(shaping, k, seed) for k in vehicle_ids}

    def send(self, sender: int, payload: bytes, sent_s: float) -> None:
        """Vehicle ``sender`` shares ``payload`` at vehicle time ``sent_s``."""
        for receiver, inbox in self._inboxes.items():
            if receiver != sender:
                inbox.put(sender, payload, sent_s)

    def receive(self, receiver: int, now_s: float) -> Iterator[Delivery]:
        """What has reached ``receiver`` by its vehicle time ``now_s``, in the order sent."""
        return self._inboxes[receiver].due(now_s)

    @property
    def sent(self) -> int:
        return sum(inbox.sent for inbox in self._inboxes.values())

    @property
    def lost(self) -> int:
        return sum(inbox.lost for inbox in self._inboxes.values())

    @property
    def delivered(self) -> int:
        return sum(inbox.delivered for inbox in self._inboxes.values())

    def counts(self) -> dict[str, int]:
        """``sent``, ``lost`` and ``delivered`` (what is still on its way at the end is neither)."""
        return {"sent": self.sent, "lost": self.lost, "delivered": self.delivered}


def add_link_shaping_arguments(parser: argparse.ArgumentParser, daemon: bool = False) -> None:
    """``--delay-ms`` and ``--loss``: the fleet's predictions delayed and lost (LinkShaping); on the
    ``daemon`` (``lqgo companion``), those it receives over Zenoh."""
    delay, loss = (
        (
            "rehearse a slow radio: every prediction this vehicle hears from another reaches its flight "
            "this much vehicle time after it arrived (ms; netem's delay, receiver side)",
            "rehearse a lossy radio: the fraction of the predictions heard that are dropped (seeded by "
            "the vehicle id; netem's loss, receiver side)",
        )
        if daemon
        else (
            "fleets: every prediction reaches the other vehicles this much vehicle time later (ms)",
            "fleets: the fraction of predictions lost, drawn per prediction per receiver (seeded)",
        )
    )
    parser.add_argument("--delay-ms", type=float, default=0.0, help=delay)
    parser.add_argument("--loss", type=float, default=0.0, help=loss)


def link_shaping_from(args: argparse.Namespace) -> LinkShaping:
    """The shaping ``--delay-ms`` and ``--loss`` ask for."""
    return LinkShaping(delay_s=args.delay_ms / 1e3, loss=args.loss)
