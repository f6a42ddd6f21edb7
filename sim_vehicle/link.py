"""The UDP MAVLink 2 link: one socket, every peer heard from recently, robust parsing.

As ArduPilot SITL's UDP serving: the vehicle listens on one address and sends every message to
every peer heard from within ``peer_timeout_s`` (a companion and a ground station at once). A
peer is an address that sent a valid frame (with signing on, a verified one), at most
``max_peers`` of them: garbage or a forged source never becomes one. Each datagram is parsed on
its own (MAVLink over UDP never splits a packet across datagrams), with one parser per peer;
bytes that do not parse are dropped and counted, never raised. Outgoing packets are MAVLink 2,
one encoder per source component.

MAVLink 2 signing: every encoder and parser is built by :func:`new_mavlink`; with a
:class:`~companion.mavlink.signing.SigningState` (one per vehicle, shared by all of them, so the replay
table spans every peer) outgoing frames are signed and incoming frames must verify. Rejected
frames are counted as ``unsigned``, ``bad_signature``, ``replayed`` or ``future``.
"""

from __future__ import annotations

import errno
import socket
from dataclasses import asdict, dataclass

from pymavlink.dialects.v20 import common as mavlink2

from companion.mavlink import signing as mavsign
from companion.mavlink.transport import Endpoint, open_transport

Address = tuple[str, int]
MAX_DATAGRAM = 65535


def new_mavlink(system: int, component: int, signing: mavsign.SigningState | None = None) -> mavlink2.MAVLink:
    """A MAVLink 2 encoder/parser for one source (or one peer), robust (never raises on bad bytes),
    signing and verifying with ``signing`` when given."""
    mav = mavsign.SigningMAVLink(None, srcSystem=system, srcComponent=component, signing=signing)
    mav.robust_parsing = True
    return mav


