"""`lqgo fly MISSION --firmware`: the real ArduCopter SITL firmware in front of rotorpy's physics,
end to end, the companion on the camera estimate and on the firmware's own MAVLink port.

Without the firmware: the companion's start calibrates the earth's field where the magnetometer
measures another than its model's (ArduPilot's HIGHRES_IMU sends micro-gauss, its world magnetic
model's field) and leaves it where it agrees; the harness builds `lqgo sim --firmware` and the
companion's argv for it; `lqgo fly` refuses what the firmware cannot fly; `lqgo batch --firmware`
flies `lqgo fly`'s flight seed after seed, writing `lqgo batch`'s statistics plus `firmware`.

With it (``LQGO_ARDUCOPTER``, as tests/sitl.py finds it; skipped without), 3-Window and S-Maze to
the goal with no contact on the airframe `lqgo fly --firmware` flies (the companion's fit of the
Hummingbird the firmware flies), the firmware's version in the summary. Each flight costs about
50 s of wall time on 2 cores: the firmware allows arming ~23 s of physics after boot (its EKF and
pre-arm checks), holds its motors 2.6 s more (ArduCopter's arming delay and spool-up), the flight
takes 10-18 s, and the physics runs at about 0.8 of real time beside the companion.
"""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2
from sitl import arducopter_binary
from test_batch import STATISTICS_KEYS

from companion.cli import build_parser, main
from companion.cli.flights import FIRMWARE_AIRFRAME, harness_config
from companion.flight.actions import Event
from companion.flight.config import FlightConfig
from companion.flight.core import FlightCore
from companion.mavlink.autopilots import dialect_for
from companion.mavlink.measurements import (
    AttitudeReport,
    CameraMeasurement,
    ImuMeasurement,
    Streams,
    VehicleStatus,
)
from companion.models import quadrotor as quad
from companion.models import wind as air
from companion.tools import harness as harness_module
from companion.tools.harness import FlightHarness, HarnessConfig, HarnessError, fly_end_to_end
from mission.examples import resolve_mission

MICRO_GAUSS = 1e6  # ArduPilot 4.6's HIGHRES_IMU field: compass.get_field() (milligauss) * 1000


def _streams(mag_flu: np.ndarray, yaw_rad: float = 0.0) -> Streams:
    """A vehicle resting level at (9.2, 2.5) facing ``yaw_rad``, its magnetometer reading ``mag_flu``."""
    params = quad.QuadrotorParams()
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    status = VehicleStatus(True, "STABILIZE", dialect_for(mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA), 0, 0, 3, 0.0)
    depth = params.camera[2]
    b = (np.array([9.2, 2.5]) - params.camera[:2]) / depth
    rho = math.asin(params.ball_radius_m / np.linalg.norm(np.array([9.2, 2.5, 0.0]) - params.camera))
    imu = ImuMeasurement(10_000_000, np.array([0.0, 0.0, 9.81]), mag_flu, np.zeros(3), 0.0)
    return Streams(status, AttitudeReport(10_000, R, np.zeros(3)), imu, CameraMeasurement(10_000_000, b, rho))


def _events(core: FlightCore) -> list[Event]:
    return [a for a in core.take_actions() if isinstance(a, Event)]


