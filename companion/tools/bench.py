"""`lqgo bench`: control-cycle speed against the paper's Table I, and how selection cost grows.

Per scenario (``l-corridor``, ``s-maze``, ``3-window``) a flight is first recorded in-process
(:func:`companion.tools.inprocess.fly_in_process`: simulator, EKF and controller in lock-step, no
sockets, not timed); then every recorded control cycle is replayed ``--repeat`` times through the
same code the daemon runs, timing each phase apart:

* ``ekf``: the camera period's measurements (2 IMU, 1 camera) into the EKF from the recorded state;
* ``relinearize``: nearest hover, A, B, H and, on a cache miss, the gains (Eq. 6-7, 17-18);
* ``predict``: the closed-loop prediction of Eq. 22-24 (only on a new model);
* ``select``: the target along the guiding path (Section V-A, Eq. 25);
* ``control``: u of Eq. 19 and the progress read-out; ``encode``: the MAVLink setpoint bytes;
* ``cycle``: all of them, one clock around the lot.

Each replay starts from a fresh controller whose model cache is prewarmed along the guiding path
(``LqgObstacleController.prewarm``, untimed), as the daemon's worker prewarms it when a mission
is accepted; ``cache_misses_per_flight`` counts the cells the flight still had to build. On up to
``BRUTEFORCE_CYCLES`` cycles the paper's brute-force selector
(``mode="bruteforce"``: candidates every 0.02 m, time steps of 0.05 s to 4 s) is timed on the
identical inputs, and the chosen targets are compared. The planar L-Corridor has no EKF,
relinearization or MAVLink link: its estimator phase is the discrete Kalman step of
:mod:`companion.tools.planar.flight` and the others are 0.

Every scenario's numbers are also given in **calibration units** (``unit_ms``, ``*_units_*``):
just before each timed cycle the run times a fixed workload, one 13-state Kalman predict and update
in numpy (:class:`Calibration`, the fastest of a few in a row: the machine's speed at that moment),
and divides that cycle's phases by it, so figures from machines of different speed compare (the
same 3-Window cycle took 1.2 ms on one machine and 5 ms on another). Per cycle, because a shared
virtual machine's speed changes within milliseconds: on one 2-core EPYC the workload took 0.029 or
0.047-0.065 ms in turns lasting 5-100 ms, so a unit timed once before the run was off by up to 2x.
``unit_ms`` is the median of the cycles' units.

``lqgo bench --scaling`` times selection against the number of random boxes and of path
segments and plots it (``bench-scaling-*.png``, in ``runs/bench`` unless told:
:mod:`companion.tools.bench_scaling`); ``lqgo bench --neighbours`` times the cycle against other
vehicles' shared predictions (:mod:`companion.tools.bench_neighbours`). Timings are wall
clock on whatever else the machine runs: compare medians, and rerun before believing a tail.
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # the simulator and the controller are imported when a flight is recorded
    from companion.tools.inprocess import CycleRecord, Measurement

Array = NDArray[np.float64]

SCENARIOS: tuple[str, ...] = ("l-corridor", "s-maze", "3-window")
PAPER_TABLE_I_MS: dict[str, float] = {"l-corridor": 9.8, "s-maze": 21.4, "3-window": 24.8}
PHASES: tuple[str, ...] = ("ekf", "relinearize", "predict", "select", "control", "encode", "cycle")
BRUTEFORCE_CYCLES = 25  # cycles per scenario on which bruteforce is timed (it is ~30x slower)
MAX_FLIGHT_S = 40.0  # simulated; the recorded flight ends at the goal
REPEAT = 5  # replays of each flight, and timed selections per scaling point, unless told
LOCAL_UNIT_REPEATS = 4  # calibration workloads before each timed cycle: the fastest is its unit
FIGURES_DIR = Path("runs/bench")  # where the scaling plots go unless told


@dataclass(frozen=True)
class RecordedCycle:
    """One recorded control cycle: the estimator before its camera period, what it measured, the
    input in force, and the estimate (at ``time_s``) the next cycle's controller saw."""

    x_before: Array
    P_before: Array
    time_before_s: float
    measurements: tuple[Measurement, ...]
    u: Array
    x_hat: Array
    P: Array
    time_s: float

    @classmethod
    def of(cls, cycle: CycleRecord) -> "RecordedCycle":
        return cls(
            cycle.x_before,
            cycle.P_before,
            cycle.time_before_s,
            cycle.measurements,
            cycle.step.u,
            cycle.x_hat,
            cycle.P,
            cycle.time_s,
        )


