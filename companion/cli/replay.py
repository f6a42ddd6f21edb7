"""`lqgo replay FILE.tlog`: turn a recorded flight into a Rerun recording (companion.tools.replay)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

DESCRIPTION = """Replay a tlog (what `lqgo companion --tlog` writes; `lqgo fly` leaves
RUN/flight.tlog) into a Rerun recording on the vehicle's clock: the autopilot's ODOMETRY estimate
with its covariance, the simulator's truth if it is in the tlog, the companion's setpoints, the
attitude, the camera's angles, mode changes and STATUSTEXTs, over the mission's world. Open the
recording with `rerun FILE.rrd`. Exit code 0 when the recording was written, 2 when the tlog or the
mission cannot be read."""


def run_replay(args: argparse.Namespace) -> int:
    from companion.tools.replay import default_recording, replay
    from companion.tools.tlog import TlogError
    from mission.schema import MissionError, load_mission

    tlog = Path(args.tlog)
    mission_file = Path(args.mission) if args.mission else tlog.with_name("mission.json")
    try:
        mission = load_mission(mission_file) if args.mission or mission_file.exists() else None
        out = Path(args.out) if args.out else default_recording(tlog)
        result = replay(tlog, out, mission, live=args.rerun)
    except (TlogError, MissionError) as exc:
        print(f"lqgo replay: {exc}", file=sys.stderr)
        return 2
    kinds = ", ".join(f"{kind} {n}" for kind, n in sorted(result.logged.items())) or "nothing to show"
    world = (
        f"the world of {mission_file}" if mission else "no world (no mission.json beside it; --mission FILE)"
    )
    print(f"lqgo replay: {result.messages} messages read; logged {kinds}; {world}")
    print(f"lqgo replay: wrote {result.recording} (open it with: rerun {result.recording})")
    return 0


def register(subparsers: Any) -> None:
    """Add `lqgo replay` to the lqgo dispatcher."""
    parser = subparsers.add_parser(
        "replay", help="turn a tlog into a Rerun 3-D recording", description=DESCRIPTION
    )
    parser.add_argument("tlog", metavar="FILE.tlog", help="the tlog to replay")
    parser.add_argument(
        "--mission",
        metavar="FILE",
        help="the mission flown (default: mission.json beside the tlog, if there)",
    )
    parser.add_argument(
        "--out", metavar="FILE.rrd", help="the recording (default: FILE.replay.rrd beside it)"
    )
    parser.add_argument("--rerun", action="store_true", help="show it in a Rerun viewer as well")
    parser.set_defaults(func=run_replay, extras=("view",))
