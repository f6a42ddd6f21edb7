"""The bridge's own MAVLink link into the firmware: ArduCopter's SERIAL1 (TCP 5762 + 10 * instance),
or PX4's onboard-payload link (UDP, :class:`UdpSideLink`).

The overhead camera speaks here as system 1, component 100 (``CAMERA_COMPONENT_ID``): its
LANDING_TARGET carries no target, so ArduPilot's MAVLink routing (``MAVLink_routing``) forwards it
to every other channel on which it has heard a system, the companion's SERIAL0 among them
(measured on ArduCopter 4.6.2: docs/sim_vehicle.md, "The real firmware in the loop"). The link
also asks for AUTOPILOT_VERSION (MAV_CMD_REQUEST_MESSAGE) and the banner (MAV_CMD_DO_SEND_BANNER)
and keeps the STATUSTEXTs the firmware broadcasts (its banner, "EKF3 IMU0 origin set", PreArm
reasons...) with the physics time they were heard at.

SERIAL1 exists only once the firmware has booted, so the link connects when the port opens and
reconnects if the firmware drops it; until then what is sent is counted as dropped. It never
sends a HEARTBEAT: a camera heartbeat from system 1 would make a MAVLink client that takes the
first heartbeat it hears (pymavlink's ``mavutil``) address its commands to the camera.
"""

from __future__ import annotations

import errno
import socket
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink.ids import AUTOPILOT_COMPONENT_ID, CAMERA_COMPONENT_ID, VEHICLE_SYSTEM_ID
from sim_vehicle.link import PacketCounters, Source, new_mavlink, parse_counted

RECONNECT_S = 0.5  # wall time between connection attempts
VERSION_REQUEST_S = 2.0  # wall time between AUTOPILOT_VERSION requests until one is answered
MAV_CMD_DO_SEND_BANNER = 42428  # ArduPilot's dialect: send the version banner as STATUSTEXTs on this link
FIRMWARE_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: "official"}  # FIRMWARE_VERSION_TYPE


