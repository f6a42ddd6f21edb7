"""Input limits as chance constraints on the selection (``select_target(input_limits=...)``): the
input predicted for a target, u(t) = u_0(t) + u_c(t) c (closed_loop.InputPrediction), kept within
lo <= u <= hi with probability at least 1 - p_bar at every grid time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.lqg.closed_loop import InputPrediction
from companion.lqg.path import GuidingPath

Array = NDArray[np.float64]


@dataclass(frozen=True)
class InputLimits:
    """lo <= u <= hi: the limits of the model's input u, each to be kept with probability at least
    1 - p_bar at t = 0 (the input commanded now) and at every grid time of the prediction. For a
    model linearized about an input u-bar, the vehicle's limits less u-bar."""

    lo: Array  # (m,)
    hi: Array  # (m,)

    def __post_init__(self) -> None:
        lo, hi = (np.asarray(v, dtype=float).reshape(-1) for v in (self.lo, self.hi))
        if lo.shape != hi.shape or not np.all(lo < hi):
            raise ValueError(f"input limits need lo < hi, input by input; got {lo} and {hi}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)


@dataclass(frozen=True)
class InputBounds:
    """The input limits as the selector tests them: the mean input a_u(t) + UG(t) c must stay
    within [lo + kappa sigma_i(t), hi - kappa sigma_i(t)] (T + 1, m), a pair of half-spaces in c
    per input and time (the chance constraint of a scalar Gaussian, exact)."""

    a: Array  # (T + 1, m)
    UG: Array  # (T + 1, m, c)
    lo: Array  # (T + 1, m)
    hi: Array  # (T + 1, m)

    @classmethod
    def of(cls, prediction: InputPrediction, x_hat: Array, limits: InputLimits, k: float, P0: Array | None):
        if prediction.UG.shape[1] != limits.lo.size:
            raise ValueError(
                f"input limits for {limits.lo.size} inputs, the model has {prediction.UG.shape[1]}"
            )
        sigma = np.sqrt(np.maximum(np.diagonal(prediction.cov(P0), axis1=1, axis2=2), 0.0))
        return cls(prediction.mean_offset(x_hat), prediction.UG, limits.lo + k * sigma, limits.hi - k * sigma)

    def violated(self, points: Array) -> NDArray[np.bool_]:
        """Which target points (n, c) break a limit at some time."""
        mu = self.a[:, None, :] + np.einsum("tmc,nc->tnm", self.UG, points)  # (T + 1, n, m)
        return np.any((mu > self.hi[:, None]) | (mu < self.lo[:, None]), axis=(0, 2))

    def intervals(self, path: GuidingPath) -> tuple[Array, Array, NDArray[np.int_]]:
        """Per (time, input, bound, segment), the open interval of arc length s along the segment
        (from its start) where the mean input a + UG (start + s d) = alpha + beta s is out of its
        bound: (lo, hi, segment)."""
        alpha = self.a[:, :, None] + np.einsum("tmc,jc->tmj", self.UG, path.starts)  # (T + 1, m, J)
        beta = np.einsum("tmc,jc->tmj", self.UG, path.directions)
        los, his = [], []
        for sign, bound in ((1.0, self.hi), (-1.0, self.lo)):  # out: sign (alpha + beta s - bound) > 0
            A, B = sign * (alpha - bound[:, :, None]), sign * beta
            with np.errstate(divide="ignore", invalid="ignore"):
                root = -A / B
            always = np.where(A > 0, -np.inf, np.inf)  # B = 0: out everywhere, or nowhere
            los.append(np.where(B > 0, root, np.where(B < 0, -np.inf, always)))
            his.append(np.where(B > 0, np.inf, np.where(B < 0, root, -always)))
        segments = np.broadcast_to(np.arange(len(path.lengths)), alpha.shape)
        return (
            np.concatenate([x.reshape(-1) for x in los]),
            np.concatenate([x.reshape(-1) for x in his]),
            np.concatenate([segments.reshape(-1)] * 2),
        )
