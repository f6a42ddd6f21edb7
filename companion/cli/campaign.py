"""`lqgo campaign FILE.toml`: Monte-Carlo campaigns on Ray; `lqgo campaign --report FILE.parquet`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

DESCRIPTION = """Fly the product of a campaign file's missions x noise_scales x winds x turbulence x
airframes x physics, seeds 0 to N-1 in every cell, as in-process flights (lqgo batch's), one Ray task
each: on this machine's cores by default, on a Ray cluster with --address. Each flight is one row of
the Parquet file (--out), rewritten as flights finish; run again, the campaign skips the rows already
there. --report FILE.parquet prints per cell the success and collision rates with exact
(Clopper-Pearson) 95% intervals and draws them. Exit code 0 when every flight ran, 1 when some failed
to run, 2 for a campaign file that cannot be flown."""

EXAMPLE = """example campaign file:
  missions = ["3-window", "s-maze"]
  noise_scales = [1.0, 2.0]
  seeds = 100                      # seeds 0 to 99 in every cell
  winds = [[0, 0, 0], [1, 0, 0]]   # optional: mean wind, east north up (m/s)
  turbulence = ["none", "light"]   # optional
  airframes = ["paper"]            # optional
  physics = ["paper", "rotorpy"]   # optional
"""


def run_campaign_command(args: argparse.Namespace) -> int:
    if args.report:
        return _report(Path(args.report), Path(args.figure) if args.figure else None)
    if not args.file:
        print("lqgo campaign: give a campaign FILE.toml (or --report FILE.parquet)", file=sys.stderr)
        return 2
    from companion.tools.campaign import CampaignError, load_campaign, run_campaign

    try:
        campaign = load_campaign(args.file)
    except CampaignError as exc:
        print(f"lqgo campaign: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path("runs") / f"campaign-{Path(args.file).stem}.parquet"
    where = f"the Ray cluster at {args.address}" if args.address else f"{args.workers or 'all'} local CPUs"
    print(f"lqgo campaign: {len(campaign.flights())} flights on {where}; rows in {out}", file=sys.stderr)
    try:
        run = run_campaign(campaign, out, args.address, args.workers, progress=not args.no_progress)
    except ConnectionError as exc:  # no Ray cluster at --address
        print(
            f"lqgo campaign: {exc} (is `ray start` running there? --address auto on its head node)",
            file=sys.stderr,
        )
        return 2
    rate = 60.0 * run.flown / run.wall_s if run.wall_s > 0 else 0.0
    print(
        f"lqgo campaign: {run.flown} flown ({run.failed} failed to run), {run.skipped} already in {out}; "
        f"{run.wall_s:.1f} s on {run.workers} CPUs ({rate:.1f} flights per minute)"
    )
    print(f"lqgo campaign: the report: lqgo campaign --report {out}")
    return 1 if run.failed else 0


def _report(path: Path, figure: Path | None) -> int:
    from companion.cli.batch import nees_line, verdicts_line
    from companion.tools.campaign import (
        MAX_FIGURE_CELLS,
        campaign_report,
        cell_name,
        factor_report,
        pooled_report,
        read_rows,
        report_figure,
    )

    if not path.exists():
        print(f"lqgo campaign: no such file {path}", file=sys.stderr)
        return 2
    rows = read_rows(path)
    report, pooled = campaign_report(rows), pooled_report(rows)
    for cell in report + ([pooled] if len(report) > 1 else []):
        s, c = cell.success, cell.collision
        errors = f", {cell.errors} failed to run" if cell.errors else ""
        clearance = "-" if cell.min_clearance_m is None else f"{cell.min_clearance_m:.3f} m"
        print(
            f"{cell_name(cell.cell)}: {s.runs} flights{errors}\n"
            f"  success   {s.count:5d}  {100 * s.rate:6.2f}%  95% [{100 * s.low:.2f}, {100 * s.high:.2f}]%\n"
            f"  collision {c.count:5d}  {100 * c.rate:6.2f}%  95% [{100 * c.low:.2f}, {100 * c.high:.2f}]%"
            f"   minimum clearance {clearance}\n"
            f"  {verdicts_line(cell.verdicts)}\n"
            f"  estimator: EKF resets {cell.ekf_resets}; {nees_line(cell.nees.to_dict())}"
        )
    figure = figure or path.with_suffix(".png")
    if len(report) <= MAX_FIGURE_CELLS:
        print(f"figure: {report_figure(report, figure)}")
        return 0
    factors = [("all flights", pooled), *factor_report(rows)]
    drawn = report_figure([cell for _, cell in factors], figure, [name for name, _ in factors])
    print(f"figure: {drawn} (by factor: {len(report)} cells, over {MAX_FIGURE_CELLS} to draw one by one)")
    return 0


def register(subparsers: Any) -> None:
    """Add `lqgo campaign` to the lqgo dispatcher."""
    p = subparsers.add_parser(
        "campaign",
        help="Monte-Carlo campaign on Ray (missions x noise x wind x airframe x physics x seeds)",
        description=DESCRIPTION,
        epilog=EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", nargs="?", metavar="FILE.toml", help="the campaign file")
    p.add_argument("--out", metavar="FILE.parquet", help="the results (default runs/campaign-NAME.parquet)")
    p.add_argument(
        "--address", help="a Ray cluster to run on (e.g. ray://head:10001 or auto); default: local"
    )
    p.add_argument("--workers", type=int, help="local CPUs to fly on (default: all)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--report", metavar="FILE.parquet", help="report on a campaign's results instead")
    p.add_argument(
        "--figure", metavar="FILE.png", help="with --report: where the figure goes (default beside it)"
    )
    p.set_defaults(func=run_campaign_command, extras=("sim", "campaign"))
