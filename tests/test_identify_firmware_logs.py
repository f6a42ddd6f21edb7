"""`lqgo airframe identify` from the firmware's own logs (companion.tools.flight_logs): an ArduPilot
DataFlash log and a PX4 ULog of a simulated flight of a vehicle heavier than the default airframe
(the paper's 0.5 kg with its motors: 0.65 kg), written in each format's own layout and read back by
pymavlink's DFReader and pyulog. Identified with the default airframe as the base, the hover
thrust (the fraction of the thrust scale that holds the vehicle up: m g / max_thrust_n) comes out
within 3 % of the truth's, so the written airframe flies the heavy vehicle's hover."""

from __future__ import annotations

import pytest
from flight_log_writers import write_dataflash, write_ulog

from companion.cli import main as lqgo
from companion.models.airframe import load_airframe
from companion.tools import flight_logs
from companion.tools import identify as ident
from companion.tools.inprocess import PhysicsConfig, fly_in_process, mission_physics
from mission.examples import load_example

HEAVY = 'name = "heavy"\n[params]\nmass_kg = 0.65\n'  # the paper's motors (max_thrust_n 9.8)
HOVER_TOLERANCE = 0.03  # relative


@pytest.fixture(scope="module")
def heavy_flight(tmp_path_factory):
    folder = tmp_path_factory.mktemp("heavy")
    (folder / "heavy.toml").write_text(HEAVY)
    truth = load_airframe(folder / "heavy.toml")
    mission = load_example("3-window")
    cycles: list = []
    physics = PhysicsConfig(airframe=str(folder / "heavy.toml"))
    result = fly_in_process(mission, mission_physics(mission, physics), seed=2, observer=cycles.append)
    assert result.goal_reached, result
    return folder, truth, cycles


def _hover(params) -> float:
    return params.mass_kg * params.gravity_mps2 / params.max_thrust_n


@pytest.mark.slow
@pytest.mark.parametrize("kind, write", [("bin", write_dataflash), ("ulg", write_ulog)])
def test_the_heavy_vehicles_hover_thrust_is_identified_from_the_firmwares_log(heavy_flight, kind, write):
    folder, truth, cycles = heavy_flight
    path = folder / f"flight.{kind}"
    write(path, cycles, truth.params.max_thrust_n)
    base = load_airframe("paper")  # the default airframe: 0.5 kg, hover 0.5
    result = ident.identify(flight_logs.read_log(path), base)
    identified = ident.identified_airframe(result, base, "identified", str(path)).params
    assert _hover(truth.params) == pytest.approx(0.65, rel=1e-6) and _hover(base.params) == pytest.approx(0.5)
    assert _hover(identified) == pytest.approx(_hover(truth.params), rel=HOVER_TOLERANCE)
    assert result.thrust.r2 > 0.9 and result.rate.value("k_w") == pytest.approx(truth.params.k_w, rel=0.15)
    # the dynamics hold k_v / m, not k_v: with the base's mass standing in, k_v scales with it
    k_v_per_kg = result.drag.value("k_v") / base.params.mass_kg
    assert k_v_per_kg == pytest.approx(truth.params.k_v / truth.params.mass_kg, rel=0.15)


@pytest.mark.slow
def test_lqgo_airframe_identify_writes_an_airframe_from_a_dataflash_log(heavy_flight, capsys):
    folder, truth, cycles = heavy_flight
    path = folder / "00000001.BIN"
    write_dataflash(path, cycles, truth.params.max_thrust_n)
    out = folder / "from-bin.toml"
    assert lqgo(["airframe", "identify", str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "max_thrust_n" in printed and f"written: {out}" in printed
    assert _hover(load_airframe(out).params) == pytest.approx(0.65, rel=HOVER_TOLERANCE)


def test_a_log_of_another_kind_or_a_broken_one_is_refused_with_the_reason(tmp_path, capsys):
    (tmp_path / "flight.csv").write_text("t,x\n")
    (tmp_path / "broken.ulg").write_bytes(b"ULog\x01\x12\x35\x01" + bytes(3))
    assert lqgo(["airframe", "identify", str(tmp_path / "flight.csv")]) == 2
    assert (
        "not a tlog (.tlog), an ArduPilot DataFlash log (.bin) or a PX4 ULog (.ulg)"
        in capsys.readouterr().err
    )
    assert lqgo(["airframe", "identify", str(tmp_path / "broken.ulg")]) == 2
    assert "broken.ulg" in capsys.readouterr().err