@dataclass(frozen=True)
class RecordedFlight:
    """A scenario's flight as the benchmark replays it, with how it ended."""

    scenario: str
    noise_scale: float | None  # the quadrotor's simulated noise (its EKF assumes it, floored); planar: None
    cycles: list[RecordedCycle]
    reached_goal: bool
    collisions: int


def _quadrotor_recording(name: str, controller_config: Any = None, seed: int = 0) -> RecordedFlight:
    from companion.tools.inprocess import InProcessConfig, fly_in_process
    from mission.examples import load_example

    cycles: list[RecordedCycle] = []
    result = fly_in_process(
        load_example(name),
        controller_config=controller_config,
        seed=seed,
        config=InProcessConfig(max_time_s=MAX_FLIGHT_S, hover_after_goal_s=0.0),
        observer=lambda cycle: cycles.append(RecordedCycle.of(cycle)),
    )
    return RecordedFlight(name, result.noise_scale, cycles, result.goal_reached, result.collisions)


def _planar_recording() -> RecordedFlight:
    from companion.models.planar import planar_model
    from companion.tools.planar.demo import l_corridor
    from companion.tools.planar.flight import PlanarFlightConfig, fly_planar

    scn = l_corridor()
    model = planar_model()
    trace = fly_planar(model, scn.x0, scn.path, scn.obstacles, PlanarFlightConfig(p_bar=scn.p_bar, seed=0))
    P = model.kalman[1]
    cycles = [RecordedCycle(x, P, 0.0, (), np.zeros(2), x, P, 0.0) for x in trace.x_hat]
    return RecordedFlight("l-corridor", None, cycles, trace.goal_reached, int(trace.min_clearance_m <= 0))


