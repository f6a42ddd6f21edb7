"""End to end: the simulator and the companion as separate processes, real MAVLink 2 over UDP,
real Zenoh sessions, missions uploaded as a user would. The simulator runs in lock-step except
in the one real-time flight."""

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from strict_json import strict_files, strict_loads

from companion.cli import main
from companion.cli.companion import EXIT_CANNOT_START
from companion.tools.fleet_harness import fly_fleet_end_to_end
from companion.tools.harness import FlightHarness, HarnessConfig, fly_end_to_end, read_json
from companion.tools.launch import CompanionArgs, SimArgs
from companion.tools.processes import start_saying_port
from mission.examples import resolve_mission
from mission.zenoh_io import current_mission
from sim_vehicle.config import WindConfig

pytestmark = pytest.mark.slow


def _flight_report(summary):
    """What a failed flight's assertion prints in full: the summary, the simulator's clock (frames
    waited out) and the last lines of both logs (pytest shortens a dict's repr to one line)."""
    run_dir = Path(summary["run_dir"])
    clock = read_json(run_dir / "sim-summary.json").get("clock")
    logs = []
    for name in ("companion.log", "sim.log"):
        path = run_dir / name
        lines = path.read_text(errors="replace").splitlines()[-15:] if path.exists() else ["(none)"]
        logs.append(f"--- {name}, last lines:\n" + "\n".join(lines))
    return "\n".join([json.dumps(summary, indent=1), f"simulator clock: {clock}", *logs])


def _assert_safe_arrival(summary):
    report = _flight_report(summary) if not (summary["goal_reached"] and summary["collisions"] == 0) else ""
    assert summary["mission_accepted"], report
    assert summary["collisions"] == 0, report
    assert summary["goal_reached"], report
    assert summary["true_distance_at_goal_m"] < 0.3
    assert summary["min_clearance_m"] > 0.0
    assert (summary["verdict"], summary["verdict_detail"]) == ("SUCCESS", "SUCCESS")


def _assert_standard_json(run_dir: Path) -> dict:
    """Every JSON file the flight wrote, and the companion's last log line, read strictly: {name: value}."""
    files = strict_files(run_dir)
    assert {"summary.json", "sim-summary.json"} <= set(files), sorted(files)
    for log in run_dir.glob("companion*.log"):
        stopped = [line for line in log.read_text().splitlines() if line.startswith("companion: stopped; ")]
        for line in stopped:
            strict_loads(line.removeprefix("companion: stopped; "))
    return files


