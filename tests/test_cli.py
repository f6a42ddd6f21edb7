"""The `lqgo` dispatcher: lazy imports, a reader that goes away, flags that keep the configs' defaults."""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from companion import cli
from companion.cli import build_parser, main
from mission.examples import example_mission

HEAVY = ("zenoh", "fcl", "numba")  # only the commands that talk, collide or fly need them
PROBE = """
import json, sys
{preload}
from companion.cli import main
try:
    status = main(sys.argv[1:])
except SystemExit as exc:  # --help
    status = exc.code
print(json.dumps({{"status": status, "heavy": sorted(set({heavy!r}) & set(sys.modules))}}), file=sys.stderr)
"""


def probe(*argv: str, preload: str = "") -> dict:
    """Run `lqgo ARGV` in a fresh interpreter: its exit status and which heavy modules it imported."""
    code = PROBE.format(preload=preload, heavy=HEAVY)
    proc = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=60)
    return json.loads(proc.stderr.strip().splitlines()[-1])


@pytest.fixture
def mission_file(tmp_path: Path) -> Path:
    path = tmp_path / "3-window.json"
    path.write_text(json.dumps(example_mission("3-window")))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("command", ["keygen", "mission validate", "--help"])
def test_light_commands_import_neither_zenoh_nor_fcl_nor_numba(command, tmp_path, mission_file):
    argv = {
        "keygen": ["keygen", str(tmp_path / "k.key")],
        "mission validate": ["mission", "validate", str(mission_file)],
        "--help": ["--help"],
    }[command]
    assert probe(*argv) == {"status": 0, "heavy": []}


@pytest.mark.slow
def test_the_probe_sees_the_heavy_modules_when_they_are_imported(mission_file):
    """The check above would fail if a module on the way imported them."""
    preload = "import mission.zenoh_io, sim_vehicle.physics, companion.lqg.spheres"
    result = probe("mission", "validate", str(mission_file), preload=preload)
    assert result == {"status": 0, "heavy": sorted(HEAVY)}


def test_a_module_that_fails_to_import_fails_the_command_line(monkeypatch):
    monkeypatch.setattr(cli, "COMMAND_MODULES", (*cli.COMMAND_MODULES, "companion.cli.no_such_module"))
    with pytest.raises(ModuleNotFoundError, match="companion.cli.no_such_module"):
        build_parser()


