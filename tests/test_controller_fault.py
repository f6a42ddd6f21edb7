"""Never die in flight (issue 10, item 5; docs/safety.md): a failed control cycle is a hold, not a crash.

Unit tests give the controller a QuadrotorLqg whose Kalman solve fails in a region of cells, a
non-finite estimate, a non-finite input; the flights inject failures mid-flight through
``ControllerConfig.fault_injector`` (the product's test hook): in-process (the same cycle as
``lqgo batch``) and through the real daemon (:class:`companion.daemon.Companion`, in this process,
against ``lqgo sim --lockstep``), where the injected failures reach every layer of the fault
boundary: the controller, the daemon's cycle, the loop and the EKF.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import socket
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from companion.control.controller import ControllerConfig, LqgObstacleController
from companion.control.failsafe import CameraLossFailsafe, FailsafeConfig
from companion.control.quadrotor_lqg import LinearizationError, QuadrotorLqg
from companion.models import quadrotor as quad
from companion.tools.harness import free_port
from companion.tools.inprocess import FlightStatus, fly_in_process, params_for
from companion.tools.launch import SimArgs
from companion.tools.processes import start_saying_port
from mission.examples import resolve_mission

MISSION, DATA = resolve_mission("3-window")
PARAMS = params_for(MISSION)
KALMAN_FAILURE = "no stabilizing Kalman solution: (A, H) must be detectable (injected)"


class FailingLqg(QuadrotorLqg):
    """A QuadrotorLqg whose Kalman solve fails for every cell west of ``fail_west_of_m`` (x)."""

    def __init__(self, fail_west_of_m: float) -> None:
        super().__init__(PARAMS, MISSION.noise_scale)
        self.fail_west_of_m = fail_west_of_m
        self.builds: list[tuple[int, int, int, int]] = []

    def _build(self, key: tuple[int, int, int, int]) -> Any:
        self.builds.append(key)
        if (key[1] + 1) * self.config.position_step_m <= self.fail_west_of_m:
            raise ValueError(KALMAN_FAILURE)
        return super()._build(key)


def flying(position: tuple[float, float, float], velocity=(-1.0, 0.0, 0.0)) -> np.ndarray:
    x = quad.hover_state(np.array(position), 0.0, PARAMS)
    x[quad.V] = velocity
    return x


P_FLYING = np.diag(np.r_[np.full(6, 1e-4), np.full(7, 1e-6)])  # 1 cm, 1 cm/s: a converged EKF


def assert_flyable(u: np.ndarray) -> None:
    """Finite, within the rate and thrust limits, and not zero thrust (the vehicle is in the air)."""
    assert np.all(np.isfinite(u))
    assert np.all(np.abs(u[:3]) <= PARAMS.max_rate_radps)
    assert 0.2 * PARAMS.hover_thrust_n < u[3] <= PARAMS.max_thrust_n


def controller_with(lqg: QuadrotorLqg, config: ControllerConfig | None = None) -> LqgObstacleController:
    controller = LqgObstacleController(MISSION, PARAMS, config)
    controller.lqg = lqg
    return controller


# ----- the controller alone ---------------------------------------------------------------------
def test_a_failed_kalman_solve_holds_with_the_last_good_model_and_recovers() -> None:
    lqg = FailingLqg(fail_west_of_m=8.0)
    controller = controller_with(lqg)
    x_good = flying((8.6, 1.3, 0.9))
    good = controller.step(x_good, P_FLYING, 1.0)
    assert good.fault is None and good.selection.safe
    model, x_bar = lqg.model_for(x_good)  # a cache hit: the model the good cycle flew

    x_bad = flying((7.9, 1.3, 0.9))  # one cell on, where the Kalman gain cannot be solved
    held = controller.step(x_bad, P_FLYING, 1.1)
    assert held.fault is not None and KALMAN_FAILURE in held.fault and "LinearizationError" in held.fault
    assert held.holding and not held.selection.safe
    np.testing.assert_array_equal(held.target, good.target)  # the last safe target, for last_target_s
    np.testing.assert_allclose(held.u, lqg.control(model, lqg.deviation(x_bad, x_bar), good.target))
    assert_flyable(held.u)

    builds = len(lqg.builds)
    again = controller.step(x_bad, P_FLYING, 1.13)
    assert again.fault is not None and len(lqg.builds) == builds  # the failed cell is remembered
    with pytest.raises(LinearizationError, match="must be detectable"):
        lqg.model_for(x_bad)

    back = controller.step(flying((8.4, 1.3, 0.9)), P_FLYING, 1.2)
    assert back.fault is None and back.selection.safe  # recovered: normal control again


def test_a_long_fault_keeps_the_last_safe_target_then_holds_where_the_vehicle_is() -> None:
    controller = controller_with(FailingLqg(fail_west_of_m=8.0))
    good = controller.step(flying((8.6, 1.3, 0.9)), P_FLYING, 1.0)
    last_target_s = controller.config.last_target_s
    within = controller.step(flying((7.9, 1.3, 0.9)), P_FLYING, 1.0 + 0.9 * last_target_s)
    np.testing.assert_array_equal(within.target, good.target)
    where = (7.8, 1.35, 0.95)
    after = controller.step(flying(where), P_FLYING, 1.0 + 1.1 * last_target_s)
    np.testing.assert_allclose(after.target, where)  # the hold position, latched
    later = controller.step(flying((7.7, 1.4, 1.0)), P_FLYING, 1.0 + 2.0 * last_target_s)
    np.testing.assert_allclose(later.target, where)
    assert_flyable(after.u)
    assert_flyable(later.u)


@pytest.mark.parametrize("bad", ["x_hat", "P"])
def test_a_non_finite_estimate_holds_from_the_last_finite_one(bad: str) -> None:
    controller = LqgObstacleController(MISSION, PARAMS)
    x_good = flying((8.6, 1.3, 0.9))
    good = controller.step(x_good, P_FLYING, 1.0)
    assert good.selection.safe
    x_hat, P = x_good.copy(), P_FLYING.copy()
    (x_hat if bad == "x_hat" else P)[4] = math.nan
    held = controller.step(x_hat, P, 1.05)
    assert held.fault == "FloatingPointError: non-finite estimate (x_hat or P)"
    np.testing.assert_array_equal(held.target, good.target)
    model, x_bar = controller.lqg.model_for(x_good)
    x_flown = x_good if bad == "x_hat" else x_hat  # a finite x_hat with a NaN P is still flown from
    np.testing.assert_allclose(
        held.u, controller.lqg.control(model, controller.lqg.deviation(x_flown, x_bar), good.target)
    )
    assert_flyable(held.u)
    assert not controller.at_goal(x_hat, P)
    assert controller.step(x_good, P_FLYING, 1.1).fault is None


class NanInput(QuadrotorLqg):
    """A QuadrotorLqg whose u = u-bar - L dx + E c comes out NaN."""

    def setpoint(self, model: Any, dx: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, bool]:
        return np.full(quad.N_INPUT, math.nan), False  # the cycle's input and the hold's (control)


def test_a_non_finite_input_is_a_fault_and_the_hold_falls_back_to_level_hover_thrust() -> None:
    controller = controller_with(NanInput(PARAMS, MISSION.noise_scale))
    held = controller.step(flying((8.6, 1.3, 0.9)), P_FLYING, 1.0)
    assert held.fault is not None and held.fault.startswith("FloatingPointError: non-finite input u")
    np.testing.assert_array_equal(held.u, quad.hover_input(PARAMS))  # the hold's u was NaN too
    assert_flyable(held.u)


def test_a_mission_whose_start_cannot_be_linearized_is_refused(monkeypatch) -> None:
    monkeypatch.setattr("companion.control.controller.QuadrotorLqg", lambda *args: FailingLqg(99.0))
    with pytest.raises(LinearizationError, match="must be detectable"):
        LqgObstacleController(MISSION, PARAMS)


def test_the_camera_loss_failsafe_holds_its_last_safe_target_on_a_fault() -> None:
    controller = controller_with(FailingLqg(fail_west_of_m=8.0))
    failsafe = CameraLossFailsafe(controller, FailsafeConfig(descend_after_s=3.0, descent_lookahead_m=0.3))
    good = failsafe.step(flying((8.6, 1.3, 0.9), (0, 0, 0)), P_FLYING, 1.0)
    assert good.fault is None and good.target is not None
    held = failsafe.step(flying((7.9, 1.3, 0.9), (0, 0, 0)), P_FLYING, 1.1)
    assert held.fault is not None and KALMAN_FAILURE in held.fault
    np.testing.assert_array_equal(held.target, good.target)
    assert_flyable(held.u)


# ----- flights -------------------------------------------------------------------------------
@dataclass
class Injector:
    """Fails relinearizations in windows of vehicle time, each opened when the estimate first
    passes west of its x (m): ``(west_of_m, duration_s, every, exception type)``."""

    windows: tuple[tuple[float, float, int, type[Exception]], ...]
    opened_s: dict[int, float] = field(default_factory=dict)
    calls: dict[int, int] = field(default_factory=dict)
    raised: int = 0

    def __call__(self, x_hat: np.ndarray, time_s: float) -> None:
        for k, (west_of_m, duration_s, every, kind) in enumerate(self.windows):
            if x_hat[0] < west_of_m:
                self.opened_s.setdefault(k, time_s)
            if k in self.opened_s and time_s - self.opened_s[k] < duration_s:
                self.calls[k] = self.calls.get(k, 0) + 1
                if self.calls[k] % every == 0:
                    self.raised += 1
                    raise kind(f"{KALMAN_FAILURE} [window {k}]")

    def closed_by(self) -> float:
        """Vehicle time the last window closed."""
        return max(self.opened_s[k] + w[1] for k, w in enumerate(self.windows))


def _report(name: str, **figures: Any) -> None:
    """The measured figures of a flight (shown with pytest -s; the docs quote them)."""
    print(f"\nCONTROLLER FAULT {name}: " + json.dumps(figures, default=str))


@pytest.mark.slow
def test_an_in_process_flight_survives_failures_mid_flight_and_reaches_the_goal() -> None:
    # 1 s of failed relinearizations between the first and second window at about 1.9 m/s, then
    # 1 s of every other one failing on the way to the third window.
    injector = Injector(((6.6, 1.0, 1, ValueError), (4.0, 1.0, 2, ValueError)))
    cycles = []
    result = fly_in_process(
        MISSION, controller_config=ControllerConfig(fault_injector=injector), observer=cycles.append
    )
    assert result.status is FlightStatus.GOAL_REACHED, result
    assert result.collisions == 0 and result.min_clearance_m > 0.05
    faulty = [c for c in cycles if c.step.fault is not None]
    assert len(faulty) == injector.raised and 40 <= injector.raised <= 50
    for c in faulty:
        assert KALMAN_FAILURE in c.step.fault and c.step.holding
        assert_flyable(c.step.u)
    after = [c for c in cycles if c.time_s > injector.closed_by() + 0.1]
    assert after and all(c.step.fault is None for c in after)  # normal control once the faults stop
    _report(
        "in-process",
        faulty_cycles=len(faulty),
        time_to_goal_s=result.time_to_goal_s,
        min_clearance_m=round(result.min_clearance_m, 3),
        min_thrust_n=round(min(c.step.u[3] for c in faulty), 2),
    )


# ----- the flight core (the daemon's and the batch's cycle) ---------------------------------------
def test_faults_are_reported_once_an_episode_per_kind_and_second_and_counted() -> None:
    from companion.flight.records import FaultLog

    log = FaultLog(report_every_s=1.0)
    due = [log.fault(kind, t) for kind, t in [("a", 0.0), ("a", 0.5), ("b", 0.6), ("b", 1.0), ("b", 1.6)]]
    assert due == [True, False, True, False, True]
    assert log.recover(2.0) == (5, 2.0) and log.recover(2.1) is None
    assert log.fault("b", 2.2)  # a new episode is reported at once, whatever its kind
    assert (log.count, log.episodes) == (6, 2)


class BrokenController:
    """A controller with a bug in its step and another in its hold."""

    def step(self, *args: Any) -> None:
        raise RuntimeError("bug in step")

    def hold(self, *args: Any, **kwargs: Any) -> None:
        raise RuntimeError("bug in hold")


def _broken_start(*args: Any) -> None:
    raise RuntimeError("bug in the start sequence")


@pytest.mark.parametrize("phase, sent", [("STARTING", "idle"), ("FLYING", "nothing")])
def test_the_cores_cycle_turns_any_exception_into_a_hold_or_idle_or_else_sends_nothing(
    phase, sent, monkeypatch
) -> None:
    from companion.estimation.ekf import EKF
    from companion.flight.actions import Event
    from companion.flight.config import FlightConfig
    from companion.flight.core import FlightCore
    from companion.flight.phases import Phase

    core = FlightCore(FlightConfig(), PARAMS)  # the cycle's fault boundary alone
    core.phase, core.controller = Phase[phase], BrokenController()
    core.log.mission_id = "m-1"
    core.ekf = EKF.landed(np.array([9.2, 2.5, 0.0]), 0.0, PARAMS, time_s=2.0)
    core.last_frame_ms = 2000
    monkeypatch.setattr(core, "_start_sequence", _broken_start)
    u = core.input()
    ((event),) = [a for a in core.take_actions() if isinstance(a, Event)]
    fields = event.fields
    assert event.name == "controller_fault" and fields["stage"] == "cycle" and fields["count"] == 1
    assert fields["mission_id"] == "m-1" and fields["vehicle_time_s"] == 2.0
    if sent == "idle":
        np.testing.assert_array_equal(u, np.zeros(quad.N_INPUT))  # never thrust before take-off
        assert fields["action"] == "idle" and fields["reason"] == "RuntimeError: bug in the start sequence"
    else:
        assert u is None and fields["action"] == "nothing sent"  # the vehicle's own failsafe, if it lasts
        assert fields["reason"] == "RuntimeError: bug in step; then the hold: RuntimeError: bug in hold"


@dataclass
class DaemonFlight:
    """``lqgo sim --lockstep`` as a process, the daemon (Companion) on a thread of this process and a
    ground station's Zenoh session collecting its events."""

    tmp_path: Path
    controller: ControllerConfig
    events: list[dict[str, Any]] = field(default_factory=list)

    def __enter__(self) -> "DaemonFlight":
        from companion.daemon import Companion, CompanionConfig
        from companion.link import LinkConfig
        from mission.zenoh_config import ZenohSettings
        from mission.zenoh_io import open_session, subscribe_events

        world = self.tmp_path / "mission.json"
        world.write_text(json.dumps(DATA))
        sim = SimArgs(
            world=world,
            port=0,  # it binds one and says which
            starts=((MISSION.start[0], MISSION.start[1]),),
            seed=0,
            summary_json=self.tmp_path / "sim-summary.json",
            lockstep=True,
        )
        self.sim, udp = start_saying_port(
            lambda fd: replace(sim, port_fd=fd).to_argv(), self.tmp_path / "sim.log"
        )
        endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
        config = CompanionConfig(
            link=LinkConfig(vehicle_port=udp),
            zenoh=ZenohSettings.server(endpoint),
            controller=self.controller,
            summary_path=self.tmp_path / "companion-summary.json",
            world=MISSION.world,  # the simulator's
        )
        self.companion = Companion(config)
        self.stop = threading.Event()
        self.summary: dict[str, Any] = {}
        self.thread = threading.Thread(target=lambda: self.summary.update(self.companion.run(self.stop)))
        self.thread.start()
        self.session = open_session(ZenohSettings.client(endpoint))
        self.subscriber = subscribe_events(self.session, MISSION.vehicle, self.events.append)
        return self

    def upload(self) -> dict[str, Any]:
        from mission.zenoh_io import upload_mission

        deadline = time.monotonic() + 30.0
        while True:
            try:
                return upload_mission(self.session, MISSION.vehicle, DATA, timeout_s=2.0)
            except TimeoutError:
                assert time.monotonic() < deadline, "the daemon never answered the upload"

    def named(self, name: str) -> list[dict[str, Any]]:
        return [e for e in list(self.events) if e.get("event") == name]

    def wait_for(self, name: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.named(name):
            assert self.thread.is_alive(), "the daemon's loop ended"
            assert self.sim.poll() is None, "the simulator died"
            assert time.monotonic() < deadline, (
                f"no {name} event; events: {[e['event'] for e in self.events]}"
            )
            time.sleep(0.02)

    def __exit__(self, *exc: object) -> None:
        self.subscriber.undeclare()
        self.session.close()
        self.stop.set()
        self.thread.join(20.0)
        self.companion.close()
        if self.sim.poll() is None:
            self.sim.send_signal(signal.SIGINT)
            self.sim.wait(10.0)


def _fail_once(method: Callable, when: Callable[[Any], bool]) -> Callable:
    """``method``, except that its first call with ``when(self)`` true raises RuntimeError (a bug, once)."""
    failed = [False]

    def failing(self, *args, **kwargs):
        if not failed[0] and when(self):
            failed[0] = True
            raise RuntimeError("injected bug in the loop")
        return method(self, *args, **kwargs)

    return failing


def _nan_once_after(method: Callable, time_s: list[float]) -> Callable:
    """``EKF._predict_step``, except that the first step after vehicle time ``time_s[0]`` (once set)
    leaves a NaN in the state, as an overflow would."""
    done = [False]

    def predict_step(self, u, dt):
        method(self, u, dt)
        if time_s and not done[0] and self.time_s > time_s[0]:
            done[0] = True
            self.x[quad.V] = math.nan

    return predict_step


@pytest.mark.slow
def test_the_daemon_survives_failures_in_every_layer_and_reaches_the_goal(
    tmp_path, monkeypatch, caplog
) -> None:
    from companion.daemon import Companion, Phase
    from companion.estimation.ekf import EKF

    # The controller's own numerics (ValueError) for 0.5 s between the first and second window; a
    # bug (RuntimeError, the daemon's cycle catches it) for 0.3 s on the way to the third.
    injector = Injector(((6.6, 0.5, 1, ValueError), (4.0, 0.3, 1, RuntimeError)))
    nan_after_s: list[float] = []
    monkeypatch.setattr(EKF, "_predict_step", _nan_once_after(EKF._predict_step, nan_after_s))
    flying_now = lambda companion: companion.core.phase is Phase.FLYING  # noqa: E731
    monkeypatch.setattr(Companion, "_publish_state", _fail_once(Companion._publish_state, flying_now))
    caplog.set_level(logging.WARNING, logger="companion.daemon")
    with DaemonFlight(tmp_path, ControllerConfig(fault_injector=injector)) as flight:
        assert flight.upload()["accepted"]
        flight.wait_for("armed", 60.0)
        nan_after_s.append(flight.companion.core.ekf.time_s + 1.0)  # a NaN in the EKF 1 s after take-off
        flight.wait_for("goal_reached", 90.0)
        summary_then = flight.companion.summary()
        time.sleep(0.3)  # the daemon flies on, hovering at the goal
        assert flight.thread.is_alive()
        faults = flight.named("controller_fault")
        recovered = flight.named("controller_recovered")
        resets = flight.named("ekf_reset")
    sim = json.loads((tmp_path / "sim-summary.json").read_text())
    summary = json.loads((tmp_path / "companion-summary.json").read_text())
    _report(
        "daemon",
        faults=[(e["stage"], e["count"], e["vehicle_time_s"], e["reason"][:40]) for e in faults],
        recovered=[(e["faulty_cycles"], e["after_s"]) for e in recovered],
        ekf_resets=[(e["group"], e["cause"], e["vehicle_time_s"]) for e in resets],
        controller_faults=summary["controller_faults"],
        loop_faults=summary["loop_faults"],
        time_to_goal_s=summary["time_to_goal_s"],
        collisions=sim["collisions"],
        min_clearance_m=sim["min_clearance_m"],
    )

    assert sim["collisions"] == 0 and sim["min_clearance_m"] > 0.05
    by_stage = {
        stage: [e for e in faults if e["stage"] == stage] for stage in ("controller", "cycle", "loop")
    }
    assert all(by_stage.values()), [(e["stage"], e["reason"]) for e in faults]
    assert all(e["action"] == "hold" for e in by_stage["controller"] + by_stage["cycle"])
    assert (
        "ValueError" in by_stage["controller"][0]["reason"]
        and KALMAN_FAILURE in by_stage["controller"][0]["reason"]
    )
    assert by_stage["cycle"][0]["reason"].startswith("RuntimeError: " + KALMAN_FAILURE)
    assert by_stage["loop"][0]["reason"] == "RuntimeError: injected bug in the loop"
    assert all(e["mission_id"] and e["vehicle_time_s"] is not None for e in faults)
    assert len(recovered) >= 2 and all(e["faulty_cycles"] >= 1 for e in recovered)
    assert summary_then["controller_faults"] == injector.raised >= 20  # 0.8 s of cycles at 30 Hz
    assert summary_then["loop_faults"] == 1 and summary_then["controller_fault_episodes"] >= 2
    assert [(e["group"], e["cause"]) for e in resets] == [("prediction", "non-finite")]
    assert summary["ekf"]["resets_non_finite"] == 1 and summary["goal_reached"]
    logged = caplog.text
    assert "controller fault" in logged and "controller recovered" in logged and "loop fault" in logged
    assert "EKF reset" in logged and "prediction non-finite" in logged
