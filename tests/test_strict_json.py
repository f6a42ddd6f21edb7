"""Every JSON the project writes is standard JSON (companion.jsonsafe): NaN and infinities as null,
numpy values as plain numbers and lists, read back by a strict parser. The writers are exercised
here with the values that used to come out as NaN; the flights, batches and benchmarks that the
other tests run parse their outputs with the same strict parser (tests/strict_json.py)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from strict_json import strict_loads

from companion.cli.companion import SUMMARY_KEYS, stopped_line
from companion.control.neighbours import SharedPrediction
from companion.jsonsafe import dumps, to_json_safe
from companion.tools.soak import SoakConfig, SoakReport
from mission.zenoh_io import to_json
from sim_vehicle.fleet import write_summary
from sim_vehicle.server import RunSummary

NAN, INF = float("nan"), float("inf")


def test_the_strict_parser_refuses_what_pythons_json_writes():
    """The check below would pass on anything if the parser took NaN: it does not."""
    for constant in (NAN, INF, -INF):
        with pytest.raises(ValueError, match="not standard JSON"):
            strict_loads(json.dumps({"x": constant}))


def test_non_finite_numbers_become_null_and_numpy_values_plain_ones():
    value = {
        "nan": NAN,
        "inf": [INF, -INF, 1.5],
        "numpy": (np.float64(NAN), np.float32(2.5), np.int64(7), np.bool_(True)),
        "arrays": [np.array([[1.0, NAN], [INF, 2.0]]), np.arange(3), np.zeros(0)],
        np.int64(3): "numpy key",
        "nested": {"deeper": [{"x": np.float64(-INF)}]},
    }
    assert to_json_safe(value) == {
        "nan": None,
        "inf": [None, None, 1.5],
        "numpy": [None, 2.5, 7, True],
        "arrays": [[[1.0, None], [None, 2.0]], [0, 1, 2], []],
        3: "numpy key",
        "nested": {"deeper": [{"x": None}]},
    }
    assert strict_loads(dumps(value, indent=2))["nan"] is None


def test_a_value_json_cannot_write_still_fails_loudly():
    with pytest.raises(TypeError):
        dumps({"set": {1, 2}})


def test_the_simulators_summaries_are_standard_json(tmp_path):
    """``lqgo sim --summary-json``: one vehicle's RunSummary and the fleet's summary."""
    one = RunSummary(1.0, 1.0, 30, 0, [], INF, 0, {"dropped": 0}, {"slips": 0}, 1.0, 0)
    one.write(tmp_path / "sim.json")
    assert strict_loads((tmp_path / "sim.json").read_text())["min_clearance_m"] is None
    write_summary(
        {"min_separation_m": np.float64(NAN), "vehicles": [{"min_clearance_m": -INF}]}, tmp_path / "f.json"
    )
    fleet = strict_loads((tmp_path / "f.json").read_text())
    assert fleet == {"min_separation_m": None, "vehicles": [{"min_clearance_m": None}]}


def test_the_companions_last_line_of_a_companion_that_never_flew_is_standard_json():
    summary = dict.fromkeys(SUMMARY_KEYS, 0) | {"cycle_ms_median": NAN, "cycle_ms_p99": np.float64(NAN)}
    line = stopped_line(summary)
    assert line.startswith("companion: stopped; ")
    said = strict_loads(line.removeprefix("companion: stopped; "))
    assert said["cycle_ms_median"] is None and said["cycle_ms_p99"] is None and said["cycles"] == 0


def test_the_soak_report_is_standard_json(tmp_path):
    """soak.json of a soak whose companion never reported a cycle time (NaN medians)."""
    sample = {"elapsed_s": 5.0, "rss_kib": None, "cycle_ms_p99": NAN, "collisions": 0}
    report = SoakReport(SoakConfig(out_dir=tmp_path), samples=[sample])
    report.final = {"companion": {"cycle_ms_median": NAN}}
    report.write()
    body = strict_loads((tmp_path / "soak.json").read_text())
    assert (
        body["samples"][0]["cycle_ms_p99"] is None and body["final"]["companion"]["cycle_ms_median"] is None
    )
    assert body["summary"]["cycle_ms_p99_median_window"] is None


def test_zenoh_payloads_and_shared_predictions_are_standard_json():
    assert strict_loads(to_json({"position_m": np.array([1.0, NAN, 2.0]), "clearance_m": INF})) == {
        "position_m": [1.0, None, 2.0],
        "clearance_m": None,
    }
    times = np.arange(0.0, 1.01, 0.5)
    mean = np.array([[1.0, 2.0, 1.0], [NAN, 2.0, 1.0], [1.0, 2.0, 1.0]])
    wire = SharedPrediction(2, 1.0, 0.25, times, mean, np.stack([np.eye(3)] * 3)).to_json()
    assert strict_loads(wire)["mean_m"][1] == [None, 2.0, 1.0]
    with pytest.raises(ValueError):
        SharedPrediction.from_json(wire)  # a receiver refuses the hole, with its reason


def test_a_finite_payload_is_written_as_json_dumps_writes_it():
    """The fast path (a finite array in one C call) and the plain one agree with json itself."""
    value = {"a": np.linspace(0.0, 1.0, 7).reshape(7, 1), "b": [0.1, 2, "x", None, True], "c": math.pi}
    plain = {"a": value["a"].tolist(), "b": value["b"], "c": math.pi}
    assert dumps(value, sort_keys=True) == json.dumps(plain, sort_keys=True)
