"""`lqgo campaign` (companion.tools.campaign): the campaign file, flights on a real local Ray
cluster streamed into Parquet, resumed, the same flights as `lqgo batch`, and the report's exact
intervals."""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from companion.cli import main
from companion.tools.batch import fly_batch
from companion.tools.campaign import (
    CELL_FIELDS,
    Campaign,
    CampaignError,
    FlightSpec,
    Rate,
    campaign_from,
    campaign_report,
    factor_report,
    fly_spec,
    load_campaign,
    read_rows,
    run_campaign,
)
from companion.tools.harness import free_port
from companion.tools.inprocess import FlightResult
from mission.examples import resolve_mission

SMALL = Campaign(missions=("3-window",), noise_scales=(1.0,), seeds=2)


def test_a_campaign_file_names_its_lists_and_the_seeds(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(
        'missions = ["3-window", "s-maze"]\nnoise_scales = [1.0, 2]\nseeds = 3\n'
        'winds = [[0, 0, 0], [1.0, 0, 0]]\nturbulence = ["none"]\nphysics = ["paper", "rotorpy"]\n'
    )
    campaign = load_campaign(path)
    assert campaign.airframes == ("paper",)  # optional lists keep their defaults
    flights = campaign.flights()
    assert len(flights) == 2 * 2 * 2 * 1 * 1 * 2 * 3
    assert [f.seed for f in flights[:4]] == [0, 1, 2, 0]  # seeds 0 to N-1 in every cell, cell by cell
    assert len({f.key for f in flights}) == len(flights)


@pytest.mark.parametrize(
    "data, says",
    [
        ({"missions": ["3-window"], "noise_scales": [1.0]}, "seeds is required"),
        ({"missions": ["3-window"], "noise_scales": [1.0], "seeds": 0}, "seeds must be a whole number >= 1"),
        ({"missions": ["nowhere"], "noise_scales": [1.0], "seeds": 2}, "mission 'nowhere'"),
        ({"missions": ["3-window"], "noise_scales": [-1], "seeds": 2}, "noise_scales must be numbers >= 0"),
        ({"missions": ["3-window"], "noise_scales": [1], "seeds": 2, "winds": [[1, 0]]}, "winds must be"),
        ({"missions": ["3-window"], "noise_scales": [1], "seeds": 2, "turbulence": ["gale"]}, "turbulence"),
        ({"missions": ["3-window"], "noise_scales": [1], "seeds": 2, "airframes": ["zeppelin"]}, "airframe"),
        (
            {"missions": ["3-window"], "noise_scales": [1], "seeds": 2, "wind": [[1, 0, 0]]},
            "unknown key 'wind'",
        ),
    ],
)
def test_a_campaign_that_cannot_be_flown_is_refused_with_its_reason(data, says):
    with pytest.raises(CampaignError, match=says):
        campaign_from(data)


@pytest.mark.slow
def test_a_flight_that_raises_is_a_failed_row_with_every_column(tmp_path):
    _, data = resolve_mission("3-window")
    mission_file = tmp_path / "mine.json"
    mission_file.write_text(json.dumps({**data, "name": "mine"}))
    spec = FlightSpec(str(mission_file), 1.0, 0.0, 0.0, 0.0, "none", "paper", "paper", 0)
    good = fly_spec(spec)
    assert good["mission"] == str(mission_file) and good["key"] == spec.key  # the campaign's names
    bad = fly_spec(FlightSpec("no-such-mission", 1.0, 0.0, 0.0, 0.0, "none", "paper", "paper", 0))
    assert good["status"] == "goal_reached" and good["error"] is None
    assert (good["verdict"], good["verdict_detail"]) == ("SUCCESS", "SUCCESS")
    assert bad["status"] == "error" and "no-such-mission" in bad["error"] and bad["verdict"] is None
    assert set(bad) == set(good)
    result_fields = set(FlightResult.__dataclass_fields__) | {"verdict", "verdict_detail"}
    assert result_fields | set(CELL_FIELDS) | {"key", "error", "wall_s"} == set(good)


@pytest.mark.slow
def test_the_report_gives_exact_intervals_per_cell(tmp_path, capsys):
    none_of_50, all_of_50 = Rate.of(0, 50), Rate.of(50, 50)
    assert none_of_50.low == 0.0 and none_of_50.high == pytest.approx(1 - 0.025 ** (1 / 50))
    assert all_of_50.high == 1.0 and all_of_50.low == pytest.approx(0.025 ** (1 / 50))
    row = fly_spec(FlightSpec("3-window", 1.0, 0.0, 0.0, 0.0, "none", "paper", "paper", 0))
    rows = [row, {**row, "seed": 1, "status": "collided", "collisions": 2}, {**row, "status": "error"}]
    (cell,) = campaign_report(rows)
    assert (cell.success.count, cell.success.runs, cell.collision.count, cell.errors) == (1, 2, 1, 1)
    # by verdict, judged from the row's fields (the collided row still says SUCCESS in its column)
    assert cell.verdicts == {"SUCCESS": 1, "COLLIDED": 1, "FAILSAFE": 0, "GOAL_NOT_REACHED": 0}
    from companion.tools.campaign import write_rows

    path = tmp_path / "r.parquet"
    write_rows(path, rows)
    assert main(["campaign", "--report", str(path)]) == 0
    said = capsys.readouterr().out
    assert "3-window x1" in said and "1 failed to run" in said and "95% [" in said
    assert "verdicts: SUCCESS 1, COLLIDED 1, FAILSAFE 0, GOAL_NOT_REACHED 0" in said
    # the estimator over the flights that ran: their NEES samples pooled as lqgo batch pools them
    assert cell.nees.samples == 2 * len(row["nees_samples"]) > 0 and cell.nees.dof == 6
    assert cell.nees.mean == pytest.approx(np.mean(row["nees_samples"]))
    assert cell.ekf_resets == 2 * row["ekf_resets"]
    assert f"estimator: EKF resets {cell.ekf_resets}; NEES (6 DOF, {cell.nees.samples} samples)" in said
    assert Path(said.split("figure: ")[1].strip()).exists()
    assert not math.isnan(cell.success.low)


def _row(mission: str, drag: float, yaw: float, seed: int, collided: bool) -> dict:
    """A flown row as the campaign writes it (the fields the report reads)."""
    cell = dict(
        zip(CELL_FIELDS, (mission, 1.0, 0.0, 0.0, 0.0, "light", "paper", "rotorpy", 1.0, drag, 1.0, yaw))
    )
    return {
        **cell,
        "seed": seed,
        "status": "collided" if collided else "goal_reached",
        "goal_reached": not collided,
        "collisions": int(collided),
        "min_clearance_m": -0.01 if collided else 0.1,
        "true_distance_at_goal_m": None if collided else 0.05,
    }


def test_a_campaign_of_many_cells_is_drawn_by_factor(tmp_path, capsys):
    """One flight in each of 2 x 2 x 10 = 40 cells (more than a figure can name one by one): the
    figure pools the flights by each field that varies, each value's rates with their intervals."""
    rows = [
        _row(mission, drag, yaw, seed=k, collided=(drag == 3.0 and yaw == 0.0 and mission == "s-maze"))
        for k, (mission, drag, yaw) in enumerate(
            (m, d, y) for m in ("3-window", "s-maze") for d in (0.5, 3.0) for y in range(0, 360, 36)
        )
    ]
    rows = [{**r, "yaw_deg": float(r["yaw_deg"])} for r in rows]
    factors = dict(factor_report(rows))
    assert list(factors)[:4] == ["mission 3-window", "mission s-maze", "drag_scale 0.5", "drag_scale 3"]
    assert len(factors) == 2 + 2 + 10  # the fields that vary, each value once
    assert (factors["mission s-maze"].collision.count, factors["mission s-maze"].collision.runs) == (1, 20)
    assert (factors["drag_scale 0.5"].success.count, factors["yaw_deg 0"].success.count) == (20, 3)
    from companion.tools.campaign import write_rows

    path = tmp_path / "many.parquet"
    write_rows(path, rows)
    assert main(["campaign", "--report", str(path)]) == 0
    said = capsys.readouterr().out
    assert "(by factor: 40 cells, over 24 to draw one by one)" in said
    assert Path(said.split("figure: ")[1].split(" (by factor")[0]).stat().st_size > 10_000


@contextlib.contextmanager
def _ray_head() -> Iterator[str]:
    """A real Ray cluster of one node (`ray start --head --block`), its GCS address given; ended by
    ending that command, which takes its own processes with it: never `ray stop`, which ends every
    Ray on the machine (another campaign beside the suite). Token authentication, as Ray asks, set
    the same on the cluster and its clients (RAY_AUTH_MODE, the caller's)."""
    port = free_port(socket.SOCK_STREAM)
    argv = [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--block", "--num-cpus", "2"]
    argv += ["--port", str(port), "--include-dashboard=false"]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    head = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    lines: queue.Queue[str | None] = queue.Queue()
    threading.Thread(target=lambda: [*map(lines.put, head.stdout), lines.put(None)], daemon=True).start()
    said: list[str] = []
    try:
        while not said or "Ray runtime started" not in said[-1]:
            line = lines.get(timeout=300)  # a deadline for a head that hangs, not a timing
            assert line is not None, "ray start ended:\n" + "".join(said)
            said.append(line)
        yield f"127.0.0.1:{port}"
    finally:
        head.terminate()
        head.wait(timeout=300)


@pytest.mark.slow
def test_a_campaign_streams_parquet_rows_on_a_ray_cluster_and_a_local_one_and_resumes(tmp_path, monkeypatch):
    """`ray start --head` (a real cluster of one node), the campaign with its address (the
    project's code shipped to its workers as py_modules); then a local campaign while that cluster
    still runs: it starts one of its own, as asked, and flies the same rows as the cluster and as
    `lqgo batch`; run again it flies nothing; with one more seed, on the cluster, only that one."""
    monkeypatch.setenv("RAY_AUTH_MODE", "token")
    with _ray_head() as address:
        on_cluster = tmp_path / "cluster.parquet"
        cluster = run_campaign(SMALL, on_cluster, address=address, progress=False)
        assert (cluster.flown, cluster.failed) == (2, 0) and len(read_rows(on_cluster)) == 2
        out = tmp_path / "local.parquet"
        local = run_campaign(SMALL, out, workers=1, progress=False)
        assert (local.flown, local.skipped, local.failed) == (2, 0, 0)
        assert local.workers == 1  # its own cluster of 1 CPU, not the 2-CPU one
        rows = read_rows(out)
        assert [r["seed"] for r in rows] == [0, 1] and all(r["status"] == "goal_reached" for r in rows)
        assert [r["min_clearance_m"] for r in read_rows(on_cluster)] == [r["min_clearance_m"] for r in rows]
        # the same flights as lqgo batch: same seeds, same flight loop, bit for bit the same score
        _, data = resolve_mission("3-window")
        batch, _ = fly_batch(data, runs=2, noise_scale=1.0, first_seed=0, workers=1)
        for result, row in zip(batch, rows):
            assert (row["min_clearance_m"], row["time_to_goal_s"]) == (
                result.min_clearance_m,
                result.time_to_goal_s,
            )
        again = run_campaign(SMALL, out, workers=2, progress=False)
        assert (again.flown, again.skipped) == (0, 2)  # nothing flown twice
        more = run_campaign(Campaign(("3-window",), (1.0,), 3), out, address=address, progress=False)
        assert (more.flown, more.skipped) == (1, 2)
        assert [r["seed"] for r in read_rows(out)] == [0, 1, 2]  # the flights' order, not the finishing one
