"""Standard JSON out of the project's values: every summary, line and payload it writes.

Python's ``json`` writes ``NaN`` and ``Infinity`` by default, which no standard parser (jq,
JavaScript, most databases) reads. :func:`to_json_safe` maps a value to plain JSON values first
(NaN and infinities to null: no value; numpy scalars and arrays to Python numbers and lists) and
:func:`dumps` writes it with ``allow_nan=False``, so that a non-finite number left anywhere is an
error here rather than a file no other tool can read. A core module (numpy only): the companion,
the missions and the simulator all write through it.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

_PLAIN_KEYS = (str, int, float, bool)


def to_json_safe(value: Any) -> Any:
    """``value`` with every non-finite float as None, numpy scalars as Python scalars, numpy
    arrays and tuples as lists, recursively through dicts and lists; anything else as it is (a
    type JSON has no form for still fails in :func:`json.dumps`)."""
    if isinstance(value, dict):
        return {_key(k): to_json_safe(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _array(value)
    if isinstance(value, (list, tuple)):
        return [to_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(value: Any, **kwargs: Any) -> str:
    """:func:`json.dumps` of :func:`to_json_safe` (``value``) with ``allow_nan=False``; ``kwargs``
    as json.dumps takes them (``indent``, ``sort_keys``, ``separators``)."""
    return json.dumps(to_json_safe(value), allow_nan=False, **kwargs)


def _array(array: np.ndarray) -> Any:
    """A numpy array as nested lists: in one C call when every entry is a finite number (the
    prediction shared every cycle), entry by entry otherwise."""
    finite = array.dtype.kind in "biu" or (array.dtype.kind == "f" and bool(np.isfinite(array).all()))
    return array.tolist() if finite else to_json_safe(array.tolist())


def _key(key: Any) -> Any:
    """A dict key JSON can write: numpy scalars as Python ones, non-finite floats and other types
    as their text."""
    if isinstance(key, np.generic):
        key = key.item()
    if isinstance(key, float) and not math.isfinite(key):
        return str(key)
    return key if key is None or isinstance(key, _PLAIN_KEYS) else str(key)


def printable(text: str, limit: int | None = 400) -> str:
    """``text`` safe for a log line: control characters (newlines, ANSI escapes) and other
    unprintable ones escaped, at most ``limit`` characters (None: all of it; a forged STATUSTEXT or
    mission key cannot forge log lines or move a terminal's cursor)."""
    escaped = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))
    return escaped if limit is None or len(escaped) <= limit else escaped[:limit] + "..."
