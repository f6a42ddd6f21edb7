"""The chi-square and normal quantiles from scipy.special are scipy.stats' numbers bit for bit
(companion/lqg/quantiles.py), and the daemon's flight path imports no scipy.stats."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import chi2, norm

from companion.lqg.quantiles import chi2_quantile, normal_quantile

PROBABILITIES = [0.0, 1e-9, 0.01, 0.5, 0.9, 0.97, 0.99, 0.9999, 1.0 - 1e-12, 1.0]


@pytest.mark.parametrize("p", PROBABILITIES)
def test_the_quantiles_are_scipy_stats_numbers(p: float) -> None:
    dof = np.arange(0, 21)
    np.testing.assert_array_equal(chi2_quantile(p, dof), chi2.ppf(p, dof))
    assert normal_quantile(p) == norm.ppf(p)


@pytest.mark.slow
def test_the_flight_core_imports_no_scipy_stats() -> None:
    """scipy.stats took about a second of each process's start (more on a companion board)."""
    code = (
        "import sys, json; import companion.flight.core, companion.control.controller; "
        "print(json.dumps('scipy.stats' in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) is False
