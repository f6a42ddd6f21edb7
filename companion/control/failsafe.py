"""The camera-loss failsafe as a controller: hold, back off to a clear column, descend, idle.

The daemon switches to it when the overhead camera has been silent for ``camera_timeout_s`` of
vehicle time (docs/faults.md) and calls ``step(x_hat, P, time_s)`` every cycle, as it calls
``LqgObstacleController.step`` while the camera works. Every target is picked by the mission
controller's LQG-Obstacle selector with the EKF's growing P, so the vehicle slows or stops
(keeping its last safe target) rather than risk an obstacle:

1. hold: fly the path flown so far, ending where the camera was lost (the vehicle stops there);
2. after ``descend_after_s`` more: along the guiding path to the point, at most ``column_reach_m``
   either way from where the vehicle is then (back along the flown path, or on if it overshot its
   hold), whose column down to the floor clears the grown obstacles the most (every clearance from
   ``column_wide_m`` up counted the same, the nearest of those first; none in reach: the nearest
   behind that clears them by ``column_margin_m``), then down to the floor, the target at most
   ``descent_lookahead_m`` past the estimate's progress (on along the descent when none is safe);
3. on the floor (the altimeter sees it): motors idle, as a land detector does, and a disarm
   request every ``disarm_retry_s`` until the daemon's disarm is accepted.

Free of I/O: the step says what the daemon must do (publish the descent, send a disarm). Like the
mission controller's, its ``step`` never raises on a numerical failure: it holds its last safe
target with the last good model (``LqgObstacleController.hold``) and says why in ``fault``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from companion.control.controller import (
    NUMERICAL_ERRORS,
    LqgObstacleController,
    check_estimate,
    describe_fault,
)
from companion.lqg import Selection
from companion.lqg.path import GuidingPath
from companion.models import quadrotor as quad

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FailsafeConfig:
    """When to descend and how; the first two come from the daemon's ``CompanionConfig``."""

    descend_after_s: float  # vehicle time holding before the descent begins
    descent_lookahead_m: float  # the descent's target at most this far past the estimate's progress
    column_margin_m: float = 0.2  # least clearance of a descent column from the grown obstacles
    # Dead reckoning drifts (its velocity comes from the drag and the held external force, whose
    # error reads as a velocity): so within this reach of the vehicle, either way along the path,
    # the descent takes the column that clears the obstacles the most, each clearance up to
    # column_wide_m worth the way there
    column_reach_m: float = 1.0
    column_wide_m: float = 0.7
    search_step_m: float = 0.05  # spacing of the points tried along the flown path and down a column
    floor_altitude_m: float = 0.05  # below this altitude ...
    floor_speed_mps: float = 0.2  # ... and this vertical speed, the vehicle is on the floor
    disarm_retry_s: float = 0.3  # vehicle time between disarm requests on the floor

    def settled(self, P: Array) -> bool:
        """The estimate's altitude and climb are known well enough to judge the floor by: their
        standard deviations below half the land detector's thresholds (right after the first fix
        the estimate is as uncertain as the filter's prior, and one seed's noise may put a landed
        vehicle above the floor)."""
        z, vz = quad.P.start + 2, quad.V.start + 2
        return bool(
            np.sqrt(P[z, z]) < 0.5 * self.floor_altitude_m and np.sqrt(P[vz, vz]) < 0.5 * self.floor_speed_mps
        )

    def on_floor(self, x_hat: Array) -> bool:
        """The land detector: below ``floor_altitude_m`` and nearly still vertically (the
        altimeter sees the floor)."""
        altitude_m, climb_mps = float(x_hat[quad.P][2]), float(x_hat[quad.V][2])
        return altitude_m < self.floor_altitude_m and abs(climb_mps) < self.floor_speed_mps


@dataclass(frozen=True)
class FailsafeStep:
    """The outcome of one failsafe cycle: u = [w* (FLU, rad/s), phi* (N)] and what to do."""

    u: Array
    target: Array | None  # None on the floor (motors idle)
    descending: bool
    on_floor: bool
    descent_from_m: Array | None = None  # set on the cycle the descent begins: the top of its column
    disarm: bool = False  # on the floor and a disarm request is due
    fault: str | None = None  # why this cycle failed and is a hold (describe_fault); None: a normal cycle


