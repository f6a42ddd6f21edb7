"""Zenoh I/O of missions and telemetry: key expressions, session settings, server and client.

Key expressions (all under ``lqgo/<vehicle-id>/``, documented in ``docs/zenoh.md``):

- ``mission``           queryable (companion): a get whose payload is the mission JSON uploads it;
                        the reply is ``{"schema": 1, "accepted": bool, "problems": [...], "mission_id": str | null}``
- ``mission/current``   queryable (companion): ``{"schema": 1, "mission_id": ..., "mission": {...} | null}``
- ``telemetry/state``   published by the companion at >= 10 Hz (fields in ``docs/zenoh.md``)
- ``events``            status events ``{"schema": 1, "event": "mission_accepted" | ..., "time": s, ...}``

Sessions are Zenoh peers with multicast scouting off and nothing on non-loopback addresses: the
companion listens on ``tcp/127.0.0.1:7447`` and clients connect to it (``DEFAULT_ENDPOINT``).
Zenoh runs query and subscriber callbacks on its own threads; ``on_accept`` and ``current``
passed to :class:`MissionServer` must be thread-safe.
"""
from __future__ import annotations

import argparse
import json
import math
import re
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Literal

import numpy as np
import zenoh

from mission.schema import Mission, parse_mission

SCHEMA = 1
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_TIMEOUT_S = 5.0
Role = Literal["server", "client"]


# ---------------------------------------------------------------------------------------------
# Key expressions


def key_prefix(vehicle_id: int) -> str:
    return f"lqgo/{int(vehicle_id)}"


def mission_key(vehicle_id: int) -> str:
    return f"{key_prefix(vehicle_id)}/mission"


def current_mission_key(vehicle_id: int) -> str:
    return f"{key_prefix(vehicle_id)}/mission/current"


def state_key(vehicle_id: int) -> str:
    return f"{key_prefix(vehicle_id)}/telemetry/state"


def events_key(vehicle_id: int) -> str:
    return f"{key_prefix(vehicle_id)}/events"


# ---------------------------------------------------------------------------------------------
# Sessions


@dataclass(frozen=True)
class ZenohSettings:
    """How to open a Zenoh session.

    Without ``config_file``: a peer (``mode``) that listens on ``listen`` and connects to
    ``connect`` only, with multicast scouting off. With ``config_file`` (JSON5, e.g. for TLS and
    access control): the file is the base; ``listen``/``connect``, when non-empty, replace the
    file's endpoints; ``mode`` and scouting apply only where the file does not set them.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: str | None = None

    @classmethod
    def server(cls, endpoint: str = DEFAULT_ENDPOINT) -> "ZenohSettings":
        """The companion's side: listen on ``endpoint``."""
        return cls(listen=(endpoint,))

    @classmethod
    def client(cls, endpoint: str = DEFAULT_ENDPOINT) -> "ZenohSettings":
        """A tool's side: connect to the companion at ``endpoint``."""
        return cls(connect=(endpoint,))

    def to_config(self) -> zenoh.Config:
        config = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        from_file = self.config_file is not None

        def unset(key: str) -> bool:
            return not from_file or json.loads(config.get_json(key)) is None

        if unset("mode"):
            config.insert_json5("mode", json.dumps(self.mode))
        if unset("scouting/multicast/enabled"):
            config.insert_json5("scouting/multicast/enabled", "false")
        for key, endpoints in (("listen/endpoints", self.listen), ("connect/endpoints", self.connect)):
            if endpoints or not from_file:  # an empty listen list keeps Zenoh off tcp/[::]:0
                config.insert_json5(key, json.dumps(list(endpoints)))
        return config

    def describe(self) -> str:
        parts = [self.mode]
        if self.listen:
            parts.append("listening on " + ", ".join(self.listen))
        if self.connect:
            parts.append("connecting to " + ", ".join(self.connect))
        if self.config_file:
            parts.append(f"config {self.config_file}")
        return ", ".join(parts)


_OPENED: dict[str, ZenohSettings] = {}  # session id -> settings, to name the endpoints in errors


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session; raises ``zenoh.ZError`` (see :func:`zenoh_reason`) on a bad endpoint, port or file."""
    session = zenoh.open(settings.to_config())
    _OPENED[str(session.zid())] = settings
    return session


def zenoh_reason(exc: Exception) -> str:
    """Zenoh's error message without the Rust source locations."""
    text = str(exc)
    inner = re.search(r'msg: "(.*?)"', text)
    return re.sub(r" at \S+\.rs:\d+\.?", "", inner.group(1) if inner else text).strip()


def connection_summary(session: zenoh.Session) -> str:
    """The session's endpoints (when opened here) and how many Zenoh nodes it reaches, for error messages."""
    nodes = len(list(session.info.peers_zid())) + len(list(session.info.routers_zid()))
    reach = f"connected to {nodes} other Zenoh node(s)" if nodes else "not connected to any other Zenoh node"
    settings = _OPENED.get(str(session.zid()))
    return f"{settings.describe()}; {reach}" if settings else reach


