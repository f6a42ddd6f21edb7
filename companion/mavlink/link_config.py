"""The configuration of the companion's link to the vehicle (companion.link.VehicleLink)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from companion.mavlink.ids import VEHICLE_SYSTEM_ID
from companion.mavlink.transport import Endpoint, parse_endpoint
from companion.models.airframe import DEFAULT_AIRFRAME


@dataclass(frozen=True)
class LinkConfig:
    vehicle_host: str = "127.0.0.1"
    vehicle_port: int = 14560
    # the connection (companion.mavlink.transport): udpout, udpin, tcp or serial; None: udpout to
    # vehicle_host:vehicle_port (the default and --vehicle-host/--vehicle-port)
    vehicle: str | None = None
    heartbeat_period_s: float = 1.0
    timesync_period_s: float = 1.0
    timesync_gain: float = 0.1  # exponential filter gain of the clock offset
    timesync_max_rtt_s: float = 0.05  # round trips slower than this are not used
    command_timeout_s: float = 0.5  # per attempt
    command_retries: int = 3  # attempts after the first
    # The vehicle's clock. A measurement more than max_time_jump_s ahead of the newest stamp of any
    # stream is dropped (``time_jump``): one frame with a huge timestamp must not make every later one stale.
    # Vehicle time more than reboot_backstep_s behind its stream's last is a reboot once
    # clock_confirm_frames measurements in a row say so (one replayed old frame is only stale); a
    # forward jump that many frames in a row confirm is the vehicle's new time. Both restart the stamps.
    max_time_jump_s: float = 2.0
    reboot_backstep_s: float = 1.0
    clock_confirm_frames: int = 3
    tlog_path: Path | None = None
    tlog_max_bytes: int = 256 * 2**20  # then the tlog rotates: the full one becomes FILE.1 (one kept)
    signing_key: bytes | None = field(default=None, repr=False)  # 32 bytes: sign and verify everything
    # what the companion flies on (companion.mavlink.measurements.ESTIMATES): "camera" (the
    # autopilot's estimate is ignored, and costs nothing), "odometry" (ODOMETRY), "autopilot" (PX4's
    # ODOMETRY; ArduPilot's LOCAL_POSITION_NED with its ATTITUDE_QUATERNION)
    estimate: str = "camera"
    vehicle_system_id: int = VEHICLE_SYSTEM_ID  # the vehicle's MAVLink system (a fleet's vehicle k: k)
    # where the autopilot's local origin (its home: ODOMETRY's x = y = z = 0) is in the mission's world
    # (m, ENU; the axes are the same, east north up): the frame change from the autopilot's frame to
    # the lab's (``--origin``)
    origin_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # udpin: a vehicle silent this long (wall s) may be found at a new address (its source port changed)
    readopt_after_s: float = 1.0
    statustext_per_s: float = 2.0  # the companion's STATUSTEXTs to the ground station, at most
    imu_rate_hz: float = 60.0  # HIGHRES_IMU's rate to ask for, where it is not sent unasked (the model's)
    # --airframe as given (a shipped name or a file): the companion's LQGO_AIRFRAME parameter
    airframe: str = DEFAULT_AIRFRAME

    @property
    def endpoint(self) -> Endpoint:
        """The vehicle's connection; EndpointError for a ``vehicle`` string that names none."""
        if self.vehicle is not None:
            return parse_endpoint(self.vehicle)
        return Endpoint("udpout", self.vehicle_host, self.vehicle_port)
