"""``lqgo monitor``: a live terminal view of one vehicle's telemetry and status events.

Plain ANSI (cursor home, clear to end of line); when the output is not a terminal, frames are
printed one after the other. Every telemetry field may be missing or malformed: it shows as "-".
Numbers are rounded for reading: scalars to 3 decimals, positions as (x, y, z) to 2. The view
imports no Zenoh; :func:`run_monitor` feeds it from a session.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, TextIO

from companion.jsonsafe import printable
from mission.zenoh_config import state_key

if TYPE_CHECKING:
    import zenoh

    from mission.view import FlightView

STALE_AFTER_S = 1.0  # telemetry is promised at >= 10 Hz: a second without it is worth a warning
TELEMETRY_TIMEOUT_S = 10.0  # how long run_monitor waits for the first sample (0: forever)
EVENT_LINES = 6
EVENT_WIDTH = 160  # characters of an event line shown
EVENT_HEADER = ("schema_version", "event", "time")  # shown as the stamp and name, not as key=value
MISSING = "-"


@dataclass
class TelemetryView:
    """The latest telemetry state, recent events and receive times; fed from Zenoh threads."""

    vehicle_id: int
    state: dict[str, Any] | None = None
    events: deque[dict[str, Any]] = field(default_factory=lambda: deque(maxlen=EVENT_LINES))
    received: deque[float] = field(default_factory=lambda: deque(maxlen=50))  # monotonic times
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def on_state(self, state: dict[str, Any]) -> None:
        with self._lock:
            self.state = state
            self.received.append(time.monotonic())

    def on_event(self, event: dict[str, Any]) -> None:
        with self._lock:
            self.events.append(event)

    def render(self, now: float | None = None) -> list[str]:
        """The frame's lines (no ANSI codes)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            s, events, rx = dict(self.state or {}), list(self.events), list(self.received)
        return _header(self.vehicle_id, rx, now) + _body(s) + _events(events)


def _header(vehicle_id: int, rx: list[float], now: float) -> list[str]:
    title = f"lqgo monitor: vehicle {vehicle_id} ({state_key(vehicle_id)})"
    if not rx:
        return [title, "  waiting for telemetry ...", ""]
    age = now - rx[-1]
    rate = f"{(len(rx) - 1) / (rx[-1] - rx[0]):.1f} Hz" if len(rx) > 1 and rx[-1] > rx[0] else f"{MISSING} Hz"
    line = f"{title}   {rate}, last sample {age:.1f} s ago"
    stale = [f"  STALE: no telemetry for {age:.1f} s"] if age > STALE_AFTER_S else []
    return [line, *stale, ""]


def _body(s: dict[str, Any]) -> list[str]:
    return [
        f"  mode        {_text(s.get('mode')):<16} armed      {_yes(s.get('armed'))}",
        f"  estimate    {_vec(s.get('position_m'))} m    v {_vec(s.get('velocity_mps'))} m/s",
        f"  cov trace   {_num(s.get('cov_trace'), '.2e')}",
        f"  target      {_vec(s.get('target_m'))} m    safe {_yes(s.get('target_safe'))}",
        f"  progress    {_progress(s.get('path_param_m'), s.get('path_length_m'))}",
        f"  clearance   {_num(s.get('clearance_m'), '.2f', ' m')} to the nearest obstacle",
        f"  cycle       {_num(s.get('cycle_ms'), '.1f', ' ms'):<16} overruns   {_text(s.get('overruns'))}",
        f"  collisions  {_text(s.get('collisions')):<16} failsafes  {_text(s.get('failsafes'))}",
        f"  goal        {'reached' if s.get('goal_reached') is True else 'not reached'}",
        "",
    ]


def _events(events: list[dict[str, Any]]) -> list[str]:
    lines = ["  events" + ("" if events else "      (none yet)")]
    for e in events:
        extra = " ".join(f"{k}={_value(v)}" for k, v in e.items() if k not in EVENT_HEADER)
        lines.append(f"    {_clock(e.get('time'))}  {_text(e.get('event'))}  {extra}"[:EVENT_WIDTH])
    return lines


def _clock(unix_s: Any) -> str:
    return time.strftime("%H:%M:%S", time.localtime(unix_s)) if _is_number(unix_s) else "--:--:--"


def _value(v: Any) -> str:
    """An event field as people read it: numbers rounded, a list of numbers as a point (x, y, z)."""
    if _is_number(v):
        return f"{v:.3f}" if isinstance(v, float) else str(v)
    if isinstance(v, list) and v and all(_is_number(x) for x in v):
        return "(" + ", ".join(f"{x:.2f}" for x in v) + ")"
    return printable(str(v), limit=None)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _num(v: Any, fmt: str, unit: str = "") -> str:
    return f"{v:{fmt}}{unit}" if _is_number(v) else MISSING


