"""MAVLink connections named as MAVProxy, MAVSDK and pymavlink name them.

``udpout:HOST:PORT``  send to HOST:PORT from a local port of our own, read only what comes back
                      from that address (the companion's default: ``udpout:127.0.0.1:14560``);
``udpin:ADDR:PORT``   listen on ADDR:PORT; the peer is the sender the link adopts: the first that
                      sends a well-formed (and, with signing, verified) frame of the vehicle's
                      autopilot, and a new one if the peer has gone silent (PX4 SITL sends to a
                      companion's 14540 this way); other senders' datagrams are never read as the
                      vehicle's;
``tcp:HOST:PORT``     a TCP client of HOST:PORT (a server for ``lqgo sim --serve``), reconnecting
                      with backoff when the peer closes;
``serial:DEVICE:BAUD`` a UART, e.g. ``serial:/dev/ttyAMA0:921600`` (pyserial), as a companion
                      computer reaches its flight controller.

Datagram kinds (UDP) deliver whole frames; stream kinds (TCP, serial) deliver bytes that may split
a frame, so their parser keeps what is left over for the next read (``Transport.stream``). Every
kind is non-blocking: ``receive`` returns what is waiting, ``fileno`` is what ``select`` waits on.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

KINDS = ("udpout", "udpin", "tcp", "serial")
USAGE = "udpout:HOST:PORT, udpin:ADDR:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD"
MAX_READ = 65535
MAX_STRANGERS = 64  # datagrams from senders not (yet) adopted, kept for the link to look at
RECONNECT_FIRST_S, RECONNECT_MAX_S = 0.2, 5.0  # a closed TCP peer is tried again after these, doubling
_log = logging.getLogger(__name__)


class EndpointError(ValueError):
    """A connection string that names no MAVLink connection; the message says what is expected."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string: ``kind``, then the host, address or device, then the port or baud."""

    kind: str
    where: str  # host, listening address or serial device
    number: int  # port, or baud rate for serial

    def __str__(self) -> str:
        return f"{self.kind}:{self.where}:{self.number}"


def parse_endpoint(text: str) -> Endpoint:
    """``kind:where:number`` (module docstring); EndpointError naming what is wrong otherwise."""
    kind, _, rest = text.partition(":")
    where, _, number = rest.rpartition(":")
    if kind not in KINDS or not where or not number.isdigit():
        raise EndpointError(f"{text!r} is not a MAVLink connection: expected {USAGE}")
    value = int(number)
    if kind != "serial" and not 0 <= value <= 65535:
        raise EndpointError(f"{text!r}: port {value} is not in 0..65535")
    if kind == "serial" and value <= 0:
        raise EndpointError(f"{text!r}: the baud rate must be positive")
    return Endpoint(kind, where, value)


class Transport(Protocol):
    stream: bool  # bytes may split frames (TCP, serial); False: every read is whole datagrams
    foreign: int  # datagrams dropped because another address than the peer's sent them

    def fileno(self) -> int: ...

    def send(self, data: bytes) -> None: ...

    def receive(self) -> list[bytes]: ...

    def close(self) -> None: ...


def open_transport(endpoint: Endpoint, server: bool = False) -> Transport:
    """The connection ``endpoint`` names, opened. ``server``: the vehicle's side (``lqgo sim
    --serve``), where ``tcp`` listens instead of connecting. OSError if it cannot be opened."""
    if endpoint.kind == "udpout":
        return UdpOut(endpoint.where, endpoint.number)
    if endpoint.kind == "udpin":
        return UdpIn(endpoint.where, endpoint.number)
    if endpoint.kind == "tcp":
        return (
            TcpServer(endpoint.where, endpoint.number)
            if server
            else TcpClient(endpoint.where, endpoint.number)
        )
    return Serial(endpoint.where, endpoint.number)


def _is_loopback(host: str) -> bool:
    return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback


class _Udp:
    """A non-blocking UDP socket and the one peer it reads from."""

    stream = False

    def __init__(self, bind: tuple[str, int], peer: tuple[str, int] | None) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(bind)
        self._sock.setblocking(False)
        self.peer = peer
        self.foreign = 0

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def fileno(self) -> int:
        return self._sock.fileno()

    def send(self, data: bytes) -> None:
        if self.peer is not None:
            self._sock.sendto(data, self.peer)

    def receive(self) -> list[bytes]:
        datagrams = []
        while True:
            try:
                data, sender = self._sock.recvfrom(MAX_READ)
            except (BlockingIOError, ConnectionRefusedError):
                return datagrams
            if sender[:2] != self.peer:
                self._stranger(data, sender[:2])
                continue
            datagrams.append(data)

    def _stranger(self, data: bytes, sender: tuple[str, int]) -> None:
        self.foreign += 1  # not the peer: dropped unread

    def close(self) -> None:
        self._sock.close()


class UdpOut(_Udp):
    """Send to HOST:PORT; bound to the loopback for a loopback peer, else to every interface (so a
    LAN or a vehicle's radio link can be reached)."""

    def __init__(self, host: str, port: int) -> None:
        peer = (socket.gethostbyname(host), port)
        super().__init__(("127.0.0.1" if _is_loopback(host) else "0.0.0.0", 0), peer)