def record(name: str, controller_config: Any = None) -> RecordedFlight:
    """The flight along scenario ``name`` whose estimator states the benchmark replays (the
    quadrotor's with ``controller_config``, a ControllerConfig; None: the default)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    return _planar_recording() if name == "l-corridor" else _quadrotor_recording(name, controller_config)


@dataclass
class Timings:
    ms: dict[str, list[float]] = field(default_factory=lambda: {p: [] for p in PHASES})
    continuous_ms: list[float] = field(default_factory=list)
    bruteforce_ms: list[float] = field(default_factory=list)
    further_or_same: int = 0
    compared: int = 0
    cache_misses: list[int] = field(default_factory=list)
    unit_ms: list[float] = field(default_factory=list)  # the local calibration unit of each cycle


def _encoder():
    """The setpoint encoding of :meth:`companion.link.VehicleLink.send_input`, without a socket."""
    from pymavlink.dialects.v20 import common as mavlink2

    from companion.mavlink.ids import COMPANION_COMPONENT_ID, COMPANION_SYSTEM_ID
    from companion.mavlink.setpoint import set_attitude_target, wire_setpoint

    mav = mavlink2.MAVLink(None, srcSystem=COMPANION_SYSTEM_ID, srcComponent=COMPANION_COMPONENT_ID)

    def encode(u: Array, time_boot_ms: int, max_thrust_n: float) -> bytes:
        return set_attitude_target(mav, *wire_setpoint(u, max_thrust_n), time_boot_ms).pack(mav)

    return encode


def _bruteforce_cycles(n: int) -> set[int]:
    return set(np.linspace(0, n - 1, min(n, BRUTEFORCE_CYCLES)).round().astype(int).tolist())


def replay_quadrotor(
    rec: RecordedFlight, repeat: int, controller_config: Any, neighbours: int = 0, compare: bool = True
) -> Timings:
    """Replay ``rec`` ``repeat`` times through the EKF and a controller of ``controller_config``
    (a ControllerConfig; the EKF carries its model's states), timing every phase; with
    ``neighbours`` other vehicles' fresh predictions in every cycle (:func:`neighbour_predictions`);
    in the first replay, unless not ``compare``, against the brute-force selection too."""
    from companion.control.controller import LqgObstacleController
    from companion.estimation.ekf import EKF, EkfConfig, noise_scale_for
    from companion.mavlink.setpoint import answer_ms
    from companion.tools.inprocess import params_for
    from mission.examples import load_example

    mission = load_example(rec.scenario)
    params = params_for(mission)
    encode = _encoder()
    out = Timings()
    brute_at = _bruteforce_cycles(len(rec.cycles))
    clock, calibration = time.perf_counter, Calibration()
    lqg = controller_config.lqg
    ekf_config = EkfConfig(wind=lqg.wind, disturbance=lqg.states.disturbance)  # the flight core's
    noise_scale = noise_scale_for(rec.noise_scale)
    c0 = rec.cycles[0]
    for r in range(repeat):
        controller = LqgObstacleController(mission, params, controller_config)
        controller.prewarm()  # untimed: the daemon's worker does it when it accepts the mission
        ekf = EKF(c0.x_before, c0.P_before, c0.time_before_s, params, noise_scale, ekf_config)
        for i, c in enumerate(rec.cycles):
            ekf.x, ekf.P, ekf.time_s = c.x_before.copy(), c.P_before.copy(), c.time_before_s
            out.unit_ms.append(calibration.local_unit_ms())
            # untimed: the daemon decodes them on a Zenoh thread (decode_core_fraction) and the loop
            # only takes the neighbour table's snapshot
            others = neighbour_predictions(neighbours, c.time_s, mission, i) if neighbours else ()
            t0 = clock()
            for sample in c.measurements:
                ekf.process(*sample, c.u)
            t1 = clock()
            x_hat, P = c.x_hat, c.P  # the recorded estimate: every repeat sees the same inputs
            step = controller.step(x_hat, P, c.time_s, others)
            t2 = clock()
            encode(step.u, answer_ms(round(1e6 * c.measurements[-1].time_s)), params.max_thrust_n)
            t3 = clock()
            ms = out.ms
            ms["ekf"].append(1e3 * (t1 - t0))
            ms["relinearize"].append(step.relinearize_ms)
            ms["predict"].append(step.predict_ms)
            ms["select"].append(step.select_ms)
            ms["control"].append(1e3 * (t2 - t1) - step.relinearize_ms - step.predict_ms - step.select_ms)
            ms["encode"].append(1e3 * (t3 - t2))
            ms["cycle"].append(1e3 * (t3 - t0))
            if compare and r == 0 and i in brute_at:
                model, x_bar = controller.lqg.model_for(x_hat)
                dx = controller.lqg.deviation(x_hat, x_bar)
                args = (
                    model,
                    dx,
                    controller.guide.vertices,
                    controller.obstacles,
                    mission.p_bar,
                    controller.config.horizon_s,
                    controller.config.constraint,
                )
                P0 = controller.lqg.model_cov(P)  # the model's states, as the controller's own selection
                _compare(out, args, dict(dt=controller.config.prediction_dt_s, P0=P0))
        out.cache_misses.append(controller.lqg.misses)
    return out


def neighbour_predictions(count: int, time_s: float, mission: Any, cycle: int) -> tuple:
    """``count`` other vehicles' predictions as the daemon receives them, fresh at ``time_s``: each
    at a seeded random place in the lab (the same for a cycle index in every replay), flying a
    straight line at up to 1 m/s, its covariance growing from 1 cm to 10 cm std over the horizon
    (about what the paper quadrotor's own prediction does at 1x noise)."""
    from companion.control.neighbours import SharedPrediction

    rng = np.random.default_rng([count, cycle])
    lo, hi = np.asarray(mission.world.bounds_lo), np.asarray(mission.world.bounds_hi)
    times = np.arange(21) * 0.2
    std = 0.01 + 0.0225 * times
    cov = (std**2)[:, None, None] * np.eye(3)
    out = []
    for k in range(count):
        start = rng.uniform(lo + 0.5, hi - 0.5)
        velocity = rng.uniform(-1.0, 1.0, 3) * [1.0, 1.0, 0.2]
        out.append(SharedPrediction(k + 2, time_s, 0.25, times, start + times[:, None] * velocity, cov))
    return tuple(out)


def replay_planar(rec: RecordedFlight, repeat: int) -> Timings:
    from companion.geometry import ObstacleUnion
    from companion.lqg import GuidingPath, select_target, time_grid, van_loan
    from companion.models.planar import planar_model
    from companion.tools.planar.demo import l_corridor
    from companion.tools.planar.flight import PlanarFlightConfig

    scn, config = l_corridor(), PlanarFlightConfig()
    out = Timings()
    brute_at = _bruteforce_cycles(len(rec.cycles))
    clock, calibration = time.perf_counter, Calibration()
    for r in range(repeat):
        model = planar_model()  # a fresh model: its prediction is computed on the first cycle
        union = ObstacleUnion.of(scn.obstacles, dim=2)
        guide = GuidingPath.of(scn.path, 2)
        Ad, Bd, Qd = van_loan(model.A, model.B, model.M, config.control_dt_s)
        Rz, H, n = model.N / config.control_dt_s, model.H, model.n
        P = model.kalman[1].copy()
        u = np.zeros(2)
        for i, c in enumerate(rec.cycles):
            out.unit_ms.append(calibration.local_unit_ms())
            t0 = clock()
            x_pred = Ad @ c.x_hat + Bd @ u  # the discrete Kalman step of companion.tools.planar.flight
            P_pred = Ad @ P @ Ad.T + Qd
            K = np.linalg.solve(H @ P_pred @ H.T + Rz, H @ P_pred).T
            _ = x_pred + K @ (H @ c.x_hat - H @ x_pred)
            P = (np.eye(n) - K @ H) @ P_pred
            t1 = clock()
            model.prediction(time_grid(config.horizon_s, config.prediction_dt_s))
            t2 = clock()
            sel = select_target(
                model,
                c.x_hat,
                guide.vertices,
                union,
                scn.p_bar,
                config.horizon_s,
                config.constraint,
                dt=config.prediction_dt_s,
            )
            t3 = clock()
            u = model.control(c.x_hat, sel.target if sel.safe else model.C @ c.x_hat)
            t4 = clock()
            ms = out.ms
            for phase, value in (
                ("ekf", t1 - t0),
                ("relinearize", 0.0),
                ("predict", t2 - t1),
                ("select", t3 - t2),
                ("control", t4 - t3),
                ("encode", 0.0),
                ("cycle", t4 - t0),
            ):
                ms[phase].append(1e3 * value)
            if r == 0 and i in brute_at:
                _compare(
                    out,
                    (model, c.x_hat, guide.vertices, union, scn.p_bar, config.horizon_s, config.constraint),
                    dict(dt=config.prediction_dt_s),
                )
        out.cache_misses.append(1)
    return out


def _compare(out: Timings, args: tuple, kwargs: dict[str, Any]) -> None:
    """Continuous and bruteforce selection on identical inputs: time both, compare the targets."""
    from companion.lqg import select_target

    t0 = time.perf_counter()
    cont = select_target(*args, **kwargs)
    t1 = time.perf_counter()
    brute = select_target(*args, mode="bruteforce", **kwargs)
    t2 = time.perf_counter()
    out.continuous_ms.append(1e3 * (t1 - t0))
    out.bruteforce_ms.append(1e3 * (t2 - t1))
    out.compared += 1
    out.further_or_same += (not brute.safe) or (cont.safe and cont.path_param >= brute.path_param - 1e-9)


def timing_stats(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {
        name: round(float(np.percentile(v, q)), 4)
        for name, q in (("median", 50), ("p90", 90), ("p99", 99), ("max", 100))
    }


class Calibration:
    """The calibration workload: one Kalman predict and update of a 13-state model with 13
    observations in numpy (P <- F P F^T + Q; S = H P H^T + R; K = P H^T S^-1; x <- x + K (z - H x);
    P <- (I - K H) P, Eqs. 16-18 in discrete form) on fixed seeded matrices. At 13 x 13, BLAS runs
    single-threaded whatever its setting."""

    def __init__(self) -> None:
        rng = np.random.default_rng(0)
        n = 13
        self.F = np.eye(n) + 0.01 * rng.standard_normal((n, n))
        self.H = rng.standard_normal((n, n))
        self.Q, self.R, self.eye = 1e-4 * np.eye(n), 1e-2 * np.eye(n), np.eye(n)
        self.x0, self.P0, self.z = rng.standard_normal(n), np.eye(n), rng.standard_normal(n)

    def once_ms(self) -> float:
        """One timed workload (ms)."""
        F, H = self.F, self.H
        t0 = time.perf_counter()
        x, P = F @ self.x0, F @ self.P0 @ F.T + self.Q
        S = H @ P @ H.T + self.R
        K = np.linalg.solve(S, H @ P).T  # P H^T S^-1 (S and P symmetric)
        x = x + K @ (self.z - H @ x)
        P = (self.eye - K @ H) @ P
        return 1e3 * (time.perf_counter() - t0)

    def local_unit_ms(self) -> float:
        """The machine's speed now: the fastest of ``LOCAL_UNIT_REPEATS`` workloads in a row (well
        under a millisecond), taken just before each timed cycle."""
        return min(self.once_ms() for _ in range(LOCAL_UNIT_REPEATS))


def bench_scenario(name: str, repeat: int, controller_config: Any = None) -> dict[str, Any]:
    """Record ``name``'s flight, replay it ``repeat`` times, and summarize (ms, and in calibration
    units timed in the same run); the quadrotor's with ``controller_config`` (a ControllerConfig;
    None: the default)."""
    from companion.control.controller import ControllerConfig

    config = controller_config or ControllerConfig()
    rec = record(name, config)
    planar = name == "l-corridor"
    t = replay_planar(rec, repeat) if planar else replay_quadrotor(rec, repeat, config)
    result: dict[str, Any] = {
        "scenario": name,
        "frames": len(rec.cycles),
        "repeat": repeat,
        "flight_reached_goal": rec.reached_goal,
        "flight_collisions": rec.collisions,
        "paper_ms": PAPER_TABLE_I_MS[name],
        "estimate_wind": not planar and config.lqg.wind is not None,
    }
    unit_ms = np.asarray(t.unit_ms)
    result["unit_ms"] = round(float(np.median(unit_ms)), 5)
    for phase in PHASES:
        result.update({f"{phase}_ms_{stat}": value for stat, value in timing_stats(t.ms[phase]).items()})
        units = timing_stats(list(np.asarray(t.ms[phase]) / unit_ms))
        result.update({f"{phase}_units_{stat}": round(value, 1) for stat, value in units.items()})
    cont, brute = float(np.median(t.continuous_ms)), float(np.median(t.bruteforce_ms))
    result.update(
        {
            "bruteforce_frames": t.compared,
            "continuous_select_ms_median": round(cont, 4),
            "bruteforce_select_ms_median": round(brute, 4),
            "speedup_vs_bruteforce": round(brute / cont, 2),
            "target_same_or_further": t.further_or_same,
            "cache_misses_per_flight": int(np.median(t.cache_misses)),
            "speedup_vs_paper_cycle": round(PAPER_TABLE_I_MS[name] / result["cycle_ms_median"], 1),
        }
    )
    return result


# ----- report ----------------------------------------------------------------------------------
def machine() -> dict[str, Any]:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
    }
