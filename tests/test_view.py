"""The 3-D view (mission.view, Rerun): what a flight records, read back from its .rrd with Rerun's
own reader; `lqgo monitor --record` beside a flight; `lqgo replay` of the flight's tlog. The flight
is 3-Window end to end, the one test_e2e and test_identify read too (tests/conftest.py's
``three_window_flight``)."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from companion.cli import main
from companion.mavlink.ids import TYPE_MASK_ATTITUDE_IGNORED
from companion.tools.tlog import COMPANION, source, tlog_messages
from mission.view import TIMELINE, FlightView, covariance_ellipsoid

WORLD = ("/world/obstacles", "/world/bounds", "/world/path", "/world/goal")


def rows_per_entity(path: Path) -> Counter[str]:
    """Rows logged per entity path in a recording (static ones included)."""
    from rerun.chunk import RrdReader

    rows: Counter[str] = Counter()
    for chunk in RrdReader(str(path)).stream().to_chunks():
        rows[chunk.entity_path] += chunk.num_rows
    return rows


def blocked_strips(path: Path) -> int:
    """Line strips logged on ``/world/path/blocked`` over the recording (an empty list when none)."""
    from rerun.chunk import RrdReader

    strips = 0
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if chunk.entity_path == "/world/path/blocked":
            batch = chunk.to_record_batch()
            column = next(name for name in batch.schema.names if name.endswith(":strips"))
            strips += sum(len(cell or []) for cell in batch.column(column).to_pylist())
    return strips


def vehicle_times(path: Path, entity: str) -> np.ndarray:
    """The ``vehicle_time`` stamps (s) of ``entity``'s rows."""
    from rerun.chunk import RrdReader

    stamps = []
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if chunk.entity_path == entity and TIMELINE in chunk.timeline_names:
            column = chunk.to_record_batch().column(TIMELINE)
            stamps += [t.total_seconds() for t in column.to_pylist()]
    return np.sort(np.array(stamps))


@pytest.mark.slow
def test_a_flight_records_the_world_the_vehicle_and_the_lqg_obstacle(three_window_flight):
    summary, run_dir, _, _ = three_window_flight
    assert summary["goal_reached"] and summary["collisions"] == 0
    recording = Path(summary["recording"])
    assert recording == run_dir / "flight.rrd"
    rows = rows_per_entity(recording)
    for entity in WORLD:
        assert rows[entity] == 1, entity  # static: logged once
    truth_rows = len(Path(summary["truth_csv"]).read_text().splitlines()) - 1
    assert rows["/vehicle/truth"] == truth_rows > 100  # every truth sample, none made up
    states = rows["/vehicle/estimate"]
    # the companion's telemetry: 10 Hz of wall time, a quarter of that on a loaded machine
    assert states >= 2.5 * summary["wall_time_s"] and states > 10
    # every sample: the covariance, the speed, and the target (or its clearing, before there is one)
    for entity in ("/vehicle/estimate/covariance", "/vehicle/target", "/series/speed_mps"):
        assert rows[entity] == states, entity
    # from the first control cycle on (the samples before the mission have none): the prediction,
    # its tube with it, the cycle time, the clearance
    flown = rows["/vehicle/prediction/mean"]
    assert rows["/vehicle/prediction/tube"] == flown and 0.5 * states < flown <= states
    for entity in ("/series/cycle_ms", "/series/clearance_m", "/series/estimate_error_m"):
        assert 0.9 * flown <= rows[entity] <= states, entity
    assert rows["/vehicle/trail"] > 5
    assert blocked_strips(recording) > 0  # the LQG-Obstacle blocked the path somewhere in the flight
    assert rows["/events"] >= 2  # mission accepted, armed, goal reached...


@pytest.mark.slow
def test_the_timeline_is_the_vehicles_clock(three_window_flight):
    summary, _, _, _ = three_window_flight
    recording = Path(summary["recording"])
    truth = vehicle_times(recording, "/vehicle/truth")
    estimate = vehicle_times(recording, "/vehicle/estimate")
    csv = np.loadtxt(summary["truth_csv"], delimiter=",", skiprows=1)[:, 0]
    np.testing.assert_allclose(truth, np.sort(csv), atol=1e-4)  # the truth component's time_boot_ms
    assert estimate[0] >= truth[0] - 1.0 and estimate[-1] <= truth[-1] + 1.0  # the same clock, not UNIX time
    assert truth[-1] == pytest.approx(summary["sim_time_s"], abs=1.0)


