"""`lqgo bench --neighbours`: what a neighbour costs. The 3-Window cycle replayed (as
:mod:`companion.tools.bench` replays it) with 0 and N other vehicles' fresh shared predictions in
every cycle, round robin, against the fleet's cost targets; and the time to decode one prediction
(on a Zenoh thread, not the loop's). Its plot is ``bench-neighbours.png``."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.tools.bench import (
    FIGURES_DIR,
    Timings,
    neighbour_predictions,
    record,
    replay_quadrotor,
    timing_stats,
)

# The fleet's cost targets: with 7 neighbours the cycle's median at most 1.5x the single vehicle's,
# and every count's p99 at most 3x its own median (docs/results.md, "What a neighbour costs")
TARGET_NEIGHBOURS = 7
MEDIAN_BOUND_VS_SINGLE = 1.5
P99_BOUND_VS_OWN_MEDIAN = 3.0


def bench_neighbours(counts: list[int], repeat: int, controller_config: Any = None) -> list[dict[str, Any]]:
    """The 3-Window cycle with 0 and each of ``counts`` neighbours, replayed in one run, round
    robin (each count once per round, ``repeat`` rounds: a drift in the machine's speed falls on
    every count alike): the cycle's and the selection's median and p99 (ms), and the ratios to the
    single vehicle's."""
    from companion.control.controller import ControllerConfig
    from mission.examples import load_example

    config = controller_config or ControllerConfig()
    rec = record("3-window", config)
    timings = {n: Timings() for n in [0, *counts]}
    for _ in range(repeat):
        for n, into in timings.items():
            t = replay_quadrotor(rec, 1, config, neighbours=n, compare=False)
            for phase in ("cycle", "select"):
                into.ms[phase] += t.ms[phase]
            into.unit_ms += t.unit_ms
    rows = []
    for n, t in timings.items():
        cycle, select = timing_stats(t.ms["cycle"]), timing_stats(t.ms["select"])
        rows.append(
            {
                "neighbours": n,
                "cycle_ms_median": cycle["median"],
                "cycle_ms_p99": cycle["p99"],
                "select_ms_median": select["median"],
                "unit_ms": round(float(np.median(t.unit_ms)), 5),
            }
        )
    base = rows[0]["cycle_ms_median"]
    decode_ms = _decode_ms(neighbour_predictions(1, 0.0, load_example("3-window"), 0)[0])
    for row in rows:
        row["median_vs_single"] = round(row["cycle_ms_median"] / base, 2)
        row["p99_vs_own_median"] = round(row["cycle_ms_p99"] / row["cycle_ms_median"], 2)
        # decoding each neighbour's prediction, 30 times a second, on a Zenoh thread (not the loop's)
        row["decode_core_fraction"] = round(row["neighbours"] * 30 * decode_ms / 1e3, 4)
    return rows


def _decode_ms(prediction: Any, repeat: int = 200) -> float:
    """The median time to decode and check one shared prediction's wire form (ms)."""
    from companion.control.neighbours import SharedPrediction

    payload = prediction.to_json()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        SharedPrediction.from_json(payload)
        times.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(times))


def plot_neighbours(rows: list[dict[str, Any]], out_dir: Path = FIGURES_DIR) -> Path:
    """Cycle cost against the number of neighbours, in ms and as ratios beside the fleet's cost
    targets: ``bench-neighbours.png`` in ``out_dir``."""
    from companion.tools.plots import pyplot, save

    plt = pyplot()
    n = np.array([r["neighbours"] for r in rows])
    fig, (ax, rx) = plt.subplots(1, 2, figsize=(11, 4))
    ax.plot(n, [r["cycle_ms_median"] for r in rows], "o-", label="cycle, median")
    ax.plot(n, [r["cycle_ms_p99"] for r in rows], "s--", label="cycle, p99")
    ax.plot(n, [r["select_ms_median"] for r in rows], "^:", label="selection, median")
    ax.axhline(33.3, color="tab:red", lw=0.8)
    ax.text(n[0], 30.5, "33.3 ms camera frame", color="tab:red", fontsize=8)
    ax.set(
        xlabel="neighbours (other vehicles' shared predictions)",
        ylabel="ms",
        title="3-Window control cycle against neighbours",
        ylim=(0, max(36.0, 1.1 * max(r["cycle_ms_p99"] for r in rows))),
    )
    rx.plot(n, [r["median_vs_single"] for r in rows], "o-", label="median / single vehicle's median")
    rx.plot(n, [r["p99_vs_own_median"] for r in rows], "s--", label="p99 / own median")
    rx.axhline(MEDIAN_BOUND_VS_SINGLE, color="tab:blue", lw=0.8, ls=":")
    rx.axhline(P99_BOUND_VS_OWN_MEDIAN, color="tab:orange", lw=0.8, ls=":")
    if TARGET_NEIGHBOURS in n:
        label = f"target: {TARGET_NEIGHBOURS} neighbours, median"
        rx.plot([TARGET_NEIGHBOURS], [MEDIAN_BOUND_VS_SINGLE], "x", color="tab:red", ms=9, label=label)
    for bound in (MEDIAN_BOUND_VS_SINGLE, P99_BOUND_VS_OWN_MEDIAN):
        rx.text(n[-1], bound, f"{bound}x", va="bottom", ha="right", fontsize=8)
    top = (
        max(P99_BOUND_VS_OWN_MEDIAN, *(max(r["median_vs_single"], r["p99_vs_own_median"]) for r in rows))
        + 0.5
    )
    rx.set(xlabel="neighbours", ylabel="ratio", title="against the cost targets", ylim=(0, top))
    for a in (ax, rx):
        a.grid(alpha=0.3)
        a.legend(fontsize=8, loc="center right" if a is ax else "lower right")
    fig.tight_layout()
    path = save(fig, out_dir / "bench-neighbours.png")
    plt.close(fig)
    return path
