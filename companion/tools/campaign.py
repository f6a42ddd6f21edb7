"""``lqgo campaign FILE.toml``: Monte-Carlo campaigns on Ray, one task per in-process flight.

A campaign is the product of missions x noise scales x winds x turbulence levels x airframes x
physics backends x the simulated vehicle's mass, drag and rate scales against its airframe file
(``mass_scales``, ``drag_scales``, ``rate_scales``: the companion flies the file) x start
headings (``yaws_deg``, degrees counter-clockwise from east) (a *cell*) x seeds 0 to N-1 (with
``distinct_seeds = true``, cell k's seeds are k N to k N + N - 1: no two flights share a seed).
Every flight is the flight loop of ``lqgo batch``
(:func:`companion.tools.batch.fly_job`, i.e. :func:`~companion.tools.inprocess.fly_in_process`);
Ray runs them on this machine's cores (a local cluster of ``workers`` CPUs, by default all) or on
a cluster (``address``). Each finished flight is one row of the Parquet file: the campaign's
parameters (``CELL_FIELDS``, ``seed``, ``key``) then every field of
:class:`~companion.tools.inprocess.FlightResult`, plus ``wall_s`` (the task's own time) and
``error`` (null, or why the flight raised: then ``status`` is ``"error"``). The rows are in the
campaign's flight order (cell by cell, seed by seed), whatever order the flights finish in, so two
runs of one campaign give the same file. The file is rewritten whole, atomically (a temporary file
renamed over it), every ``FLUSH_EVERY_S``, so a campaign killed at any moment leaves a readable
file; run again, it skips every row already there (an ``error`` row is flown again).

The report (:func:`campaign_report`) gives per cell the success and collision rates with exact
(Clopper-Pearson) 95 % intervals, and :func:`report_figure` draws them.
"""

from __future__ import annotations

import itertools
import math
import os
import time
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable

from companion.flight.verdict import Verdict, in_process_verdict, verdict_counts
from companion.models.airframe import DEFAULT_AIRFRAME
from mission.examples import resolve_mission

if TYPE_CHECKING:
    from companion.tools.batch import NeesConsistency

CELL_FIELDS: tuple[str, ...] = (
    "mission",
    "noise_scale",
    "wind_east_mps",
    "wind_north_mps",
    "wind_up_mps",
    "turbulence",
    "airframe",
    "physics",
    "mass_scale",
    "drag_scale",
    "rate_scale",
    "yaw_deg",
)
# the axes of a campaign file beyond the required ones, and their defaults
SCALE_AXES = {"mass_scales": "mass_scale", "drag_scales": "drag_scale", "rate_scales": "rate_scale"}
FLUSH_EVERY_S = 10.0  # the Parquet file is rewritten at most this often while flights finish
CONFIDENCE = 0.95
MAX_FIGURE_CELLS = 24  # beyond this many cells the figure pools the flights by factor (factor_report)
KNOWN_KEYS = frozenset(
    {
        "missions",
        "noise_scales",
        "seeds",
        "winds",
        "turbulence",
        "airframes",
        "physics",
        "yaws_deg",
        "distinct_seeds",
    }
    | SCALE_AXES.keys()
)


class CampaignError(ValueError):
    """A campaign file that cannot be flown; the message lists every problem."""