class UdpIn(_Udp):
    """Listen on ADDR:PORT. Datagrams from anyone but the peer are kept (the newest MAX_STRANGERS),
    unread, for the link (``take_strangers``): it adopts a sender (``adopt``) once one of its frames
    is the vehicle's; until then nothing is sent and nothing is read as the vehicle's."""

    def __init__(self, address: str, port: int) -> None:
        super().__init__((address, port), None)
        self._strangers: deque[tuple[bytes, tuple[str, int]]] = deque(maxlen=MAX_STRANGERS)

    def _stranger(self, data: bytes, sender: tuple[str, int]) -> None:
        self._strangers.append((data, sender))

    def take_strangers(self) -> list[tuple[bytes, tuple[str, int]]]:
        """The datagrams of senders not adopted since the last call, with their senders."""
        strangers = list(self._strangers)
        self._strangers.clear()
        return strangers

    def adopt(self, sender: tuple[str, int]) -> None:
        """``sender`` is the vehicle from now on (the link saw its frames)."""
        if sender != self.peer:
            _log.info(
                "link: the vehicle is at %s:%d%s", *sender, "" if self.peer is None else f" (was {self.peer})"
            )
        self.peer = sender


class _Stream:
    """A byte stream (a connected TCP socket or a serial port)."""

    stream = True
    foreign = 0

    def receive(self) -> list[bytes]:
        chunk = self._read()
        return [chunk] if chunk else []


class TcpClient(_Stream):
    """A TCP client; it keeps trying to connect for ``connect_timeout_s`` (the vehicle, or a
    simulator started a moment before, may not listen yet). When the peer closes (or the connection
    fails), it says so in the log and connects again, first after RECONNECT_FIRST_S, then at
    doubling intervals up to RECONNECT_MAX_S, saying so once it is back (``reconnects``); meanwhile
    nothing is read and what is sent is dropped. It never raises into the caller's loop."""

    def __init__(self, host: str, port: int, connect_timeout_s: float = 5.0) -> None:
        self._address = (host, port)
        self.reconnects = 0
        self._idle_r, self._idle_w = socket.socketpair()  # what select waits on while disconnected
        self._sock: socket.socket | None = None
        deadline = time.monotonic() + connect_timeout_s
        while True:
            try:
                self._sock = self._connect(connect_timeout_s)
                break
            except ConnectionRefusedError as exc:
                if time.monotonic() >= deadline:
                    self.close()
                    raise ConnectionRefusedError(
                        exc.errno, f"TCP {host}:{port} refused the connection for {connect_timeout_s:g} s"
                    ) from exc
                time.sleep(0.1)
        self._retry_at, self._backoff_s = 0.0, RECONNECT_FIRST_S

    def _connect(self, timeout_s: float) -> socket.socket:
        sock = socket.create_connection(self._address, timeout=timeout_s)
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return sock

    def fileno(self) -> int:
        """The socket; while disconnected, one that never reads (the reconnect is tried on send:
        the link sends a HEARTBEAT every second)."""
        return self._sock.fileno() if self._sock is not None else self._idle_r.fileno()

    def send(self, data: bytes) -> None:
        if self._sock is None and not self._reconnect():
            return
        try:
            self._sock.sendall(data)
        except OSError as exc:
            self._lost(f"sending failed: {exc}")

    def _read(self) -> bytes:
        if self._sock is None and not self._reconnect():
            return b""
        try:
            data = self._sock.recv(MAX_READ)
        except BlockingIOError:
            return b""
        except OSError as exc:
            self._lost(str(exc))
            return b""
        if not data:
            self._lost("the peer closed the connection")
        return data

    def _lost(self, why: str) -> None:
        _log.warning("link: TCP %s:%d lost (%s); reconnecting", *self._address, why)
        if self._sock is not None:
            self._sock.close()
        self._sock = None
        self._retry_at, self._backoff_s = time.monotonic() + RECONNECT_FIRST_S, RECONNECT_FIRST_S

    def _reconnect(self) -> bool:
        """One attempt, when due; True if connected again."""
        if time.monotonic() < self._retry_at:
            return False
        try:
            self._sock = self._connect(0.1)
        except OSError:
            self._backoff_s = min(2.0 * self._backoff_s, RECONNECT_MAX_S)
            self._retry_at = time.monotonic() + self._backoff_s
            return False
        self.reconnects += 1
        _log.warning("link: TCP %s:%d reconnected (reconnect %d)", *self._address, self.reconnects)
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        self._idle_r.close()
        self._idle_w.close()


class TcpServer(_Stream):
    """Listen on ADDR:PORT and serve one client at a time (the newest that connected)."""

    def __init__(self, address: str, port: int) -> None:
        self._server = socket.create_server((address, port))
        self._server.setblocking(False)
        self._client: socket.socket | None = None

    def fileno(self) -> int:
        return self._client.fileno() if self._client is not None else self._server.fileno()

    def send(self, data: bytes) -> None:
        if self._client is None:
            return
        try:
            self._client.sendall(data)
        except OSError:
            self._drop()

    def _read(self) -> bytes:
        try:
            client, _ = self._server.accept()
        except BlockingIOError:
            pass
        else:
            self._drop()
            client.setblocking(False)
            self._client = client
        if self._client is None:
            return b""
        try:
            data = self._client.recv(MAX_READ)
        except BlockingIOError:
            return b""
        except OSError:
            data = b""
        if not data:
            self._drop()
        return data

    def _drop(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def close(self) -> None:
        self._drop()
        self._server.close()


class Serial(_Stream):
    """A UART through pyserial (8N1, no flow control), non-blocking."""

    def __init__(self, device: str, baud: int) -> None:
        import serial  # pyserial: only for this kind

        try:
            self._port = serial.Serial(device, baud, timeout=0, write_timeout=1.0)
        except serial.SerialException as exc:  # an OSError for the callers: cannot open
            raise OSError(f"cannot open serial port {device}: {exc}") from exc

    def fileno(self) -> int:
        return self._port.fileno()

    def send(self, data: bytes) -> None:
        self._port.write(data)

    def _read(self) -> bytes:
        return self._port.read(self._port.in_waiting or 1)

    def close(self) -> None:
        self._port.close()
