"""Zenoh I/O of missions and telemetry: sessions, the companion's server side, the tools' client side.

Key expressions, session settings and the shared flags are in :mod:`mission.zenoh_config` (which
imports no Zenoh). Every payload is a JSON object with ``"schema_version": 1``
(``PAYLOAD_SCHEMA_VERSION``); all keys are under ``lqgo/<vehicle-id>/`` (``docs/zenoh.md``):

- ``mission``           queryable (companion): a get whose payload is the mission JSON uploads it;
                        the reply is ``{"schema_version": 1, "accepted": bool, "problems": [...],
                        "mission_id": str | null}``
- ``mission/current``   queryable (companion):
                        ``{"schema_version": 1, "mission_id": ..., "mission": {...} | null}``
- ``telemetry/state``   published by the companion at >= 10 Hz (fields in ``docs/zenoh.md``)
- ``events``            status events
                        ``{"schema_version": 1, "event": "mission_accepted" | ..., "time": s, ...}``

Sessions are Zenoh peers with multicast scouting off and nothing on non-loopback addresses: the
companion listens on ``tcp/127.0.0.1:7447`` and clients connect to it (``DEFAULT_ENDPOINT``).
Zenoh runs query and subscriber callbacks on its own threads; :class:`MissionServer` calls
``on_accept`` on a worker thread of its own and ``current`` on Zenoh's: both must be thread-safe.
A plain endpoint beyond loopback is refused unless ``--insecure`` (:mod:`mission.zenoh_security`).
"""

from __future__ import annotations

import json
import logging
import queue
import re
import threading
import time
from typing import Any, Callable

import zenoh

from companion.jsonsafe import dumps, printable
from mission.schema import Mission, MissionError, parse_mission
from mission.zenoh_config import (
    DEFAULT_ENDPOINT,
    DEFAULT_TIMEOUT_S,
    PREDICTIONS_KEY,
    ZenohSettings,
    ZenohSetupError,
    current_mission_key,
    events_key,
    mission_key,
    prediction_key,
    state_key,
)

_log = logging.getLogger(__name__)

PAYLOAD_SCHEMA_VERSION = 1
TAKE_OVER_REFUSED = (
    "take_over_airborne: refused: this companion cannot tell the operator's uploads from anyone's; it "
    "takes a vehicle in the air only over TLS with client certificates and an access-control list that "
    "lets only the operator's certificate (CN operator) or the fleet router upload "
    "(mission/zenoh/companion-tls-acl.json5, fleet-vehicle.json5)"
)
Listener = Callable[[dict[str, Any]], None]  # called with each JSON object received


# ---------------------------------------------------------------------------------------------
# Sessions


_OPENED: dict[str, ZenohSettings] = {}  # session id -> settings, to name the endpoints in errors


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a session; raises :class:`ZenohSetupError` (bad endpoint, port in use, bad config file)."""
    try:
        session = zenoh.open(settings.to_config())
    except zenoh.ZError as exc:
        raise ZenohSetupError(settings, zenoh_reason(exc)) from exc
    except ValueError as exc:  # our own refusal (e.g. a TLS endpoint replaced by a plain one)
        raise ZenohSetupError(settings, str(exc)) from exc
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


def to_json(obj: Any) -> str:
    """JSON text for a payload: numpy values become lists/numbers, NaN and infinities become null
    (:func:`companion.jsonsafe.dumps`)."""
    return dumps(obj)


def _versioned(fields: dict[str, Any]) -> dict[str, Any]:
    """A payload: ``schema_version`` first (unless ``fields`` sets it), then ``fields``."""
    return {"schema_version": PAYLOAD_SCHEMA_VERSION, **fields}


# ---------------------------------------------------------------------------------------------
# Companion side


class TelemetryPublisher:
    """Publishes the companion's state (``.state``, >= 10 Hz) and status events (``.event``)."""

    def __init__(self, session: zenoh.Session, vehicle_id: int) -> None:
        self._state = session.declare_publisher(state_key(vehicle_id))
        self._events = session.declare_publisher(
            events_key(vehicle_id), priority=zenoh.Priority.INTERACTIVE_HIGH
        )

    def state(self, fields: dict[str, Any]) -> None:
        """Publish a state sample; ``schema_version`` and ``time`` (UNIX s) are filled in when absent."""
        self._state.put(to_json(_versioned({"time": time.time(), **fields})))

    def event(self, name: str, /, **fields: Any) -> None:
        """Publish status event ``name`` (fields may include their own ``name``, e.g. the mission's)."""
        self._events.put(to_json(_versioned({"time": time.time(), **fields, "event": name})))

    def close(self) -> None:
        self._state.undeclare()
        self._events.undeclare()