@dataclass(frozen=True)
class Campaign:
    """What to fly: every combination of the lists, each with seeds 0 to ``seeds`` - 1."""

    missions: tuple[str, ...]
    noise_scales: tuple[float, ...]
    seeds: int
    winds: tuple[tuple[float, float, float], ...] = ((0.0, 0.0, 0.0),)  # mean wind, world ENU (m/s)
    turbulence: tuple[str, ...] = ("none",)
    airframes: tuple[str, ...] = (DEFAULT_AIRFRAME,)
    physics: tuple[str, ...] = ("paper",)
    mass_scales: tuple[float, ...] = (1.0,)
    drag_scales: tuple[float, ...] = (1.0,)
    rate_scales: tuple[float, ...] = (1.0,)
    yaws_deg: tuple[float, ...] = (0.0,)
    distinct_seeds: bool = False  # cell k flies seeds k N .. k N + N - 1 (N = seeds), not 0 .. N - 1

    def flights(self) -> list["FlightSpec"]:
        """Every flight, cell by cell (in the order the lists give them), seeds in order."""
        cells = itertools.product(
            self.missions,
            self.noise_scales,
            self.winds,
            self.turbulence,
            self.airframes,
            self.physics,
            self.mass_scales,
            self.drag_scales,
            self.rate_scales,
            self.yaws_deg,
        )
        n, flights = self.seeds, []
        for index, (mission, noise, wind, turbulence, airframe, physics, *vehicle) in enumerate(cells):
            first = index * n if self.distinct_seeds else 0
            for seed in range(first, first + n):
                flights.append(
                    FlightSpec(mission, noise, *wind, turbulence, airframe, physics, seed, *vehicle)
                )
        return flights


@dataclass(frozen=True)
class FlightSpec:
    """One flight of a campaign: its cell and its seed."""

    mission: str
    noise_scale: float
    wind_east_mps: float
    wind_north_mps: float
    wind_up_mps: float
    turbulence: str
    airframe: str
    physics: str
    seed: int
    mass_scale: float = 1.0  # the simulated vehicle's against its airframe file's
    drag_scale: float = 1.0
    rate_scale: float = 1.0
    yaw_deg: float = 0.0  # the start heading, degrees counter-clockwise from east

    @property
    def key(self) -> str:
        """A stable name of the flight: the row a resumed campaign finds it by."""
        return "/".join(f"{getattr(self, name)!r}" for name in (*CELL_FIELDS, "seed"))


