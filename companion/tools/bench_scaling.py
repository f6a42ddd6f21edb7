"""`lqgo bench --scaling`: how selection's cost grows, with the number of obstacles (random boxes
in a cube) and with the guiding path's segments, with and without the broad phase; plotted as
``bench-scaling-obstacles.png`` and ``bench-scaling-segments.png``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from companion.tools.bench import FIGURES_DIR, REPEAT

Array = NDArray[np.float64]


def _scaling_setup():
    from companion.control.controller import LqgObstacleController
    from companion.lqg import time_grid
    from companion.models import quadrotor as quad
    from companion.models import wind as air
    from mission.examples import load_example

    params = quad.QuadrotorParams()
    controller = LqgObstacleController(load_example("3-window"), params)
    layout = controller.lqg.config.states
    x_hat = air.hover_state(np.zeros(3), 0.0, params, layout)
    x_hat[3] = 0.5  # moving east at 0.5 m/s
    model, x_bar = controller.lqg.model_for(x_hat)
    model.prediction(time_grid(4.0, 0.05))
    n_other = layout.n - 6
    P = np.diag(np.r_[np.full(3, 1e-4), np.full(3, 1e-3), np.full(n_other, 1e-4)])
    return model, controller.lqg.deviation(x_hat, x_bar), controller.lqg.model_cov(P)


def random_boxes(
    count: int, world_m: float, rng: np.random.Generator, keep_clear: Array | None = None
) -> list:
    """``count`` axis-aligned boxes (0.2-1 m a side) uniform in a cube of side ``world_m``
    centred on the origin, none within 1.5 m of the points ``keep_clear``."""
    from companion.geometry import Box

    boxes: list = []
    while len(boxes) < count:
        centre = rng.uniform(-world_m / 2, world_m / 2, size=(2 * count, 3))
        if keep_clear is not None:
            d = np.min(np.linalg.norm(centre[:, None] - keep_clear[None], axis=2), axis=1)
            centre = centre[d > 1.5]
        half = rng.uniform(0.1, 0.5, size=(len(centre), 3))
        boxes += [Box(c - h, c + h) for c, h in zip(centre, half)]
    return boxes[:count]


def _time_select(model, dx, path, union, P, repeat: int, broad_phase: bool = True) -> float:
    from companion.lqg import select_target

    best = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        select_target(model, dx, path, union, 0.03, 4.0, "halfspace", dt=0.05, P0=P, broad_phase=broad_phase)
        best.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(best))


SCALING_WORLD_M = 50.0  # side of the cube (centred on the start) the random boxes fill
SCALING_PATH_M = 20.0  # length of the scaling guiding path (a wave heading east)


def scaling(repeat: int = REPEAT, seed: int = 0) -> dict[str, list[dict[str, float]]]:
    """Selection cost (median ms) as the obstacles grow (10 to 10,000 random boxes in a 50 m
    cube, a 10-segment 20 m path) and as the path grows (10 to 1,000 segments, 1,000 boxes).
    ``no_broad_phase`` is the same selection with every obstacle tested (the narrow phase alone)."""
    from companion.geometry import ObstacleUnion

    model, dx, P = _scaling_setup()
    rng = np.random.default_rng(seed)
    out: dict[str, list[dict[str, float]]] = {"obstacles": [], "segments": []}

    def path_of(segments: int, length_m: float) -> Array:
        t = np.linspace(0.0, 1.0, segments + 1)
        return np.column_stack([length_m * t, 1.5 * np.sin(6 * np.pi * t), 1.0 + 0.5 * np.sin(4 * np.pi * t)])

    path = path_of(10, SCALING_PATH_M)
    for count in (10, 100, 1000, 10000):
        union = ObstacleUnion.of(random_boxes(count, SCALING_WORLD_M, rng, path), dim=3)
        row = {"size": count, "select_ms": _time_select(model, dx, path, union, P, repeat)}
        if count <= 1000:
            row["no_broad_phase_ms"] = _time_select(
                model, dx, path, union, P, max(1, repeat // 2), broad_phase=False
            )
        out["obstacles"].append(row)
    union = ObstacleUnion.of(random_boxes(1000, SCALING_WORLD_M, rng, path_of(1000, SCALING_PATH_M)), dim=3)
    for segments in (10, 30, 100, 300, 1000):
        path = path_of(segments, SCALING_PATH_M)
        row = {"size": segments, "select_ms": _time_select(model, dx, path, union, P, repeat)}
        out["segments"].append(row)
    return out


def plot_scaling(results: dict[str, list[dict[str, float]]], out_dir: Path = FIGURES_DIR) -> list[Path]:
    """The scaling curves, one figure per key of ``results``: ``bench-scaling-{key}.png`` in ``out_dir``."""
    from companion.tools.plots import pyplot, save

    plt = pyplot()
    paths = []
    for key, xlabel, title in (
        ("obstacles", "random boxes in the world", "Selection cost vs obstacles (10 segments)"),
        ("segments", "guiding-path segments", "Selection cost vs path length (1,000 boxes)"),
    ):
        rows = results[key]
        x = np.array([r["size"] for r in rows], dtype=float)
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.loglog(x, [r["select_ms"] for r in rows], "o-", label="continuous, with broad phase")
        if any("no_broad_phase_ms" in r for r in rows):
            sub = [r for r in rows if "no_broad_phase_ms" in r]
            ax.loglog(
                [r["size"] for r in sub],
                [r["no_broad_phase_ms"] for r in sub],
                "s--",
                label="continuous, every obstacle tested",
            )
        ref = rows[0]["select_ms"] * x / x[0]
        ax.loglog(x, ref, ":", color="grey", label="linear growth")
        ax.axhline(33.3, color="tab:red", lw=0.8)
        ax.text(x[0], 36, "33.3 ms camera frame", color="tab:red", fontsize=8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("select_target median (ms)")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        paths.append(save(fig, out_dir / f"bench-scaling-{key}.png"))
        plt.close(fig)
    return paths
