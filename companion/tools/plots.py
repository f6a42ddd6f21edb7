"""Figures: the obstacle drawing, top views of missions and flights, saving (matplotlib, Agg).

Used by ``lqgo planar`` / ``montecarlo`` (Figs. 2-6), ``lqgo fly`` (Figs. 1, 7, 8a and the wind)
and ``lqgo sweep`` (Fig. 8b). Everything is drawn in the paper's world frame (x east, y north, m).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from companion.geometry import Box, Obstacle, Sphere

WIND_PANEL_MARGIN_MPS = 1.5  # wind.png: each panel spans the true wind +- this


def pyplot():
    """matplotlib.pyplot on the file-only Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def footprint(o: Obstacle) -> Obstacle:
    """The top-view (x, y) footprint of a 3-D obstacle; 2-D obstacles unchanged."""
    if o.dim == 2:
        return o
    if isinstance(o, Sphere):
        return Sphere(o.center[:2], o.radius)
    R = None if o.rotation is None else np.asarray(o.rotation)[:2, :2]
    return Box(o.lo[:2], o.hi[:2], R)


def draw_obstacles(ax, obstacles: Sequence[Obstacle], **style: Any) -> None:
    """Discs as outlines, boxes (rotated or not) as polygons, in top view."""
    import matplotlib.patches as mpatches

    for o in map(footprint, obstacles):
        if isinstance(o, Sphere):
            ax.add_patch(mpatches.Circle(o.center, o.radius, fill=False, **style))
        else:
            corners = np.array(
                [[o.lo[0], o.lo[1]], [o.hi[0], o.lo[1]], [o.hi[0], o.hi[1]], [o.lo[0], o.hi[1]]]
            )
            ax.add_patch(mpatches.Polygon((corners - o.center) @ o.R.T + o.center, closed=True, **style))


def draw_mission_top(ax, mission, title: str) -> None:
    """Walls (grey), the guiding path (red) and the lab bounds of a mission, in top view."""
    draw_obstacles(ax, mission.world.obstacles, facecolor="#777777", edgecolor="k", alpha=0.6)
    ax.plot(*mission.path[:, :2].T, "r-", lw=1, label="guiding path")
    lo, hi = mission.world.bounds_lo, mission.world.bounds_hi
    ax.set(
        aspect="equal",
        xlim=(lo[0], hi[0]),
        ylim=(lo[1], hi[1]),
        xlabel="x east (m)",
        ylabel="y north (m)",
        title=title,
    )


def draw_moving_top(ax, world, times_s: np.ndarray, positions_m: np.ndarray) -> None:
    """Each moving obstacle's mean track over the flight (dotted) and, at its closest approach to
    the vehicle, its footprint beside the vehicle's (same colour), in top view."""
    import matplotlib.patches as mpatches

    for j, moving in enumerate(world.moving):
        centres, _ = moving.at(times_s)
        colour = f"C{(j + 1) % 10}"
        k = int(np.argmin(np.linalg.norm(centres - positions_m, axis=1)))  # centre to centre
        ax.plot(*centres[:, :2].T, ":", color=colour, lw=1)
        draw_obstacles(ax, [moving.placed(float(times_s[k]))], facecolor=colour, edgecolor=colour, alpha=0.6)
        ax.add_patch(
            mpatches.Circle(positions_m[k, :2], world.robot_radius_m, fill=False, color=colour, lw=1.5)
        )
        ax.plot([], [], "s", color=colour, alpha=0.5, label=f"moving {j} at t = {times_s[k]:.1f} s (closest)")


def save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    fig.clf()
    return path


def flight_figures(
    mission, times_s: Sequence[float], positions_m: Sequence[Sequence[float]], out: Path
) -> list[Path]:
    """A flight's true trace: top view with walls and path (Figs. 1, 7), x/y/z over time (Fig. 8a)."""
    plt = pyplot()
    P, t = np.array(positions_m), np.array(times_s)
    top, ax = plt.subplots(figsize=(9, 5))
    draw_mission_top(ax, mission, f"{mission.name}: top view (walls grey; markers at 4 Hz)")
    ax.plot(*P[:, :2].T, "b-", lw=1.5, label="true trace")
    step = max(1, int(round(len(t) / max(t[-1] - t[0], 1e-9) / 4)))  # 4 Hz markers, as Fig. 1
    ax.plot(*P[::step, :2].T, "bo", ms=3)
    draw_moving_top(ax, mission.world, t, P)
    ax.legend(loc="upper right", fontsize=8)
    paths = [save(top, out / "top_view.png")]
    fig, ax = plt.subplots(figsize=(9, 4))
    for k, label in enumerate(("x", "y", "z")):
        ax.plot(t - t[0], P[:, k], label=label)
    ax.set(xlabel="time (s)", ylabel="position (m)", title=f"{mission.name}: position over time (Fig. 8a)")
    ax.legend()
    paths.append(save(fig, out / "xyz_over_time.png"))
    plt.close("all")
    return paths


