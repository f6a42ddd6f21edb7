"""`lqgo airframe identify LOG` (fit a vehicle's constants from a recorded flight) and
`lqgo airframe show NAME|FILE` (an airframe as the companion reads it); docs/airframes.md.

The fits (:mod:`companion.tools.identify`: numpy, scipy, pymavlink; a PX4 ULog: pyulog) are
imported when they run.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path
from typing import Any

from companion.models.airframe import (
    DEFAULT_AIRFRAME,
    AirframeError,
    airframe_toml,
    load_airframe,
    parse_airframe,
)

IDENTIFY_DESCRIPTION = """Fit the paper model's drag k_v, rate constant k_w, thrust constant k_phi and
thrust scale max_thrust_n to a recorded flight by least squares, print each fit with its residuals
and write an airframe file with the base airframe's other values. The flight: a tlog (`lqgo fly`
writes runs/<run>/flight.tlog, `lqgo companion --tlog FILE` any flight: the IMU, the camera and the
companion's setpoints), or the autopilot's own log: an ArduPilot DataFlash log (.bin: IMU, ATT,
XKF1, RATE, CTUN) or a PX4 ULog (.ulg: sensor_combined, vehicle_attitude, vehicle_local_position,
vehicle_rates_setpoint), whose velocity is the autopilot's estimate and whose commands are its own
rate targets and thrust. Exit code 0 when written, 2 when the log or the base cannot be used."""
SHOW_DESCRIPTION = "Print an airframe as the companion reads it: every value, defaults filled in."
EXIT_UNUSABLE = 2


def run_identify(args: argparse.Namespace) -> int:
    from companion.tools import identify as ident
    from companion.tools.flight_logs import read_log

    out = Path(args.out) if args.out else Path(args.log).with_name("identified.toml")
    try:
        base = load_airframe(args.base)
        result = ident.identify(read_log(args.log), base)
        text = ident.airframe_file(result, ident.identified_airframe(result, base, out.stem, args.log), base)
        parse_airframe(tomllib.loads(text), out)  # what is written must load
    except (ident.IdentifyError, AirframeError) as exc:
        print(f"lqgo airframe identify: {exc}", file=sys.stderr)
        return EXIT_UNUSABLE
    print(f"lqgo airframe identify {args.log}:")
    print(ident.report(result, base))
    out.write_text(text)
    print(f"written: {out}   (fly it: lqgo fly MISSION --airframe {out})")
    return 0


def run_show(args: argparse.Namespace) -> int:
    try:
        airframe = load_airframe(args.airframe)
    except AirframeError as exc:
        print(f"lqgo airframe show: {exc}", file=sys.stderr)
        return EXIT_UNUSABLE
    print(airframe_toml(airframe, header=[f"read from {airframe.source}"]), end="")
    return 0


def register(subparsers: Any) -> None:
    """Add `lqgo airframe identify` and `lqgo airframe show` to the lqgo dispatcher."""
    parser = subparsers.add_parser("airframe", help="airframes: identify a vehicle from a flight, show one")
    sub = parser.add_subparsers(dest="airframe_command", metavar="COMMAND", required=True)
    identify = sub.add_parser(
        "identify",
        help="fit drag, rate and thrust constants from a flight's log",
        description=IDENTIFY_DESCRIPTION,
    )
    identify.add_argument(
        "log", metavar="LOG", help="the recorded flight: a .tlog (runs/<run>/flight.tlog), .bin or .ulg"
    )
    identify.add_argument(
        "--out", metavar="FILE", help="the airframe file to write (default: identified.toml next to the log)"
    )
    identify.add_argument(
        "--base",
        metavar="NAME|FILE",
        default=DEFAULT_AIRFRAME,
        help="the airframe giving the mass, camera and every value not fitted (default %(default)s)",
    )
    identify.set_defaults(func=run_identify)
    show = sub.add_parser("show", help="print an airframe with every value", description=SHOW_DESCRIPTION)
    show.add_argument("airframe", metavar="NAME|FILE", help="a shipped airframe or a TOML file")
    show.set_defaults(func=run_show)