@dataclass
class PacketCounters:
    """Packets received and, by reason, dropped (a packet is dropped for at most one reason)."""

    received: int = 0
    bad_crc: int = 0
    malformed: int = 0
    unknown_msgid: int = 0
    wrong_target: int = 0
    invalid_field: int = 0
    unsigned: int = 0  # signing on: no signature (and not an allowed unsigned message)
    bad_signature: int = 0  # signing on: the signature does not verify (wrong key, altered frame)
    replayed: int = 0  # signing on: a verified frame whose timestamp is not after its stream's last
    future: int = 0  # signing on: a verified frame over a minute ahead of this side's clock (never adopted)
    unhandled: int = 0  # valid, but nothing the sim acts on (a peer's HEARTBEAT...): not an error
    peers_refused: int = 0  # valid datagrams from a new address while ``max_peers`` are live: not streamed to

    @property
    def signing_rejected(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed + self.future

    @property
    def dropped(self) -> int:
        return (
            self.bad_crc
            + self.malformed
            + self.unknown_msgid
            + self.wrong_target
            + self.invalid_field
            + self.signing_rejected
        )

    def as_dict(self) -> dict[str, int]:
        return {**asdict(self), "dropped": self.dropped}


class Source:
    """Encodes messages from one component (its own sequence numbers) to MAVLink 2 bytes."""

    def __init__(self, system: int, component: int, signing: mavsign.SigningState | None = None) -> None:
        self.mav = new_mavlink(system, component, signing)

    def pack(self, msg: mavlink2.MAVLink_message) -> bytes:
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return bytes(data)


def parse_counted(
    parser: mavlink2.MAVLink, data: bytes, counters: PacketCounters, stream: bool
) -> list[mavlink2.MAVLink_message]:
    """The valid messages in ``data``; every bad one counted by its reason, none raised. A frame
    left incomplete is dropped as truncated for a datagram (UDP never splits one), kept for the
    next chunk of a ``stream`` (TCP, serial)."""
    try:
        parsed = parser.parse_buffer(data) or []
    except Exception:  # noqa: BLE001 - whatever pymavlink raises on garbage, drop the datagram
        parsed = [mavlink2.MAVLink_bad_data(data, "parser error")]
    if parser.buf_len() > 0 and not stream:  # a truncated packet: never completed by a later datagram
        parsed.append(mavlink2.MAVLink_bad_data(parser.buf[parser.buf_index :], "truncated"))
        parser.buf, parser.buf_index = bytearray(), 0
        parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
    good = []
    for msg in parsed:
        counters.received += 1
        if isinstance(msg, mavlink2.MAVLink_bad_data):
            if not mavsign.count_rejection(counters, msg):
                if "CRC" in msg.reason:
                    counters.bad_crc += 1
                else:
                    counters.malformed += 1
        elif isinstance(msg, mavlink2.MAVLink_unknown):
            counters.unknown_msgid += 1
        else:
            good.append(msg)
    return good


class UdpLink:
    """The vehicle's UDP socket, its peers and their parsers."""

    def __init__(
        self,
        host: str,
        port: int,
        system: int,
        component: int,
        peer_timeout_s: float = 5.0,
        signing: mavsign.SigningState | None = None,
        max_peers: int = 8,
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.peer_timeout_s = peer_timeout_s
        self.max_peers = max_peers
        self.counters = PacketCounters()
        self._system, self._component = system, component
        self._signing = signing
        self._peers: dict[Address, float] = {}  # streamed to: sent a valid (verified) frame lately
        self._parsers: dict[Address, mavlink2.MAVLink] = {}  # the peers', and the newest others'

    @property
    def address(self) -> Address:
        host, port = self.sock.getsockname()
        return host, port

    @property
    def peers(self) -> list[Address]:
        return list(self._peers)

    def receive(self, now: float) -> list[tuple[mavlink2.MAVLink_message, Address]]:
        """Every valid message waiting on the socket; bad bytes are counted and dropped."""
        messages = []
        while True:
            try:
                data, addr = self.sock.recvfrom(MAX_DATAGRAM)
            except BlockingIOError:
                return messages
            except OSError as exc:  # e.g. ECONNREFUSED: ICMP from a peer that went away
                if exc.errno in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                    continue
                raise
            good = self._parse(addr, data)
            if any(self._signing is None or m.get_signed() for m in good):
                self._admit(addr, now)
            messages.extend((m, addr) for m in good)

    def _admit(self, addr: Address, now: float) -> None:
        """A source of a valid frame becomes a peer, up to ``max_peers``; with signing on only a
        verified frame counts (an unsigned HEARTBEAT is accepted, not streamed to). Garbage, a bad
        signature or a spoofed source address never makes its sender one: the table cannot grow
        per forged source, and the vehicle streams to no address that did not prove the key."""
        if addr in self._peers or len(self._peers) < self.max_peers:
            self._peers[addr] = now
        else:
            self.counters.peers_refused += 1

    def _parse(self, addr: Address, data: bytes) -> list[mavlink2.MAVLink_message]:
        parser = self._parsers.get(addr)
        if parser is None:
            parser = self._parsers[addr] = new_mavlink(self._system, self._component, self._signing)
            strangers = [a for a in self._parsers if a not in self._peers]
            for old in strangers[: max(0, len(strangers) - self.max_peers)]:  # oldest first
                del self._parsers[old]
        return parse_counted(parser, data, self.counters, stream=False)

    def send(self, data: bytes, now: float) -> None:
        """Send one packet to every live peer, forgetting peers silent for ``peer_timeout_s``."""
        for addr, last_heard in list(self._peers.items()):
            if now - last_heard > self.peer_timeout_s:
                del self._peers[addr]
                self._parsers.pop(addr, None)
                continue
            try:
                self.sock.sendto(data, addr)
            except OSError:  # peer gone or buffer full: UDP is best effort
                pass

    def close(self) -> None:
        self.sock.close()


class TransportLink:
    """One more way to reach the vehicle (``lqgo sim --serve URL``): a companion listening with
    ``udpin`` (the vehicle sends to it, as PX4 SITL sends to 14540), a TCP client, a UART. One
    peer and one parser, counted in the UDP link's counters; the vehicle streams to it from the
    start (a UART or a chosen address is not a spoofable source)."""

    def __init__(
        self,
        endpoint: Endpoint,
        counters: PacketCounters,
        system: int,
        component: int,
        signing: mavsign.SigningState | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.counters = counters
        self._transport = open_transport(endpoint, server=True)
        self._parser = new_mavlink(system, component, signing)

    def fileno(self) -> int:
        return self._transport.fileno()

    def receive(self, now: float) -> list[tuple[mavlink2.MAVLink_message, Address]]:
        messages = []
        try:
            chunks = self._transport.receive()
        except OSError:  # the peer went away (a TCP client closed): it may come back
            return []
        for chunk in chunks:
            for msg in parse_counted(self._parser, chunk, self.counters, self._transport.stream):
                messages.append((msg, (str(self.endpoint), 0)))
        return messages

    def send(self, data: bytes, now: float) -> None:
        try:
            self._transport.send(data)
        except OSError:  # nobody listening yet, or a full buffer: best effort, as UDP
            pass

    def close(self) -> None:
        self._transport.close()
