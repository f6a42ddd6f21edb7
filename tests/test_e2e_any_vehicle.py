"""End to end (issue 26): the vehicle the companion meets, not its airframe file. The simulator and
the companion as separate processes, MAVLink 2 over UDP in lock-step, Zenoh; the companion with no
``--airframe`` (the paper's file) in each: a vehicle 30 % heavier than the file, one that starts
facing backwards, and one in a 2 m/s wind with light gusts (rotorpy's multirotor, whose drag the
file does not know). Each reaches the goal with no collision. The heavier vehicle's autopilot says
its hover thrust (MPC_THR_HOVER 0.65, where the file hovers at 0.5), which the companion takes as
its thrust scale; the disturbance's thrust scale is then left at 1 (the in-process tests fly the
same vehicle with nothing told: tests/test_disturbance.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.models.airframe import load_airframe
from companion.tools.harness import HarnessConfig, fly_end_to_end
from sim_vehicle.config import WindConfig

pytestmark = pytest.mark.slow


def _heavier_airframe(directory: Path) -> Path:
    """The paper's airframe file with 30 % more mass: the simulated vehicle's, never the companion's."""
    text = Path(load_airframe("paper").source).read_text()
    assert "mass_kg = 0.5 " in text
    path = directory / "heavier.toml"
    heavier = text.replace('name = "paper"', 'name = "heavier"').replace("mass_kg = 0.5 ", "mass_kg = 0.65 ")
    path.write_text(heavier)
    return path


FLIGHTS = {
    "heavier": lambda d: dict(sim_args=("--airframe", str(_heavier_airframe(d)))),
    "backwards": lambda d: dict(yaw_deg=180.0),
    "wind-2mps": lambda d: dict(physics="rotorpy", wind=WindConfig((0.0, 2.0, 0.0), "light")),
}


@pytest.mark.parametrize("flight", list(FLIGHTS))
def test_the_vehicle_it_meets_flies_to_the_goal_without_an_airframe_file(tmp_path, flight):
    config = HarnessConfig(out_dir=tmp_path, quiet=True, **FLIGHTS[flight](tmp_path))
    summary = fly_end_to_end("3-window", config)
    report = json.dumps({k: summary.get(k) for k in ("verdict_detail", "why_not_reached", "run_dir")})
    assert summary["goal_reached"] and summary["collisions"] == 0, report
    assert summary["true_distance_at_goal_m"] < 0.3 and summary["min_clearance_m"] > 0.0, report
    companion = json.loads((Path(summary["run_dir"]) / "companion-summary.json").read_text())
    model = companion["model"]
    assert model is not None and abs(model["thrust_scale"] - 1.0) < 0.1, model  # the autopilot told it