def key_vehicle(key: str) -> int | None:
    """The vehicle id of a key ``lqgo/<id>/...``; None if it names none."""
    parts = key.split("/")
    return int(parts[1]) if len(parts) > 2 and parts[1].isdigit() else None


class PredictionExchange:
    """Shares this vehicle's prediction on ``lqgo/<id>/prediction`` and hands every other vehicle's
    payload to ``on_prediction(payload)`` (on a Zenoh thread; it must not raise). Samples are sent
    express, and dropped rather than queued under congestion: a late prediction is replaced by the
    next cycle's anyway."""

    def __init__(
        self, session: zenoh.Session, vehicle_id: int, on_prediction: Callable[[bytes, int | None], None]
    ) -> None:
        own = prediction_key(vehicle_id)
        self._publisher = session.declare_publisher(
            own, congestion_control=zenoh.CongestionControl.DROP, express=True
        )

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            if key != own:  # the key's vehicle: the payload must be that vehicle's (its ACL: its own key)
                on_prediction(sample.payload.to_bytes(), key_vehicle(key))

        self._subscriber = session.declare_subscriber(PREDICTIONS_KEY, on_sample)

    def share(self, payload: bytes) -> None:
        self._publisher.put(payload)

    def close(self) -> None:
        self._subscriber.undeclare()
        self._publisher.undeclare()


class TokenBucket:
    """At most ``burst`` at once, refilled at ``per_s``: ``take()`` is 0 when one is taken, else the
    seconds until one is there (nothing taken). Thread-safe."""

    def __init__(self, per_s: float, burst: int, clock: Callable[[], float] = time.monotonic) -> None:
        self._per_s, self._burst, self._clock = per_s, float(burst), clock
        self._tokens, self._at = float(burst), clock()
        self._lock = threading.Lock()

    def take(self) -> float:
        now = self._clock()
        with self._lock:
            self._tokens = min(self._burst, self._tokens + (now - self._at) * self._per_s)
            self._at = now
            if self._tokens >= 1.0:
                self._tokens -= 1.0
                return 0.0
            return (1.0 - self._tokens) / self._per_s