def test_a_field_in_other_units_and_another_direction_is_calibrated_at_the_first_fix():
    """The field at ArduPilot's default home in Australia (12.8 deg east, 65.8 deg up, 0.58 G; the
    model's points 66 deg down) in micro-gauss, read facing 30 deg: the world's field becomes it,
    the magnetometer's sigma scales with it."""
    params = quad.QuadrotorParams()
    dec, inc, total = math.radians(12.8), math.radians(-65.8), 0.58  # inclination: positive down
    field_enu = total * np.array(
        [math.cos(inc) * math.sin(dec), math.cos(inc) * math.cos(dec), -math.sin(inc)]
    )
    yaw = math.radians(30.0)
    c, s = math.cos(yaw), math.sin(yaw)
    body = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]) @ field_enu  # R^T: world to body
    core = FlightCore(FlightConfig(), params)
    core.start(_streams(body * MICRO_GAUSS, yaw))
    np.testing.assert_allclose(core.params.k_d, field_enu * MICRO_GAUSS, rtol=1e-9)
    scale = total * MICRO_GAUSS / np.linalg.norm(params.k_d)
    np.testing.assert_allclose(core.params.sensor_std[quad.Z_D], params.sensor_std[quad.Z_D] * scale)
    np.testing.assert_array_equal(core.params.sensor_std[quad.Z_G], params.sensor_std[quad.Z_G])
    assert core.ekf.params is core.params
    (event,) = [e for e in _events(core) if e.name == "field_calibrated"]
    assert event.fields["declination_deg"] == pytest.approx(12.8, abs=0.01)
    assert event.fields["inclination_deg"] == pytest.approx(-65.8, abs=0.01)
    # the EKF expects what the magnetometer read at the start, heading and all
    expected = air.observe(core.ekf.x, core.params)[quad.Z_D]
    np.testing.assert_allclose(expected, body * MICRO_GAUSS, rtol=1e-6)


def test_the_models_field_stands_where_the_magnetometer_agrees_with_it():
    """The project's simulator: the model's own field, with the magnetometer's noise (1x, 2 sigma on
    each axis): nothing calibrated, no event; the params the core was given."""
    params = quad.QuadrotorParams()
    noisy = params.k_d + 2.0 * params.sensor_std[quad.Z_D]
    core = FlightCore(FlightConfig(), params)
    core.start(_streams(noisy))
    assert core.params is params
    assert not [e for e in _events(core) if e.name == "field_calibrated"]


@pytest.fixture
def fake_firmware(tmp_path: Path) -> Path:
    """An executable file named as a firmware, with a copter.parm beside it (argv only: never run)."""
    binary = tmp_path / "fw" / "arducopter"
    binary.parent.mkdir()
    binary.write_text("#!/bin/sh\nexit 1\n")
    binary.chmod(binary.stat().st_mode | stat.S_IXUSR)
    (binary.parent / "copter.parm").write_text("FRAME_CLASS 1\n")
    return binary


def test_the_harness_builds_the_firmware_flight(tmp_path: Path, fake_firmware: Path):
    mission, data = resolve_mission("3-window")
    config = HarnessConfig(out_dir=tmp_path, firmware=str(fake_firmware), seed=4, estimate="autopilot")
    harness = FlightHarness(mission, {**data, "noise_scale": 1.0}, config)
    flown = harness.config
    assert (flown.physics, flown.autopilot, flown.lockstep) == ("rotorpy", "ardupilot", True)
    assert harness.run_dir.name == "3-window-noise1-seed4-firmware-autopilot"
    harness._prepare_firmware()
    harness.endpoint = "tcp/127.0.0.1:7447"  # the Zenoh endpoint entering the harness picks
    port = 5760 + 10 * harness.firmware_instance
    sim = harness.sim_command(tmp_path / "mission.json", 14600)
    assert sim[sim.index("--firmware") + 1] == str(fake_firmware.resolve())
    assert sim[sim.index("--firmware-params") + 1] == str((fake_firmware.parent / "copter.parm").resolve())
    assert sim[sim.index("--instance") + 1] == str(harness.firmware_instance)
    assert sim[sim.index("--port") + 1] == "14600" and sim[
        sim.index("--start") + 1 : sim.index("--start") + 3
    ] == [
        "9.2",
        "2.5",
    ]
    assert not {"--physics", "--autopilot", "--lockstep", "--estimate-bias"} & set(sim)
    companion = harness.companion_command(tmp_path / "mission.json", 14600)
    assert companion[companion.index("--vehicle") + 1] == f"tcp:127.0.0.1:{port}"
    assert companion[companion.index("--autopilot") + 1] == "ardupilot"
    # on its own estimate, from where it booted: its EKF's origin is the mission's start
    origin = companion.index("--origin")
    assert companion[origin + 1 : origin + 4] == ["9.2", "2.5", "0"]
    assert "--vehicle-port" not in companion