@dataclass(frozen=True)
class DescentColumns:
    """Where a camera-loss descent may go down: the arc lengths (m) along the guiding path of the
    points whose column clears the grown obstacles by ``column_margin_m``, and by how much (m)."""

    arc_m: Array
    clearance_m: Array

    def choose(self, s_m: float, config: FailsafeConfig) -> float:
        """The arc length of the descent's column for a vehicle at ``s_m`` along the path: within
        ``column_reach_m`` of it, either way, the clearest (clearances from ``column_wide_m`` up
        alike, the nearest among equals), else the nearest behind it, else the path's start."""
        away = np.abs(self.arc_m - s_m)
        in_reach = away <= config.column_reach_m + 1e-9
        if in_reach.any():
            worth = np.minimum(self.clearance_m, config.column_wide_m)
            best = in_reach & (worth >= worth[in_reach].max() - 1e-9)
            return float(self.arc_m[best][np.argmin(away[best])])  # the nearest of the clearest
        behind = self.arc_m[self.arc_m <= s_m + 1e-9]
        return float(behind[-1]) if behind.size else 0.0


@dataclass(frozen=True)
class _Hold:
    """When and where the camera was lost, and the path flown until then."""

    since_s: float
    progress_m: float  # arc length of the guiding path's point nearest the hold position
    flown: Array  # the guiding path from its start to progress_m


class CameraLossFailsafe:
    """Lands the vehicle safely without the camera, flying the mission ``controller`` was flying.

    The first ``step`` latches where the camera was lost (its estimate); build a new failsafe
    for every camera loss.
    """

    def __init__(
        self,
        controller: LqgObstacleController,
        config: FailsafeConfig,
        columns: DescentColumns | None = None,
    ) -> None:
        self.controller = controller
        self.config = config
        # the guiding path's points above a clear column: :func:`clear_columns`, computed here
        # unless given (the daemon computes them when it accepts the mission)
        self.columns = clear_columns(controller, config) if columns is None else columns
        self._hold: _Hold | None = None
        self._descent: Array | None = None  # the descent's polyline, once it has begun
        self._descent_guide: GuidingPath | None = None  # the same, to project onto (built once)
        self._descent_began: Array | None = None  # the top of its column, until a step has reported it
        self._last_safe: Array | None = None  # the last safe target picked
        self._disarm_requested_s = -np.inf

    def step(self, x_hat: Array, P: Array, time_s: float) -> FailsafeStep:
        """One cycle for the estimate (x_hat, P) taken at vehicle time ``time_s``; on a numerical
        failure a hold of the last safe target (``fault`` set), never an exception."""
        try:
            step = self._step(x_hat, P, time_s)
        except NUMERICAL_ERRORS as exc:
            hold = self.controller.hold(x_hat, time_s, describe_fault(exc), target=self._last_safe)
            descending = self._descent is not None
            step = FailsafeStep(hold.u, hold.target, descending, on_floor=False, fault=hold.fault)
        began, self._descent_began = self._descent_began, None
        return step if began is None else replace(step, descent_from_m=began)

    def _step(self, x_hat: Array, P: Array, time_s: float) -> FailsafeStep:
        """The cycle itself; raises on a numerical failure (see ``step``)."""
        check_estimate(x_hat, P)
        if self._hold is None:
            self._hold = self._latch(x_hat, time_s)
        hold = self._hold
        if self._descent is None and time_s - hold.since_s > self.config.descend_after_s:
            self._descent = self._descent_path(self._progress_near(x_hat[quad.P], hold.progress_m))
            self._descent_guide = GuidingPath.of(self._descent, 3)
            self._descent_began = self._descent[-2]
        descending = self._descent is not None
        if descending and self.config.on_floor(x_hat):
            return FailsafeStep(
                u=np.zeros(quad.N_INPUT),
                target=None,
                descending=True,
                on_floor=True,
                disarm=self._disarm_due(time_s),
            )
        if descending:
            target = self._descent_target(x_hat, P, time_s)
        else:
            target = self._target(x_hat, P, time_s, hold.flown, None)
        return FailsafeStep(
            u=self.controller.control_toward(x_hat, target),
            target=target,
            descending=descending,
            on_floor=False,
        )

    def _latch(self, x_hat: Array, time_s: float) -> _Hold:
        progress_m = self.controller.progress_m(x_hat[quad.P])
        return _Hold(float(time_s), progress_m, self.controller.path_section(0.0, progress_m))

    def _target(
        self,
        x_hat: Array,
        P: Array,
        time_s: float,
        vertices: Array,
        lookahead_m: float | None,
        sel: Selection | None = None,
    ) -> Array:
        """The furthest safe target along ``vertices`` (at most ``lookahead_m`` past the estimate's
        progress; ``sel`` if already selected), else the last safe one, else where the estimate is."""
        sel = sel or self.controller.select_along(x_hat, P, time_s, vertices, lookahead_m)
        if sel.safe:
            self._last_safe = np.asarray(sel.target, dtype=float)
        elif self._last_safe is None:
            self._last_safe = x_hat[quad.P].copy()
        return self._last_safe

    def _descent_target(self, x_hat: Array, P: Array, time_s: float) -> Array:
        """The descent's target: the furthest safe one along the descent (``_target``); when none
        is safe, on along the descent all the same, at most ``descent_lookahead_m`` past the
        estimate's progress. The column was cleared of the grown obstacles when the mission was
        accepted, and the way to it is the mission's guiding path; a dead-reckoned P only grows, so
        a hold would last for ever, drifting as the estimate does (a hold off the column hovered
        until it drifted into a wall, 40 s later), and it is no safer than going on down."""
        lookahead_m = self.config.descent_lookahead_m
        sel = self.controller.select_along(x_hat, P, time_s, self._descent, lookahead_m)
        if sel.safe:
            return self._target(x_hat, P, time_s, self._descent, lookahead_m, sel)
        descent = self._descent_guide
        progress_m = descent.project(x_hat[quad.P])
        self._last_safe = descent.point_at(min(progress_m + lookahead_m, descent.length))
        return self._last_safe

    def _progress_near(self, position: Array, s_hold_m: float) -> float:
        """The arc length of the path's point nearest ``position`` within twice the column's reach
        of the hold (a vehicle that overshot its hold is nearer a column ahead; never a leg of the
        path beyond a wall)."""
        reach_m = 2.0 * self.config.column_reach_m
        lo_m = max(s_hold_m - reach_m, 0.0)
        near = GuidingPath.of(self.controller.path_section(lo_m, s_hold_m + reach_m), 3)
        return lo_m + near.project(position)

    def _descent_path(self, s_m: float) -> Array:
        """From the vehicle's point ``s_m`` of the path along it to its column
        (``DescentColumns.choose``), then down (a look-up in the precomputed ``columns``: no
        geometry in the control cycle)."""
        controller = self.controller
        s_clear = self.columns.choose(s_m, self.config)
        top = controller.path_point(s_clear)
        return np.vstack([controller.path_section(s_m, s_clear), [top[0], top[1], 0.0]])

    def _disarm_due(self, time_s: float) -> bool:
        """A disarm request now, at most one every ``disarm_retry_s``."""
        if time_s - self._disarm_requested_s <= self.config.disarm_retry_s:
            return False
        self._disarm_requested_s = time_s
        return True


