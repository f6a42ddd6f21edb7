"""Fleets under delay and loss (issue 28): the shaped radio between vehicles
(companion.tools.fleet_link) delays a prediction by vehicle time and loses some, each receiver on
its own and the same for a seed, and a fleet still flies through it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest

from companion.control.neighbours import NeighbourTable, SharedPrediction
from companion.tools.fleet import fly_fleet_in_process
from companion.tools.fleet_link import LinkShaping, PredictionLink
from mission.fleets import fleet_missions

CAMERA_PERIOD_S = 1.0 / 30.0


def _payload(vehicle: int, time_s: float) -> bytes:
    times = np.arange(0.0, 2.01, 0.2)
    mean = np.array([5.0, 5.0, 1.2]) + times[:, None] * np.array([0.5, 0.0, 0.0])
    cov = (0.01 + 0.001 * times)[:, None, None] * np.eye(3)
    return SharedPrediction(vehicle, time_s, 0.25, times, mean, cov).to_json()


def _heard(table: NeighbourTable, now_s: float) -> dict[int, float]:
    return {p.vehicle: p.time_s for p in table.snapshot(now_s)}


def test_a_delayed_prediction_reaches_the_receiver_its_delay_later():
    """100 ms of delay: vehicle 1's neighbour table hears vehicle 2's prediction of t = 1 s not at
    1 s, nor one camera period short of 1.1 s, but at 1.1 s; vehicle 2 never hears its own."""
    link = PredictionLink(LinkShaping(delay_s=0.1), [1, 2], seed=0)
    table = NeighbourTable(1)
    link.send(2, _payload(2, 1.0), 1.0)
    for now_s in (1.0, 1.1 - CAMERA_PERIOD_S):
        for d in link.receive(1, now_s):
            table.offer(d.payload, d.sender)
        assert _heard(table, now_s) == {}
    for d in link.receive(1, 1.1):
        table.offer(d.payload, d.sender)
    assert _heard(table, 1.1) == {2: 1.0}
    assert list(link.receive(2, 10.0)) == []
    assert link.counts() == {"sent": 1, "lost": 0, "delivered": 1}


def test_unshaped_a_prediction_arrives_at_once():
    link = PredictionLink(LinkShaping(), [1, 2, 3], seed=0)
    link.send(3, b"p", 2.0)
    assert [(d.sender, d.payload) for d in link.receive(1, 2.0)] == [(3, b"p")]
    assert [d.due_s for d in link.receive(2, 2.0)] == [2.0]


def test_a_lost_prediction_never_arrives():
    """With every prediction lost, the receiver hears nothing however long it waits."""
    link = PredictionLink(LinkShaping(loss=1.0), [1, 2], seed=0)
    table = NeighbourTable(1)
    for k in range(30):
        link.send(2, _payload(2, k * CAMERA_PERIOD_S), k * CAMERA_PERIOD_S)
    for d in link.receive(1, 100.0):
        table.offer(d.payload, d.sender)
    assert table.received == 0 and _heard(table, 2.0) == {}
    assert link.counts() == {"sent": 30, "lost": 30, "delivered": 0}


def test_loss_is_per_receiver_at_its_rate_and_the_same_for_a_seed():
    """30 % loss: each receiver loses its own draws (not the same predictions), the fraction lost
    is within the exact 99.9 % interval of 0.3, and the seed fixes which."""

    def arrivals(seed: int) -> dict[int, list[float]]:
        link = PredictionLink(LinkShaping(loss=0.3), [1, 2, 3], seed=seed)
        for k in range(2000):
            link.send(1, b"p", float(k))
        return {r: [d.due_s for d in link.receive(r, 1e9)] for r in (2, 3)}

    first = arrivals(7)
    assert first == arrivals(7) and first != arrivals(8)
    assert first[2] != first[3]
    for got in first.values():
        assert binomtest(2000 - len(got), 2000, 0.3).pvalue > 1e-3


@pytest.mark.parametrize(
    "fields, problem",
    [({"delay_s": -0.1}, "delay"), ({"delay_s": float("nan")}, "delay"), ({"loss": 1.5}, "loss")],
)
def test_a_shaping_out_of_range_is_refused(fields, problem):
    with pytest.raises(ValueError, match=problem):
        LinkShaping(**fields)


@pytest.mark.slow
def test_a_head_on_pair_still_passes_through_300_ms_and_30_percent_loss():
    """head-on-2 with every prediction 300 ms late and 30 % of them lost: both arrive, no contact,
    a different flight from the unshaped one (the shaping is in the loop), and the loss is near its
    rate."""
    missions = fleet_missions("head-on-2")
    shaped = fly_fleet_in_process(missions, seed=0, link=LinkShaping(delay_s=0.3, loss=0.3))
    assert shaped.goal_reached, [v.status for v in shaped.vehicles]
    assert shaped.collisions == 0 and shaped.min_separation_m > 0.0
    counts = shaped.predictions
    assert binomtest(counts["lost"], counts["sent"], 0.3).pvalue > 1e-3
    assert counts["delivered"] <= counts["sent"] - counts["lost"]
    unshaped = fly_fleet_in_process(missions, seed=0)
    assert unshaped.predictions["lost"] == 0
    assert unshaped.min_separation_m != shaped.min_separation_m


@pytest.mark.slow
def test_windows_4_seed_6_through_100_ms_of_delay():
    """With 100 ms of delay windows-4 seed 6 locked up at 2fc9408 (docs/results.md, fleets under
    delay and loss): vehicle 4 backed off down its lane's take-off to the floor, vehicle 3 was
    boxed in at the west window's mouth with vehicle 1 waiting in front of it until the 60 s ran
    out, and vehicle 3 touched the frame. The rules it broke are tested one by one in
    tests/test_fleet_backoff.py; this flight is the whole: every vehicle arrives, no contact (at
    2fc9408 with those rules too; the estimator's changes since moved this flight, and without them
    it no longer locks up either)."""
    result = fly_fleet_in_process(fleet_missions("windows-4"), seed=6, link=LinkShaping(delay_s=0.1))
    assert result.goal_reached and result.collisions == 0


def test_lqgo_batch_shapes_a_fleets_link_and_refuses_it_for_one_vehicle(capsys):
    """`lqgo batch FLEET --delay-ms D --loss P`: the statistics carry the shaping and the losses;
    one vehicle has no predictions to shape, and a loss beyond 1 is no fraction: both refused."""
    from companion.cli import main

    shaped = ["--workers", "1", "--delay-ms", "100", "--loss", "0.1", "--json"]
    assert main(["batch", "head-on-2", "--runs", "1", *shaped]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert (stats["delay_ms"], stats["loss"]) == (100.0, 0.1) and stats["predictions"]["lost"] > 0
    assert main(["batch", "s-maze", "--runs", "1", "--loss", "0.1"]) == 2
    assert "one vehicle" in capsys.readouterr().out
    assert main(["batch", "head-on-2", "--runs", "1", "--loss", "2"]) == 2
    assert "loss must be a fraction" in capsys.readouterr().out


def test_companions_over_zenoh_fly_swap_4_through_100_ms_and_10_percent_loss(tmp_path):
    """The shaping on the real path: four companions sharing their predictions over Zenoh, each
    taking what it hears as a 100 ms, 10 %-lossy radio would bring it (``lqgo companion --delay-ms
    100 --loss 0.1``, receiver side, in vehicle time): every vehicle at its goal, no contact, and
    each companion lost about a tenth of what it heard."""
    from companion.tools.fleet_harness import fly_fleet_end_to_end
    from companion.tools.harness import HarnessConfig

    config = HarnessConfig(
        out_dir=tmp_path, quiet=True, timeout_s=150.0, companion_args=("--delay-ms", "100", "--loss", "0.1")
    )
    summary = fly_fleet_end_to_end("swap-4", config)
    assert summary["verdict"] == "SUCCESS", summary["vehicles"]
    assert summary["collisions"] == 0 and summary["inter_vehicle_collisions"] == 0
    for k in range(1, 5):
        companion = json.loads((Path(summary["run_dir"]) / f"companion-{k}-summary.json").read_text())
        link = companion["prediction_link"]
        assert link["delay_ms"] == 100.0 and link["loss"] == 0.1, link
        assert link["sent"] > 300 and binomtest(link["lost"], link["sent"], 0.1).pvalue > 1e-3, link
        assert link["delivered"] > 0.8 * link["sent"] and companion["neighbours"]["predictions_rejected"] == 0
