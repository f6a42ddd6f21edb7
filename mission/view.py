"""The 3-D view of a flight with Rerun (``rerun-sdk``): live in its viewer, recorded to ``.rrd``.

What it shows, on the ``vehicle_time`` timeline (s of the vehicle's clock, as the companion's
telemetry and the simulator's truth are stamped), in the paper's world frame (x, y, z, z up):

* ``world/obstacles``, ``world/spheres``, ``world/bounds``: the mission's world (static);
  ``world/path`` the guiding path and ``world/goal`` its end (static);
* ``world/moving``: the moving obstacles (boxes and spheres) where their trajectories put them,
  every TRAIL_EVERY_S of vehicle time (the companion's knowledge: their mean positions);
* ``world/path/blocked``: the stretches of the path inside the LQG-Obstacle this cycle (red);
* ``vehicle/truth``: the simulator's ground truth (its truth component's LOCAL_POSITION_NED),
  and ``vehicle/trail`` the way it came;
* ``vehicle/estimate`` and ``vehicle/estimate/covariance``: the companion's estimate and its
  position covariance as an ellipsoid of ``SIGMA_SCALE`` standard deviations;
* ``vehicle/target``: the target configuration the selector chose (green: outside the
  LQG-Obstacle; orange: none was, the vehicle holds);
* ``vehicle/prediction/mean`` and ``vehicle/prediction/tube``: the closed-loop prediction toward
  that target (Eq. 22-24), its mean and ``SIGMA_SCALE``-sigma ellipsoids along it;
* ``series/...``: cycle time (ms), clearance (m), speed (m/s), estimate error against the truth
  (m) and the wind estimate (m/s, ENU) when there is one; ``events``: the companion's events.

:class:`FlightView` takes the companion's telemetry samples (``lqgo/<id>/telemetry/state``,
docs/zenoh.md), its events, and truth samples, from any thread (Rerun's time is per thread).
The ``rerun`` package is imported only when a view opens.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from companion.geometry import Box, MovingObstacle, Sphere
from companion.lqg import GuidingPath
from mission.schema import Mission
from mission.zenoh_config import WARNING_EVENTS

if TYPE_CHECKING:
    import rerun as rr

Array = NDArray[np.float64]
_log = logging.getLogger(__name__)
APPLICATION_ID = "lqgo"
TIMELINE = "vehicle_time"
SIGMA_SCALE = 3.0  # ellipsoids are drawn this many standard deviations out
TRAIL_EVERY_S = 0.5  # the truth's trail is logged again this often (vehicle time)
TRAIL_SPACING_S = 0.1  # its points this far apart (vehicle time) ...
TRAIL_POINTS = 600  # ... the last minute of them: what a long replay logs stays bounded
FLUSH_TIMEOUT_S = 5.0  # a viewer gone away must not hold up the flight's end
TRUTH_MATCH_S = 0.05  # a truth sample this close in time to an estimate scores its error
_RED, _GREEN, _ORANGE, _BLUE, _GREY = (
    (230, 60, 60),
    (60, 190, 90),
    (240, 150, 40),
    (70, 130, 230),
    (150, 150, 150),
)


def covariance_ellipsoid(cov: Array, scale: float = SIGMA_SCALE) -> tuple[Array, Array]:
    """The half-sizes (m) and rotation quaternion (x, y, z, w) of the ellipsoid ``scale`` standard
    deviations out of a 3x3 covariance (m^2): its principal axes and their sigmas."""
    values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]  # a proper rotation
    from scipy.spatial.transform import Rotation

    return scale * np.sqrt(np.clip(values, 0.0, None)), Rotation.from_matrix(vectors).as_quat()


@dataclass
class FlightView:
    """One flight's Rerun recording (see the module docstring)."""

    recording: "rr.RecordingStream"
    path: GuidingPath | None = None
    _truth: deque[tuple[float, Array]] = field(default_factory=lambda: deque(maxlen=256))
    _trail: deque[Array] = field(default_factory=lambda: deque(maxlen=TRAIL_POINTS))
    _trail_point_s: float = -np.inf
    _trail_logged_s: float = -np.inf
    _moving: tuple[MovingObstacle, ...] = ()
    _last_time_s: float | None = None  # the newest vehicle time seen: for events that name none
    _lock: threading.Lock = field(default_factory=threading.Lock)

    @classmethod
    def open(cls, name: str, record: Path | None = None, live: bool = False) -> "FlightView":
        """A view named ``name``, recorded to ``record`` (an ``.rrd`` file) and, with ``live``,
        streamed to a Rerun viewer spawned for it (``rerun`` from the rerun-sdk wheel); at least
        one of the two. Each view is a recording of its own (a new id), even of the same flight."""
        import rerun as rr

        if record is None and not live:
            raise ValueError("a flight view is recorded to a file, shown live, or both")
        recording = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()))
        recording.send_recording_name(name)
        sinks: list[Any] = []
        if record is not None:
            record.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(record)))
        if live and _spawn_viewer(recording):
            sinks.append(rr.GrpcSink())
        if sinks:
            recording.set_sinks(*sinks)
        recording.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        return cls(recording)

    def world(self, mission: Mission) -> None:
        """The mission's world, guiding path and goal (static: they hold for the whole flight)."""
        import rerun as rr

        log, world = self.recording.log, mission.world
        boxes = [o for o in world.obstacles if isinstance(o, Box)]
        spheres = [o for o in world.obstacles if isinstance(o, Sphere)]
        for entity, present in (("world/obstacles", boxes), ("world/spheres", spheres)):
            if not present:  # a world drawn before (another mission's) had some
                log(entity, rr.Clear(recursive=False), static=True)
        if boxes:
            log("world/obstacles", _boxes(boxes), static=True)
        if spheres:
            log(
                "world/spheres",
                rr.Ellipsoids3D(
                    centers=[s.center for s in spheres],
                    half_sizes=[[s.radius] * 3 for s in spheres],
                    colors=_GREY,
                ),
                static=True,
            )
        lo, hi = np.asarray(world.bounds_lo, dtype=float), np.asarray(world.bounds_hi, dtype=float)
        log(
            "world/bounds",
            rr.Boxes3D(centers=[(lo + hi) / 2], half_sizes=[(hi - lo) / 2], colors=_GREY),
            static=True,
        )
        self._moving = world.moving
        if not world.moving:
            log("world/moving", rr.Clear(recursive=True), static=True)
        self.path = GuidingPath.of(mission.path, 3)
        log("world/path", rr.LineStrips3D([mission.path], colors=_BLUE, radii=0.01), static=True)
        log(
            "world/goal",
            rr.Points3D([mission.goal], colors=_BLUE, radii=mission.goal_tolerance_m),
            static=True,
        )

    def truth(self, time_s: float, position_m: Array) -> None:
        """A ground-truth sample (vehicle time, s; world frame, m)."""
        import rerun as rr

        position_m = np.asarray(position_m, dtype=float)
        with self._lock:
            self._truth.append((time_s, position_m))
            self._last_time_s = time_s
            if time_s - self._trail_point_s >= TRAIL_SPACING_S:
                self._trail.append(position_m)
                self._trail_point_s = time_s
            trail = np.array(self._trail) if time_s - self._trail_logged_s >= TRAIL_EVERY_S else None
            if trail is not None:
                self._trail_logged_s = time_s
        self.recording.set_time(TIMELINE, duration=time_s)
        self.recording.log("vehicle/truth", rr.Points3D([position_m], colors=_GREY, radii=0.06))
        if trail is not None and len(trail) > 1:
            self.recording.log("vehicle/trail", rr.LineStrips3D([trail], colors=_GREY, radii=0.01))
        if trail is not None and self._moving:
            self._log_moving(time_s)

    def _log_moving(self, time_s: float) -> None:
        """The moving obstacles at their mean positions at vehicle time ``time_s``."""
        import rerun as rr

        placed = [o.placed(time_s) for o in self._moving]
        boxes = [o for o in placed if isinstance(o, Box)]
        spheres = [o for o in placed if isinstance(o, Sphere)]
        if boxes:
            self.recording.log("world/moving/boxes", _boxes(boxes))
        if spheres:
            centers, half = [o.center for o in spheres], [[o.radius] * 3 for o in spheres]
            self.recording.log(
                "world/moving/spheres", rr.Ellipsoids3D(centers=centers, half_sizes=half, colors=_ORANGE)
            )

    def state(self, sample: dict[str, Any]) -> None:
        """One telemetry sample of the companion (docs/zenoh.md); a missing or malformed field is
        left out of the view, never an error."""
        time_s = _number(sample.get("time"))
        if time_s is None:
            return
        with self._lock:
            self._last_time_s = time_s
        self.recording.set_time(TIMELINE, duration=time_s)
        position = _vector(sample.get("position_m"))
        if position is not None:
            self._estimate(position, _matrix(sample.get("position_cov_m2")))
            self._series("series/estimate_error_m", self._error(time_s, position))
        self._target(_vector(sample.get("target_m")), sample.get("target_safe") is True)
        self._prediction(sample.get("prediction"))
        self._blocked(sample.get("blocked_m"))
        velocity = _vector(sample.get("velocity_mps"))
        self._series("series/speed_mps", None if velocity is None else float(np.linalg.norm(velocity)))
        self._series("series/cycle_ms", _number(sample.get("cycle_ms")))
        self._series("series/clearance_m", _number(sample.get("clearance_m")))
        wind = _vector(sample.get("wind_enu_mps"))
        if wind is not None:
            for axis, value in zip(("east", "north", "up"), wind):
                self._series(f"series/wind_enu_mps/{axis}", float(value))

    def event(self, event: dict[str, Any]) -> None:
        """A companion event, as a line of text at the vehicle time it names (or the last one)."""
        name = str(event.get("event", "?"))
        fields = ", ".join(
            f"{k}={v}" for k, v in event.items() if k not in ("schema_version", "event", "time")
        )
        level = "WARN" if name in WARNING_EVENTS else "INFO"
        self.text(_number(event.get("vehicle_time_s")), f"{name}: {fields}", level)

    def text(self, time_s: float | None, line: str, level: str = "INFO") -> None:
        """A line on ``events`` at vehicle time ``time_s`` (None: the newest vehicle time the
        view has seen, from the telemetry or the truth; before any, no time: static)."""
        import rerun as rr

        with self._lock:
            time_s = self._last_time_s if time_s is None else time_s
        if time_s is None:
            self.recording.log("events", rr.TextLog(line, level=level), static=True)
            return
        self.recording.set_time(TIMELINE, duration=time_s)
        self.recording.log("events", rr.TextLog(line, level=level))

    def scalar(self, time_s: float, entity: str, value: float | None) -> None:
        """One sample of the time series ``entity`` (under ``series/``) at vehicle time ``time_s``."""
        self.recording.set_time(TIMELINE, duration=time_s)
        self._series(f"series/{entity}", value)

    def close(self) -> None:
        """Write out what is buffered and close the recording's file and viewer stream."""
        try:
            self.recording.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except Exception as exc:  # a viewer that went away: the file sink has what it had
            _log.warning("3-D view: flushing %s: %s", self.recording, exc)
        self.recording.disconnect()

    # ----- the parts of a state sample -------------------------------------------------------
    def _estimate(self, position: Array, cov: Array | None) -> None:
        import rerun as rr

        self.recording.log("vehicle/estimate", rr.Points3D([position], colors=_BLUE, radii=0.05))
        if cov is not None:
            half, quaternion = covariance_ellipsoid(cov)
            self.recording.log(
                "vehicle/estimate/covariance",
                rr.Ellipsoids3D(
                    centers=[position],
                    half_sizes=[half],
                    quaternions=[rr.Quaternion(xyzw=quaternion)],
                    colors=_BLUE,
                ),
            )

    def _target(self, target: Array | None, safe: bool) -> None:
        import rerun as rr

        if target is None:
            self.recording.log("vehicle/target", rr.Clear(recursive=False))
        else:
            self.recording.log(
                "vehicle/target", rr.Points3D([target], colors=_GREEN if safe else _ORANGE, radii=0.07)
            )

    def _prediction(self, prediction: Any) -> None:
        import rerun as rr

        if not isinstance(prediction, dict):
            self.recording.log("vehicle/prediction", rr.Clear(recursive=True))
            return
        mean = _array(prediction.get("mean_m"), (-1, 3))
        cov = _array(prediction.get("cov_m2"), (-1, 3, 3))
        if mean is None or len(mean) == 0:
            return
        self.recording.log("vehicle/prediction/mean", rr.LineStrips3D([mean], colors=_GREEN, radii=0.01))
        if cov is None or len(cov) != len(mean):
            return
        halves, quaternions = zip(*(covariance_ellipsoid(c) for c in cov))
        self.recording.log(
            "vehicle/prediction/tube",
            rr.Ellipsoids3D(
                centers=mean,
                half_sizes=halves,
                quaternions=[rr.Quaternion(xyzw=q) for q in quaternions],
                colors=(*_GREEN, 60),
            ),
        )

    def _blocked(self, blocked: Any) -> None:
        import rerun as rr

        intervals = _array(blocked, (-1, 2))
        if intervals is None or self.path is None:
            return
        path = self.path
        strips = [path.section(max(a, 0.0), min(b, path.length)) for a, b in intervals]
        self.recording.log("world/path/blocked", rr.LineStrips3D(strips, colors=_RED, radii=0.03))

    def _series(self, entity: str, value: float | None) -> None:
        import rerun as rr

        if value is not None and np.isfinite(value):
            self.recording.log(entity, rr.Scalars(value))

    def _error(self, time_s: float, position: Array) -> float | None:
        """Distance from the estimate to the truth sample nearest in time, if one is close enough."""
        with self._lock:
            if not self._truth:
                return None
            t, truth = min(self._truth, key=lambda sample: abs(sample[0] - time_s))
        return float(np.linalg.norm(position - truth)) if abs(t - time_s) <= TRUTH_MATCH_S else None


