"""`lqgo soak`: a long real-time run of repeated 3-Window missions, there and back (issue #6).

The simulator (real time, 1x noise) and the companion run as separate processes, as in
``lqgo fly``. The soak flies 3-Window, then the same path reversed (ending hovering at the first
airborne waypoint, since a goal on the floor is not allowed), then 3-Window again from the hover,
and so on until ``--minutes`` have passed. Every ``--sample`` seconds it records

- the companion's resident memory (VmRSS from /proc/<pid>/status),
- the control-cycle times seen in telemetry during the window (each state sample carries the
  latest cycle's duration; their p99 per window) and the companion's cumulative overrun and
  skipped-frame counters,
- the simulator's collision counter (its truth stream, never seen by the companion),

and writes ``soak.json`` (report) and ``soak.png`` (RSS and cycle p99 over time) into ``--out``
(rewritten after every mission, so an interrupted soak leaves its figures so far). Not part of
CI; the command in docs/faults.md. The module level imports only numpy: the harness (processes,
Zenoh) is imported when the soak starts.
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from companion.jsonsafe import dumps
from companion.scheduling import realtime_args

if TYPE_CHECKING:
    from companion.tools.harness import FlightHarness

MISSION = "3-window"


@dataclass(frozen=True)
class SoakConfig:
    """What ``lqgo soak`` flies, how long, and where it reports."""

    minutes: float = 30.0  # wall clock
    out_dir: Path = Path("runs/soak")  # soak.json, soak.png and the flight's logs
    noise_scale: float = 1.0
    seed: int = 0
    sample_s: float = 5.0  # wall-clock interval between samples
    mission_timeout_s: float = 120.0  # a leg not at its goal by then ends the soak
    slow_core: int = 1  # > 1: the companion gets 1/slow_core of one core (companion.tools.rehearsal)
    slow_core_by: str = "load"  # how: "load" (busy competitors) or "quota" (a CPU quota)
    realtime_priority: int | None = None  # the companion's --realtime-priority (None: not asked)


def rss_kib(pid: int) -> int | None:
    """Resident set size of a process (KiB), from /proc; None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def legs(data: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The first mission (from the floor), the way back, and the way there again from the hover."""
    path = data["path"]
    airborne = path[1:] if path[0][2] == 0.0 else path
    back = {**data, "name": f"{data['name']}-back", "path": airborne[::-1]}
    again = {**data, "path": airborne}
    return data, back, again


@dataclass
class Sampler:
    """Collects the cycle times of telemetry samples between two reads."""

    cycle_ms: list[float] = field(default_factory=list)
    latest: dict[str, Any] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def on_state(self, state: dict[str, Any]) -> None:
        with self._lock:
            self.latest = state
            if state.get("cycle_ms") is not None:
                self.cycle_ms.append(float(state["cycle_ms"]))

    def take(self) -> tuple[list[float], dict[str, Any]]:
        with self._lock:
            cycles, self.cycle_ms = self.cycle_ms, []
            return cycles, dict(self.latest)


STEAL_SAMPLE_S = 0.05  # how often the companion's core's steal time is read
STEAL_EVENT_MS = 5.0  # steal within one sample at least this long is an event, kept with its time
_CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")  # /proc/stat's unit


def cpu_steal_s(cpu: int | None) -> float | None:
    """The time the hypervisor has taken from ``cpu`` (None: from all of them) since boot (s),
    from /proc/stat's steal column; None where there is none (not Linux, not a VM)."""
    name = "cpu" if cpu is None else f"cpu{cpu}"
    try:
        for line in Path("/proc/stat").read_text().splitlines():
            fields = line.split()
            if fields[0] == name and len(fields) > 8:
                return int(fields[8]) * _CLOCK_TICK_S
    except OSError:
        pass
    return None


@dataclass
class StealWatch:
    """Samples the steal time of the companion's core every ``STEAL_SAMPLE_S`` (on a thread of
    the soak, off that core): on a virtual machine the hypervisor runs other guests on our CPU
    now and then, and a companion held off its core for tens of milliseconds that way overruns
    whatever it does. Keeps the total and each sample of at least ``STEAL_EVENT_MS``."""

    cpu: int | None = None
    total_ms: float = 0.0
    events: list[tuple[float, float]] = field(default_factory=list)  # (UNIX time, steal ms in the sample)
    _stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> "StealWatch":
        self._thread = threading.Thread(target=self._run, name="steal", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def near(self, when: float, before_s: float = 0.25, after_s: float = 0.1) -> float:
        """Steal (ms) sampled from ``before_s`` before ``when`` (UNIX time) to ``after_s`` after it."""
        return sum(ms for t, ms in self.events if when - before_s <= t <= when + after_s)

    def _run(self) -> None:
        last = cpu_steal_s(self.cpu)
        while last is not None and not self._stop.wait(STEAL_SAMPLE_S):
            now = cpu_steal_s(self.cpu)
            stolen_ms, last = 1e3 * (now - last), now
            self.total_ms += stolen_ms
            if stolen_ms >= STEAL_EVENT_MS:
                self.events.append((time.time(), stolen_ms))


def overruns_in_summary(summary: Path) -> list[dict[str, float]]:
    """The companion's overruns as it kept them in its summary (``overrun_log``: the newest
    ``companion.cycles.OVERRUN_LOG_SIZE``, each with its UNIX time and where its time went); none
    if it wrote no summary."""
    data = json.loads(summary.read_text()) if summary.exists() else {}
    return list(data.get("overrun_log") or [])


@dataclass
class SoakReport:
    config: SoakConfig
    samples: list[dict[str, Any]] = field(default_factory=list)
    missions: list[dict[str, Any]] = field(default_factory=list)
    finished: bool = False
    final: dict[str, Any] = field(default_factory=dict)  # the processes' own summaries, at the end
    # each overrun the companion kept (its summary's overrun_log) with the steal on its core around it
    overrun_lines: list[dict[str, float]] = field(default_factory=list)
    steal_ms_total: float | None = None

    def summary(self) -> dict[str, Any]:
        rss = [s["rss_kib"] for s in self.samples if s["rss_kib"] is not None]
        p99 = [s["cycle_ms_p99"] for s in self.samples if s["cycle_ms_p99"] is not None]
        t = [s["elapsed_s"] for s in self.samples if s["cycle_ms_p99"] is not None]
        last = self.samples[-1] if self.samples else {}
        # RSS growth after warm-up (the first 2 minutes load models and fill caches)
        warm = [s["rss_kib"] for s in self.samples if s["rss_kib"] is not None and s["elapsed_s"] >= 120]
        return {
            "elapsed_s": last.get("elapsed_s"),
            "missions_flown": len(self.missions),
            "goals_reached": sum(m["goal_reached"] for m in self.missions),
            "collisions": last.get("collisions"),
            "rss_kib_first": rss[0] if rss else None,
            "rss_kib_max": max(rss) if rss else None,
            "rss_kib_last": rss[-1] if rss else None,
            "rss_growth_after_warmup_kib": (warm[-1] - warm[0]) if len(warm) > 1 else None,
            "cycle_ms_p99_median_window": float(np.median(p99)) if p99 else None,
            "cycle_ms_p99_max_window": float(max(p99)) if p99 else None,
            "cycle_ms_p99_trend_ms_per_min": (
                float(np.polyfit(np.array(t) / 60.0, p99, 1)[0]) if len(p99) > 2 else None
            ),
            "overruns": last.get("overruns"),
            "skipped_frames": last.get("skipped_frames"),
            "bunched_frames": last.get("bunched_frames"),
            "companion_failsafes": last.get("failsafes"),
            "steal_ms_total": self.steal_ms_total,
            "overruns_with_steal": sum(o["steal_ms"] >= STEAL_EVENT_MS for o in self.overrun_lines),
        }

    def write(self) -> None:
        """``soak.json`` and, with two samples or more, ``soak.png`` into the configured folder."""
        out, config = self.config.out_dir, self.config
        body = {
            "schema_version": 1,
            "minutes": config.minutes,
            "noise_scale": config.noise_scale,
            "seed": config.seed,
            "finished": self.finished,
            "summary": self.summary(),
            "missions": self.missions,
            "samples": self.samples,
            "overrun_lines": self.overrun_lines,
            **({"final": self.final} if self.final else {}),
        }
        (out / "soak.json").write_text(dumps(body, indent=2))
        if len(self.samples) > 1:
            soak_figure(self.samples, out / "soak.png")


def soak_figure(samples: list[dict[str, Any]], path: Path) -> Path:
    from companion.tools.plots import pyplot, save

    plt = pyplot()
    t = np.array([s["elapsed_s"] for s in samples]) / 60.0
    rss = np.array([np.nan if s["rss_kib"] is None else s["rss_kib"] / 1024.0 for s in samples])
    p99 = np.array([np.nan if s["cycle_ms_p99"] is None else s["cycle_ms_p99"] for s in samples])
    steal = np.array([s.get("steal_ms", np.nan) for s in samples], dtype=float)
    overruns = np.diff([0] + [s["overruns"] or 0 for s in samples])  # new in each window
    panels = 3 if np.isfinite(steal).any() else 2  # a report from before the steal was sampled: two
    fig, axes = plt.subplots(panels, 1, figsize=(9, 2.4 * panels + 0.4), sharex=True)
    a, b = axes[0], axes[1]
    a.plot(t, rss, "b-")
    a.set(
        ylabel="companion RSS (MiB)", title="lqgo soak: repeated 3-Window there and back, real time, noise x1"
    )
    b.plot(t, p99, "r.-", ms=3)
    late = overruns > 0
    b.plot(t[late], p99[late], "kx", ms=7, label="a window with overruns")
    b.set(ylabel="cycle p99 per window (ms)")
    if late.any():
        b.legend(loc="upper right", fontsize=8)
    if panels == 3:
        axes[2].plot(t, steal, "m.-", ms=3)
        axes[2].set(ylabel="hypervisor steal on the\ncompanion's core (ms/window)")
    axes[-1].set(xlabel="time (min)")
    for ax in axes:
        ax.grid(alpha=0.3)
    save(fig, path)
    plt.close(fig)
    return path


class _SoakRun:
    """The soak in flight: the harness, the report, and when the next sample is due."""

    def __init__(
        self, harness: FlightHarness, report: SoakReport, sampler: Sampler, steal: StealWatch
    ) -> None:
        self.harness, self.report, self.sampler, self.steal = harness, report, sampler, steal
        self.t0 = self.next_sample = time.monotonic()
        self._steal_ms = 0.0  # the steal total at the last sample

    def sample(self) -> None:
        cycles, state = self.sampler.take()
        h = self.harness
        steal_ms, self._steal_ms = self.steal.total_ms - self._steal_ms, self.steal.total_ms
        self.report.samples.append(
            {
                "elapsed_s": round(time.monotonic() - self.t0, 2),
                "rss_kib": rss_kib(h.companion.pid),
                "cycle_ms_p99": float(np.percentile(cycles, 99)) if cycles else None,
                "cycle_ms_median": float(np.median(cycles)) if cycles else None,
                "cycle_samples": len(cycles),
                "overruns": state.get("overruns"),
                "skipped_frames": state.get("skipped_frames"),
                "bunched_frames": state.get("bunched_frames"),
                "failsafes": state.get("failsafes"),
                "phase": state.get("phase"),
                "collisions": h.truth.collisions,
                "sim_time_s": state.get("time"),
                "steal_ms": round(steal_ms, 1),  # taken from the companion's core since the last sample
            }
        )

    def fly_leg(self, leg: int, data: dict[str, Any], say: Callable[[str], None]) -> bool:
        """Upload one leg, sample while it flies, hover 1 s at its goal; whether it got there."""
        h = self.harness
        seen = len(h.progress.events)
        started = time.monotonic()
        reply = h.upload(data)
        goal = self._wait_for_goal(seen, started)
        time.sleep(1.0)  # hovering at the goal before the next leg
        self.report.missions.append(
            {
                "leg": leg,
                "name": data["name"],
                "accepted": bool(reply.get("accepted")),
                "goal_reached": goal,
                "wall_s": round(time.monotonic() - started, 2),
                "collisions_so_far": h.truth.collisions,
            }
        )
        say(
            f"soak: leg {leg} {data['name']}: {'goal' if goal else 'NO GOAL'} in "
            f"{time.monotonic() - started:.1f} s; RSS {rss_kib(h.companion.pid)} KiB; "
            f"collisions {h.truth.collisions}; {(time.monotonic() - self.t0) / 60:.1f} min"
        )
        self.report.write()
        return goal

    def _wait_for_goal(self, seen: int, started: float) -> bool:
        """Sampling on schedule until a ``goal_reached`` event after the first ``seen`` events."""
        h, config = self.harness, self.report.config
        while time.monotonic() - started < config.mission_timeout_s and h.alive():
            if any(e.get("event") == "goal_reached" for e in h.progress.events[seen:]):
                return True
            if time.monotonic() >= self.next_sample:
                self.sample()
                self.next_sample += config.sample_s
            time.sleep(0.05)
        return False


def soak(config: SoakConfig = SoakConfig(), say: Callable[[str], None] = print) -> SoakReport:
    """Fly 3-Window there and back until ``config.minutes`` have passed (or a leg misses its goal);
    the report, also written to ``config.out_dir``."""
    from companion.tools.harness import FlightHarness, HarnessConfig
    from mission.examples import resolve_mission

    config.out_dir.mkdir(parents=True, exist_ok=True)
    mission, data = resolve_mission(MISSION)
    first, back, again = legs({**data, "noise_scale": config.noise_scale})
    harness = FlightHarness(
        mission,
        first,
        HarnessConfig(
            noise_scale=config.noise_scale,
            seed=config.seed,
            lockstep=False,
            out_dir=config.out_dir,
            quiet=True,
            slow_core=config.slow_core,
            slow_core_by=config.slow_core_by,
            companion_args=realtime_args(config.realtime_priority),
            record=False,  # half an hour of 3-D view is not what a soak measures
        ),
    )
    report, sampler = SoakReport(config), Sampler()
    harness.add_state_listener(sampler.on_state)
    end = time.monotonic() + 60.0 * config.minutes
    with harness:
        steal = StealWatch(harness.companion_core).start()
        run = _SoakRun(harness, report, sampler, steal)
        leg = 0
        try:
            while time.monotonic() < end and harness.alive():
                if not run.fly_leg(leg, first if leg == 0 else (back if leg % 2 else again), say):
                    break
                leg += 1
        except KeyboardInterrupt:  # Ctrl-C or SIGTERM (lqgo soak): stop, clean up, report what was flown
            say(f"soak: stopped by the user during leg {leg}")
        run.sample()
        steal.stop()
    report.finished = time.monotonic() >= end
    _add_final_summaries(report, harness.run_dir)
    attribute_overruns(report, steal, harness.run_dir / "companion-summary.json")
    report.write()
    return report


def _add_final_summaries(report: SoakReport, run_dir: Path) -> None:
    """The simulator's and the companion's own summaries (written as they stop) into the report."""
    sim_s, comp_s = (
        json.loads(p.read_text()) if p.exists() else {}
        for p in (run_dir / "sim-summary.json", run_dir / "companion-summary.json")
    )
    report.samples[-1]["collisions"] = sim_s.get("collisions", report.samples[-1]["collisions"])
    report.final = {
        "sim": {
            k: sim_s.get(k)
            for k in (
                "sim_time_s",
                "wall_time_s",
                "frames",
                "collisions",
                "min_clearance_m",
                "failsafes",
                "clock",
            )
        },
        "companion": {
            k: comp_s.get(k)
            for k in (
                "cycles",
                "cycle_ms_median",
                "cycle_ms_p99",
                "cycle_ms_max",
                "overruns",
                "skipped_frames",
                "bunched_frames",
                "failsafes",
                "missions_accepted",
            )
        },
    }


def attribute_overruns(report: SoakReport, steal: StealWatch, summary: Path) -> None:
    """Each overrun the companion kept (its summary's ``overrun_log``), with the steal sampled on its
    core around it."""
    report.steal_ms_total = round(steal.total_ms, 1)
    report.overrun_lines = [
        {
            "time": o["time"],
            "late_ms": o["late_ms"],
            "computing_ms": o["computing_ms"],
            "steal_ms": round(steal.near(o["time"]), 1),
        }
        for o in overruns_in_summary(summary)
    ]
