"""In-process flights (lqgo batch): the same physics and companion code, no sockets."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from strict_json import strict_loads

from companion.cli import main
from companion.geometry import Box
from companion.tools import inprocess
from companion.tools.batch import flight_verdict
from companion.tools.inprocess import FlightStatus, InProcessConfig, fly_in_process
from mission.examples import load_example
from mission.schema import Mission
from mission.world import World

# The per-run summary's keys as `lqgo batch` has always written them; FlightResult adds "status"
# and the estimator's (ESTIMATOR_RUN_KEYS).
RUN_KEYS = (
    "mission",
    "noise_scale",
    "seed",
    "constraint",
    "goal_reached",
    "true_distance_at_goal_m",
    "time_to_goal_s",
    "collisions",
    "min_clearance_m",
    "final_position_m",
    "hold_cycles",
    "cycles",
    "saturated_cycles",
    "cycle_ms_median",
    "cycle_ms_p99",
)
ESTIMATOR_RUN_KEYS = ("ekf_resets", "nees_samples", "nees_mean")
FAILSAFE_RUN_KEYS = ("failsafes", "landed_from_hold_m", "touchdown_error_m")
STATISTICS_KEYS = (
    "mission",
    "runs",
    "noise_scale",
    "first_seed",
    "constraint",
    "selector",
    "success_rate",
    "verdicts",
    "goal_rate",
    "collision_rate",
    "collisions_total",
    "min_clearance_m",
    "time_to_goal_s_median",
    "saturated_fraction",
    "input_limits",
    "cycle_ms_median",
    "cycle_ms_p99_max",
    "ekf_resets_per_flight",
    "nees",
    "wall_time_s",
    "workers",
    "physics",
    "airframe",
    "wind_enu_mps",
    "turbulence",
    "yaw_deg",
    "airframe_scales",
    "estimate_wind",
)


@pytest.mark.slow
def test_batch_cli_reports_success_clearance_resets_and_nees(capsys):
    assert main(["batch", "3-window", "--runs", "4", "--workers", "2", "--json"]) == 0
    stats = strict_loads(capsys.readouterr().out)
    assert tuple(stats) == STATISTICS_KEYS
    assert stats["runs"] == 4 and stats["success_rate"] == 1.0 and stats["collision_rate"] == 0.0
    assert stats["verdicts"] == {"SUCCESS": 4, "COLLIDED": 0, "FAILSAFE": 0, "GOAL_NOT_REACHED": 0}
    assert stats["min_clearance_m"]["min"] > 0.0
    resets = stats["ekf_resets_per_flight"]
    assert tuple(resets) == ("mean", "max") and 0 <= resets["mean"] <= resets["max"]
    nees = stats["nees"]
    assert tuple(nees) == ("dof", "samples", "mean", "band_95", "in_band", "time_fraction_in_band")
    # one sample per whole second flown: 3-Window takes a few seconds, never the 60 s timeout
    assert nees["dof"] == 6 and 4 * 3 <= nees["samples"] <= 4 * 60
    lo, hi = nees["band_95"]
    assert 0.0 < lo < 6.0 < hi and nees["mean"] > 0.0 and nees["in_band"] == (lo <= nees["mean"] <= hi)
    assert 0.0 <= nees["time_fraction_in_band"] <= 1.0


@pytest.mark.slow
def test_batch_cli_flies_the_camera_loss_failsafe(capsys):
    """--camera-lost-after: each flight's camera stops for good that long after take-off; the
    failsafe lands it (verdict FAILSAFE) and the statistics say where, against where it held."""
    args = ["batch", "3-window", "--runs", "1", "--seed", "2", "--workers", "1", "--camera-lost-after", "2"]
    assert main([*args, "--json"]) == 0
    stats = strict_loads(capsys.readouterr().out)
    assert stats["camera_lost_after_s"] == 2.0 and stats["collision_rate"] == 0.0
    assert stats["verdicts"] == {"SUCCESS": 0, "COLLIDED": 0, "FAILSAFE": 1, "GOAL_NOT_REACHED": 0}
    landing = stats["failsafe_landing"]
    assert landing["landed"] == 1 and tuple(landing["landed_from_hold_m"]) == ("min", "median", "p95", "max")
    assert 0.0 < landing["landed_from_hold_m"]["max"] < 1.0
    assert 0.0 < landing["touchdown_error_m"]["max"] < 1.0
    assert main(["batch", "windows-4", "--camera-lost-after", "2"]) == 2
    assert "--camera-lost-after flies one vehicle's failsafe" in capsys.readouterr().out


@pytest.mark.slow
def test_batch_cli_prints_resets_and_the_nees_test(capsys):
    assert main(["batch", "3-window", "--runs", "1", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("seed    0: SUCCESS  goal  collisions 0")
    assert "verdicts: SUCCESS 1, COLLIDED 0, FAILSAFE 0, GOAL_NOT_REACHED 0" in out
    assert "EKF resets" in out and "NEES (6 DOF" in out and "95% band [" in out
    assert "of sample times in their band" in out


@pytest.mark.slow
def test_same_seed_same_flight():
    mission = load_example("s-maze")
    config = InProcessConfig(max_time_s=3.0)
    a, b = (fly_in_process(mission, seed=7, noise_scale=1.0, config=config) for _ in range(2))
    assert a.final_position_m == b.final_position_m


@pytest.mark.slow
def test_a_flight_reaching_its_goal_scores_and_serializes(three_window_in_process):
    result, cycles = three_window_in_process  # 3-Window, seed 0, shared (tests/conftest.py)
    assert result.status is FlightStatus.GOAL_REACHED and result.goal_reached and result.collisions == 0
    assert flight_verdict(result).detail == "SUCCESS"
    assert flight_verdict(replace(result, collisions=3, min_clearance_m=-0.02)).detail == (
        "COLLIDED (3 contacts, 0.020 m deep)"
    )
    body = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert tuple(body) == RUN_KEYS + ("status",) + ESTIMATOR_RUN_KEYS + FAILSAFE_RUN_KEYS
    assert body["status"] == "goal_reached" and body["failsafes"] == 0 and body["landed_from_hold_m"] is None
    assert body["nees_samples"] == list(result.nees_samples) and body["ekf_resets"] == result.ekf_resets
    assert len(body["final_position_m"]) == 3 and body["hold_cycles"] == result.hold_cycles
    # the observer sees every cycle: the EKF before, this period's measurements (2 IMU, 1 camera), after
    assert [c.index for c in cycles] == list(range(len(cycles))) and len(cycles) > 100
    last = cycles[-1]
    assert len(last.measurements) == 3 and last.time_before_s < last.time_s == last.measurements[-1].time_s
    assert last.step.u.shape == (4,) and last.x_hat.shape == (17,) and last.P.shape == (17, 17)  # 13 + 4
    # NEES: at the end of every 30th cycle (t = 1, 2, ... s flown), against the truth at that instant
    take_off_s, once_a_second = cycles[0].time_before_s, cycles[29::30]
    assert len(result.nees_samples) == len(once_a_second) == len(cycles) // 30 > 5
    for k, (c, sample) in enumerate(zip(once_a_second, result.nees_samples, strict=True), start=1):
        truth = c.period.truth[-1]
        assert truth.time_s == pytest.approx(c.time_s, abs=1e-6)  # the wire's whole microseconds
        assert c.time_s == pytest.approx(take_off_s + k, abs=1e-6)
        e = c.x_hat[:6] - truth.state[:6]
        assert sample == pytest.approx(e @ np.linalg.inv(c.P[:6, :6]) @ e)
    assert result.nees_mean == pytest.approx(np.mean(result.nees_samples))


def test_a_flight_counts_its_ekf_resets(monkeypatch):
    """Whatever resets the EKF (here: from outside, on three camera periods in flight) is counted per
    flight."""
    from companion.flight.core import FlightCore

    receive, calls = FlightCore.receive, []

    def receive_and_reset(core, items):
        taken = receive(core, items)
        if core.phase.airborne:
            calls.append(None)
            if len(calls) in (20, 40, 60):
                core.ekf.reset("test")
        return taken

    monkeypatch.setattr(FlightCore, "receive", receive_and_reset)
    result = fly_in_process(load_example("3-window"), seed=0, config=InProcessConfig(max_time_s=3.0))
    assert result.ekf_resets == 3 and len(result.nees_samples) == 3


def test_the_controller_plans_for_the_noise_flown(monkeypatch):
    """``noise_scale`` (lqgo batch --noise-scale) replaces the mission's (1x) for the plan, as for
    the simulator and the EKF."""
    planned: list[float] = []

    class Spy(inprocess.LqgObstacleController):
        def __init__(self, mission, *args, **kwargs):
            planned.append(mission.noise_scale)
            super().__init__(mission, *args, **kwargs)

    monkeypatch.setattr(inprocess, "LqgObstacleController", Spy)
    mission = load_example("s-maze")
    config = InProcessConfig(max_time_s=0.5)
    assert fly_in_process(mission, seed=2, noise_scale=3.0, config=config).noise_scale == 3.0
    assert fly_in_process(mission, seed=2, config=config).noise_scale == 1.0
    assert planned == [3.0, 1.0] and mission.noise_scale == 1.0


@pytest.mark.slow
def test_a_path_through_a_wall_makes_the_vehicle_hold_not_crash():
    """Validation refuses such a mission; built directly, the controller must still never fly
    into the wall: no target beyond it is outside the LQG-Obstacle, so the vehicle stops at the
    last safe point before it and hovers there."""
    wall = Box([4.9, 0.0, 0.0], [5.1, 5.0, 3.0])  # floor to ceiling, wall to wall
    mission = Mission(
        version=1,
        vehicle=1,
        name="through-a-wall",
        world=World(obstacles=(wall,), robot_radius_m=0.25),
        path=np.array([[8.0, 2.5, 0.0], [8.0, 2.5, 1.0], [2.0, 2.5, 1.0]]),
        goal_tolerance_m=0.3,
        p_bar=0.03,
        noise_scale=1.0,
    )
    result = fly_in_process(mission, seed=3, noise_scale=1.0, config=InProcessConfig(max_time_s=15.0))
    assert result.collisions == 0 and not result.goal_reached and result.status is FlightStatus.TIMEOUT
    assert 5.1 + 0.25 < result.final_position_m[0] < 7.0  # went towards the wall, stopped before it
    assert result.min_clearance_m > 0.0


@pytest.mark.slow
def test_the_tool_commands_load_neither_zenoh_nor_fcl():
    """Lazy CLI: building the batch, bench and soak parsers imports no tool's I/O stack."""
    code = (
        "import argparse, sys\n"
        "from companion.cli import batch, bench, soak\n"
        "sub = argparse.ArgumentParser().add_subparsers()\n"
        "for module in (batch, bench, soak):\n"
        "    module.register(sub)\n"
        "heavy = ('zenoh', 'fcl', 'matplotlib', 'sim_vehicle.physics', 'sim_vehicle.server')\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