class MissionServer:
    """The companion's mission queryables: upload (validated) and current mission.

    ``on_accept(mission)`` is called only for a mission that validates and is addressed to this
    vehicle; if it raises, the upload is rejected with its message. A rejected mission never
    reaches ``on_accept``, so the flying mission stays. Handlers never raise into Zenoh.
    ``publisher``, when given, gets a ``mission_accepted`` / ``mission_rejected`` event per upload.

    Off Zenoh's threads: the upload callback only takes a token and queues the query (at most
    ``max_waiting`` waiting; one more is rejected at once, ``busy``); one worker thread validates
    and calls ``on_accept``, one upload at a time, and replies when done (within the uploader's
    timeout: the companion bounds the work of acceptance, companion/acceptance.py).

    Rate limits (token buckets, ``rate_limited`` counts what they turned away, unread): uploads
    ``upload_burst`` at once then ``uploads_per_s``; current-mission queries ``current_burst``
    then ``currents_per_s``, answered from the reply serialized once per mission. Each is one
    bucket for every peer: Zenoh's Python API tells a queryable nothing of who asks that the asker
    cannot invent (``source_info`` is the querier's own claim, unset by ``session.get``), so the
    buckets are per queryable; with the shipped TLS + ACL configs only the operator's certificate
    (or the fleet router, for the operator) reaches the upload queryable at all, so its bucket is
    the operator's, and a viewer's flood of current-mission queries drains only that bucket.

    ``operator_only`` (the session's settings admit only the operator's certificate to uploads:
    ``ZenohSettings.operator_only_uploads``): without it a ``take_over_airborne`` mission is rejected.
    """

    def __init__(
        self,
        session: zenoh.Session,
        vehicle_id: int,
        on_accept: Callable[[Mission], None],
        current: Callable[[], Mission | None],
        publisher: TelemetryPublisher | None = None,
        uploads_per_s: float = 2.0,
        upload_burst: int = 5,
        currents_per_s: float = 20.0,
        current_burst: int = 40,
        operator_only: bool = False,
        max_waiting: int = 4,
    ) -> None:
        self.vehicle_id = int(vehicle_id)
        self._on_accept, self._current, self._publisher = on_accept, current, publisher
        self.operator_only = operator_only
        self._lock = threading.Lock()
        self.accepted = 0
        self.rejected = 0
        self.rate_limited = 0
        self.busy = 0  # uploads turned away because max_waiting were waiting
        self._uploads = TokenBucket(uploads_per_s, upload_burst)
        self._currents = TokenBucket(currents_per_s, current_burst)
        self._cached: tuple[Mission | None, str] | None = None  # (mission, its reply's JSON)
        self._waiting: queue.Queue[tuple[zenoh.Query, bytes] | None] = queue.Queue(max_waiting)
        self._worker = threading.Thread(target=self._work, name="mission-accept", daemon=True)
        self._worker.start()
        self._queryables = [
            session.declare_queryable(mission_key(vehicle_id), self._handle_upload),
            session.declare_queryable(current_mission_key(vehicle_id), self._handle_current),
        ]

    def review(self, payload: bytes) -> dict[str, Any]:
        """Validate an upload, hand a good one to ``on_accept``, count it: the reply."""
        mission, problems = self._check(payload)
        if mission is not None:
            try:
                self._on_accept(mission)
            except MissionError as exc:  # refused by the vehicle, with its reasons (e.g. another world)
                mission, problems = None, exc.problems
            except Exception as exc:  # the companion could not take it: report, keep going
                refusal = f"the companion could not take it ({type(exc).__name__}: {exc})"
                mission, problems = None, [f"mission: {refusal}"]
        with self._lock:
            if mission is not None:
                self.accepted += 1
            else:
                self.rejected += 1
        mission_id = mission.mission_id if mission is not None else None
        self._announce(mission, mission_id, problems)
        return _versioned({"accepted": mission is not None, "problems": problems, "mission_id": mission_id})

    def _check(self, payload: bytes) -> tuple[Mission | None, list[str]]:
        if not payload:
            return None, ["mission: empty query payload (send the mission JSON as the payload of the get)"]
        mission, problems = parse_mission(payload)
        if mission is not None and mission.vehicle != self.vehicle_id:
            return None, [
                f"vehicle: the mission is for vehicle {mission.vehicle}, this is vehicle {self.vehicle_id}"
            ]
        if mission is not None and mission.take_over_airborne and not self.operator_only:
            return None, [TAKE_OVER_REFUSED]
        return mission, problems

    def _announce(self, mission: Mission | None, mission_id: str | None, problems: list[str]) -> None:
        """Log the verdict; publish it, best effort: a failed event must not change a verdict
        already acted on."""
        if mission is not None:
            _log.info("mission %s accepted: %r", mission_id, mission.name)
        else:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            _log.warning("mission rejected: %s%s", printable(problems[0]) if problems else "?", more)
        if self._publisher is None:
            return
        try:
            if mission is not None:
                self._publisher.event("mission_accepted", mission_id=mission_id, name=mission.name)
            else:
                self._publisher.event(
                    "mission_rejected", problems=problems[:10], rejected_total=self.rejected
                )
        except Exception:
            pass

    def _refuse(self, query: zenoh.Query, problem: str, counter: str) -> None:
        """Reject an upload unread: logged, counted in ``counter``, answered."""
        _log.warning("mission rejected: %s", printable(problem))
        with self._lock:
            setattr(self, counter, getattr(self, counter) + 1)
        _reply(query, _versioned({"accepted": False, "mission_id": None, "problems": [problem]}))

    def _handle_upload(self, query: zenoh.Query) -> None:
        """Zenoh's callback: a token, then the query waits for the worker; returns at once."""
        wait_s = self._uploads.take()
        if wait_s > 0.0:
            self._refuse(query, f"mission: too many uploads; retry in {wait_s:.1f} s", "rate_limited")
            return
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            self._waiting.put_nowait((query, payload))
        except queue.Full:
            waiting = self._waiting.maxsize
            self._refuse(query, f"mission: the companion is still checking {waiting} uploads; retry", "busy")
        except Exception as exc:  # a payload Zenoh could not hand over: reject, never raise into Zenoh
            self._refuse(query, f"mission: unreadable upload ({type(exc).__name__}: {exc})", "rejected")

    def _work(self) -> None:
        """The worker: one upload at a time, replied to when checked (None stops it)."""
        while (item := self._waiting.get()) is not None:
            query, payload = item
            try:
                reply = self.review(payload)
            except Exception as exc:  # never let a bad upload take the worker down
                with self._lock:
                    self.rejected += 1
                problem = f"mission: internal error while checking it ({type(exc).__name__}: {exc})"
                reply = _versioned({"accepted": False, "mission_id": None, "problems": [problem]})
            _reply(query, reply)
            try:
                query.drop()  # the final answer: the uploader's get ends now
            except Exception:  # already gone
                pass

    def _handle_current(self, query: zenoh.Query) -> None:
        wait_s = self._currents.take()
        if wait_s > 0.0:
            with self._lock:
                self.rate_limited += 1
            error = f"too many current-mission queries; retry in {wait_s:.1f} s"
            _reply(query, _versioned({"mission_id": None, "mission": None, "error": error}))
            return
        try:
            mission = self._current()
            cached = self._cached
            if cached is None or cached[0] is not mission:  # serialized once per mission
                fields = {"mission_id": mission.mission_id if mission else None}
                cached = (
                    mission,
                    to_json(_versioned({**fields, "mission": mission.to_dict() if mission else None})),
                )
                self._cached = cached
            text = cached[1]
        except Exception as exc:
            text = to_json(
                _versioned({"mission_id": None, "mission": None, "error": f"{type(exc).__name__}: {exc}"})
            )
        try:
            query.reply(query.key_expr, text)
        except Exception:  # the asker went away
            pass

    def close(self) -> None:
        for q in self._queryables:
            q.undeclare()
        self._waiting.put(None)
        self._worker.join()


