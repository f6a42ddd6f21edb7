"""`lqgo mission example|validate` offline, and the monitor's frame with missing or odd fields."""

import json
import subprocess
import sys

import pytest

from companion.cli import main
from mission.cli import dumps_compact
from mission.examples import example_mission, example_names
from mission.monitor import TelemetryView


@pytest.mark.parametrize("name", example_names())
def test_example_prints_the_shipped_json(name, capsys):
    assert main(["mission", "example", name]) == 0
    assert json.loads(capsys.readouterr().out) == example_mission(name)


def test_validate(tmp_path, capsys):
    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    good.write_text(json.dumps(example_mission("s-maze")))
    bad.write_text('{"version": 1, "path": [[0, 0, NaN]], "p_bar": 0.03}')
    assert main(["mission", "validate", str(good)]) == 0
    assert f"{good}: valid. 's-maze' for vehicle 1: 3-D, 5 waypoints" in capsys.readouterr().out
    assert main(["mission", "validate", str(good), str(bad)]) == 1
    out = capsys.readouterr().out
    assert f"{bad}: 6 problem(s):" in out and "  - path[0]: z is NaN" in out


@pytest.mark.slow
def test_the_installed_command_runs():
    """As a newcomer runs it: the console script, an unknown name, exit codes."""
    ok = subprocess.run(
        [sys.executable, "-m", "companion.cli", "mission", "example", "l-corridor"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert ok.returncode == 0 and json.loads(ok.stdout)["name"] == "l-corridor"
    bad = subprocess.run(
        [sys.executable, "-m", "companion.cli", "mission", "example", "maze"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert bad.returncode == 2 and "choose from '3-window', 's-maze', 'l-corridor'" in bad.stderr


def test_monitor_frame_copes_with_missing_and_odd_fields():
    view = TelemetryView(vehicle_id=3)
    assert "waiting for telemetry" in "\n".join(view.render())
    view.on_state(
        {
            "mode": None,
            "armed": "maybe",
            "position_m": [1, "x"],
            "path_param_m": 2.0,
            "clearance_m": None,
            "collisions": 0,
        }
    )
    view.on_event({"event": "failsafe", "time": "soon", "reason": "offboard loss"})
    frame = "\n".join(view.render())
    assert "vehicle 3 (lqgo/3/telemetry/state)" in frame
    assert "armed      -" in frame and "-      -      -" in frame and "2.00 / - m" in frame
    assert "--:--:--  failsafe  reason=offboard loss" in frame
    later = "\n".join(view.render(now=view.received[-1] + 2.5))
    assert "STALE: no telemetry for 2.5 s" in later


def test_dumps_compact_keeps_points_on_one_line():
    text = dumps_compact(example_mission("3-window"))
    assert json.loads(text) == example_mission("3-window")
    assert "\n    [9.2, 2.5, 0.0],\n" in text


def test_monitor_rounds_event_values_for_reading():
    view = TelemetryView(vehicle_id=1)
    view.on_event(
        {
            "schema_version": 1,
            "event": "goal_reached",
            "time": 1.7e9,
            "mission_id": "6079d301d695",
            "vehicle_time_s": 15.899999999999999,
            "time_to_goal_s": 12.0,
            "position_m": [0.8000000000000003, 2.4999999999999996, 1.3000000000000007],
            "cycles": 457,
        }
    )
    line = next(line for line in view.render() if "goal_reached" in line)
    assert line.endswith(
        "goal_reached  mission_id=6079d301d695 vehicle_time_s=15.900 time_to_goal_s=12.000 "
        "position_m=(0.80, 2.50, 1.30) cycles=457"
    )
    assert "schema_version" not in line


def test_monitor_escapes_control_characters_in_names_and_texts():
    """A mission name or STATUSTEXT with terminal escape sequences is shown, not obeyed."""
    view = TelemetryView(vehicle_id=1)
    view.on_state({"mode": "OFFBOARD\x1b[2J", "armed": True})
    view.on_event({"event": "vehicle_text", "time": 1.7e9, "text": "\x1b]0;owned\x07hi\r\n"})
    frame = "\n".join(view.render())
    assert "\x1b" not in frame and "\x07" not in frame and "\r" not in frame
    assert "OFFBOARD\\x1b[2J" in frame and "text=\\x1b]0;owned\\x07hi\\r\\n" in frame
