"""`lqgo soak`: a long real-time run of repeated 3-Window missions there and back."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from companion.cli import add_realtime_priority_argument, add_slow_core_argument
from companion.jsonsafe import dumps
from companion.tools.soak import SoakConfig

DEFAULTS = SoakConfig()


def run_soak(args: argparse.Namespace) -> int:
    from companion.tools.rehearsal import RehearsalError
    from companion.tools.soak import soak

    config = SoakConfig(
        minutes=args.minutes,
        out_dir=Path(args.out),
        noise_scale=args.noise_scale,
        seed=args.seed,
        sample_s=args.sample,
        slow_core=args.slow_core,
        slow_core_by=args.slow_core_by,
        realtime_priority=args.realtime_priority,
    )
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)  # SIGTERM stops it as Ctrl-C does
    try:
        report = soak(config)
    except RehearsalError as exc:
        print(f"soak: {exc}", file=sys.stderr)
        return 2
    finally:
        signal.signal(signal.SIGTERM, previous)
    s = report.summary()
    print(dumps(s, indent=2))
    print(f"soak: report {config.out_dir / 'soak.json'}, figure {config.out_dir / 'soak.png'}")
    ok = report.finished and s["collisions"] == 0 and s["goals_reached"] == s["missions_flown"]
    return 0 if ok else 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("soak", help="long real-time run of repeated 3-Window missions there and back")
    p.add_argument(
        "--minutes", type=float, default=DEFAULTS.minutes, help="how long to fly (default %(default)s)"
    )
    p.add_argument("--out", default=str(DEFAULTS.out_dir), help="report folder (default %(default)s)")
    p.add_argument("--noise-scale", type=float, default=DEFAULTS.noise_scale)
    p.add_argument("--seed", type=int, default=DEFAULTS.seed)
    p.add_argument(
        "--sample", type=float, default=DEFAULTS.sample_s, help="sampling interval (s, default %(default)s)"
    )
    add_slow_core_argument(p)
    add_realtime_priority_argument(p, "the companion")
    p.set_defaults(func=run_soak, extras=("sim",))