def test_lqgo_monitor_records_the_telemetry_and_draws_the_flying_missions_world(three_window_flight):
    _, _, monitor_rrd, monitor_err = three_window_flight
    assert monitor_rrd.exists(), monitor_err
    rows = rows_per_entity(monitor_rrd)
    assert rows["/world/path"] >= 1 and rows["/world/obstacles"] >= 1  # asked of mission/current
    assert rows["/vehicle/estimate"] > 10 and rows["/vehicle/prediction/tube"] > 10
    assert rows["/vehicle/truth"] == 0  # the monitor sees only what the companion publishes


@pytest.mark.slow
def test_lqgo_replay_turns_the_flights_tlog_into_a_recording(three_window_flight, capsys):
    _, run_dir, _, _ = three_window_flight
    tlog = run_dir / "flight.tlog"
    out = run_dir / "replayed.rrd"
    assert main(["replay", str(tlog), "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert f"wrote {out}" in said and "the world of" in said  # mission.json beside the tlog
    sent = [
        msg.time_boot_ms * 1e-3
        for msg in tlog_messages(tlog)
        if source(msg) == COMPANION
        and msg.get_type() == "SET_ATTITUDE_TARGET"
        and msg.type_mask == TYPE_MASK_ATTITUDE_IGNORED
    ]
    rows = rows_per_entity(out)
    assert rows["/series/setpoint/thrust"] == len(sent) > 100  # every rate setpoint the companion sent
    assert rows["/world/path"] == 1 and rows["/events"] >= 2  # disarmed, then OFFBOARD armed
    assert rows["/series/attitude/roll_deg"] > 100 and rows["/series/camera/angle_x_rad"] > 100
    assert rows["/vehicle/estimate"] > 100  # the autopilot's ODOMETRY
    # on the vehicle's clock: each setpoint at the time of the frame it answered
    np.testing.assert_allclose(vehicle_times(out, "/series/setpoint/thrust"), np.sort(sent), atol=1e-6)


def test_lqgo_replay_refuses_a_file_that_is_no_tlog(tmp_path, capsys):
    bogus = tmp_path / "notes.tlog"
    bogus.write_bytes(b"\x00" * 8 + b"this is not MAVLink at all")
    assert main(["replay", str(bogus)]) == 2
    assert "not a tlog" in capsys.readouterr().err
    assert not (tmp_path / "notes.replay.rrd").exists()


def test_malformed_telemetry_is_left_out_of_the_view_never_an_error(tmp_path):
    view = FlightView.open("bad", tmp_path / "bad.rrd")
    for sample in (
        {},
        {"time": "soon"},
        {"time": 1.0, "position_m": [1, 2], "position_cov_m2": "eye", "target_m": None},
        {
            "time": 2.0,
            "position_m": [1.0, 2.0, float("nan")],
            "prediction": {"mean_m": [[1, 2, 3]], "cov_m2": 7},
        },
        {"time": 3.0, "blocked_m": [[1, 2, 3]], "velocity_mps": {"x": 1}, "cycle_ms": True},
    ):
        view.state(sample)
    view.event({"event": "failsafe", "vehicle_time_s": "later"})
    view.close()
    rows = rows_per_entity(tmp_path / "bad.rrd")
    assert rows["/vehicle/estimate"] == 0 and rows["/vehicle/prediction/mean"] == 1 and rows["/events"] == 1


@pytest.mark.slow
def test_a_covariance_ellipsoid_has_the_sigmas_along_its_principal_axes():
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("zyx", [30, 10, -20], degrees=True).as_matrix()
    cov = R @ np.diag([0.04, 0.01, 0.0025]) @ R.T
    half, quaternion = covariance_ellipsoid(cov, scale=3.0)
    axes = Rotation.from_quat(quaternion).as_matrix()
    for k, sigma in enumerate(np.sqrt(np.diag(axes.T @ cov @ axes))):
        assert half[k] == pytest.approx(3.0 * sigma)
    assert sorted(half) == pytest.approx([0.15, 0.3, 0.6])