def test_3window_reaches_the_goal_without_collision(three_window_flight):
    """`lqgo fly 3-window` (tests/conftest.py's flight, which test_view and test_identify read too)."""
    summary = three_window_flight.summary
    _assert_safe_arrival(summary)
    files = _assert_standard_json(Path(summary["run_dir"]))
    assert files["summary.json"] == strict_loads(json.dumps(summary)) and "companion-summary.json" in files
    assert summary["overruns"] == 0
    assert {"top_view.png", "xyz_over_time.png"} <= {p.split("/")[-1] for p in summary["figures"]}
    # The companion's tlog holds both directions and pymavlink's own tool reads it.
    tlog = Path(summary["run_dir"]) / "flight.tlog"
    dump = subprocess.run(
        [
            sys.executable,
            str(Path(sys.executable).parent / "mavlogdump.py"),
            "--types",
            "SET_ATTITUDE_TARGET,LANDING_TARGET",
            str(tlog),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "SET_ATTITUDE_TARGET" in dump.stdout and "LANDING_TARGET" in dump.stdout


def test_moving_obstacles_crossing_the_path_are_let_by(tmp_path):
    """Two spheres shuttle across the guiding path and a door slides across it (crossing-traffic):
    the companion knows their trajectories and waits for each; the simulator checks true
    collisions against where they truly are (in process, a companion blind to them hits two)."""
    summary = fly_end_to_end("crossing-traffic", HarnessConfig(out_dir=tmp_path, quiet=True, seed=1))
    _assert_safe_arrival(summary)
    from rerun.chunk import RrdReader  # the 3-D view draws them where they are, every 0.5 s

    moving = [c for c in RrdReader(summary["recording"]).stream().to_chunks() if "moving" in c.entity_path]
    assert {c.entity_path for c in moving} == {"/world/moving/boxes", "/world/moving/spheres"}
    assert sum(c.num_rows for c in moving) >= 2 * int(summary["sim_time_s"] / 0.5) - 4


def test_swap_4_over_udp_and_zenoh_in_lock_step(tmp_path):
    """Four vehicles of one simulator (lqgo sim --vehicles 4), four companions sharing their
    predictions over Zenoh: every vehicle at its goal, no collision of any kind."""
    summary = fly_fleet_end_to_end("swap-4", HarnessConfig(out_dir=tmp_path, quiet=True, timeout_s=150.0))
    assert summary["goal_reached"], summary["vehicles"]
    assert summary["verdict"] == "SUCCESS" and [v["verdict"] for v in summary["vehicles"]] == ["SUCCESS"] * 4
    assert {f"companion-{k}-summary.json" for k in range(1, 5)} <= set(
        _assert_standard_json(Path(summary["run_dir"]))
    )
    assert summary["collisions"] == 0 and summary["inter_vehicle_collisions"] == 0
    assert summary["min_separation_m"] > 0.0
    for vehicle in summary["vehicles"]:
        others = sorted(set(range(1, 5)) - {vehicle["vehicle"]})
        assert vehicle["neighbours"]["heard"] == others and vehicle["neighbours"]["predictions_rejected"] == 0
        assert vehicle["why_not_reached"] is None
    assert {"top_view.png", "separation.png"} <= {Path(p).name for p in summary["figures"]}


def test_the_batch_flies_the_same_flight_as_the_processes(tmp_path):
    """``lqgo batch``'s in-process flight is the daemon's flight core against the simulator's
    vehicle: with the same seed it flies the trajectory the two processes fly in lock-step over
    UDP (to the wire's float32 rounding, which the in-process wire shares)."""
    import numpy as np

    from companion.tools.inprocess import InProcessConfig, fly_in_process
    from mission.examples import load_example

    summary = fly_end_to_end("s-maze", HarnessConfig(out_dir=tmp_path, seed=4, quiet=True))
    _assert_safe_arrival(summary)
    truth: dict[int, np.ndarray] = {}
    result = fly_in_process(
        load_example("s-maze"),
        seed=4,
        config=InProcessConfig(hover_after_goal_s=0.0),
        observer=lambda c: truth.setdefault(
            round(1e3 * c.period.truth[-1].time_s), c.period.truth[-1].state[:3]
        ),
    )
    assert result.time_to_goal_s == pytest.approx(summary["time_to_goal_s"], abs=0.034)  # one frame
    rows = np.loadtxt(Path(summary["run_dir"]) / "truth.csv", delimiter=",", skiprows=1)
    flown = {round(1e3 * t): xyz for t, *xyz in rows if round(1e3 * t) in truth}
    assert len(flown) > 100
    deviation_m = max(float(np.linalg.norm(truth[ms] - np.array(xyz))) for ms, xyz in flown.items())
    assert deviation_m < 0.01, deviation_m
    assert result.min_clearance_m == pytest.approx(summary["min_clearance_m"], abs=0.005)


@pytest.mark.parametrize("noise", [0.0, 1.0, 2.0, 5.0])
def test_smaze_at_every_noise_level(tmp_path, noise):
    config = HarnessConfig(out_dir=tmp_path, noise_scale=noise, seed=1, quiet=True)
    _assert_safe_arrival(fly_end_to_end("s-maze", config))


def test_3window_in_real_time(tmp_path):
    """In real time, as deployed: the companion asks for SCHED_FIFO (companion.scheduling); as
    root it gets it, without the permission it says so and flies all the same."""
    config = HarnessConfig(
        out_dir=tmp_path, lockstep=False, quiet=True, companion_args=("--realtime-priority", "10")
    )
    summary = fly_end_to_end("3-window", config)
    _assert_safe_arrival(summary)
    assert summary["wall_time_s"] >= 0.9 * summary["sim_time_s"]  # it really ran at wall-clock pace
    if os.geteuid() == 0:
        assert summary["scheduling"] == "SCHED_FIFO 10"
    else:
        assert summary["scheduling"].startswith("normal (SCHED_FIFO refused")
        assert "realtime_refused" in summary["events"]


def test_a_flight_cut_short_says_why(tmp_path, capsys):
    """`lqgo fly` whose --timeout runs out before the goal: exit code 1, and the summary (JSON and
    text, its first line) gives the verdict and why the goal was not reached; the JSON is standard,
    on stdout and in every file the flight wrote."""
    args = ["fly", "3-window", "--timeout", "0.3", "--no-record", "--out", str(tmp_path)]
    assert main([*args, "--json"]) == 1
    summary = strict_loads(capsys.readouterr().out)
    assert not summary["goal_reached"] and summary["collisions"] == 0
    why = "no goal_reached within the 0.3 s (wall) the harness waited (--timeout)"
    assert summary["why_not_reached"] == why
    assert list(summary)[:2] == ["verdict", "verdict_detail"]
    assert (summary["verdict"], summary["verdict_detail"]) == (
        "GOAL_NOT_REACHED",
        f"GOAL NOT REACHED ({why})",
    )
    assert _assert_standard_json(Path(summary["run_dir"]))["summary.json"] == summary
    assert main(args) == 1
    text = capsys.readouterr().out.split("\n\n", 1)[1]  # after the progress lines
    assert text.startswith(f"3-window: GOAL NOT REACHED ({why})\n  goal reached                    no\n")


def test_a_fleet_cut_short_says_why_for_each_vehicle(tmp_path, capsys):
    args = ["fly", "head-on-2", "--timeout", "0.5", "--out", str(tmp_path)]
    assert main([*args, "--json"]) == 1
    summary = strict_loads(capsys.readouterr().out)
    vehicles = summary["vehicles"]
    why = "no goal_reached within the 0.5 s (wall) the harness waited (--timeout)"
    assert [(v["goal_reached"], v["why_not_reached"]) for v in vehicles] == [(False, why)] * 2
    assert [v["verdict_detail"] for v in vehicles] == [f"GOAL NOT REACHED ({why})"] * 2
    overall = f"GOAL NOT REACHED (2 of 2 vehicles not at their goals; vehicle 1: {why})"
    assert (summary["verdict"], summary["verdict_detail"]) == ("GOAL_NOT_REACHED", overall)
    assert _assert_standard_json(Path(summary["run_dir"]))["summary.json"] == summary


def test_3window_with_the_ardupilot_personality(tmp_path):
    """`lqgo fly 3-window --autopilot ardupilot`: the companion finds ArduCopter in the HEARTBEAT,
    sets GUID_OPTIONS' thrust bit, flies GUIDED_NOGPS and reaches the goal."""
    summary = fly_end_to_end(
        "3-window", HarnessConfig(out_dir=tmp_path, seed=2, quiet=True, autopilot="ardupilot")
    )
    _assert_safe_arrival(summary)
    assert summary["autopilot"] == "ardupilot" and summary["vehicle_failsafes"] == 0
    log = (Path(summary["run_dir"]) / "companion.log").read_text()
    assert "autopilot: name=ardupilot, rate_mode=GUIDED_NOGPS, params_set=GUID_OPTIONS 0 -> 8" in log


@pytest.mark.parametrize("mission", ["3-window", "s-maze"])
def test_flying_on_the_autopilots_odometry(tmp_path, mission):
    """`lqgo fly MISSION --estimate odometry`: the companion flies on the vehicle's own estimate and
    covariance (ODOMETRY), not the camera."""
    config = HarnessConfig(out_dir=tmp_path, seed=3, quiet=True, estimate="odometry")
    summary = fly_end_to_end(mission, config)
    _assert_safe_arrival(summary)
    assert summary["estimate"] == "odometry"
    companion = json.loads((Path(summary["run_dir"]) / "companion-summary.json").read_text())
    assert companion["estimate"] == "odometry" and companion["autopilot"] == "px4"


def test_a_companion_told_px4_refuses_an_ardupilot_vehicle(tmp_path):
    ardupilot = SimArgs(port=0, autopilot="ardupilot")
    sim, port = start_saying_port(lambda fd: replace(ardupilot, port_fd=fd).to_argv(), tmp_path / "sim.log")
    try:
        companion = subprocess.run(
            CompanionArgs(None, vehicle_port=port, autopilot="px4", world_from_mission=True).to_argv(),
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        sim.terminate()
        sim.wait(10)
    assert companion.returncode == EXIT_CANNOT_START, companion.stderr
    assert (
        "cannot fly this vehicle: the vehicle's HEARTBEAT says autopilot 3 (ardupilot), not px4"
        in companion.stderr
    )


def test_rejected_mission_leaves_the_flying_one(tmp_path):
    mission, data = resolve_mission("3-window")
    with FlightHarness(mission, data, HarnessConfig(out_dir=tmp_path, quiet=True)) as h:
        reply = h.upload(data)
        assert reply["accepted"]
        flying_id = reply["mission_id"]
        bad = json.loads(json.dumps(data))
        bad["path"][3] = [5.0, 1.0, 1.0]  # into the middle wall
        bad["p_bar"] = 2.0
        rejected = h.upload(bad)
        assert not rejected["accepted"]
        problems = rejected["problems"]
        assert any("p_bar" in p for p in problems) and any("path" in p for p in problems)
        assert h.upload(b"{not json")["accepted"] is False
        assert current_mission(h.session, mission.vehicle)["mission_id"] == flying_id
        assert main(["monitor", "--once", "--connect", h.endpoint, "--timeout", "10"]) == 0
        assert h.wait_for_goal(timeout_s=120)
    summary = h.summary(reply)
    _assert_safe_arrival(summary)
    assert "mission_rejected" in summary["events"]


@pytest.mark.parametrize(
    "wind",
    [
        pytest.param(WindConfig(), id="still-air"),
        pytest.param(WindConfig((1.0, 0.0, 0.0), "light"), id="1mps-light"),
    ],
)
@pytest.mark.parametrize("mission", ["3-window", "s-maze"])
def test_rotorpy_hummingbird_with_the_wind_state(end_to_end, mission, wind):
    """An independent physics model (rotorpy's Hummingbird, aerodynamics on), in still air and in
    a 1 m/s east wind with light gusts: the daemon estimates the wind (--estimate-wind) and flies
    both missions to the goal clean; the companion process is the one a user runs. In still air
    the wind state, with no wind to find, must not cost the flight its goal or its clearance.
    3-Window in the wind is the flight test_wind_figure reads (conftest's ``end_to_end``)."""
    config = HarnessConfig(
        quiet=True,
        physics="rotorpy",
        airframe="hummingbird",
        wind=wind,
        companion_args=("--estimate-wind",),
    )
    summary = end_to_end(mission, config)
    _assert_safe_arrival(summary)
    assert summary["physics"] == "rotorpy" and summary["airframe"] == "hummingbird"
    assert summary["wind_enu_mps"] == list(wind.mean_enu_mps)
    assert summary["turbulence"] == wind.turbulence