def _text(v: Any) -> str:
    return MISSING if v is None else printable(str(v))[:40]


def _yes(v: Any) -> str:
    return ("yes" if v else "no") if isinstance(v, bool) else MISSING


def _vec(v: Any) -> str:
    if isinstance(v, list) and v and all(_is_number(x) for x in v):
        return " ".join(f"{x:6.2f}" for x in v[:3])
    return f"{MISSING:>6} {MISSING:>6} {MISSING:>6}"


def _progress(done: Any, total: Any, width: int = 30) -> str:
    if not (_is_number(done) and _is_number(total) and total > 0):
        return f"{_num(done, '.2f')} / {_num(total, '.2f')} m"
    frac = min(max(done / total, 0.0), 1.0)
    bar = "#" * round(frac * width)
    return f"[{bar:<{width}}] {done:5.2f} / {total:.2f} m ({100 * frac:.0f}%)"


@dataclass
class WorldFollower:
    """Draws the flying mission's world and guiding path into a 3-D view (mission.view), and again
    whenever the telemetry names another mission: asked of the companion's ``mission/current`` on
    a thread of its own, so the terminal view never waits for the answer."""

    session: Any
    vehicle_id: int
    flight_view: FlightView
    drawn: str | None = None
    _asking: threading.Thread | None = None

    def __call__(self, state: dict[str, Any]) -> None:
        mission_id = state.get("mission_id")
        if not isinstance(mission_id, str) or mission_id == self.drawn:
            return
        if self._asking is None or not self._asking.is_alive():
            self._asking = threading.Thread(target=self._draw, name="world", daemon=True)
            self._asking.start()

    def _draw(self) -> None:
        from mission.schema import parse_mission
        from mission.zenoh_io import current_mission

        try:
            reply = current_mission(self.session, self.vehicle_id, timeout_s=2.0)
        except (TimeoutError, RuntimeError):
            return  # asked again with a later frame
        mission, _ = parse_mission(reply.get("mission") or {})
        if mission is not None:
            self.flight_view.world(mission)
            self.drawn = reply.get("mission_id")


def run_monitor(
    session: zenoh.Session,
    vehicle_id: int,
    once: bool = False,
    timeout_s: float = TELEMETRY_TIMEOUT_S,
    refresh_hz: float = 5.0,
    out: TextIO | None = None,
    flight_view: FlightView | None = None,
) -> int:
    """Show telemetry until Ctrl-C (or one frame with ``once``), and with ``flight_view`` in that
    3-D view as well (the telemetry, the events and the flying mission's world).

    Returns 1 if no telemetry arrives within ``timeout_s`` (0: wait forever), else 0.
    """
    from mission.zenoh_io import connection_summary, subscribe_events, subscribe_telemetry

    out = out or sys.stdout
    view = TelemetryView(vehicle_id)
    subscribers = [
        subscribe_telemetry(session, vehicle_id, view.on_state),
        subscribe_events(session, vehicle_id, view.on_event),
    ]
    follow = None
    if flight_view is not None:
        subscribers += [
            subscribe_telemetry(session, vehicle_id, flight_view.state),
            subscribe_events(session, vehicle_id, flight_view.event),
        ]
        follow = WorldFollower(session, vehicle_id, flight_view)
    ansi = out.isatty() and not once
    try:
        deadline = time.monotonic() + timeout_s
        while not view.received:
            if timeout_s > 0 and time.monotonic() > deadline:
                print(
                    f"no telemetry on {state_key(vehicle_id)} within {timeout_s:g} s "
                    f"({connection_summary(session)}). Is `lqgo companion` running for vehicle "
                    f"{vehicle_id}, and are the endpoints right (see --connect / --zenoh-config)?",
                    file=sys.stderr,
                )
                return 1
            time.sleep(0.02)
        if once:
            print("\n".join(view.render()), file=out)
            return 0
        _live(view, out, ansi, refresh_hz, follow)
        return 0
    finally:
        for sub in subscribers:
            sub.undeclare()


def _live(
    view: TelemetryView,
    out: TextIO,
    ansi: bool,
    refresh_hz: float,
    follow: Callable[[dict[str, Any]], None] | None = None,
) -> None:
    period = 1.0 / refresh_hz if ansi else 1.0  # a log gets one frame a second
    if ansi:
        out.write("\x1b[?25l\x1b[2J")  # hide the cursor, clear the screen
    try:
        while True:
            if follow is not None:
                follow(dict(view.state or {}))
            lines = view.render()
            if ansi:
                out.write("\x1b[H" + "".join(f"{line}\x1b[K\n" for line in lines) + "\x1b[J")
            else:
                out.write("\n".join(lines) + "\n\n")
            out.flush()
            time.sleep(period)
    except KeyboardInterrupt:
        pass
    finally:
        if ansi:
            out.write("\x1b[?25h")
            out.flush()