def _spawn_viewer(recording: "rr.RecordingStream") -> bool:
    """Start a Rerun viewer for ``recording``: the ``rerun`` beside this interpreter (the wheel's,
    in a virtual environment whose ``bin`` is not on PATH) or on PATH. A viewer that cannot start
    (no display on Linux, none installed) is said once and the flight goes on, recorded if asked."""
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        _log.warning(
            "3-D view: no display (DISPLAY, WAYLAND_DISPLAY unset): no live viewer; the recording goes on"
        )
        return False
    here = Path(sys.executable).parent
    if (here / "rerun").exists() and str(here) not in os.environ.get("PATH", "").split(os.pathsep):
        os.environ["PATH"] = f"{here}{os.pathsep}{os.environ.get('PATH', '')}"
    try:
        recording.spawn(connect=False)
    except Exception as exc:  # the view is for a person watching: never the flight's end
        _log.warning("3-D view: no live viewer (%s: %s); the recording goes on", type(exc).__name__, exc)
        return False
    return True


def _boxes(boxes: list[Box]) -> Any:
    import rerun as rr
    from scipy.spatial.transform import Rotation

    quaternions = [
        rr.Quaternion(
            xyzw=[0.0, 0.0, 0.0, 1.0] if b.rotation is None else Rotation.from_matrix(b.rotation).as_quat()
        )
        for b in boxes
    ]
    return rr.Boxes3D(
        centers=[(b.lo + b.hi) / 2 for b in boxes],
        half_sizes=[(b.hi - b.lo) / 2 for b in boxes],
        quaternions=quaternions,
        colors=(200, 200, 200, 160),
        fill_mode="solid",
    )


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _array(value: Any, shape: tuple[int, ...]) -> Array | None:
    """``value`` as a finite float array of ``shape`` (-1: any length), or None."""
    try:
        array = np.asarray(value, dtype=float).reshape(shape)
    except (TypeError, ValueError):
        return None
    return array if np.all(np.isfinite(array)) else None


def _vector(value: Any) -> Array | None:
    return _array(value, (3,))


def _matrix(value: Any) -> Array | None:
    return _array(value, (3, 3))