def add_zenoh_arguments(parser: argparse.ArgumentParser, role: Role) -> None:
    """The Zenoh flags every lqgo command shares: ``--zenoh-config``, ``--listen``, ``--connect``.

    With none of them, a server listens on and a client connects to ``DEFAULT_ENDPOINT``.
    """
    group = parser.add_argument_group("Zenoh (default: peer mode, no multicast, "
                                      f"{'listen on' if role == 'server' else 'connect to'} {DEFAULT_ENDPOINT})")
    group.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config file (e.g. TLS, access control)")
    group.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                       help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    group.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                       help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.set_defaults(zenoh_role=role)


def settings_from_args(args: argparse.Namespace) -> ZenohSettings:
    """Settings from :func:`add_zenoh_arguments` flags; the default endpoint only without a config file."""
    listen, connect = tuple(args.listen), tuple(args.connect)
    if not (args.zenoh_config or listen or connect):
        return ZenohSettings.server() if args.zenoh_role == "server" else ZenohSettings.client()
    return ZenohSettings(listen=listen, connect=connect, config_file=args.zenoh_config)


def to_json(obj: Any) -> str:
    """JSON text for a payload: numpy values become lists/numbers, NaN and infinities become null."""

    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple, np.ndarray)):
            return [clean(x) for x in v]
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            return None
        return v

    return json.dumps(clean(obj), allow_nan=False)


# ---------------------------------------------------------------------------------------------
# Companion side


class TelemetryPublisher:
    """Publishes the companion's state (``.state``, >= 10 Hz) and status events (``.event``)."""

    def __init__(self, session: zenoh.Session, vehicle_id: int) -> None:
        self._state = session.declare_publisher(state_key(vehicle_id))
        self._events = session.declare_publisher(events_key(vehicle_id), priority=zenoh.Priority.INTERACTIVE_HIGH)

    def state(self, fields: dict[str, Any]) -> None:
        """Publish a state sample; ``schema`` and ``time`` (UNIX s) are filled in when absent."""
        self._state.put(to_json({"schema": SCHEMA, "time": time.time(), **fields}))

    def event(self, name: str, /, **fields: Any) -> None:
        """Publish status event ``name`` (fields may include their own ``name``, e.g. the mission's)."""
        self._events.put(to_json({"schema": SCHEMA, "time": time.time(), **fields, "event": name}))

    def close(self) -> None:
        self._state.undeclare()
        self._events.undeclare()


