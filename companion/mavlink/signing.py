"""MAVLink 2 message signing for the vehicle link: the key file, and pymavlink's signing made strict.

Both ends (``sim_vehicle`` and the companion) use this module. A link with a key signs every
frame it sends and verifies every frame it receives, with pymavlink's built-in signing
(``MAVLink.signing``: ``secret_key``, ``link_id``, ``timestamp``, ``sign_outgoing``,
``allow_unsigned_callback``, ``stream_timestamps``). The signature is the MAVLink 2 one: the first
6 bytes of SHA-256(key + header + payload + CRC + link id + 48-bit timestamp), the timestamp in
10 us units since 2015-01-01 00:00 UTC.

What pymavlink 2.4 does not do, and :class:`SigningState` / :class:`SigningMAVLink` add:

* it records a stream's timestamp *before* checking the signature, so one forged frame with a
  huge timestamp locks the real sender out; here a frame must verify before it counts;
* it compares digests with ``!=``; here with ``hmac.compare_digest``;
* its outgoing timestamp starts at 0 and counts packets; here it is never behind the wall clock
  (as the spec asks), so a receiver's one-minute window for a new stream accepts it and a
  restarted sender stays ahead of what it sent before;
* its replay table (``stream_timestamps``) is per parser; here one :class:`SigningState` is
  shared by every parser and encoder of a link, so a frame replayed from another UDP address
  (a new parser in the simulator) is still a replay;
* its failures all read "Invalid signature"; here the reason is ``unsigned``, ``bad_signature``
  or ``replayed`` (:func:`rejection`), so links count them apart.

A replay is a verified frame whose timestamp is not after the last one of its stream
(link id, system, component), or the first frame of a stream more than a minute older than
this side's clock. A verified frame more than a minute *ahead* of this side's clock (its own
timestamp: the wall clock, or the newest timestamp it has adopted) is refused as ``future``
and never adopted (the spec allows it): adopting one key holder's far-future timestamp would
make every correctly clocked frame after it look like a replay. Unsigned frames are rejected
unless their message id is in ``allow_unsigned``.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import os
import secrets
import stat
import time
from pathlib import Path
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink2

KEY_BYTES = 32
KEY_HEX_CHARS = 2 * KEY_BYTES
MAVLINK_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01 00:00:00 UTC
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us
NEW_STREAM_MAX_AGE = 60 * TIMESTAMP_UNITS_PER_S  # as pymavlink and the spec: one minute
MAX_AHEAD = 60 * TIMESTAMP_UNITS_PER_S  # a verified frame further ahead of this side's clock is refused
SIGNATURE_BYTES = 6
REJECTIONS = ("unsigned", "bad_signature", "replayed", "future")  # the counter names, also used by the links
_REASON_PREFIX = "signing:"


class SigningKeyError(ValueError):
    """A key file that is missing, malformed or readable by others; the message says which and what to do."""


# ----- the key file ---------------------------------------------------------------------------
def generate_key() -> bytes:
    """32 random bytes from the operating system's CSPRNG."""
    return secrets.token_bytes(KEY_BYTES)


def write_key_file(path: str | Path, key: bytes | None = None, force: bool = False) -> bytes:
    """Write ``key`` (default: a new one) as 64 hex characters and a newline, mode 0600; return it.

    Refuses to replace an existing file unless ``force``. The file is created with owner-only
    permissions from the start (never world-readable, not even briefly).
    """
    path = Path(path)
    key = generate_key() if key is None else key
    _check_key(key, str(path))
    if path.exists() and not force:
        raise SigningKeyError(
            f"{path} already exists; keep it, or pass --force to replace it "
            "(every vehicle and companion using the old key must then get the new one)"
        )
    if force and path.exists():
        path.unlink()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    return key


def load_key_file(path: str | Path) -> bytes:
    """The 32-byte key in ``path`` (64 hex characters, optionally a trailing newline).

    Raises :class:`SigningKeyError` if the file is missing, is not a regular file, is readable or
    writable by group or others, or does not hold exactly one 64-hex-character key.
    """
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise SigningKeyError(
            f"signing key file {path} does not exist (create one with `lqgo keygen {path}`)"
        ) from None
    except OSError as exc:
        raise SigningKeyError(f"cannot read signing key file {path}: {exc.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise SigningKeyError(f"signing key file {path} is not a regular file")
    if info.st_mode & 0o077:
        raise SigningKeyError(
            f"signing key file {path} is accessible by group or others (mode "
            f"{stat.S_IMODE(info.st_mode):04o}); run `chmod 600 {path}`"
        )
    try:
        text = path.read_text(encoding="ascii")
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"cannot read signing key file {path}: {exc}") from None
    body = text[:-1] if text.endswith("\n") else text
    if len(body) != KEY_HEX_CHARS or any(c not in "0123456789abcdefABCDEF" for c in body):
        raise SigningKeyError(
            f"signing key file {path} must hold exactly {KEY_HEX_CHARS} hexadecimal characters "
            f"(a {KEY_BYTES}-byte key) and optionally a newline; it holds {len(text)} characters "
            f"(create a good one with `lqgo keygen FILE`)"
        )
    key = bytes.fromhex(body)
    _check_key(key, str(path))
    return key


