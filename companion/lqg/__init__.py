"""The generic linear-Gaussian LQR / LQG-Obstacle core (Sections III-IV, V-A of the paper).

Nothing in here knows a robot: any (A, B, C, Q, R, H, M, N) works. Public API (stable,
documented in docs/api.md): :func:`lqr_gains`, :func:`kalman_gain`, :class:`LinearGaussianModel`,
:func:`predict`, :func:`select_target` (with ``input_limits=`` :class:`InputLimits` and ``moving=``
obstacles), :class:`Selection`.
"""

from companion.lqg.closed_loop import (
    ClosedLoopPrediction,
    InputPrediction,
    LinearGaussianModel,
    discretize,
    horizon_from_eigenvalues,
    predict,
    psd_factor,
    van_loan,
)
from companion.lqg.gains import kalman_gain, lqr_gains
from companion.lqg.input_limits import InputBounds, InputLimits
from companion.lqg.moving import MovingSet
from companion.lqg.path import GuidingPath
from companion.lqg.selector import (
    CONSTRAINTS,
    MODES,
    ChanceInputs,
    Selection,
    furthest_free,
    kappa,
    merged_intervals,
    select_target,
    time_grid,
)

__all__ = [
    "CONSTRAINTS",
    "MODES",
    "ChanceInputs",
    "ClosedLoopPrediction",
    "GuidingPath",
    "InputBounds",
    "InputLimits",
    "InputPrediction",
    "LinearGaussianModel",
    "MovingSet",
    "Selection",
    "discretize",
    "furthest_free",
    "merged_intervals",
    "horizon_from_eigenvalues",
    "kalman_gain",
    "kappa",
    "lqr_gains",
    "predict",
    "psd_factor",
    "select_target",
    "time_grid",
    "van_loan",
]
