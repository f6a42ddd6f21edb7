"""The simulated vehicle off its airframe file (issue 26): --mass-scale, --drag-scale, --rate-scale on
both backends, the companion flying the file (sim_vehicle/airframe_scales.py)."""

from __future__ import annotations

import pytest

from companion.cli import build_parser
from companion.models.quadrotor import QuadrotorParams
from companion.tools.campaign import campaign_from
from companion.tools.inprocess import InProcessVehicle, mission_physics
from mission.examples import load_example
from sim_vehicle.config import AirframeScales, PhysicsConfig
from sim_vehicle.physics import make_physics

SCALES = AirframeScales(mass_scale=1.3, drag_scale=3.0, rate_scale=0.5)


def test_the_paper_backend_flies_the_scaled_vehicle():
    params = QuadrotorParams()
    sim = make_physics(params, load_example("3-window").world, PhysicsConfig(airframe_scales=SCALES))
    assert (sim.params.mass_kg, sim.params.k_v, sim.params.k_w) == pytest.approx((0.65, 0.45, 10.0))
    assert sim.params.max_thrust_n == params.max_thrust_n  # the file's motors


def test_the_rotorpy_backend_flies_the_scaled_vehicle():
    pytest.importorskip("rotorpy")
    from sim_vehicle.physics.rotorpy_backend import default_vehicle

    params = QuadrotorParams()
    base = default_vehicle(params)
    config = PhysicsConfig(backend="rotorpy", airframe_scales=SCALES)
    sim = make_physics(params, load_example("3-window").world, config)
    for key, factor in (("mass", 1.3), ("Ixx", 1.3), ("c_Dx", 3.0), ("k_d", 3.0), ("k_z", 3.0), ("k_w", 0.5)):
        assert sim.vehicle[key] == pytest.approx(base[key] * factor), key
    assert sim.mass_kg == pytest.approx(0.65)


def test_the_companion_flies_the_file_not_the_simulated_vehicle():
    mission = load_example("3-window")
    flight = InProcessVehicle(mission, mission_physics(mission, PhysicsConfig(airframe_scales=SCALES)))
    assert flight.sim.params.mass_kg == pytest.approx(0.65)
    assert flight.core.params.mass_kg == 0.5 and flight.core.ekf.params.mass_kg == 0.5


def test_the_flags_and_the_campaign_axes():
    args = build_parser().parse_args(["batch", "3-window", "--mass-scale", "1.3", "--drag-scale", "3"])
    assert (args.mass_scale, args.drag_scale, args.rate_scale) == (1.3, 3.0, 1.0)
    with pytest.raises(ValueError, match="mass_scale"):
        AirframeScales(mass_scale=0.0)
    axes = {"mass_scales": [0.8, 1.3], "yaws_deg": [0, 180], "distinct_seeds": True}
    campaign = campaign_from({"missions": ["3-window"], "noise_scales": [1], "seeds": 2, **axes})
    flights = campaign.flights()
    assert len(flights) == 8 and len({f.seed for f in flights}) == 8
    assert {(f.mass_scale, f.yaw_deg) for f in flights} == {(m, y) for m in (0.8, 1.3) for y in (0.0, 180.0)}