def _check_key(key: bytes, where: str) -> None:
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"{where}: a signing key has {KEY_BYTES} bytes, not {len(key)}")
    if not any(key):
        raise SigningKeyError(
            f"{where}: the all-zero key means 'signing off' in MAVLink (SETUP_SIGNING); "
            "use a random key (`lqgo keygen FILE`)"
        )


def add_signing_argument(parser: argparse._ActionsContainer) -> None:
    """The ``--signing-key FILE`` flag shared by ``lqgo sim``, ``lqgo companion`` and ``lqgo fly``."""
    parser.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key file (64 hex characters, mode 0600, from `lqgo keygen FILE`): "
        "sign everything sent, reject unsigned, wrongly signed and replayed frames",
    )


# ----- signing on the link --------------------------------------------------------------------
def wall_clock_timestamp(unix_s: float) -> int:
    """A MAVLink signing timestamp (10 us units since 2015-01-01 UTC) for a UNIX time."""
    return int((unix_s - MAVLINK_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S)


def _reason(kind: str, detail: str) -> str:
    return f"{_REASON_PREFIX}{kind}: {detail}"


def rejection(msg: mavlink2.MAVLink_message) -> str | None:
    """For a ``MAVLink_bad_data`` the signing check produced: ``unsigned``, ``bad_signature``,
    ``replayed`` or ``future``."""
    if not isinstance(msg, mavlink2.MAVLink_bad_data) or not msg.reason.startswith(_REASON_PREFIX):
        return None
    kind = msg.reason[len(_REASON_PREFIX) :].split(":", 1)[0]
    return kind if kind in REJECTIONS else None


def count_rejection(counters: object, msg: mavlink2.MAVLink_message) -> bool:
    """If ``msg`` is a signing rejection, add one to ``counters.<reason>`` (fields named as
    :data:`REJECTIONS`) and return True."""
    kind = rejection(msg)
    if kind is None:
        return False
    setattr(counters, kind, getattr(counters, kind) + 1)
    return True


class SigningState(mavlink2.MAVLinkSigning):
    """pymavlink's signing state for one link end, shared by all its encoders and parsers.

    ``timestamp`` (the next outgoing one) never falls behind the wall clock ``clock`` (UNIX s).
    ``allow_unsigned``: message ids accepted without a signature (default: none).
    """

    def __init__(
        self,
        key: bytes,
        link_id: int = 0,
        allow_unsigned: frozenset[int] = frozenset(),
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._clock = clock
        self._timestamp = 0
        super().__init__()
        _check_key(key, "signing")
        self.secret_key = key
        self.link_id = link_id
        self.sign_outgoing = True
        self.allow_unsigned = allow_unsigned
        self.allow_unsigned_callback = self._allow_unsigned

    @property  # type: ignore[override]
    def timestamp(self) -> int:
        return max(self._timestamp, wall_clock_timestamp(self._clock()))

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._timestamp = value

    def _allow_unsigned(self, mav: mavlink2.MAVLink, msg_id: int) -> bool:
        """pymavlink calls this for unsigned frames only (signed ones that fail raise first, below)."""
        if msg_id in self.allow_unsigned:
            return True
        self.reject_count += 1
        raise mavlink2.MAVError(_reason("unsigned", f"message {msg_id} without a signature"))


class SigningMAVLink(mavlink2.MAVLink):
    """pymavlink's MAVLink with the strict signature check of this module.

    With ``signing`` (a :class:`SigningState`, shared by every encoder/parser of the link) it
    signs what it packs and verifies what it parses; a rejected frame comes back from
    ``parse_buffer`` (robust parsing) as ``MAVLink_bad_data`` whose reason :func:`rejection` reads.
    Without, it is plain pymavlink.
    """

    def __init__(
        self, file: object, srcSystem: int = 0, srcComponent: int = 0, signing: SigningState | None = None
    ) -> None:
        super().__init__(file, srcSystem=srcSystem, srcComponent=srcComponent)
        if signing is not None:
            self.signing = signing

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        """Verify the signature, then the timestamp; record it only for a frame that verified."""
        signing = self.signing
        signed, signature = bytes(msgbuf[:-SIGNATURE_BYTES]), bytes(msgbuf[-SIGNATURE_BYTES:])
        expected = hashlib.sha256(signing.secret_key + signed).digest()[:SIGNATURE_BYTES]
        if not hmac.compare_digest(expected, signature):
            raise mavlink2.MAVError(_reason("bad_signature", f"from {srcSystem}/{srcComponent}"))
        link_id = msgbuf[-13]
        timestamp = int.from_bytes(msgbuf[-12:-SIGNATURE_BYTES], "little")
        stream = (link_id, srcSystem, srcComponent)
        last = signing.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            raise mavlink2.MAVError(
                _reason("replayed", f"timestamp {timestamp} <= {last} of stream {stream}")
            )
        now = signing.timestamp
        if last is None and timestamp + NEW_STREAM_MAX_AGE < now:
            raise mavlink2.MAVError(
                _reason("replayed", f"new stream {stream} starts over a minute in the past")
            )
        if timestamp > now + MAX_AHEAD:
            ahead_s = (timestamp - now) / TIMESTAMP_UNITS_PER_S
            raise mavlink2.MAVError(_reason("future", f"timestamp {ahead_s:.0f} s ahead of this clock"))
        signing.stream_timestamps[stream] = timestamp
        signing.timestamp = max(signing.timestamp, timestamp)
        return True