def load_campaign(path: str | Path) -> Campaign:
    """Read and check a campaign file (TOML); CampaignError with every problem."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise CampaignError(f"cannot read {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: not TOML: {exc}") from None
    return campaign_from(data, str(path))


def campaign_from(data: dict[str, Any], where: str = "campaign") -> Campaign:
    """A campaign from its TOML table (see the module docstring), every problem listed."""
    from mission.schema import MissionError
    from sim_vehicle.config import PHYSICS_BACKENDS, TURBULENCE_LEVELS

    problems = [
        f"unknown key {k!r} (known: {', '.join(sorted(KNOWN_KEYS))})" for k in data if k not in KNOWN_KEYS
    ]
    for key in ("missions", "noise_scales", "seeds"):
        if key not in data:
            problems.append(f"{key} is required")
    missions = _strings(data, "missions", problems)
    noise = _list(data, "noise_scales", problems, lambda v: _number(v) is not None and v >= 0, "numbers >= 0")
    seeds = data.get("seeds", 0)
    if not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1:
        problems.append(f"seeds must be a whole number >= 1 (seeds 0 to N-1 for every cell), got {seeds!r}")
    winds = _list(data, "winds", problems, lambda v: _vector3(v), "[east, north, up] m/s triples")
    turbulence = _strings(data, "turbulence", problems, TURBULENCE_LEVELS)
    airframes = _strings(data, "airframes", problems)
    physics = _strings(data, "physics", problems, PHYSICS_BACKENDS)
    scales = {
        key: _list(data, key, problems, lambda v: _number(v) is not None and v > 0, "numbers > 0")
        for key in SCALE_AXES
    }
    yaws = _list(data, "yaws_deg", problems, lambda v: _number(v) is not None, "numbers (degrees)")
    distinct = data.get("distinct_seeds", False)
    if not isinstance(distinct, bool):
        problems.append(f"distinct_seeds must be true or false, got {distinct!r}")
    for name in missions:
        try:
            resolve_mission(name)
        except MissionError as exc:
            problems.append(f"mission {name!r}: {exc}")
    problems += _airframe_problems(airframes)
    if problems:
        raise CampaignError(f"{where}: " + "; ".join(problems))
    defaults = Campaign((), (), 1)
    return Campaign(
        missions=tuple(missions),
        noise_scales=tuple(float(v) for v in noise),
        seeds=seeds,
        winds=tuple(tuple(float(c) for c in w) for w in winds) if "winds" in data else defaults.winds,
        turbulence=tuple(turbulence) if "turbulence" in data else defaults.turbulence,
        airframes=tuple(airframes) if "airframes" in data else defaults.airframes,
        physics=tuple(physics) if "physics" in data else defaults.physics,
        **{
            key: tuple(float(v) for v in values) if key in data else getattr(defaults, key)
            for key, values in scales.items()
        },
        yaws_deg=tuple(float(v) for v in yaws) if "yaws_deg" in data else defaults.yaws_deg,
        distinct_seeds=distinct is True,
    )


def _list(
    data: dict[str, Any], key: str, problems: list[str], ok: Callable[[Any], bool], what: str
) -> list[Any]:
    value = data.get(key, [])
    if not isinstance(value, list) or (key in data and not value):
        problems.append(f"{key} must be a non-empty list of {what}")
        return []
    bad = [v for v in value if not ok(v)]
    if bad:
        problems.append(f"{key} must be {what}; not {', '.join(map(repr, bad[:3]))}")
    return [v for v in value if ok(v)]


def _strings(
    data: dict[str, Any], key: str, problems: list[str], choices: Iterable[str] | None = None
) -> list[str]:
    allowed = None if choices is None else tuple(choices)
    what = "names" if allowed is None else f"names among {', '.join(allowed)}"
    return _list(
        data, key, problems, lambda v: isinstance(v, str) and (allowed is None or v in allowed), what
    )


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def _vector3(value: Any) -> bool:
    return isinstance(value, list) and len(value) == 3 and all(_number(c) is not None for c in value)


def _airframe_problems(names: list[str]) -> list[str]:
    from companion.models.airframe import AirframeError, load_airframe

    problems = []
    for name in names:
        try:
            load_airframe(name)
        except AirframeError as exc:
            problems.append(f"airframe {name!r}: {exc}")
    return problems


# ----- one flight --------------------------------------------------------------------------------
def fly_spec(spec: FlightSpec, mission_data: dict[str, Any] | None = None) -> dict[str, Any]:
    """Fly one campaign flight in this process: its row (parameters, then the flight's result).
    ``mission_data``: the mission, read where the campaign started (a worker of a cluster has no
    mission files); None: read here."""
    from companion.tools.batch import flight_verdict, fly_job, job_for
    from sim_vehicle.config import AirframeScales

    started = time.perf_counter()
    try:
        wind = _wind(spec)
        job = job_for(
            spec.mission,
            spec.seed,
            spec.noise_scale,
            spec.airframe,
            spec.physics,
            wind,
            mission_data,
            scales=AirframeScales(spec.mass_scale, spec.drag_scale, spec.rate_scale),
            yaw_rad=math.radians(spec.yaw_deg),
        )
        result = fly_job(job)
    except Exception as exc:  # a flight that raises is a failed row, never the campaign's end
        return error_row(spec, f"{type(exc).__name__}: {exc}", time.perf_counter() - started)
    body = result.to_dict()
    for name in CELL_FIELDS + ("seed",):
        body.pop(name, None)  # the parameters' own values, not the result's echo of them
    wall_s = round(time.perf_counter() - started, 3)
    verdict = flight_verdict(result).to_dict()
    return {**asdict(spec), "key": spec.key, **verdict, **body, "error": None, "wall_s": wall_s}


def error_row(spec: FlightSpec, error: str, wall_s: float = 0.0) -> dict[str, Any]:
    """The row of a flight that failed to run (it raised, or its worker died): the result's
    columns null, ``status`` "error" and why."""
    row = {**asdict(spec), "key": spec.key, **_empty_result()}
    return {**row, "status": "error", "error": error, "wall_s": round(wall_s, 3)}


def _wind(spec: FlightSpec) -> Any:
    from sim_vehicle.config import WindConfig

    return WindConfig((spec.wind_east_mps, spec.wind_north_mps, spec.wind_up_mps), spec.turbulence)


def _empty_result() -> dict[str, Any]:
    """A failed flight's result columns (nulls), so that every row has the same columns."""
    from companion.tools.inprocess import FlightResult

    names = [f.name for f in fields(FlightResult) if f.name not in CELL_FIELDS + ("seed",)]
    return dict.fromkeys(("verdict", "verdict_detail", *names))


# ----- the Parquet file --------------------------------------------------------------------------
def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a campaign's Parquet file (none if it does not exist yet)."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist() if path.exists() else []


def write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rewrite the Parquet file with ``rows``, atomically: a reader (or a kill) never sees half a file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(pa.Table.from_pylist(rows), temporary)
    os.replace(temporary, path)


# ----- the engine --------------------------------------------------------------------------------
@dataclass(frozen=True)
class CampaignRun:
    """How a campaign ran: flights in it, already in the file, flown now, failed now, wall time."""

    path: Path
    flights: int
    skipped: int
    flown: int
    failed: int
    wall_s: float
    workers: int


def run_campaign(
    campaign: Campaign,
    out: Path,
    address: str | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> CampaignRun:
    """Fly every flight of ``campaign`` not in ``out`` yet, on Ray (a local cluster of ``workers``
    CPUs; a cluster at ``address``), streaming the rows into ``out`` (see the module docstring)."""
    import ray

    rows = [r for r in read_rows(out) if r.get("status") != "error"]  # a failed flight is flown again
    done = {r["key"] for r in rows}
    flights = campaign.flights()
    specs = [s for s in flights if s.key not in done]
    started = time.monotonic()
    if not specs:
        write_rows(out, rows)
        return CampaignRun(out, len(flights), len(done), 0, 0, 0.0, 0)
    missions = {name: resolve_mission(name)[1] for name in campaign.missions}  # read here, flown anywhere
    _start_ray(address, workers)
    try:
        cpus = int(ray.cluster_resources().get("CPU", 1))
        remote = ray.remote(num_cpus=1, max_retries=0)(fly_spec)
        data = {name: ray.put(d) for name, d in missions.items()}
        pending = {remote.remote(spec, data[spec.mission]): spec for spec in specs}
        rank = {spec.key: i for i, spec in enumerate(flights)}
        failed = _collect(pending, rows, out, progress, len(done), cpus, rank)
    finally:
        ray.shutdown()
    return CampaignRun(out, len(flights), len(done), len(specs), failed, time.monotonic() - started, cpus)


def _start_ray(address: str | None, workers: int | None) -> None:
    """A local Ray cluster of ``workers`` CPUs, quietly, or a connection to the cluster at
    ``address``, which gets the project's code with the job (its nodes need the dependencies)."""
    import ray

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    quiet = dict(include_dashboard=False, log_to_driver=False, logging_level="error")
    if address is None:
        # "local": a cluster of its own, even where a `ray start` one runs on this machine
        ray.init(address="local", num_cpus=workers or os.cpu_count(), **quiet)
        return
    import companion
    import mission
    import sim_vehicle

    ray.init(address=address, runtime_env={"py_modules": [companion, mission, sim_vehicle]}, **quiet)


def _collect(
    pending: dict[Any, FlightSpec],
    rows: list[dict[str, Any]],
    out: Path,
    progress: bool,
    skipped: int,
    cpus: int,
    rank: dict[str, int],
) -> int:
    """Take the rows as the flights finish (a task whose worker died is an error row), rewriting
    ``out`` every ``FLUSH_EVERY_S`` in the flights' order (``rank`` by key; rows of other campaigns
    in the file after them); the failures."""
    import ray
    from tqdm import tqdm

    bar = tqdm(total=len(pending), unit="flight", disable=not progress, dynamic_ncols=True)
    failed, flushed = 0, time.monotonic()
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=min(len(pending), 16), timeout=1.0)
            for ref in ready:
                spec = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker died (a crash, out of memory)
                    row = error_row(spec, f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
                rows.append(row)
                failed += row["status"] == "error"
            bar.update(len(ready))
            bar.set_postfix_str(
                f"running {min(len(pending), cpus)}, failed {failed}, from the file {skipped}"
            )
            if ready and (time.monotonic() - flushed >= FLUSH_EVERY_S or not pending):
                _write_in_order(out, rows, rank)
                flushed = time.monotonic()
    finally:
        _write_in_order(out, rows, rank)  # Ctrl-C: what finished is kept
        bar.close()
    return failed


def _write_in_order(out: Path, rows: list[dict[str, Any]], rank: dict[str, int]) -> None:
    """``rows`` sorted by ``rank`` of their key (others after, as they were), written to ``out``."""
    rows.sort(key=lambda row: rank.get(row["key"], len(rank)))
    write_rows(out, rows)


# ----- the report --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rate:
    """``count`` of ``runs``, its rate and the exact (Clopper-Pearson) interval at ``CONFIDENCE``."""

    count: int
    runs: int
    low: float
    high: float

    @property
    def rate(self) -> float:
        return self.count / self.runs if self.runs else math.nan

    @classmethod
    def of(cls, count: int, runs: int) -> "Rate":
        from scipy.stats import binomtest

        if runs == 0:
            return cls(0, 0, math.nan, math.nan)
        ci = binomtest(count, runs).proportion_ci(confidence_level=CONFIDENCE, method="exact")
        return cls(count, runs, float(ci.low), float(ci.high))


@dataclass(frozen=True)
class CellReport:
    """One cell's flights: success (goal reached, truth within tolerance, no collision), collision
    (any true collision), the flights that ran by verdict (:data:`~companion.flight.verdict.VERDICTS`,
    judged from each row's fields), the flights that failed to run, and the estimator over the
    flights that ran: the Monte-Carlo NEES test of their samples (``lqgo batch``'s,
    :func:`companion.tools.batch.nees_consistency`) and the EKF resets."""

    cell: tuple[Any, ...]
    success: Rate
    collision: Rate
    errors: int
    min_clearance_m: float | None
    verdicts: dict[str, int]
    nees: NeesConsistency
    ekf_resets: int


# a file written before a field was a cell's reads as its default: scale 1, heading 0
_CELL_DEFAULTS = {"mass_scale": 1.0, "drag_scale": 1.0, "rate_scale": 1.0, "yaw_deg": 0.0}


def _cell_value(row: dict[str, Any], name: str) -> Any:
    """``row``'s value of the cell field ``name``, its default where the file predates the field."""
    return row.get(name, _CELL_DEFAULTS.get(name))


def campaign_report(rows: list[dict[str, Any]]) -> list[CellReport]:
    """Per cell (``CELL_FIELDS``, in the order first met), over its flights that ran."""
    cells: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for row in rows:
        cells.setdefault(tuple(_cell_value(row, name) for name in CELL_FIELDS), []).append(row)
    return [_cell_report(cell, flights) for cell, flights in cells.items()]


def factor_report(rows: list[dict[str, Any]]) -> list[tuple[str, CellReport]]:
    """For each cell field that varies over ``rows``, each of its values with every flight that
    has it pooled (``"drag_scale 3"``: the campaign's rates along that factor), in ``CELL_FIELDS``'
    order and each field's values in the order first met: the figure of a campaign of more cells
    than ``MAX_FIGURE_CELLS``."""
    factors: list[tuple[str, CellReport]] = []
    for name in CELL_FIELDS:
        groups: dict[Any, list[dict[str, Any]]] = {}
        for row in rows:
            groups.setdefault(_cell_value(row, name), []).append(row)
        if len(groups) > 1:
            factors += [(f"{name} {_shown(value)}", _cell_report((), g)) for value, g in groups.items()]
    return factors


def _shown(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def pooled_report(rows: list[dict[str, Any]]) -> CellReport:
    """Every flight of the file as one cell (``cell`` empty): the campaign's overall rates."""
    return _cell_report((), rows)


def _cell_report(cell: tuple[Any, ...], flights: list[dict[str, Any]]) -> CellReport:
    from companion.tools.batch import nees_consistency
    from companion.tools.inprocess import NEES_DOF

    ran = [r for r in flights if r["status"] != "error"]
    clearance = [r["min_clearance_m"] for r in ran if r["min_clearance_m"] is not None]
    return CellReport(
        cell,
        Rate.of(sum(r["status"] == "goal_reached" for r in ran), len(ran)),
        Rate.of(sum((r["collisions"] or 0) > 0 for r in ran), len(ran)),
        len(flights) - len(ran),
        min(clearance) if clearance else None,
        verdict_counts(row_verdict(r) for r in ran),
        nees_consistency([list(r.get("nees_samples") or ()) for r in ran], NEES_DOF),
        sum(int(r.get("ekf_resets") or 0) for r in ran),
    )


def row_verdict(row: dict[str, Any]) -> Verdict:
    """The verdict of a row that ran, from its result's fields (a file written before rows had a
    ``verdict`` is judged as a new one)."""
    names = ("goal_reached", "collisions", "min_clearance_m", "status", "true_distance_at_goal_m")
    return in_process_verdict(*(row[name] for name in names))


def cell_name(cell: tuple[Any, ...]) -> str:
    """``3-window x1, wind 0 0 0 m/s, turbulence none, paper airframe, paper physics``."""
    if not cell:
        return "all flights"
    mission, noise, east, north, up, turbulence, airframe, physics, mass, drag, rate, yaw = cell
    wind = f"wind {east:g} {north:g} {up:g} m/s"
    named = (("mass", mass), ("drag", drag), ("rate", rate))
    scales = " ".join(f"{name} x{value:g}" for name, value in named if value != 1)
    vehicle = f", vehicle {scales} of the file" if scales else ""
    heading = f", yaw {yaw:g} deg" if yaw else ""
    return (
        f"{mission} x{noise:g}, {wind}, turbulence {turbulence}, {airframe} airframe, {physics} physics"
        f"{vehicle}{heading}"
    )


def report_figure(report: list[CellReport], path: Path, names: list[str] | None = None) -> Path:
    """Success and collision rates per cell with their 95 % intervals (in %), each labelled with its
    count and interval; each axis spans the intervals, so a thousand flights' narrow ones show. Each
    row is named ``names`` (default: the cell's name, :func:`cell_name`)."""
    from companion.tools.plots import pyplot, save

    names = names or [cell_name(r.cell) for r in report]
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 0.6 * len(report) + 2.0), sharey=True)
    y = list(range(len(report)))
    for ax, rate_of, title in zip(
        axes, (lambda r: r.success, lambda r: r.collision), ("success", "collision")
    ):
        rates = [rate_of(r) for r in report]
        x = [100 * q.rate for q in rates]
        err = [[100 * (q.rate - q.low) for q in rates], [100 * (q.high - q.rate) for q in rates]]
        ax.errorbar(x, y, xerr=err, fmt="o", capsize=4)
        lo, hi = 100 * min(q.low for q in rates), 100 * max(q.high for q in rates)
        pad = max(0.5, 0.15 * (hi - lo))
        ax.set(
            title=f"{title} rate (%), exact {CONFIDENCE:.0%} interval",
            xlim=(max(0.0, lo - pad), min(100.0, hi + pad)),
        )
        for yk, q in zip(y, rates):
            label = f"{q.count}/{q.runs}: [{100 * q.low:.2f}, {100 * q.high:.2f}]%"
            middle = 50 * (q.low + q.high)  # over the interval: inside the axis
            ax.annotate(
                label, (middle, yk), textcoords="offset points", xytext=(0, 8), ha="center", fontsize=8
            )
        ax.grid(alpha=0.3)
    axes[0].set_yticks(y, [f"{name}\n{r.success.runs} flights" for name, r in zip(names, report)], fontsize=8)
    axes[0].set_ylim(len(report) - 0.5, -0.7)
    save(fig, path)
    plt.close(fig)
    return path