@dataclass(frozen=True)
class FirmwareVersion:
    """AUTOPILOT_VERSION's flight software version, as ArduPilot packs it (major.minor.patch-type)."""

    major: int
    minor: int
    patch: int
    release_type: str
    git_hash: str  # flight_custom_version: the first 8 hex digits of the commit

    @classmethod
    def of_message(cls, msg: mavlink2.MAVLink_autopilot_version_message) -> FirmwareVersion:
        v = int(msg.flight_sw_version)
        custom = bytes(msg.flight_custom_version).rstrip(b"\0").decode("ascii", "replace")
        return cls(
            v >> 24, (v >> 16) & 0xFF, (v >> 8) & 0xFF, FIRMWARE_TYPES.get(v & 0xFF, str(v & 0xFF)), custom
        )

    @property
    def number(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT of the firmware, stamped with the physics time it was heard at (s)."""

    time_s: float
    severity: int
    text: str


@dataclass
class SideLinkCounters:
    sent: int = 0
    dropped: int = 0  # not connected, or the socket's buffer full
    connections: int = 0
    packets: PacketCounters = field(default_factory=PacketCounters)


class SideLink:
    """A MAVLink 2 TCP client of the firmware's SERIAL1, sending as the camera component."""

    def __init__(self, host: str, port: int, component: int = CAMERA_COMPONENT_ID) -> None:
        self.address = (host, port)
        self.source = Source(VEHICLE_SYSTEM_ID, component)
        self.counters = SideLinkCounters()
        self.version: FirmwareVersion | None = None
        self.banner: str | None = None  # "ArduCopter V4.6.2 (1ebd4d99)"
        self.statustexts: list[StatusText] = []
        self._sock: socket.socket | None = None
        self._parser = new_mavlink(VEHICLE_SYSTEM_ID, component)
        self._next_connect_s = 0.0
        self._next_version_request_s = 0.0

    @property
    def connected(self) -> bool:
        return self._sock is not None

    @property
    def firmware(self) -> str | None:
        """The firmware's name and version, e.g. "ArduCopter V4.6.2": its banner's first two words,
        else AUTOPILOT_VERSION's number (None until either is heard)."""
        if self.banner is not None:
            return " ".join(self.banner.split()[:2])
        if self.version is not None:
            return f"ArduPilot V{self.version.number}"
        return None

    def service(self, wall_s: float, time_s: float) -> None:
        """Connect when due, read what arrived, ask for the version until it comes."""
        if self._sock is None and wall_s >= self._next_connect_s:
            self._connect(wall_s)
        if self._sock is None:
            return
        self._read(time_s)
        if (self.version is None or self.banner is None) and wall_s >= self._next_version_request_s:
            self._request_version()
            self._next_version_request_s = wall_s + VERSION_REQUEST_S

    def send(self, msg: mavlink2.MAVLink_message) -> bool:
        """Send one message; False (counted as dropped) when not connected or the buffer is full."""
        if self._sock is None:
            self.counters.dropped += 1
            return False
        try:
            self._sock.send(self.source.pack(msg))
        except BlockingIOError:
            self.counters.dropped += 1
            return False
        except OSError:
            self._disconnect()
            self.counters.dropped += 1
            return False
        self.counters.sent += 1
        return True

    def close(self) -> None:
        self._disconnect()

    def _connect(self, wall_s: float) -> None:
        self._next_connect_s = wall_s + RECONNECT_S
        try:
            sock = socket.create_connection(self.address, timeout=0.05)
        except OSError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock
        self._parser = new_mavlink(VEHICLE_SYSTEM_ID, self.source.mav.srcComponent)
        self.counters.connections += 1

    def _disconnect(self) -> None:
        if self._sock is not None:
            self._sock.close()
        self._sock = None

    def _read(self, time_s: float) -> None:
        assert self._sock is not None
        while True:
            try:
                data = self._sock.recv(65536)
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno not in (errno.ECONNRESET, errno.EPIPE):
                    raise
                data = b""
            if not data:  # the firmware closed the port (it stopped)
                self._disconnect()
                return
            for msg in parse_counted(self._parser, data, self.counters.packets, stream=True):
                self._handle(msg, time_s)

    def _handle(self, msg: mavlink2.MAVLink_message, time_s: float) -> None:
        kind = msg.get_type()
        if kind == "AUTOPILOT_VERSION":
            self.version = FirmwareVersion.of_message(msg)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            text = text.rstrip("\0")
            self.statustexts.append(StatusText(time_s, int(msg.severity), text))
            if self.banner is None and text.startswith("Ardu") and " V" in text:
                self.banner = text

    def _request_version(self) -> None:
        """Ask for AUTOPILOT_VERSION and for the banner (ArduPilot's MAV_CMD_DO_SEND_BANNER)."""
        for command, param1 in (
            (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
            (MAV_CMD_DO_SEND_BANNER, 0),
        ):
            self.send(
                mavlink2.MAVLink_command_long_message(
                    VEHICLE_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, command, 0, param1, 0, 0, 0, 0, 0, 0
                )
            )


PX4_VERSION_TYPES = {0: "dev", 64: "alpha", 128: "beta", 192: "rc", 255: ""}  # "" for a release


class UdpSideLink(SideLink):
    """The same link over UDP, as PX4 SITL offers it: its onboard-payload MAVLink port ("Onboard
    link to camera", UDP 14280 + instance, answering to 14030 + instance, bound here), started with
    forwarding (``-f``), so the camera's LANDING_TARGET reaches the companion's offboard link.

    The link counts as connected once PX4 has been heard on it (before that, what is sent is
    dropped and counted); PX4 sends no banner, so the firmware is named from AUTOPILOT_VERSION.
    """

    def __init__(self, host: str, port: int, local_port: int, component: int = CAMERA_COMPONENT_ID) -> None:
        super().__init__(host, port, component)
        self.local_address = (host, local_port)
        self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._udp.bind(self.local_address)  # taken now: a busy port fails before the firmware starts
        self._udp.connect(self.address)  # PX4 sends from this port: only its datagrams arrive
        self._udp.setblocking(False)

    @property
    def firmware(self) -> str | None:
        """The firmware's name and version, e.g. "PX4 v1.17.0" (a pre-release with its type, "PX4
        v1.17.0-rc"), from AUTOPILOT_VERSION; None until heard."""
        v = self.version
        if v is None:
            return None
        return f"PX4 v{v.number}" + (f"-{v.release_type}" if v.release_type else "")

    def service(self, wall_s: float, time_s: float) -> None:
        self._read(time_s)
        if self._sock is not None and self.version is None and wall_s >= self._next_version_request_s:
            self._request_version()
            self._next_version_request_s = wall_s + VERSION_REQUEST_S

    def close(self) -> None:
        self._sock = None
        self._udp.close()

    def _disconnect(self) -> None:
        """A send refused (ICMP: PX4 gone): send again once heard again; the socket stays."""
        self._sock = None

    def _read(self, time_s: float) -> None:
        while True:
            try:
                data = self._udp.recv(65536)
            except BlockingIOError:
                return
            except ConnectionRefusedError:  # ICMP: PX4 not (yet, or no longer) on its port
                continue
            if self._sock is None:  # first heard: from now on, send
                self._sock = self._udp
                self.counters.connections += 1
            for msg in parse_counted(self._parser, data, self.counters.packets, stream=False):
                self._handle(msg, time_s)

    def _handle(self, msg: mavlink2.MAVLink_message, time_s: float) -> None:
        if msg.get_type() == "AUTOPILOT_VERSION":
            v = int(msg.flight_sw_version)
            self.version = FirmwareVersion(
                v >> 24,
                (v >> 16) & 0xFF,
                (v >> 8) & 0xFF,
                PX4_VERSION_TYPES.get(v & 0xFF, str(v & 0xFF)),
                bytes(msg.flight_custom_version)[::-1].hex(),  # PX4: the commit's bytes, little-endian
            )
        else:
            super()._handle(msg, time_s)

    def _request_version(self) -> None:
        self.send(
            mavlink2.MAVLink_command_long_message(
                VEHICLE_SYSTEM_ID,
                AUTOPILOT_COMPONENT_ID,
                mavlink2.MAV_CMD_REQUEST_MESSAGE,
                0,
                mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )
