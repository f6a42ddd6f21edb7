"""The wind a user sees: the companion's estimate (telemetry over Zenoh) against the simulator's true
wind (WIND_COV, NED, from the truth component) in wind.png and the flight summary."""

import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.ids import TRUTH_COMPONENT_ID
from companion.models import quadrotor as quad
from companion.tools.harness import HarnessConfig
from companion.tools.plots import wind_figure
from sim_vehicle import telemetry
from sim_vehicle.config import WindConfig
from sim_vehicle.physics import TruthSample

MEAN_WIND_ENU_MPS = (1.0, 0.0, 0.0)  # toward the east
# Light turbulence in a 1 m/s wind has horizontal gusts of 0.40 m/s std per axis (docs/wind.md). An
# estimate stuck at zero would score the RMS of the true horizontal wind, about sqrt(1 + 2 0.4^2) =
# 1.15 m/s, and a perfect constant at the mean the gusts' sqrt(2) 0.4 = 0.57 m/s. Below 0.5 m/s the
# EKF has learnt the mean and tracks part of the gusts (seed 0: 0.16 to 0.19 m/s).
WIND_ERROR_BOUND_MPS = 0.5
# A 10 s flight averages the gusts over about one correlation time (L_u / airspeed, ~10 s), so the
# true mean wind's direction wanders by about atan(0.4 / 1) = 22 deg (seed 0: 13 deg south of east).
# A frame mix-up (ENU sent as NED, a sign) would turn it by 90 or 180 deg.
DIRECTION_BOUND_DEG = 30.0


def test_wind_cov_is_the_true_wind_in_ned():
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=TRUTH_COMPONENT_ID)
    sample = TruthSample(2.5, np.zeros(quad.N_STATE), np.array([1.0, 2.0, 3.0]))  # east, north, up
    msg = telemetry.wind_cov(mav, sample)
    assert (msg.wind_x, msg.wind_y, msg.wind_z) == (2.0, 1.0, -3.0)  # north, east, down
    assert msg.time_usec == 2_500_000 and math.isnan(msg.var_horiz)


@pytest.mark.slow
def test_wind_figure_without_an_estimate(tmp_path):
    """A flight without --estimate-wind still shows the true wind."""
    none = (np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)))
    truth = (np.linspace(0.0, 2.0, 61), np.tile(MEAN_WIND_ENU_MPS, (61, 1)))
    assert wind_figure("test", none, truth, tmp_path).stat().st_size > 0


def _true_winds_ned(tlog: Path) -> np.ndarray:
    """(time_s, north, east, down) of every WIND_COV the companion's link received (and ignored)."""
    log = mavutil.mavlink_connection(str(tlog))
    rows = []
    while (msg := log.recv_match(type="WIND_COV")) is not None:
        assert msg.get_srcComponent() == TRUTH_COMPONENT_ID
        rows.append((msg.time_usec * 1e-6, msg.wind_x, msg.wind_y, msg.wind_z))
    return np.array(rows)


@pytest.mark.slow
def test_the_wind_estimate_against_the_true_wind(end_to_end):
    """One real flight (rotorpy's Hummingbird, 1 m/s east wind, light gusts, --estimate-wind; the
    flight test_e2e's wind-state test flies too, shared: conftest's ``end_to_end``): wind.png is
    drawn, the estimate is close to the truth, and the truth on the wire is NED."""
    config = HarnessConfig(
        quiet=True,
        physics="rotorpy",
        airframe="hummingbird",
        wind=WindConfig(MEAN_WIND_ENU_MPS, "light"),
        companion_args=("--estimate-wind",),
    )
    summary = end_to_end("3-window", config)
    assert summary["goal_reached"] and summary["collisions"] == 0, summary
    assert "wind.png" in {Path(p).name for p in summary["figures"]}
    assert summary["wind_estimate_error_mps"] < WIND_ERROR_BOUND_MPS, summary
    truth = _true_winds_ned(Path(summary["run_dir"]) / "flight.tlog")
    assert truth[-1, 0] == pytest.approx(summary["sim_time_s"], abs=0.1)  # stamped with vehicle time
    north, east, _ = truth[:, 1:].mean(axis=0)
    assert abs(math.degrees(math.atan2(north, east))) < DIRECTION_BOUND_DEG, (north, east)
