"""The estimator's honesty: NEES (Bar-Shalom's Monte-Carlo chi-square test) on synthetic errors."""

import json

import numpy as np
import pytest

from companion.models import quadrotor as quad
from companion.tools.batch import chi2_band, nees_consistency
from companion.tools.inprocess import NEES_DOF, nees

RUNS, TIMES = 20, 200  # N independent runs, K sample times


def _covariance(rng: np.random.Generator) -> np.ndarray:
    """A 16-D (wind-augmented) covariance whose position-velocity block is correlated."""
    A = rng.normal(size=(16, 16))
    return A @ A.T + 0.1 * np.eye(16)


def _runs(reported_over_true: float, seed: int = 0, lengths: list[int] | None = None) -> list[list[float]]:
    """NEES of errors drawn with a true covariance P_true, as a filter reporting
    ``reported_over_true`` x P_true would compute them."""
    rng = np.random.default_rng(seed)
    P_true = _covariance(rng)
    root = np.linalg.cholesky(P_true)
    x_true = rng.normal(size=quad.N_STATE)
    runs = []
    for length in lengths or [TIMES] * RUNS:
        errors = rng.normal(size=(length, 16)) @ root.T
        runs.append(
            [nees(np.r_[x_true, np.zeros(3)] + e, reported_over_true * P_true, x_true) for e in errors]
        )
    return runs


def test_nees_is_the_position_velocity_mahalanobis_distance():
    P = np.diag(np.arange(1.0, 17.0))  # 16-D: position, velocity, the rest, then the wind
    x_true = np.zeros(quad.N_STATE)
    x_hat = np.zeros(16)
    x_hat[[0, 4, 8, 14]] = 2.0  # p_x, v_y, and two states the NEES leaves out
    assert nees(x_hat, P, x_true) == pytest.approx(4.0 / 1.0 + 4.0 / 5.0)
    assert NEES_DOF == 6


def test_the_band_is_the_chi_square_region_of_the_run_average():
    lo, hi = chi2_band(1, 6)
    assert lo == pytest.approx(1.2373, abs=1e-4) and hi == pytest.approx(14.4494, abs=1e-4)  # tables
    lo20, hi20 = chi2_band(20, 6)
    assert lo < lo20 < 6.0 < hi20 < hi  # more runs, a tighter band about the dof


def test_a_consistent_filter_is_in_band_about_95_percent_of_the_time():
    result = nees_consistency(_runs(1.0), NEES_DOF)
    assert result.samples == RUNS * TIMES and result.dof == 6
    assert result.mean == pytest.approx(6.0, abs=0.3)
    assert result.in_band and result.band_95[0] < 6.0 < result.band_95[1]
    assert 0.9 <= result.time_fraction_in_band <= 0.99


@pytest.mark.parametrize("reported_over_true", [0.25, 4.0])
def test_a_covariance_four_times_wrong_fails(reported_over_true):
    """Over-confident (P 4x too small: NEES about 24) or under-confident (4x too large: about 1.5)."""
    result = nees_consistency(_runs(reported_over_true), NEES_DOF)
    assert result.mean == pytest.approx(6.0 / reported_over_true, rel=0.1)
    assert not result.in_band and result.time_fraction_in_band < 0.05


def test_runs_that_stop_early_are_tested_with_the_runs_still_flying():
    """After 10 samples only 2 runs go on: their average spreads as chi-square(12) / 2, far wider
    than the 20-run band, so a test using N = 20 throughout would fail a consistent filter."""
    lengths = [TIMES] * 2 + [10] * (RUNS - 2)
    result = nees_consistency(_runs(1.0, seed=1, lengths=lengths), NEES_DOF)
    assert result.samples == sum(lengths) and 0.9 <= result.time_fraction_in_band <= 0.99
    over = nees_consistency(_runs(0.25, seed=1, lengths=lengths), NEES_DOF)
    assert over.time_fraction_in_band < 0.15  # 2 runs catch 4x over-confidence ~92 % of the time


def test_no_sample_is_reported_as_none_and_serializes():
    body = json.loads(json.dumps(nees_consistency([[], []], NEES_DOF).to_dict()))
    assert body == {
        "dof": 6,
        "samples": 0,
        "mean": None,
        "band_95": None,
        "in_band": None,
        "time_fraction_in_band": None,
    }
