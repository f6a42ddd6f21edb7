"""A neighbour's prediction is not believed as it claims (docs/safety.md): one forged packet can
neither freeze a vehicle's view of a neighbour nor blind the fleet to it nor make a keep-out that
never ends, and nothing in it can overflow the selection's arithmetic. Each is refused and counted,
never a hold."""

from __future__ import annotations

import numpy as np

from companion.control.neighbours import NeighbourConfig, NeighbourTable, SharedPrediction


def _prediction(vehicle: int, time_s: float, mean_m: float = 5.0, radius_m: float = 0.25) -> SharedPrediction:
    times = np.array([0.0, 0.5, 1.0])
    mean = np.array([[mean_m, 5.0, 1.0], [mean_m + 0.5, 5.0, 1.0], [mean_m + 1.0, 5.0, 1.0]])
    cov = np.repeat(np.eye(3)[None] * 0.01, 3, axis=0)
    return SharedPrediction(vehicle, time_s, radius_m, times, mean, cov)


def _table(now_s: float = 100.0) -> NeighbourTable:
    table = NeighbourTable(1)
    table.snapshot(now_s)  # the receiver's clock, as every cycle gives it
    return table


def test_a_prediction_from_the_far_future_cannot_freeze_a_neighbour():
    table = _table()
    table.offer(_prediction(2, 1e9).to_json(), 2)  # claims to be from the far future
    table.offer(_prediction(2, 1e300).to_json(), 2)  # the knot times would collapse
    assert table.rejected == 2 and "window" in table.last_problem
    table.offer(_prediction(2, 100.1).to_json(), 2)  # the real one: still taken
    assert [p.time_s for p in table.snapshot(100.2)] == [100.1]


def test_a_prediction_on_another_vehicles_key_or_for_this_vehicle_is_refused():
    table = _table()
    table.offer(_prediction(3, 100.0).to_json(), 2)  # vehicle 2's key, vehicle 3's prediction
    table.offer(_prediction(1, 100.0).to_json(), 1)  # claims to be the receiver itself
    assert table.rejected == 2 and table.snapshot(100.0) == ()


def test_numbers_beyond_the_lab_are_refused_before_they_reach_the_kernels():
    table = _table()
    table.offer(_prediction(2, 100.0, mean_m=1e200).to_json(), 2)  # finite, yet squares to inf
    assert table.rejected == 1 and "out of bounds" in table.last_problem
    payload = _prediction(2, 100.0).to_json().replace(b'"times_s":[0.0,0.5,1.0]', b'"times_s":[0.0,0.5,1e9]')
    table.offer(payload, 2)
    assert table.rejected == 2 and table.snapshot(100.0) == ()


def test_a_silent_neighbour_is_forgotten_and_a_restarted_one_heard_again():
    config = NeighbourConfig()
    table = _table()
    table.offer(_prediction(2, 100.0, radius_m=5.0).to_json(), 2)  # a 5 m keep-out, then silence
    assert len(table.snapshot(100.0 + config.forget_after_s)) == 1
    assert table.snapshot(100.1 + config.forget_after_s) == ()  # not a keep-out for the daemon's life
    table = _table(200.0)
    table.offer(_prediction(2, 204.0).to_json(), 2)
    table.snapshot(195.0)  # vehicle 2 restarted its clock (back by 9 s): its new predictions count
    table.offer(_prediction(2, 196.0).to_json(), 2)
    assert [p.time_s for p in table.snapshot(196.0)] == [196.0]
    table.offer(_prediction(2, 195.5).to_json(), 2)  # a merely late one is ignored
    assert [p.time_s for p in table.snapshot(196.0)] == [196.0]
