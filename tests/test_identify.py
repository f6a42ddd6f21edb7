"""`lqgo airframe identify`: the paper model's constants fitted to recorded flights whose truth is known.

Tolerances, from flights of both missions over 6 seeds each: the drag and the thrust scale come
out within 2 % and 0.1 %, the rate constant within 4 %, the thrust constant within 17 % (its
67 ms lag is the least excited, seen through the accelerometer's noise). Asserted: k_v and k_w
within 10 %, k_phi within 25 %, max_thrust_n within 2 %; on the rotorpy backend, the drag within
20 % of its rotor drag at hover, 4 k_d omega_hover (issue 10).
"""

import math
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.cli import main
from companion.models import quadrotor as quad
from companion.models.airframe import load_airframe
from companion.tools import identify as ident
from companion.tools.harness import HarnessConfig, fly_end_to_end
from companion.tools.inprocess import PhysicsConfig, fly_in_process, mission_physics
from mission.examples import load_example
from sim_vehicle.config import WindConfig

TOLERANCE = {"k_v": 0.10, "k_w": 0.10, "k_phi": 0.25, "max_thrust_n": 0.02}
# A vehicle unlike the paper's, so a fit that stayed at the base's values would fail.
ODD_AIRFRAME = 'name = "odd"\n[params]\nk_v = 0.25\nk_w = 14.0\nk_phi = 10.0\nmax_thrust_n = 11.0\n'


def _assert_recovers(result: ident.Identification, truth: quad.QuadrotorParams) -> None:
    written = dict(result.written)
    for key, tolerance in TOLERANCE.items():
        assert written[key] == pytest.approx(getattr(truth, key), rel=tolerance), (key, written)
    assert all(fit.r2 > 0.9 and fit.samples > 200 for fit in result.fits), result.fits


def _recording(cycles, max_thrust_n: float) -> ident.Recording:
    """What a tlog of an in-process flight would hold: the periods' samples and each cycle's setpoint."""
    imu = [s for c in cycles for s in c.period.imu]
    truth = [s for c in cycles for s in c.period.truth]
    return ident.Recording(
        imu_s=np.array([s.time_s for s in imu]),
        accel_flu_mps2=np.array([s.accel_flu_mps2 for s in imu]),
        gyro_flu_radps=np.array([s.gyro_flu_radps for s in imu]),
        altitude_m=np.array([s.altitude_m for s in imu]),
        following=np.ones(len(imu), dtype=bool),
        camera_s=np.array([c.period.camera.time_s for c in cycles]),
        b=np.array([c.period.camera.b for c in cycles]),
        attitude_s=np.array([s.time_s for s in truth]),
        R_enu_flu=np.array([quad.rotation(s.state[quad.R]) for s in truth]),
        setpoint_s=np.array([c.time_before_s for c in cycles]),
        rates_flu_radps=np.array([c.step.u[:3] for c in cycles]),
        thrust_norm=np.array([c.step.u[3] / max_thrust_n for c in cycles]),
    )


@pytest.mark.slow
@pytest.mark.parametrize("wind", [(0.0, 0.0), (0.5, -0.3)])
def test_identifies_a_vehicle_unlike_its_base_from_an_in_process_flight(tmp_path, wind):
    path = tmp_path / "odd.toml"
    path.write_text(ODD_AIRFRAME)
    truth = load_airframe(path)
    mission = load_example("3-window")
    physics = PhysicsConfig(airframe=str(path), wind=WindConfig(mean_enu_mps=(*wind, 0.0)))
    cycles = []
    fly_in_process(mission, mission_physics(mission, physics), seed=1, observer=cycles.append)
    base = load_airframe("paper")
    result = ident.identify(_recording(cycles, truth.params.max_thrust_n), base)
    _assert_recovers(result, truth.params)
    assert result.notes == ()
    assert result.wind_en_mps == pytest.approx(wind, abs=0.1)  # drag acts on the airspeed: the wind is found
    airframe = ident.identified_airframe(result, base, "odd-identified", "a flight")
    assert airframe.params.mass_kg == base.params.mass_kg and airframe.rotorpy == base.rotorpy