def _reply(query: zenoh.Query, reply: dict[str, Any]) -> None:
    try:
        query.reply(query.key_expr, to_json(reply))
    except Exception:  # the asker went away; nothing to tell it
        pass


# ---------------------------------------------------------------------------------------------
# Client side

ZENOH_QUERY_TIMEOUT = "Timeout"  # the error reply's payload when a get's timeout passes unanswered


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
                error = reply.err.payload.to_string()
                if error == ZENOH_QUERY_TIMEOUT:  # the queryable took longer than the get waits
                    raise TimeoutError(f"no answer on {key} within {timeout_s:g} s (Zenoh: {error})")
                raise RuntimeError(f"{key} answered with an error: {error}")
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
    session: zenoh.Session,
    vehicle_id: int,
    mission: dict[str, Any] | str | bytes,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> dict[str, Any]:
    """Upload a mission (a dict, or the JSON text as is) and wait for the verdict.

    Returns the reply ``{"schema_version", "accepted", "problems", "mission_id"}``; raises TimeoutError
    naming the key when no companion answers.
    """
    payload = (
        mission
        if isinstance(mission, bytes)
        else (mission.encode("utf-8") if isinstance(mission, str) else to_json(mission).encode("utf-8"))
    )
    return _ask(session, mission_key(vehicle_id), payload, timeout_s)


def current_mission(
    session: zenoh.Session, vehicle_id: int, timeout_s: float = DEFAULT_TIMEOUT_S
) -> dict[str, Any]:
    """The companion's answer ``{"schema_version", "mission_id", "mission": dict | None}``.

    Raises TimeoutError naming the key when no companion answers.
    """
    return _ask(session, current_mission_key(vehicle_id), None, timeout_s)


def _subscribe(session: zenoh.Session, key: str, callback: Listener) -> zenoh.Subscriber:
    def on_sample(sample: zenoh.Sample) -> None:
        try:
            data = json.loads(sample.payload.to_bytes())
        except ValueError:
            return  # not ours to crash over: a malformed sample is dropped
        if isinstance(data, dict):
            callback(data)

    return session.declare_subscriber(key, on_sample)


def subscribe_telemetry(session: zenoh.Session, vehicle_id: int, callback: Listener) -> zenoh.Subscriber:
    """Call ``callback(state_dict)`` for every telemetry state sample (on a Zenoh thread)."""
    return _subscribe(session, state_key(vehicle_id), callback)


def subscribe_events(session: zenoh.Session, vehicle_id: int, callback: Listener) -> zenoh.Subscriber:
    """Call ``callback(event_dict)`` for every status event (on a Zenoh thread)."""
    return _subscribe(session, events_key(vehicle_id), callback)