@pytest.mark.slow
def test_a_reader_that_goes_away_ends_it_quietly(mission_file):
    """`lqgo mission validate ... | head -1`: more than a pipe holds, and the reader leaves after a line."""
    files = [str(mission_file)] * 600  # ~150 kB of output
    proc = subprocess.Popen(
        [sys.executable, "-m", "companion.cli", "mission", "validate", *files],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().startswith(f"{mission_file}: valid.")
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == cli.EXIT_READER_GONE
    assert err == ""  # no BrokenPipeError traceback, no "Exception ignored"


# ---------------------------------------------------------------------------------------------
# Defaults come from the config dataclasses


def test_companion_flags_left_unset_keep_the_companion_config():
    from companion.cli.companion import companion_config
    from companion.daemon import CompanionConfig

    assert companion_config(build_parser().parse_args(["companion"])) == CompanionConfig()
    config = companion_config(
        build_parser().parse_args(
            ["companion", "--vehicle-id", "3", "--camera-timeout", "2", "--horizon", "3"]
        )
    )
    assert (config.vehicle_id, config.camera_timeout_s, config.controller.horizon_s) == (3, 2.0, 3.0)
    assert config.camera_descend_s == CompanionConfig().camera_descend_s
    flags = ["companion", "--estimate", "odometry", "--autopilot", "ardupilot"]
    config = companion_config(build_parser().parse_args(flags))
    assert (config.estimate, config.autopilot) == ("odometry", "ardupilot")


def _every_parser(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(the command words, the parser) of ``lqgo`` and every subcommand under it, sub-subcommands
    (``lqgo mission upload``, ``lqgo airframe identify``) included."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _every_parser(sub, (*path, name))


CONFIG_ATTRIBUTE = re.compile(r"\b[A-Z][a-z]+(?:[A-Z][a-z]*)+\.[a-z_]\w*")  # CompanionConfig.vehicle_id


def test_every_help_shows_default_values_not_where_they_live():
    """Each ``--help`` of every subcommand: no default shown as a config attribute, lines joined
    (argparse wraps "default:" and the name onto two lines)."""
    helps = {" ".join(path): parser.format_help() for path, parser in _every_parser(build_parser())}
    assert {"companion", "fly", "sweep", "mission upload", "airframe identify"} <= set(helps)
    for command, text in helps.items():
        flat = " ".join(text.split())
        assert not CONFIG_ATTRIBUTE.search(flat), f"lqgo {command} --help: {CONFIG_ATTRIBUTE.search(flat)[0]}"
        assert "%(" not in flat and "default: None" not in flat, command


def test_the_values_shown_are_the_config_dataclasses_defaults():
    from companion.daemon import CompanionConfig
    from companion.tools.harness import HarnessConfig

    helps = {" ".join(path): " ".join(p.format_help().split()) for path, p in _every_parser(build_parser())}
    daemon, harness = CompanionConfig(), HarnessConfig()
    assert f"key prefix id (default: {daemon.vehicle_id})" in helps["companion"]
    assert f"camera frame (s of vehicle time) (default: {daemon.camera_timeout_s})" in helps["companion"]
    assert f"vehicle's streams (s) (default: {daemon.connect_timeout_s})" in helps["companion"]
    for command in ("fly", "sweep"):
        assert f"simulator noise seed (default: {harness.seed})" in helps[command]
        assert f"summaries and figures (default: {harness.out_dir})" in helps[command]
    assert f"wall seconds (default: {harness.timeout_s})" in helps["fly"]


@pytest.mark.parametrize(
    "flags,estimated",
    [
        ([], False),  # the paper's airframe: its drag barely shows the wind (docs/wind.md)
        (["--airframe", "hummingbird"], True),  # the airframe's estimate_wind
        (["--airframe", "hummingbird", "--no-estimate-wind"], False),  # the flag wins
        (["--estimate-wind"], True),
    ],
)
def test_the_wind_state_is_the_airframes_unless_a_flag_says(flags, estimated):
    from companion.cli.companion import companion_config

    config = companion_config(build_parser().parse_args(["companion", *flags]))
    assert (config.controller.lqg.wind is not None) is estimated


def test_companion_that_cannot_open_zenoh_says_where(capsys):
    assert main(["companion", "--vehicle-port", "9", "--world-from-mission", "--listen", "tcp/nowhere"]) == 2
    err = capsys.readouterr().err
    opening = "cannot open the Zenoh session (peer, listening on tcp/nowhere): "
    assert err.startswith(f"companion: cannot start: {opening}") and "Traceback" not in err


def test_fly_flags_left_unset_keep_the_harness_config(monkeypatch, capsys):
    from companion.tools import harness

    flown = []

    def fake_fly(name_or_file, config):
        flown.append(config)
        return {"mission": name_or_file, "goal_reached": True, "collisions": 0, "verdict": "SUCCESS"}

    monkeypatch.setattr(harness, "fly_end_to_end", fake_fly)
    assert main(["fly", "3-window", "--json"]) == 0
    given = ["--realtime", "--timeout", "9", "--seed", "2", "--out", "elsewhere", "--autopilot", "ardupilot"]
    given += ["--estimate", "odometry", "--estimate-bias", "0", "0.2", "0"]
    assert main(["fly", "3-window", "--json", *given]) == 0
    assert flown[0] == harness.HarnessConfig(quiet=True)
    assert flown[1] == harness.HarnessConfig(
        quiet=True,
        lockstep=False,
        timeout_s=9.0,
        seed=2,
        out_dir=Path("elsewhere"),
        autopilot="ardupilot",
        estimate="odometry",
        estimate_bias_enu_m=(0.0, 0.2, 0.0),
    )
    assert json.loads(capsys.readouterr().out.splitlines()[0])["mission"] == "3-window"


@pytest.mark.slow
def test_sweep_flies_each_noise_level_and_draws_them(monkeypatch, tmp_path, capsys):
    from companion.tools import sweep

    def fake_fly(name_or_file, config):
        trace = tmp_path / f"truth-{config.noise_scale:g}.csv"
        trace.write_text("t,x,y,z\n0,9.2,2.5,0\n1,5,2.5,1\n2,0.8,2.5,1.3\n")
        return {
            "mission": name_or_file,
            "noise_scale": config.noise_scale,
            "quiet": config.quiet,
            "goal_reached": True,
            "collisions": int(config.noise_scale > 1),
            "min_clearance_m": 0.3,
            "truth_csv": str(trace),
        }

    monkeypatch.setattr(sweep, "fly_end_to_end", fake_fly)
    assert main(["sweep", "3-window", "--out", str(tmp_path), "--noise-scales", "0", "2"]) == 1  # 2x collided
    out, err = capsys.readouterr()
    runs = [json.loads(line) for line in out.splitlines()]
    assert [(r["noise_scale"], r["quiet"]) for r in runs] == [(0.0, True), (2.0, True)]
    figure = tmp_path / "sweep-3-window.png"
    assert f"figure: {figure}" in err and figure.stat().st_size > 0
    assert build_parser().parse_args(["sweep", "3-window"]).noise_scales == [0.0, 1.0, 2.0, 5.0]
    assert main(["sweep", str(tmp_path / "nowhere.json")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_planar_figures_go_under_runs_by_default():
    for command in ("planar", "montecarlo"):
        assert build_parser().parse_args([command]).out == str(Path("runs") / "planar")
        assert build_parser().parse_args([command, "--out", "figs"]).out == "figs"


def test_a_flight_that_cannot_set_up_its_run_folder_says_why(tmp_path, capsys):
    """--out naming a file, not a folder: a one-line reason and exit 2, no traceback."""
    not_a_folder = tmp_path / "runs"
    not_a_folder.write_text("")
    assert main(["fly", "3-window", "--out", str(not_a_folder), "--json"]) == 2
    assert f"lqgo fly: cannot fly: [Errno 20] Not a directory: '{not_a_folder}" in capsys.readouterr().err
