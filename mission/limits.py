"""The mission format's limits: a mission over a size limit is rejected before it is looked at
further, and every number a mission brings is bounded (docs/missions.md). The checks
(:mod:`mission.schema`, :mod:`mission.world_checks`, :mod:`mission.json_checks`) read them here;
``mission.schema.MAX_*`` are the same names."""

from __future__ import annotations

# Size limits: a mission over any of them is rejected before it is looked at further.
MAX_PAYLOAD_BYTES = 1_000_000
MAX_WAYPOINTS = 1_000
MAX_OBSTACLES = 256
MAX_NAME_CHARS = 100
MAX_LISTED_PROBLEMS = 50  # further problems are summarized in one line
# Value limits: every number a mission brings is bounded, so none can make the controller's model
# unsolvable in flight (a noise scale of 1e6, a lab a light-year wide).
MAX_COORDINATE_M = 1_000.0  # |x|, |y|, |z| of the lab's bounds and of every obstacle
MAX_PATH_LENGTH_M = 10_000.0
MAX_NOISE_SCALE = 10.0  # the paper flies up to 5x
MAX_ROBOT_RADIUS_M = 5.0
MAX_GOAL_TOLERANCE_M = 10.0
MIN_P_BAR = 1e-6
MAX_TRAJECTORY_KNOTS = 1_000  # of one moving obstacle
MAX_TRAJECTORY_TIME_S = 1e6  # a knot's time, s of vehicle time
MAX_POSITION_STD_M = 10.0
