"""The chi-square and normal quantiles the chance constraints and the EKF's gates use, from
scipy.special: the numbers scipy.stats' ``chi2.ppf`` and ``norm.ppf`` compute (they call the same
special functions), without importing scipy.stats, which took about a second of every process's
start on this project's VM (more on a companion board)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special


def chi2_quantile(p: float, dof: ArrayLike) -> NDArray[np.float64]:
    """x with P(chi^2_dof <= x) = p (scipy.stats.chi2.ppf(p, dof)); nan for 0 degrees of freedom."""
    dof = np.asarray(dof)
    with np.errstate(invalid="ignore"):
        return np.where(dof > 0, 2.0 * special.gammaincinv(dof / 2.0, p), np.nan)


def normal_quantile(p: float) -> float:
    """x with P(N(0, 1) <= x) = p (scipy.stats.norm.ppf(p))."""
    return float(special.ndtri(p))
