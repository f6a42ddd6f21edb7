"""The companion daemon's configuration (``companion.daemon.Companion``; the CLI builds it from
``lqgo companion``'s flags): the link, Zenoh, the flight core's part (:attr:`CompanionConfig.flight`)
and the daemon's own timings."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from companion.control.controller import ControllerConfig
from companion.control.link_shaping import LinkShaping
from companion.flight.config import FlightConfig
from companion.link import LinkConfig
from mission.world import World
from mission.zenoh_config import ZenohSettings

_FLIGHT = FlightConfig  # the flight's defaults: one home (companion.flight.core.FlightConfig)


@dataclass(frozen=True)
class CompanionConfig:
    link: LinkConfig = field(default_factory=LinkConfig)
    zenoh: ZenohSettings = field(default_factory=ZenohSettings.server)
    vehicle_id: int = _FLIGHT.vehicle_id
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    connect_timeout_s: float = 10.0
    # the estimate flown on (companion.mavlink.measurements.ESTIMATES): "camera", the paper's EKF of
    # the overhead camera and the IMU, or "odometry", the autopilot's own (ODOMETRY's x-hat and P)
    estimate: str = _FLIGHT.estimate
    # the autopilot the vehicle must be ("px4", "ardupilot": companion.mavlink.autopilots); None:
    # whichever its HEARTBEAT says
    autopilot: str | None = None
    camera_timeout_s: float = _FLIGHT.camera_timeout_s  # vehicle s without a frame before HOLDING
    camera_descend_s: float = _FLIGHT.camera_descend_s  # vehicle s HOLDING before descending
    descent_lookahead_m: float = _FLIGHT.descent_lookahead_m  # the descent's target at most this far ahead
    camera_grace_s: float = 0.015  # wall time a camera message may trail its frame's IMU, then dead reckoning
    telemetry_hz: float = 10.0
    start_frames: int = _FLIGHT.start_frames  # setpoint frames streamed before asking for OFFBOARD
    ekf_noise_scale: float = _FLIGHT.ekf_noise_scale  # until a mission says what noise to expect
    # A mission accepted while the vehicle hovers at a goal starts once the prewarm process has
    # built the models of its first ``warm_cells`` cells along the path, or after ``warm_wait_s``
    # (wall) at most: started at once, its first cycles built them in the loop (the rehearsed
    # slow-core soak's overruns, docs/benchmarks.md)
    warm_cells: int = 12
    warm_wait_s: float = _FLIGHT.warm_wait_s
    fault_report_s: float = _FLIGHT.fault_report_s  # a fault that persists is reported at most this often
    link_silent_s: float = 1.0  # wall time without a message from the vehicle before link_lost
    summary_path: Path | None = None
    # The vehicle's obstacle map (``--world FILE``): a mission must keep it (mission.world.world_problems).
    # None only with world_from_mission (``--world-from-mission``, for demos): the first accepted
    # mission's world becomes the known one, and every later mission must keep that.
    world: World | None = None
    world_from_mission: bool = False
    # SCHED_FIFO priority (2-99) of the loop, its other threads one lower (companion.scheduling); None:
    # the default policy
    realtime_priority: int | None = None
    # The other vehicles' predictions as a slow, lossy radio would bring them (``--delay-ms``,
    # ``--loss``: netem's delay and loss, receiver side, in vehicle time; a rehearsal, default none)
    prediction_link: LinkShaping = field(default_factory=LinkShaping)

    @property
    def flight(self) -> FlightConfig:
        """The flight core's part."""
        return FlightConfig(
            vehicle_id=self.vehicle_id,
            controller=self.controller,
            estimate=self.estimate,
            camera_timeout_s=self.camera_timeout_s,
            camera_descend_s=self.camera_descend_s,
            descent_lookahead_m=self.descent_lookahead_m,
            start_frames=self.start_frames,
            ekf_noise_scale=self.ekf_noise_scale,
            warm_wait_s=self.warm_wait_s,
            fault_report_s=self.fault_report_s,
        )
