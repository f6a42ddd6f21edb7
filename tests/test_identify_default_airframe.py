"""A vehicle heavier than the default airframe (0.6 kg on the paper's motors: hover thrust 0.6 of
the thrust scale, not 0.5), flown by the companion with the default airframe (it is not told),
end to end (the daemon, the simulator, real UDP and Zenoh, the companion's tlog); `lqgo airframe
identify` on that tlog writes an airframe with the vehicle's dynamics: its hover thrust within 3 %
and its drag per kilogram (the model's k_v / m; the mass itself is not identifiable) within 10 %,
where the default airframe's is 20 % off; the companion flies the vehicle with it to the goal."""

from __future__ import annotations

import json

import pytest
from daemon_flight import fly, sim_server

from companion.cli import main as lqgo
from companion.models.airframe import load_airframe
from mission.examples import resolve_mission

pytestmark = pytest.mark.slow
MISSION, DATA = resolve_mission("3-window")
HEAVY = 'name = "heavy"\n[params]\nmass_kg = 0.6\n'  # the paper's k_v 0.15 and max_thrust_n 9.8


def _hover(params) -> float:
    return params.mass_kg * params.gravity_mps2 / params.max_thrust_n


def test_a_flight_flown_with_the_default_airframe_identifies_the_vehicles_dynamics(tmp_path):
    (tmp_path / "heavy.toml").write_text(HEAVY)
    truth, default = load_airframe(tmp_path / "heavy.toml").params, load_airframe("paper").params
    world = tmp_path / "mission.json"
    world.write_text(json.dumps(DATA))
    tlog = tmp_path / "default.tlog"
    heavy = ("--airframe", str(tmp_path / "heavy.toml"))
    first, second = tmp_path / "default", tmp_path / "identified"
    first.mkdir(), second.mkdir()
    fly(sim_server(world, MISSION, *heavy), MISSION, DATA, first, "--tlog", str(tlog))  # --airframe paper
    out = tmp_path / "identified.toml"
    assert lqgo(["airframe", "identify", str(tlog), "--out", str(out)]) == 0
    identified = load_airframe(out).params
    assert _hover(truth) == pytest.approx(0.6) and _hover(default) == pytest.approx(0.5)
    assert _hover(identified) == pytest.approx(_hover(truth), rel=0.03)
    per_kg = truth.k_v / truth.mass_kg
    assert identified.k_v / identified.mass_kg == pytest.approx(per_kg, rel=0.10)
    assert default.k_v / default.mass_kg != pytest.approx(per_kg, rel=0.15)  # what it replaced
    flown = fly(sim_server(world, MISSION, *heavy), MISSION, DATA, second, "--airframe", str(out))
    summary, events, collisions = flown
    assert summary["goal_reached"] and collisions == 0, [e.get("event") for e in events]
