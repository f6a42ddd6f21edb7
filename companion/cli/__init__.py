"""The `lqgo` command line: one entry point, one subcommand family per module.

Each module listed in ``COMMAND_MODULES`` exposes ``register(subparsers)``, which adds its
subcommands and sets ``func`` (called with the parsed namespace, returns an exit code). Every
module is imported when the parser is built, and a module that fails to import fails the command
line; what a command needs beyond argparse (Zenoh, python-fcl, matplotlib, the daemon) it
imports when it runs, so ``lqgo keygen`` and ``lqgo mission validate`` load neither Zenoh nor fcl.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import sys
from typing import Any  # noqa: E402

COMMAND_MODULES: tuple[str, ...] = (
    "sim_vehicle.cli",  # lqgo sim
    "companion.cli.companion",  # lqgo companion
    "mission.cli",  # lqgo mission ..., lqgo monitor
    "companion.cli.flights",  # lqgo fly, lqgo sweep
    "companion.cli.batch",  # lqgo batch
    "companion.cli.campaign",  # lqgo campaign
    "companion.cli.bench",  # lqgo bench
    "companion.cli.soak",  # lqgo soak
    "companion.cli.planar",  # lqgo planar, lqgo montecarlo
    "companion.cli.keygen",  # lqgo keygen
    "companion.cli.airframe",  # lqgo airframe identify, lqgo airframe show
    "companion.cli.replay",  # lqgo replay
)
# The optional extras (pyproject.toml) and the modules each brings: a companion board installs lqgo
# alone (the daemon and its CLI); a command that needs an extra it lacks says which to install
EXTRA_OF_MODULE: dict[str, str] = {
    "fcl": "sim",  # python-fcl: the simulator's collisions
    "rotorpy": "sim",
    "matplotlib": "sim",  # the flights' figures
    "rerun": "view",  # rerun-sdk: the 3-D view and recordings
    "ray": "campaign",
    "pyarrow": "campaign",
    "tqdm": "campaign",
    "pyulog": "logs",  # PX4's .ulg logs (lqgo airframe identify)
}
EXIT_INTERRUPTED = 130  # Ctrl-C, as a shell reports SIGINT
EXIT_READER_GONE = 1  # stdout's reader went away (`lqgo mission show | head`), as Python exits on EPIPE
EXIT_MISSING_EXTRA = 2  # a usage error, as argparse's: the command needs an extra not installed


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lqgo",
        description="LQG-Obstacles companion computer: simulate, fly and monitor a quadrotor.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        status = _run(argv)
        sys.stdout.flush()  # so that a reader gone away shows here, not as a traceback at exit
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        _discard_stdout()
        return EXIT_READER_GONE
    except ModuleNotFoundError as exc:
        extra = EXTRA_OF_MODULE.get((exc.name or "").split(".")[0])
        if extra is None:
            raise
        print(missing_extra(exc.name or "", extra, argv), file=sys.stderr)
        return EXIT_MISSING_EXTRA
    return status


def missing_extra(module: str, extra: str, argv: list[str] | None) -> str:
    """What to tell a user whose command needs ``module``, which comes with lqgo[``extra``]."""
    command = " ".join(["lqgo", *(sys.argv[1:] if argv is None else argv)[:1]])
    return (
        f"{command}: needs {module!r}, an optional dependency: install it with "
        f"pip install 'lqgo[{extra}]' (a companion board needs none of the extras; README, 'Install')"
    )


def _run(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    lacking = _lacking_extra(getattr(args, "extras", ()))
    if lacking is not None:
        print(missing_extra(*lacking, argv), file=sys.stderr)
        return EXIT_MISSING_EXTRA
    return int(args.func(args) or 0)


def _lacking_extra(extras: tuple[str, ...]) -> tuple[str, str] | None:
    """The first (module, extra) of the command's ``extras`` (its parser's ``extras`` default) that
    is not installed, before the command does anything."""
    for module, extra in EXTRA_OF_MODULE.items():
        if extra in extras and not _installed(module):
            return module, extra
    return None


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _discard_stdout() -> None:
    """Point stdout at /dev/null: Python flushes it again at exit, and must not fail again (Python docs)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())


if __name__ == "__main__":
    sys.exit(main())


SHOWN_DEFAULT = "shown_default"  # the attribute of an action that shows_default sets


