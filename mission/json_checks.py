"""The mission checks' building blocks: the problems found, as ``"where: what"`` lines (at most
``MAX_LISTED_PROBLEMS`` listed), and the checks of JSON values every part of a mission uses: numbers
(finite, bounded), vectors, matrices and unknown keys, each saying where and what is wrong."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.jsonsafe import printable
from mission.limits import MAX_LISTED_PROBLEMS

Array = NDArray[np.float64]
AXES = ("x", "y", "z")


class Problems(list[str]):
    """The problems found so far, as ``"where: what"`` lines."""

    def add(self, where: str, what: str) -> None:
        self.append(f"{where}: {what}" if where else what)


def is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def json_type(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    if isinstance(v, (list, tuple)):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return "an object"
    return type(v).__name__


def as_float(v: Any) -> float | None:
    """A JSON number as a float (None when it is not a number or does not fit in one)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        return float(v)
    except OverflowError:
        return None


def bad_number(v: Any) -> str:
    if is_int(v):
        return "is too large"
    f = as_float(v)
    if f is None:
        return f"is {json_type(v)}, not a number"
    return "is NaN" if math.isnan(f) else "is infinite"


def number(obj: dict[str, Any], key: str, where: str, problems: Problems, ok: Any, rule: str) -> float | None:
    at = f"{where}.{key}" if where else key
    if key not in obj:
        problems.add(at, f"missing (expected a number {rule})")
        return None
    v = as_float(obj[key])
    if v is None or not math.isfinite(v):
        problems.add(at, f"{bad_number(obj[key])} (expected a number {rule})")
        return None
    if not ok(v):
        problems.add(at, f"{v:g} is out of range (expected {rule})")
        return None
    return v


def vector(v: Any, where: str, dim: int | None, problems: Problems) -> Array | None:
    """A list of ``dim`` finite numbers (2 or 3 when ``dim`` is None), named x, y, z in problems."""
    want = "[x, y, z]" if dim == 3 else "[x, y]" if dim == 2 else "[x, y] or [x, y, z]"
    if not isinstance(v, (list, tuple)):
        problems.add(where, f"expected {want} in metres, got {json_type(v)}")
        return None
    if (dim is not None and len(v) != dim) or (dim is None and len(v) not in (2, 3)):
        problems.add(where, f"expected {want} ({dim or '2 or 3'} numbers), got {len(v)}")
        return None
    ok = True
    for axis, item in enumerate(v):
        f = as_float(item)
        if f is None or not math.isfinite(f):
            problems.add(where, f"{AXES[axis]} {bad_number(item)}")
            ok = False
    return np.array([float(x) for x in v]) if ok else None


def matrix(v: Any, where: str, dim: int, problems: Problems) -> None:
    if not isinstance(v, (list, tuple)) or len(v) != dim:
        problems.add(
            where, f"expected a {dim}x{dim} rotation matrix (a list of {dim} rows), got {json_type(v)}"
        )
        return
    for i, row in enumerate(v):
        if not isinstance(row, (list, tuple)) or len(row) != dim:
            problems.add(f"{where}[{i}]", f"expected a row of {dim} numbers, got {json_type(row)}")
        elif any(f is None or not math.isfinite(f) for f in map(as_float, row)):
            problems.add(f"{where}[{i}]", "every entry must be a finite number")


def unknown_keys(obj: dict[str, Any], allowed: tuple[str, ...], where: str, problems: Problems) -> None:
    for key in obj:
        if key not in allowed:
            at = printable(f"{where}.{key}" if where else str(key), limit=80)  # a key is the sender's text
            problems.add(at, f"unknown field (expected one of {', '.join(allowed)})")


def fmt(p: Array) -> str:
    return "(" + ", ".join(f"{x:.2f}" for x in p) + ")"


def truncated(problems: list[str]) -> list[str]:
    if len(problems) <= MAX_LISTED_PROBLEMS:
        return list(problems)
    rest = len(problems) - MAX_LISTED_PROBLEMS
    return problems[:MAX_LISTED_PROBLEMS] + [f"... and {rest} more problem(s)"]
