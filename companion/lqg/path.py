"""The guiding path of a selection (Section V-A): a polyline parameterized by arc length."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class GuidingPath:
    """A polyline pi in configuration space, parametrized by arc length s (m)."""

    vertices: Array  # (m + 1, c)
    starts: Array  # (m, c) segment start points
    directions: Array  # (m, c) unit directions
    lengths: Array  # (m,)
    offsets: Array  # (m,) arc length at each segment start

    @classmethod
    def of(cls, path: ArrayLike, dim: int) -> "GuidingPath":
        V = np.asarray(path, dtype=float)
        if V.ndim == 1 and V.size == dim:
            V = V[None, :]
        if V.ndim != 2 or V.shape[0] == 0 or V.shape[1] != dim:
            raise ValueError(f"path must be a non-empty list of {dim}-D points, got shape {V.shape}")
        if not np.all(np.isfinite(V)):
            raise ValueError("path must be finite (no NaN or inf)")
        keep = np.concatenate([[True], np.linalg.norm(np.diff(V, axis=0), axis=1) > 1e-12])
        V = V[keep]
        if len(V) == 1:  # a single point: one zero-length segment
            V = np.vstack([V, V])
        delta = np.diff(V, axis=0)
        lengths = np.linalg.norm(delta, axis=1)
        directions = delta / np.where(lengths > 0, lengths, 1.0)[:, None]
        offsets = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        return cls(V, V[:-1], directions, lengths, offsets)

    @property
    def length(self) -> float:
        return float(self.offsets[-1] + self.lengths[-1])

    def point_at(self, s: float) -> Array:
        """pi(s): the point at arc length s (clamped to the path)."""
        s = min(max(float(s), 0.0), self.length)
        j = self.segment_at(s)
        return self.starts[j] + (s - float(self.offsets[j])) * self.directions[j]

    def direction_at(self, s: float) -> Array:
        """The unit direction of the segment holding arc length s."""
        return self.directions[self.segment_at(s)]

    def segment_at(self, s: float) -> int:
        """The index of the segment holding arc length s (the first for s <= 0, the last past the end)."""
        j = int(np.searchsorted(self.offsets, s, side="right")) - 1
        return min(max(j, 0), len(self.lengths) - 1)

    def until(self, end_m: float) -> "GuidingPath":
        """The path from its start to arc length ``end_m`` (clamped): its own segments up to there,
        the last one cut, with no geometry recomputed (the selector's window, every cycle)."""
        if end_m >= self.length:
            return self
        end_m = max(float(end_m), 0.0)
        j = max(int(np.searchsorted(self.offsets, end_m, side="left")) - 1, 0)  # at a vertex: the one before
        last = self.starts[j] + (end_m - float(self.offsets[j])) * self.directions[j]
        lengths = self.lengths[: j + 1].copy()
        lengths[j] = end_m - float(self.offsets[j])
        vertices = np.vstack([self.vertices[: j + 1], last[None]])
        keep = slice(0, j + 1)
        return GuidingPath(vertices, self.starts[keep], self.directions[keep], lengths, self.offsets[keep])

    def section(self, start_m: float, end_m: float) -> Array:
        """The polyline from arc length ``start_m`` to ``end_m`` (backwards when ``end_m <
        start_m``): both end points and the vertices strictly between them. From the start to (or
        past) the end it is the path's own vertices."""
        if start_m <= 0.0 and end_m >= self.length:
            return self.vertices
        ends = self.offsets + self.lengths  # arc length of each vertex after the first
        lo, hi = min(start_m, end_m), max(start_m, end_m)
        inner = self.vertices[1:][(lo < ends) & (ends < hi)]
        return np.vstack(
            [
                self.point_at(start_m)[None],
                inner if start_m <= end_m else inner[::-1],
                self.point_at(end_m)[None],
            ]
        )

    def sample(self, spacing: float) -> tuple[Array, Array]:
        """Arc lengths every ``spacing`` m (and the end point) and the points there."""
        s = np.append(np.arange(0.0, self.length, spacing), self.length)
        return s, np.array([self.point_at(v) for v in s])

    def project(self, point: ArrayLike) -> float:
        """Arc length of the path point nearest to ``point``."""
        p = np.asarray(point, dtype=float)
        along = np.clip(np.einsum("mc,mc->m", p - self.starts, self.directions), 0.0, self.lengths)
        dist = np.linalg.norm(self.starts + along[:, None] * self.directions - p, axis=1)
        j = int(np.argmin(dist))
        return float(self.offsets[j] + along[j])
