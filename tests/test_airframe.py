"""Airframe files (companion.models.airframe) and the --airframe, --physics, --wind and
--turbulence flags of lqgo sim, companion, fly and batch."""

import tomllib
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from companion.cli import build_parser, main
from companion.models.airframe import (
    DEFAULT_AIRFRAME,
    PARAM_KEYS,
    PARAM_NOTES,
    Airframe,
    AirframeError,
    RotorpyVehicle,
    airframe_toml,
    load_airframe,
    parse_airframe,
    shipped_airframes,
)
from companion.models.quadrotor import QuadrotorParams
from sim_vehicle.config import PhysicsConfig, WindConfig

ROOT = Path(__file__).resolve().parents[1]


def _same_params(a: QuadrotorParams, b: QuadrotorParams) -> None:
    for f in fields(QuadrotorParams):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert type(x) is type(y) and np.array_equal(np.asarray(x), np.asarray(y)), f.name


def _write(tmp_path: Path, text: str, name: str = "vehicle.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_the_paper_airframe_is_exactly_the_default_params():
    airframe = load_airframe("paper")
    _same_params(airframe.params, QuadrotorParams())
    assert airframe.name == "paper" and airframe.rotorpy is None
    assert load_airframe().name == DEFAULT_AIRFRAME == PhysicsConfig().airframe == "paper"


def test_the_hummingbird_airframe_describes_rotorpys_vehicle():
    airframe = load_airframe("hummingbird")
    params = airframe.params
    assert (params.mass_kg, params.gravity_mps2, params.k_w, params.max_thrust_n) == (0.5, 9.81, 20.0, 9.8)
    omega_hover = np.sqrt(0.5 * 9.81 / (4 * 5.57e-6))  # rotorpy's hummingbird_params: mass, k_eta
    assert params.k_v == pytest.approx(4 * 1.19e-4 * omega_hover, rel=2e-3)  # 4 k_d omega_hover
    assert params.k_phi * (1 / 60) <= 2.0  # the EKF's 1/60 s sub-step integrates it (docs/airframes.md)
    assert params.robot_radius_m == pytest.approx(0.17 + 0.10)  # arm + rotor radius
    assert airframe.rotorpy == RotorpyVehicle("hummingbird", (("k_w", 20.0), ("mass", 0.5)))
    assert airframe.rotorpy.module == "rotorpy.vehicles.hummingbird_params"


def test_the_rotorpy_section_overrides_rotorpys_dict_and_refuses_unknown_keys():
    base = {"mass": 0.5, "k_w": 1, "rotor_pos": {"r1": np.zeros(3)}}
    vehicle = RotorpyVehicle("hummingbird", (("k_w", 20.0),))
    quad_params = vehicle.quad_params(base)
    assert (quad_params["mass"], quad_params["k_w"], base["k_w"]) == (0.5, 20.0, 1)
    assert quad_params["rotor_pos"]["r1"] is not base["rotor_pos"]["r1"]  # a deep copy
    with pytest.raises(AirframeError, match="k_x: not a key of rotorpy.vehicles.hummingbird_params"):
        RotorpyVehicle("hummingbird", (("k_x", 1.0),)).quad_params(base)


def test_every_params_key_is_documented_for_the_files_written():
    assert tuple(PARAM_NOTES) == PARAM_KEYS == tuple(f.name for f in fields(QuadrotorParams))
    docs = (ROOT / "docs" / "airframes.md").read_text()
    assert all(f"| `{key}` |" in docs for key in PARAM_KEYS)


def test_the_shipped_airframes_are_package_data():
    assert shipped_airframes() == ("hummingbird", "paper")
    package_data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "models/airframes/*.toml" in package_data["companion"]


def test_a_file_gives_some_keys_and_keeps_the_paper_values_for_the_rest(tmp_path):
    path = _write(
        tmp_path, "[params]\nmass_kg = 0.8\nk_v = 0.3\ncamera_position_m = [1, 2, 5]\n", "quad-x.toml"
    )
    airframe = load_airframe(str(path))
    params = airframe.params
    assert (params.mass_kg, params.k_v, params.camera_position_m) == (0.8, 0.3, (1.0, 2.0, 5.0))
    assert isinstance(params.mass_kg, float) and params.k_w == QuadrotorParams().k_w
    assert airframe.name == "quad-x" and airframe.source == str(path)  # named after its file


def test_every_problem_is_listed(tmp_path):
    text = """name = 3
colour = "red"
estimate_wind = "yes"
[params]
mass = 0.5
k_v = "fast"
k_w = -1
k_phi = true
camera_position_m = [1, 2]
sensor_std = [0.1]
[rotorpy]
vehicle = "hummingbird"
k_w = "stiff"
"""
    with pytest.raises(AirframeError) as caught:
        load_airframe(_write(tmp_path, text))
    assert caught.value.problems == [
        "colour: unknown key (known: name, description, estimate_wind, params, rotorpy)",
        "name: expected a string, got a number (3)",
        "estimate_wind: must be true or false, got 'yes'",
        "params.mass: unknown key (did you mean mass_kg?)",
        "params.k_v: expected a number, got a string ('fast')",
        "params.k_w: -1 is out of range (expected > 0)",
        "params.k_phi: expected a number, got a boolean (True)",
        "params.camera_position_m: expected an array of 3 numbers, got an array ([1, 2])",
        "params.sensor_std: expected an array of 13 numbers, got an array ([0.1])",
        "rotorpy.k_w: expected a number replacing rotorpy's value, got a string ('stiff')",
    ]
    assert "10 problem(s)" in str(caught.value)


def test_a_vehicle_that_cannot_hover_is_refused(tmp_path):
    with pytest.raises(AirframeError, match="max_thrust_n: 4 N cannot lift the vehicle .* 4.9 N"):
        load_airframe(_write(tmp_path, "[params]\nmax_thrust_n = 4.0\n"))


def test_a_missing_file_and_bad_toml_say_what_is_wrong(tmp_path):
    with pytest.raises(
        AirframeError, match=r"cannot read nope\.toml: .*shipped airframe: hummingbird, paper"
    ):
        load_airframe("nope.toml")
    with pytest.raises(AirframeError, match="not valid TOML: .*line 1"):
        load_airframe(_write(tmp_path, "mass_kg = = 1\n"))


def test_written_files_load_back_the_same(tmp_path):
    for name in shipped_airframes():
        airframe = load_airframe(name)
        path = _write(tmp_path, airframe_toml(airframe, header=["a header"]), f"{name}.toml")
        again = load_airframe(path)
        _same_params(again.params, airframe.params)
        assert (again.name, again.description, again.rotorpy, again.estimate_wind) == (
            name,
            airframe.description,
            airframe.rotorpy,
            airframe.estimate_wind,
        )
        assert path.read_text().startswith("# a header\n")


def test_the_vehicle_is_the_larger_of_the_world_and_the_airframe():
    airframe = Airframe("big", "", QuadrotorParams(robot_radius_m=0.3))
    assert airframe.vehicle_radius_m(0.25) == 0.3 and airframe.vehicle_radius_m(0.4) == 0.4


def test_parse_airframe_names_the_source_in_its_error():
    with pytest.raises(AirframeError, match="airframe here.toml: 1 problem"):
        parse_airframe({"params": []}, Path("here.toml"))


# ----- the flags -----------------------------------------------------------------------------------
def test_lqgo_sim_flies_the_airframe_and_its_radius():
    from sim_vehicle.cli import build_server

    args = build_parser().parse_args(
        ["sim", "--port", "0", "--airframe", "hummingbird", "--wind", "1", "0", "0"]
    )
    server = build_server(args)
    try:
        assert server.sim.params.k_v == load_airframe("hummingbird").params.k_v
        assert server.sim.world.robot_radius_m == server.sim.params.robot_radius_m == 0.27
        assert server.sim.config.airframe == "hummingbird"
        assert server.sim.config.wind == WindConfig(mean_enu_mps=(1.0, 0.0, 0.0))
    finally:
        server.close()


def test_lqgo_sim_and_companion_refuse_a_bad_airframe(tmp_path, capsys):
    path = _write(tmp_path, "[params]\nk_w = 0\n")
    assert main(["sim", "--port", "0", "--airframe", str(path)]) == 2
    assert main(["companion", "--vehicle-port", "9", "--world-from-mission", "--airframe", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("params.k_w: 0 is out of range (expected > 0)") == 2 and "Traceback" not in err


def test_lqgo_fly_passes_physics_airframe_and_wind_to_the_harness(monkeypatch, capsys):
    from companion.tools import harness

    flown = []

    def fake_fly(name_or_file, config):
        flown.append(config)
        return {"mission": name_or_file, "goal_reached": True, "collisions": 0, "verdict": "SUCCESS"}

    monkeypatch.setattr(harness, "fly_end_to_end", fake_fly)
    given = [
        "--physics",
        "rotorpy",
        "--airframe",
        "hummingbird",
        "--wind",
        "1",
        "-0.5",
        "0",
        "--turbulence",
        "light",
    ]
    assert main(["fly", "3-window", "--json", *given]) == 0
    assert flown[0] == harness.HarnessConfig(
        quiet=True,
        physics="rotorpy",
        airframe="hummingbird",
        wind=WindConfig(mean_enu_mps=(1.0, -0.5, 0.0), turbulence="light"),
    )


def test_lqgo_fly_refuses_a_bad_airframe_before_starting_anything(tmp_path, capsys):
    assert main(["fly", "3-window", "--airframe", str(tmp_path / "none.toml"), "--out", str(tmp_path)]) == 2
    assert "lqgo fly: airframe" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # no run folder, no process


@pytest.mark.slow
def test_lqgo_batch_flies_the_airframe_and_states_the_conditions(capsys):
    import json

    assert (
        main(["batch", "3-window", "--runs", "1", "--workers", "1", "--airframe", "hummingbird", "--json"])
        == 0
    )
    stats = json.loads(capsys.readouterr().out)
    assert stats["success_rate"] == 1.0 and stats["collision_rate"] == 0.0
    conditions = {k: stats[k] for k in ("physics", "airframe", "wind_enu_mps", "turbulence")}
    assert conditions == {
        "physics": "paper",
        "airframe": "hummingbird",
        "wind_enu_mps": [0.0, 0.0, 0.0],
        "turbulence": "none",
    }
    assert stats["min_clearance_m"]["min"] > 0.0  # measured from the hummingbird's 0.27 m sphere


def test_in_process_flights_plan_and_check_with_the_airframes_radius():
    from companion.tools.inprocess import params_for
    from mission.examples import load_example

    mission = load_example("3-window")
    assert params_for(mission).robot_radius_m == 0.25
    params = params_for(mission, load_airframe("hummingbird"))
    assert (params.robot_radius_m, params.k_v, params.gravity_mps2) == (0.27, 0.223, 9.81)


def test_lqgo_airframe_show_prints_a_file_that_loads(tmp_path, capsys):
    assert main(["airframe", "show", "hummingbird"]) == 0
    path = _write(tmp_path, capsys.readouterr().out, "hummingbird.toml")
    _same_params(load_airframe(path).params, load_airframe("hummingbird").params)
    assert main(["airframe", "show", str(tmp_path / "none.toml")]) == 2