def clear_columns(controller: LqgObstacleController, config: FailsafeConfig) -> DescentColumns:
    """The points, every ``search_step_m`` along the mission's guiding path, whose column, sampled
    every ``search_step_m`` down to the robot's radius above the floor, clears the grown obstacles
    by ``column_margin_m``, and each one's clearance: where a camera-loss descent may go down.
    One vectorized distance query over every column of the path (a few ms; the daemon computes it
    when it accepts the mission, not in the control cycle)."""
    steps = np.arange(0.0, controller.path_length_m + 1e-9, config.search_step_m)
    if not len(controller.obstacles):
        return DescentColumns(steps, np.full(steps.size, np.inf))
    tops = np.array([controller.path_point(s) for s in steps])
    floor_m = controller.robot_radius_m
    columns, points = [], []
    for k, (x, y, z) in enumerate(tops):
        heights = np.arange(z, -1e-9, -config.search_step_m)
        heights = heights[heights > floor_m]
        columns.append(np.full(heights.size, k))
        points.append(np.column_stack([np.full(heights.size, x), np.full(heights.size, y), heights]))
    column = np.concatenate(columns)
    clearance = np.full(steps.size, np.inf)
    np.minimum.at(clearance, column, controller.obstacles.signed_distance(np.vstack(points)))
    clear = clearance > config.column_margin_m
    return DescentColumns(steps[clear], clearance[clear])
