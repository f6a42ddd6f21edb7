"""argparse value types shared by every `lqgo` subcommand (one rule, one message each), and
:func:`given`, which lets a config dataclass keep the defaults of the flags a user left out."""

from __future__ import annotations

import argparse
import math
from typing import Any


def finite(text: str) -> float:
    """A finite float (inf and nan refused)."""
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return value


def non_negative(text: str) -> float:
    """A finite float >= 0."""
    value = float(text)
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return value


def positive(text: str) -> float:
    """A finite float > 0."""
    value = non_negative(text)
    if value == 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def probability(text: str) -> float:
    """A probability bound in (0, 1]."""
    value = float(text)
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text}")
    return value


def given(**options: Any) -> dict[str, Any]:
    """The options the user gave (not None), as config fields: the rest keep their dataclass defaults.

    For flags whose default lives in a config that is heavy to import (Zenoh, fcl): the flag's
    default is None, and ``Config(**given(field=args.flag))`` leaves the field to the config.
    """
    return {name: value for name, value in options.items() if value is not None}