def fleet_figures(
    name: str, missions, times_s: np.ndarray, traces_m: np.ndarray, separation_m: np.ndarray, out: Path
) -> list[Path]:
    """A fleet's flight: every vehicle's true trace in one top view (start o, goal x), and the
    smallest surface-to-surface separation between two vehicles over time. ``traces_m`` (n, N, 3),
    ``separation_m`` (n,) at ``times_s`` (n,)."""
    plt = pyplot()
    top, ax = plt.subplots(figsize=(8, 8) if missions[0].world.bounds_hi[1] > 6 else (9, 5))
    draw_mission_top(ax, missions[0], f"{name}: top view of {len(missions)} vehicles' true traces")
    ax.lines[0].remove()  # the first vehicle's guiding path: each is drawn below, in its colour
    for k, mission in enumerate(missions):
        colour = f"C{k % 10}"
        ax.plot(*mission.path[:, :2].T, ":", color=colour, lw=1)
        ax.plot(*traces_m[:, k, :2].T, "-", color=colour, lw=1.5, label=f"vehicle {k + 1}")
        ax.plot(*mission.start[:2], "o", color=colour)
        ax.plot(*mission.goal[:2], "x", color=colour, ms=9)
    draw_moving_top(ax, missions[0].world, times_s, traces_m[:, 0])
    ax.legend(loc="upper right", fontsize=7, ncol=2)
    paths = [save(top, out / "top_view.png")]
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(times_s - times_s[0], separation_m, "k-", lw=1.2)
    ax.axhline(0.0, color="r", lw=1, label="contact")
    k = int(np.argmin(separation_m))
    ax.plot(times_s[k] - times_s[0], separation_m[k], "ro", label=f"closest: {separation_m[k]:.2f} m")
    ax.set(
        xlabel="time (s)",
        ylabel="separation (m)",
        title=f"{name}: smallest separation between two vehicles (surface to surface)",
        ylim=(min(-0.1, float(separation_m.min()) - 0.1), float(np.percentile(separation_m, 95)) + 0.5),
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(save(fig, out / "separation.png"))
    plt.close("all")
    return paths


def wind_figure(
    name: str,
    estimate: tuple[np.ndarray, np.ndarray, np.ndarray],
    truth: tuple[np.ndarray, np.ndarray],
    out: Path,
) -> Path:
    """The companion's wind estimate with its +-2 sigma band against the true wind at the vehicle,
    east, north and up (m/s) over vehicle time, one panel each: ``out/wind.png``.

    ``estimate`` = (times_s (n,), winds_enu_mps (n, 3), sigmas_mps (n, 3)), n = 0 when the companion
    does not estimate the wind; ``truth`` = (times_s (m,), winds_enu_mps (m, 3)). Each panel spans
    the true wind +- ``WIND_PANEL_MARGIN_MPS``; estimates beyond it are marked on the panel's edge."""
    plt = pyplot()
    (t_est, w_est, s_est), (t_true, w_true) = estimate, truth
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for k, (ax, axis) in enumerate(zip(axes, ("east", "north", "up"))):
        ax.plot(t_true, w_true[:, k], color="k", lw=0.8, label="true wind at the vehicle (simulator)")
        lo, hi = w_est[:, k] - 2.0 * s_est[:, k], w_est[:, k] + 2.0 * s_est[:, k]
        ax.fill_between(t_est, lo, hi, color="C0", alpha=0.25, lw=0, label="estimate +-2 sigma")
        ax.plot(t_est, w_est[:, k], color="C0", lw=1.8, label="companion's estimate (EKF)")
        bottom, top = w_true[:, k].min() - WIND_PANEL_MARGIN_MPS, w_true[:, k].max() + WIND_PANEL_MARGIN_MPS
        _mark_off_scale(ax, t_est, w_est[:, k], bottom, top)
        ax.set(ylim=(bottom, top), ylabel=f"wind {axis} (m/s)")
        ax.grid(alpha=0.3)
    legend = {
        label: h for ax in axes for h, label in zip(*ax.get_legend_handles_labels())
    }  # one legend, 3 panels
    axes[0].legend(legend.values(), legend.keys(), loc="upper right", fontsize=8, ncol=2)
    axes[-1].set_xlabel("vehicle time (s)")
    if t_est.size:
        axes[-1].set_xlim(t_est[0], t_est[-1])
    what = "estimated vs true" if t_est.size else "true (the companion does not estimate it)"
    axes[0].set_title(f"{name}: wind at the vehicle, {what}; world ENU")
    path = save(fig, out / "wind.png")
    plt.close("all")
    return path


def _mark_off_scale(ax, t: np.ndarray, values: np.ndarray, bottom: float, top: float) -> None:
    """Triangles on the panel's edge where ``values`` leave [bottom, top]."""
    for beyond, edge, marker in ((values > top, top, "^"), (values < bottom, bottom, "v")):
        if beyond.any():
            ax.plot(
                t[beyond],
                np.full(beyond.sum(), edge),
                marker,
                color="C0",
                ms=6,
                clip_on=False,
                label="estimate off the scale",
            )


def sweep_figure(mission, runs: list[dict[str, Any]], out: Path) -> Path:
    """xy traces of one mission at several noise levels in one top view (Fig. 8b)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 5))
    draw_mission_top(ax, mission, f"{mission.name}: true xy traces for each noise level (Fig. 8b)")
    for run, color in zip(runs, plt.cm.viridis(np.linspace(0, 0.9, len(runs)))):
        trace = np.loadtxt(run["truth_csv"], delimiter=",", skiprows=1, ndmin=2)
        outcome = "goal" if run["goal_reached"] else "no goal"
        ax.plot(
            trace[:, 1],
            trace[:, 2],
            color=color,
            lw=1.5,
            label=f"{run['noise_scale']:g}x noise: {outcome}, {run['collisions']} collisions, "
            f"clearance {run['min_clearance_m']:.2f} m",
        )
    ax.legend(fontsize=7, loc="lower left")
    path = save(fig, out / f"sweep-{mission.name}.png")
    plt.close("all")
    return path