def test_the_first_order_response_is_exact_over_held_steps():
    t = np.array([0.0, 0.1, 0.3, 0.35])
    u = np.array([1.0, 2.0, -1.0, 0.0])
    x = ident._first_order(u, 0.5, 4.0, t)
    expected = [0.5]
    for i in range(3):
        expected.append(u[i] + (expected[-1] - u[i]) * math.exp(-4.0 * (t[i + 1] - t[i])))
    assert np.allclose(x, expected)


def test_stretches_split_at_gaps_and_unusable_samples():
    t = np.concatenate([np.arange(30) / 60, 1.0 + np.arange(30) / 60])
    usable = np.ones(t.size, dtype=bool)
    usable[12] = False
    assert ident._stretches(t, usable) == [slice(0, 12), slice(13, 30), slice(30, 60)]


def test_a_file_without_a_flight_is_refused_with_the_reason(tmp_path):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    beat = mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(mav)
    tlog = tmp_path / "beats.tlog"
    tlog.write_bytes(b"".join(struct.pack(">Q", k) + beat for k in range(3)))
    with pytest.raises(ident.IdentifyError, match="too few imu, camera, attitude, setpoint messages"):
        ident.read_tlog(tlog)
    (tmp_path / "text.tlog").write_text("not MAVLink at all")
    with pytest.raises(ident.IdentifyError, match="not a tlog"):
        ident.read_tlog(tmp_path / "text.tlog")
    assert main(["airframe", "identify", str(tmp_path / "none.tlog")]) == 2


# ----- recorded flights: the processes, MAVLink 2 over UDP, the companion's tlog ------------------
@pytest.mark.slow
def test_identifies_the_paper_vehicle_from_the_tlog_of_lqgo_fly(three_window_flight, tmp_path, capsys):
    summary = three_window_flight.summary  # `lqgo fly 3-window`, shared (tests/conftest.py)
    assert (summary["physics"], summary["airframe"], summary["turbulence"]) == ("paper", "paper", "none")
    tlog = Path(summary["run_dir"]) / "flight.tlog"
    recording = ident.read_tlog(tlog)
    truth = load_airframe("paper").params
    _assert_recovers(ident.identify(recording, load_airframe("paper")), truth)
    odd = tmp_path / "odd.toml"
    odd.write_text(ODD_AIRFRAME)
    _assert_recovers(ident.identify(recording, load_airframe(odd)), truth)  # from a base far off
    out = tmp_path / "identified.toml"
    assert main(["airframe", "identify", str(tlog), "--out", str(out), "--base", str(odd)]) == 0
    printed = capsys.readouterr().out
    assert "k_phi" in printed and "R^2" in printed and f"written: {out}" in printed
    airframe = load_airframe(out)
    assert airframe.name == "identified" and airframe.params.k_v == pytest.approx(truth.k_v, rel=0.1)
    assert airframe.params.camera_position_m == truth.camera_position_m  # the base's, kept


@pytest.mark.slow
def test_identifies_the_drag_of_the_rotorpy_hummingbird_within_20_percent(tmp_path):
    pytest.importorskip("sim_vehicle.physics.rotorpy_backend", reason="the rotorpy backend is not there yet")
    from rotorpy.vehicles.hummingbird_params import quad_params

    config = HarnessConfig(out_dir=tmp_path, quiet=True, physics="rotorpy", airframe="hummingbird")
    summary = fly_end_to_end("3-window", config)
    assert (summary["physics"], summary["airframe"]) == ("rotorpy", "hummingbird")
    assert "physics rotorpy" in (Path(summary["run_dir"]) / "sim.log").read_text()
    result = ident.identify(
        ident.read_tlog(Path(summary["run_dir"]) / "flight.tlog"), load_airframe("hummingbird")
    )
    omega_hover = math.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    rotor_drag = 4 * quad_params["k_d"] * omega_hover  # N/(m/s), at hover
    assert result.drag.value("k_v") == pytest.approx(rotor_drag, rel=0.2)
    assert result.drag.r2 > 0.9 and result.rate.value("k_w") == pytest.approx(20.0, rel=0.2)