class MissionServer:
    """The companion's mission queryables: upload (validated) and current mission.

    ``on_accept(mission)`` is called only for a mission that validates and is addressed to this
    vehicle; if it raises, the upload is rejected with its message. A rejected mission never
    reaches ``on_accept``, so the flying mission stays. Handlers never raise into Zenoh.
    ``publisher``, when given, gets a ``mission_accepted`` / ``mission_rejected`` event per upload.
    """

    def __init__(
        self,
        session: zenoh.Session,
        vehicle_id: int,
        on_accept: Callable[[Mission], None],
        current: Callable[[], Mission | None],
        publisher: TelemetryPublisher | None = None,
    ) -> None:
        self.vehicle_id = int(vehicle_id)
        self._on_accept, self._current, self._publisher = on_accept, current, publisher
        self._lock = threading.Lock()
        self.accepted = 0
        self.rejected = 0
        self._queryables = [
            session.declare_queryable(mission_key(vehicle_id), self._handle_upload),
            session.declare_queryable(current_mission_key(vehicle_id), self._handle_current),
        ]

    def review(self, payload: bytes) -> dict[str, Any]:
        """Validate an upload, hand a good one to ``on_accept``, count it: the reply dict."""
        mission, problems = self._check(payload)
        if mission is not None:
            try:
                self._on_accept(mission)
            except Exception as exc:  # the companion refused it (e.g. while landing): report, keep going
                mission, problems = None, [f"mission: the companion could not take it ({type(exc).__name__}: {exc})"]
        with self._lock:
            if mission is not None:
                self.accepted += 1
            else:
                self.rejected += 1
        mission_id = mission.mission_id if mission is not None else None
        self._announce(mission, mission_id, problems)
        return {"schema": SCHEMA, "accepted": mission is not None, "problems": problems, "mission_id": mission_id}

    def _check(self, payload: bytes) -> tuple[Mission | None, list[str]]:
        if not payload:
            return None, ["mission: empty query payload (send the mission JSON as the payload of the get)"]
        mission, problems = parse_mission(payload)
        if mission is not None and mission.vehicle != self.vehicle_id:
            return None, [f"vehicle: the mission is for vehicle {mission.vehicle}, this is vehicle {self.vehicle_id}"]
        return mission, problems

    def _announce(self, mission: Mission | None, mission_id: str | None, problems: list[str]) -> None:
        """Best effort: a failed event must not change a verdict already acted on."""
        if self._publisher is None:
            return
        try:
            if mission is not None:
                self._publisher.event("mission_accepted", mission_id=mission_id, name=mission.name)
            else:
                self._publisher.event("mission_rejected", problems=problems[:10], rejected_total=self.rejected)
        except Exception:
            pass

    def _handle_upload(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            reply = self.review(payload)
        except Exception as exc:  # never let a bad upload take the companion down
            with self._lock:
                self.rejected += 1
            reply = {"schema": SCHEMA, "accepted": False, "mission_id": None,
                     "problems": [f"mission: internal error while checking it ({type(exc).__name__}: {exc})"]}
        _reply(query, reply)

    def _handle_current(self, query: zenoh.Query) -> None:
        try:
            mission = self._current()
            reply = {"schema": SCHEMA, "mission_id": mission.mission_id if mission else None,
                     "mission": mission.to_dict() if mission else None}
        except Exception as exc:
            reply = {"schema": SCHEMA, "mission_id": None, "mission": None,
                     "error": f"{type(exc).__name__}: {exc}"}
        _reply(query, reply)

    def close(self) -> None:
        for q in self._queryables:
            q.undeclare()


def _reply(query: zenoh.Query, reply: dict[str, Any]) -> None:
    try:
        query.reply(query.key_expr, to_json(reply))
    except Exception:  # the asker went away; nothing to tell it
        pass


# ---------------------------------------------------------------------------------------------
# Client side


def _ask(session: zenoh.Session, key: str, payload: bytes | None, timeout_s: float) -> dict[str, Any]:
    """The first JSON reply to a get on ``key``, retrying until ``timeout_s`` while no queryable matches.

    A get with no matching queryable ends at once (also while a fresh session is still
    connecting), so retrying cannot deliver an upload twice: a get that reached the companion
    waits for its answer.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        for reply in session.get(key, payload=payload, timeout=remaining):
            if reply.ok is None:
                raise RuntimeError(f"{key} answered with an error: {reply.err.payload.to_string()}")
            text = reply.ok.payload.to_string()
            try:
                answer = json.loads(text)
            except ValueError as exc:
                raise RuntimeError(f"{key} answered with something that is not JSON: {text[:200]!r}") from exc
            if not isinstance(answer, dict):
                raise RuntimeError(f"{key} answered with JSON that is not an object: {text[:200]!r}")
            return answer
        time.sleep(min(0.05, max(deadline - time.monotonic(), 0)))
    raise TimeoutError(
        f"no companion answered on {key} within {timeout_s:g} s ({connection_summary(session)}). "
        "Is `lqgo companion` running for this vehicle id and listening there? By default it listens "
        f"on {DEFAULT_ENDPOINT}; point elsewhere with --connect or --zenoh-config."
    )


def upload_mission(
    session: zenoh.Session, vehicle_id: int, mission: dict[str, Any] | str | bytes, timeout_s: float = DEFAULT_TIMEOUT_S
) -> dict[str, Any]:
    """Upload a mission (a dict, or the JSON text as is) and wait for the verdict.

    Returns the reply ``{"schema", "accepted", "problems", "mission_id"}``; raises TimeoutError
    naming the key when no companion answers.
    """
    payload = mission if isinstance(mission, bytes) else (
        mission.encode("utf-8") if isinstance(mission, str) else to_json(mission).encode("utf-8"))
    return _ask(session, mission_key(vehicle_id), payload, timeout_s)


def current_mission(session: zenoh.Session, vehicle_id: int, timeout_s: float = DEFAULT_TIMEOUT_S) -> dict[str, Any]:
    """The companion's answer ``{"schema", "mission_id", "mission": dict | None}``; TimeoutError if none."""
    return _ask(session, current_mission_key(vehicle_id), None, timeout_s)


def _subscribe(session: zenoh.Session, key: str, callback: Callable[[dict[str, Any]], None]) -> zenoh.Subscriber:
    def on_sample(sample: zenoh.Sample) -> None:
        try:
            data = json.loads(sample.payload.to_bytes())
        except ValueError:
            return  # not ours to crash over: a malformed sample is dropped
        if isinstance(data, dict):
            callback(data)

    return session.declare_subscriber(key, on_sample)


def subscribe_telemetry(session: zenoh.Session, vehicle_id: int, callback: Callable[[dict[str, Any]], None]) -> zenoh.Subscriber:
    """Call ``callback(state_dict)`` for every telemetry state sample (on a Zenoh thread)."""
    return _subscribe(session, state_key(vehicle_id), callback)


def subscribe_events(session: zenoh.Session, vehicle_id: int, callback: Callable[[dict[str, Any]], None]) -> zenoh.Subscriber:
    """Call ``callback(event_dict)`` for every status event (on a Zenoh thread)."""
    return _subscribe(session, events_key(vehicle_id), callback)