def test_lqgo_fly_firmware_takes_the_companions_fit_of_the_vehicle_the_firmware_flies():
    """`lqgo fly --firmware` flies the hummingbird airframe unless --airframe says otherwise; without
    --firmware the default stays the paper's."""
    parse = build_parser().parse_args
    assert harness_config(parse(["fly", "3-window", "--firmware"])).airframe == FIRMWARE_AIRFRAME
    assert harness_config(parse(["fly", "3-window", "--firmware", "--airframe", "paper"])).airframe == "paper"
    assert harness_config(parse(["fly", "3-window"])).airframe == "paper"
    assert harness_config(parse(["fly", "3-window"])).firmware is None


def test_the_firmware_flies_without_lqgos_signing(tmp_path: Path, fake_firmware: Path):
    key = tmp_path / "key"
    key.write_text("ab" * 32)
    os.chmod(key, 0o600)
    with pytest.raises(HarnessError, match="signs by its own parameters"):
        fly_end_to_end(
            "3-window", HarnessConfig(out_dir=tmp_path, firmware=str(fake_firmware), signing_key=key)
        )


def test_lqgo_fly_refuses_what_the_firmware_cannot_fly(tmp_path: Path, capsys):
    assert main(["fly", "swap-4", "--firmware", "--out", str(tmp_path)]) == 2
    assert "--firmware flies one vehicle" in capsys.readouterr().err
    missing = tmp_path / "no-such-arducopter"
    assert main(["fly", "3-window", "--firmware", str(missing), "--out", str(tmp_path)]) == 2
    assert f"{missing}: not an executable file" in capsys.readouterr().err


def _flown(config: HarnessConfig, clearance_m: float) -> dict[str, object]:
    """The keys of `lqgo fly`'s summary a batch reads, for a flight of ``config``'s seed."""
    collided = clearance_m < 0
    return {
        "verdict": "COLLIDED" if collided else "SUCCESS",
        "verdict_detail": "COLLIDED (1 contact)" if collided else "SUCCESS",
        "mission": "s-maze",
        "noise_scale": 1.0,
        "seed": config.seed,
        "goal_reached": True,
        "collisions": int(collided),
        "min_clearance_m": clearance_m,
        "time_to_goal_s": 10.0 + config.seed,
        "ekf_resets": 2 * config.seed,
        "cycle_ms_median": 4.0,
        "cycle_ms_p99": 9.0 + config.seed,
        "wall_time_s": 40.0,
        "firmware": "ArduCopter V4.6.2",
    }


