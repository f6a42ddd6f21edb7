"""`lqgo soak`'s own accounting (companion.tools.soak): the overruns read back as data from the
companion's summary (the daemon keeps each one it logs, companion.cycles), and the hypervisor's
steal put beside them."""

from __future__ import annotations

import json

import pytest

from companion.cycles import OVERRUN_LOG_SIZE, CycleStats, Overrun
from companion.tools.soak import (
    SoakConfig,
    SoakReport,
    StealWatch,
    attribute_overruns,
    cpu_steal_s,
    overruns_in_summary,
)

AT = 1_797_726_736.831  # UNIX s


def _summary(tmp_path, *overruns: Overrun) -> object:
    path = tmp_path / "companion-summary.json"
    path.write_text(json.dumps({"overruns": len(overruns), "overrun_log": [o.record() for o in overruns]}))
    return path


def test_an_overrun_is_one_record_logged_as_its_line_and_kept_as_its_fields():
    overrun = Overrun(AT, 36.04, 9.6, 2.6, 0.1, 12.1, 15.3, 0.0)
    line = overrun.line()
    assert line.startswith(
        "companion: overrun: 36.0 ms since the frame was received, 9.6 ms of them computing"
    )
    assert overrun.record() == {
        "time": AT, "late_ms": 36.0, "computing_ms": 9.6, "ekf_ms": 2.6, "relinearize_ms": 0.1,
        "select_ms": 12.1, "cycle_ms": 15.3, "gc_ms": 0.0,
    }  # fmt: skip
    stats = CycleStats()
    for k in range(OVERRUN_LOG_SIZE + 5):
        stats.overrun_log.append(Overrun(AT + k, 40.0, 1.0, 1.0, 0.0, 0.0, 1.0, 0.0))
    assert len(stats.overrun_log) == OVERRUN_LOG_SIZE and stats.overrun_log[0].time == AT + 5  # the newest


def test_the_overruns_of_the_companions_summary_are_read_back_with_their_times(tmp_path):
    path = _summary(
        tmp_path,
        Overrun(AT, 36.0, 9.6, 2.6, 0.1, 12.1, 15.3, 0.0),
        Overrun(AT + 5.289, 53.6, 16.0, 42.4, 0.1, 4.8, 49.9, 0.0),
    )
    found = overruns_in_summary(path)
    assert [(o["late_ms"], o["computing_ms"]) for o in found] == [(36.0, 9.6), (53.6, 16.0)]
    assert found[1]["time"] - found[0]["time"] == pytest.approx(5.289)
    assert overruns_in_summary(tmp_path / "none.json") == []


def test_each_overrun_gets_the_steal_sampled_around_it(tmp_path):
    path = _summary(tmp_path, Overrun(AT, 36.0, 9.6, 2.6, 0.1, 12.1, 15.3, 0.0))
    steal = StealWatch(total_ms=200.0, events=[(AT - 0.2, 60.0), (AT + 0.05, 30.0), (AT - 5.0, 90.0)])
    report = SoakReport(SoakConfig(out_dir=tmp_path))
    attribute_overruns(report, steal, path)
    assert report.overrun_lines == [{"time": AT, "late_ms": 36.0, "computing_ms": 9.6, "steal_ms": 90.0}]
    assert report.summary()["overruns_with_steal"] == 1 and report.steal_ms_total == 200.0


def test_the_steal_counter_is_read_where_linux_has_one():
    total = cpu_steal_s(None)
    assert total is None or total >= 0.0
    assert cpu_steal_s(10_000) is None  # no such CPU
