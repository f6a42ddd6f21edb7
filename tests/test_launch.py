"""companion.tools.launch: the argv the harnesses start is what ``lqgo companion`` and ``lqgo sim``
parse back into the arguments given (their own parsers, companion.cli.build_parser), and a field
left None is a flag not given (the command's default)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from companion.cli import build_parser
from companion.tools.launch import CompanionArgs, SimArgs, SimFirmware

PARSER = build_parser()
WORLD = Path("/tmp/world.json")


def _parsed(argv: list[str]):
    assert argv[:3] == [sys.executable, "-m", "companion.cli"]
    return PARSER.parse_args(argv[3:])


def test_a_companion_on_the_simulator_parses_back():
    args = CompanionArgs(
        WORLD,
        vehicle_port=14600,
        vehicle_id=2,
        listen="tcp/127.0.0.1:7448",
        connect="tcp/127.0.0.1:7447",
        constraint="halfspace",
        summary_json=Path("/tmp/s.json"),
        tlog=Path("/tmp/f.tlog"),
        airframe="hummingbird",
        autopilot="ardupilot",
        estimate="odometry",
        signing_key=Path("/tmp/k.key"),
        extra=("--camera-timeout", "2"),
    )
    ns = _parsed(args.to_argv())
    assert ns.command == "companion" and (ns.world, ns.vehicle_port, ns.vehicle_id) == (str(WORLD), 14600, 2)
    assert (ns.listen, ns.connect) == (["tcp/127.0.0.1:7448"], ["tcp/127.0.0.1:7447"])
    assert (ns.constraint, ns.airframe, ns.autopilot, ns.estimate) == (
        "halfspace",
        "hummingbird",
        "ardupilot",
        "odometry",
    )
    assert (ns.summary_json, ns.tlog, ns.signing_key) == ("/tmp/s.json", "/tmp/f.tlog", "/tmp/k.key")
    assert ns.camera_timeout == 2.0 and ns.vehicle is None and ns.origin is None


def test_a_companion_on_the_firmware_parses_back_and_unset_flags_keep_their_defaults():
    args = CompanionArgs(
        WORLD, vehicle="tcp:127.0.0.1:5760", connect_timeout_s=60.0, origin_enu_m=(9.2, 2.5, 0.0)
    )
    argv = args.to_argv()
    ns, defaults = _parsed(argv), _parsed(CompanionArgs(WORLD).to_argv())
    assert (ns.vehicle, ns.connect_timeout, ns.origin) == ("tcp:127.0.0.1:5760", 60.0, [9.2, 2.5, 0.0])
    assert "--vehicle-port" not in argv and ns.vehicle_port == defaults.vehicle_port
    assert CompanionArgs(WORLD).to_argv()[3:] == ["companion", "--world", str(WORLD)]


@pytest.mark.parametrize("firmware", [None, "arducopter", "px4"])
def test_a_simulator_parses_back(firmware):
    fw = {
        None: None,
        "arducopter": SimFirmware(
            Path("/fw/arducopter"), 1, Path("/tmp/fw"), Path("/tmp/t.csv"), Path("/fw/a.parm")
        ),
        "px4": SimFirmware(Path("/fw/px4"), 2, Path("/tmp/fw"), Path("/tmp/t.csv")),
    }[firmware]
    args = SimArgs(
        world=WORLD,
        port=14600,
        starts=((9.2, 2.5), (1.0, 2.0)),
        noise_scale=1.5,
        seed=7,
        summary_json=Path("/tmp/sim.json"),
        airframe="paper",
        yaw_deg=30.0,
        vehicles=2,
        wind_enu_mps=(1.0, 0.5, 0.0),
        turbulence="light",
        physics="paper",
        autopilot="ardupilot",
        estimate_bias_enu_m=(0.1, 0.0, 0.0),
        lockstep=True,
        firmware=fw,
        extra=("--loss-timeout", "1"),
    )
    ns = _parsed(args.to_argv())
    assert ns.command == "sim" and (ns.world, ns.port, ns.vehicles, ns.seed) == (str(WORLD), 14600, 2, 7)
    assert ns.start == [[9.2, 2.5], [1.0, 2.0]] and ns.noise_scale == 1.5 and ns.yaw == 30.0
    assert (ns.wind, ns.turbulence, ns.estimate_bias) == ([1.0, 0.5, 0.0], "light", [0.1, 0.0, 0.0])
    assert (ns.physics, ns.autopilot, ns.lockstep, ns.loss_timeout) == ("paper", "ardupilot", True, 1.0)
    if fw is not None:
        assert (ns.firmware, ns.instance, ns.truth_csv) == (str(fw.firmware), fw.instance, str(fw.truth_csv))
        assert ns.firmware_params == (None if fw.firmware_params is None else str(fw.firmware_params))


def test_a_companion_taking_the_missions_world_parses_back_and_needs_one_map():
    ns = _parsed(CompanionArgs(None, vehicle_port=14600, world_from_mission=True).to_argv())
    assert ns.world_from_mission and ns.world is None and ns.vehicle_port == 14600
    assert not _parsed(CompanionArgs(WORLD).to_argv()).world_from_mission
    for world, from_mission in ((None, False), (WORLD, True)):  # neither, both
        with pytest.raises(ValueError, match="--world or --world-from-mission"):
            CompanionArgs(world, world_from_mission=from_mission)


def test_a_simulator_given_only_a_port_keeps_every_other_default():
    argv = SimArgs(port=14600, autopilot="ardupilot").to_argv()
    assert argv[3:] == ["sim", "--port", "14600", "--autopilot", "ardupilot"]
    assert SimArgs().to_argv()[3:] == ["sim"]
    ns = _parsed(argv)
    assert (ns.port, ns.autopilot) == (14600, "ardupilot")


def test_a_simulator_binding_its_own_port_says_it_on_the_descriptor_given():
    ns = _parsed(SimArgs(port=0, port_fd=7).to_argv())
    assert (ns.port, ns.port_fd) == (0, 7)
    assert _parsed(SimArgs(port=14600).to_argv()).port_fd is None


def test_a_firmware_left_its_own_working_directory_gets_no_firmware_dir():
    firmware = SimFirmware(Path("/fw/arducopter"), 3, None, Path("/tmp/t.csv"))
    ns = _parsed(SimArgs(port=14600, firmware=firmware).to_argv())
    assert (ns.firmware, ns.instance, ns.firmware_dir) == ("/fw/arducopter", 3, None)