def test_lqgo_batch_firmware_flies_lqgo_flys_flight_seed_after_seed(
    tmp_path: Path, fake_firmware: Path, monkeypatch, capsys
):
    """`lqgo batch --firmware`: one `lqgo fly --firmware` flight per seed, in seed order, each line as it
    ends; the statistics are `lqgo batch`'s keys plus `firmware`, saturation and NEES null."""
    flown: list[HarnessConfig] = []
    clearances = {7: 0.31, 8: -0.02, 9: 0.36}

    def fly(mission: str, config: HarnessConfig) -> dict[str, object]:
        assert mission == "s-maze"
        flown.append(config)
        return _flown(config, clearances[config.seed])

    monkeypatch.setattr(harness_module, "fly_end_to_end", fly)
    argv = ["batch", "s-maze", "--firmware", str(fake_firmware), "--runs", "3", "--seed", "7"]
    assert main([*argv, "--out", str(tmp_path), "--wind", "0", "1", "0", "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert [c.seed for c in flown] == [7, 8, 9]
    first = flown[0]
    assert (first.firmware, first.airframe, first.out_dir, first.wind.mean_enu_mps) == (
        str(fake_firmware),
        FIRMWARE_AIRFRAME,
        tmp_path,
        (0.0, 1.0, 0.0),
    )
    assert first.quiet and not first.record and first.timeout_s >= 600.0
    assert tuple(stats) == (*STATISTICS_KEYS, "firmware")
    assert stats["firmware"] == "ArduCopter V4.6.2" and (stats["runs"], stats["first_seed"]) == (3, 7)
    assert stats["verdicts"] == {"SUCCESS": 2, "COLLIDED": 1, "FAILSAFE": 0, "GOAL_NOT_REACHED": 0}
    assert stats["success_rate"] == pytest.approx(2 / 3) and stats["collisions_total"] == 1
    assert stats["min_clearance_m"]["min"] == -0.02 and stats["min_clearance_m"]["median"] == 0.31
    assert stats["ekf_resets_per_flight"] == {"mean": 16.0, "max": 18}
    assert (stats["time_to_goal_s_median"], stats["cycle_ms_p99_max"]) == (18.0, 18.0)
    assert (stats["physics"], stats["airframe"], stats["wind_enu_mps"]) == (
        "rotorpy",
        "hummingbird",
        [0, 1, 0],
    )
    assert stats["saturated_fraction"] is None and stats["nees"] is None and stats["workers"] == 1
    # without --json: each seed's line, then the statistics
    flown.clear()
    assert main([*argv, "--runs", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("seed    7: SUCCESS") and "clearance" in lines[0] and "wall 40 s" in lines[0]
    assert "firmware: ArduCopter V4.6.2" in lines and any("NEES: not measured" in line for line in lines)


@pytest.mark.parametrize(
    "flags, said",
    [
        (["--workers", "2"], "--workers"),
        (["--paper"], "--paper"),
        (["--mass-scale", "1.3"], "--mass-scale"),
    ],
)
def test_lqgo_batch_firmware_refuses_what_it_cannot_fly(fake_firmware: Path, capsys, flags, said):
    assert main(["batch", "s-maze", "--firmware", str(fake_firmware), *flags]) == 2
    assert said in capsys.readouterr().out
    assert main(["batch", "swap-4", "--firmware", str(fake_firmware)]) == 2
    assert "swap-4" in capsys.readouterr().out


# S-Maze: 32-38 cm of clearance in the loop; 3-Window 6.8-15.6 cm (docs/results.md, "The real firmware
# in the loop"), on the firmware's lock-step clock but the companion's wall clock: a seed does not fix
# the flight
@pytest.mark.slow
@pytest.mark.parametrize("mission", ["s-maze", "3-window"])
def test_the_real_firmware_flies_the_mission_to_the_goal(tmp_path: Path, mission: str):
    binary, _ = arducopter_binary()  # skips, saying what it needs, without the firmware
    # the timeout is a give-up: a loaded machine ran the firmware lock-step at 0.16x real time
    config = HarnessConfig(
        out_dir=tmp_path, quiet=True, firmware=str(binary), airframe=FIRMWARE_AIRFRAME, timeout_s=900.0
    )
    summary = fly_end_to_end(mission, config)
    run_dir = Path(summary["run_dir"])
    report = "\n".join(
        [json.dumps(summary, indent=1)]
        + [
            f"--- {name}:\n" + (run_dir / name).read_text(errors="replace")[-3000:]
            for name in ("companion.log", "sim.log")
        ]
    )
    assert (summary["verdict"], summary["collisions"]) == ("SUCCESS", 0), report
    assert summary["goal_reached"] and summary["true_distance_at_goal_m"] < 0.3, report
    assert summary["firmware"].startswith("ArduCopter V"), report
    assert (summary["physics"], summary["autopilot"], summary["estimate"]) == (
        "rotorpy",
        "ardupilot",
        "camera",
    )
    assert json.loads((run_dir / "summary.json").read_text())["firmware"] == summary["firmware"]
    log = (run_dir / "companion.log").read_text()
    assert "field_calibrated" in log and "armed" in log, report