class ShownDefaults(argparse.HelpFormatter):
    """Help that ends an option's line with ``(default: VALUE)`` where :func:`shows_default` told
    it where VALUE lives: a config dataclass's field, read only when the help is shown (the class
    may import what the command alone needs, Zenoh for one), so each default has one home."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = super()._get_help_string(action) or ""
        where = getattr(action, SHOWN_DEFAULT, None)
        if where is None:
            return text
        value = str(config_default(*where)).replace("%", "%%")  # argparse expands %-fields next
        return f"{text} (default: {value})"


def shows_default(action: argparse.Action, config: str, field: str) -> argparse.Action:
    """Show ``field``'s default in the ``config`` class ("module:Class") in ``action``'s help (its
    parser's ``formatter_class`` :class:`ShownDefaults`); the flag itself stays None when unset,
    so that the config keeps its default."""
    setattr(action, SHOWN_DEFAULT, (config, field))
    return action


def config_default(config: str, field: str) -> Any:
    """The default of ``field`` of the dataclass ``config`` ("module:Class"), imported here."""
    module, name = config.split(":")
    return getattr(getattr(importlib.import_module(module), name)(), field)


def add_slow_core_argument(parser: argparse.ArgumentParser) -> None:
    """``--slow-core N`` and ``--slow-core-by load|quota``: rehearse a companion-class CPU
    (companion.tools.rehearsal, docs/benchmarks.md)."""
    parser.add_argument(
        "--slow-core",
        type=_core_share,
        default=1,
        metavar="N",
        help="rehearse a slow companion: 1/N of one core, about N times slower (Linux; default 1: "
        "no rehearsal)",
    )
    parser.add_argument(
        "--slow-core-by",
        choices=("load", "quota"),
        default="load",
        help="how --slow-core takes the core away: load (N - 1 busy processes share it: preempted "
        "as on a loaded board) or quota (a CPU quota, 1/N of every millisecond: a slower CPU; needs "
        "root) (default %(default)s)",
    )


def _core_share(text: str) -> int:
    """An argparse type: --slow-core's N, a whole number of at least 1."""
    try:
        share = int(text)
    except ValueError:
        share = 0
    if share < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: the share of one core is 1/N, N a whole number >= 1")
    return share


def add_realtime_priority_argument(parser: argparse.ArgumentParser, who: str) -> None:
    """``--realtime-priority P``: SCHED_FIFO at priority P for ``who`` (companion.scheduling)."""
    parser.add_argument(
        "--realtime-priority",
        type=realtime_priority,
        metavar="P",
        help=f"run {who} under SCHED_FIFO, its loop at priority P (2-99) and its other threads at P - 1, "
        "ahead of other load on the board "
        "(Linux, needs CAP_SYS_NICE; refused: it says so and runs normally; docs/benchmarks.md)",
    )


def realtime_priority(text: str) -> int:
    """An argparse type: the loop's SCHED_FIFO priority (2-99)."""
    from companion.scheduling import check_priority

    try:
        return check_priority(int(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: a real-time priority is an integer 2 to 99") from exc


def add_estimate_wind_argument(parser: argparse.ArgumentParser) -> None:
    """``--estimate-wind`` / ``--no-estimate-wind``: the wind as three more states of the EKF and the
    controller's model (:mod:`companion.models.wind`), or the paper's 13 alone; left out, the
    airframe's ``estimate_wind`` decides (:func:`estimates_wind`)."""
    parser.add_argument(
        "--estimate-wind",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="estimate the wind (3 more EKF states) and lean into it, or not (default: the airframe's "
        "estimate_wind: on for hummingbird, off for paper); measured in docs/wind.md",
    )


def estimates_wind(args: argparse.Namespace) -> bool:
    """``--estimate-wind`` if given, else the ``--airframe``'s ``estimate_wind`` (the paper's
    airframe when the command has no ``--airframe``)."""
    from companion.models.airframe import DEFAULT_AIRFRAME, load_airframe

    if args.estimate_wind is not None:
        return bool(args.estimate_wind)
    return load_airframe(getattr(args, "airframe", DEFAULT_AIRFRAME)).estimate_wind


def add_input_limits_argument(parser: argparse.ArgumentParser) -> None:
    """``--input-limits``: the selector keeps the predicted body rates and thrust within the
    vehicle's limits (ControllerConfig.input_limits; docs/api.md)."""
    parser.add_argument(
        "--input-limits",
        action="store_true",
        help="keep the predicted rates and thrust within the vehicle's limits with probability 1 - p_bar",
    )


def controller_config_from(args: argparse.Namespace, **fields: Any) -> Any:
    """The ControllerConfig of the flags (``fields`` plus the wind state, :func:`estimates_wind`),
    with the disturbance's states on whatever the estimate (the camera, or the autopilot's)."""
    from companion.control.controller import ControllerConfig
    from companion.control.quadrotor_lqg import QuadrotorLqgConfig
    from companion.models.wind import WindModel

    wind = WindModel() if estimates_wind(args) else None
    return ControllerConfig(lqg=QuadrotorLqgConfig(wind=wind), **fields)
