"""`lqgo sweep`: one mission at several noise levels, and the paper's Fig. 8b."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from companion.fly import _flat, resolve_mission


def sweep_figure(runs: list[dict[str, Any]], out: Path) -> Path:
    """xy traces of every run in one top view with the walls (Fig. 8b)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from companion.planar_demo import _draw_obstacles, _save

    mission, _ = resolve_mission(runs[0]["mission"])
    fig, ax = plt.subplots(figsize=(9, 5))
    _draw_obstacles(ax, [_flat(o) for o in mission.world.obstacles], facecolor="#777777", edgecolor="k", alpha=0.6)
    ax.plot(*mission.path[:, :2].T, "r-", lw=0.8, label="guiding path")
    for run, color in zip(runs, plt.cm.viridis(np.linspace(0, 0.9, len(runs)))):
        trace = np.loadtxt(run["truth_csv"], delimiter=",", skiprows=1, ndmin=2)
        outcome = "goal" if run["goal_reached"] else "no goal"
        ax.plot(trace[:, 1], trace[:, 2], color=color, lw=1.5,
                label=f"{run['noise_scale']:g}x noise: {outcome}, {run['collisions']} collisions, "
                      f"clearance {run['min_clearance_m']:.2f} m")
    lo, hi = mission.world.bounds_lo, mission.world.bounds_hi
    ax.set(aspect="equal", xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel="x east (m)", ylabel="y north (m)",
           title=f"{mission.name}: true xy traces for each noise level (Fig. 8b)")
    ax.legend(fontsize=7, loc="lower left")
    path = _save(fig, out / f"sweep-{mission.name}.png")
    plt.close("all")
    return path
