"""True collision detection of the robot's encapsulating sphere against a world, with python-fcl.

The world's obstacles are workspace geometry (:class:`mission.world.World`, not inflated); the
robot is ``fcl.Sphere(world.robot_radius_m)`` at the true position p (paper frame, m). Boxes become
``fcl.Box`` with their rotation and centre, spheres ``fcl.Sphere``; all obstacles sit in one
broadphase manager (dynamic AABB tree), queried once per physics sub-step. A moving obstacle
(:attr:`World.moving`) is its own fcl object, moved before each query to where it truly is: its
trajectory's mean position at the sub-step's time plus one offset per flight, drawn from its
position covariance (seeded), so that the companion's uncertainty about it is real.
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np

from companion.geometry import Box, Obstacle, Sphere
from mission.world import World

Array = np.ndarray


@dataclass(frozen=True)
class Contact:
    """One query: whether the sphere touches an obstacle and its clearance (m).

    ``clearance_m`` is the distance from the robot's surface to the nearest obstacle surface
    (centre distance minus robot radius): positive when free, negative (penetration depth) in
    contact, ``inf`` in an empty world.
    """

    in_collision: bool
    clearance_m: float


def fcl_object(obstacle: Obstacle) -> fcl.CollisionObject:
    """The fcl object of a 3-D workspace obstacle (box with rotation, or sphere)."""
    if obstacle.dim != 3:
        raise ValueError(
            f"the simulator needs 3-D obstacles, got a {obstacle.dim}-D {type(obstacle).__name__}"
        )
    if isinstance(obstacle, Box):
        size = obstacle.hi - obstacle.lo
        return fcl.CollisionObject(fcl.Box(*size), fcl.Transform(obstacle.R, obstacle.center))
    if isinstance(obstacle, Sphere):
        return fcl.CollisionObject(fcl.Sphere(obstacle.radius), fcl.Transform(obstacle.center))
    raise TypeError(f"unsupported obstacle {type(obstacle).__name__}")


class CollisionWorld:
    """The world's obstacles in an fcl broadphase manager, and its moving ones, queried with the
    robot's sphere. ``seed`` draws the moving obstacles' true offsets from their trajectories."""

    def __init__(self, world: World, seed: np.random.SeedSequence | int | None = 0) -> None:
        self.robot_radius_m = world.robot_radius_m
        self._objects = [fcl_object(o) for o in world.obstacles]
        self._manager = fcl.DynamicAABBTreeCollisionManager()
        if self._objects:
            self._manager.registerObjects(self._objects)
            self._manager.setup()
        self._robot = fcl.CollisionObject(fcl.Sphere(world.robot_radius_m), fcl.Transform())
        rng = np.random.default_rng(seed)
        self.moving = world.moving
        self.offsets_m = [rng.multivariate_normal(np.zeros(o.dim), o.cov_m2[0]) for o in world.moving]
        self._moving_objects = [fcl_object(o.shape) for o in world.moving]

    def __len__(self) -> int:
        return len(self._objects) + len(self._moving_objects)

    def moving_centres_m(self, time_s: float) -> Array:
        """Where the moving obstacles' centres truly are at ``time_s`` (n, 3; paper frame, m)."""
        if not self.moving:
            return np.zeros((0, 3))
        return np.array([o.at([time_s])[0][0] + e for o, e in zip(self.moving, self.offsets_m)])

    def query(self, position_enu_m: Array, time_s: float = 0.0) -> Contact:
        """Contact of the robot's sphere centred at ``position_enu_m`` (paper frame) at ``time_s``
        (s since boot: where the moving obstacles are)."""
        if not len(self):
            return Contact(False, float("inf"))
        self._robot.setTranslation(np.asarray(position_enu_m, dtype=float))
        hit, clearance = False, float("inf")
        if self._objects:
            collision = fcl.CollisionData()
            self._manager.collide(self._robot, collision, fcl.defaultCollisionCallback)
            distance = fcl.DistanceData()
            distance.request.enable_signed_distance = True
            self._manager.distance(self._robot, distance, fcl.defaultDistanceCallback)
            hit, clearance = bool(collision.result.is_collision), float(distance.result.min_distance)
        for obj, centre in zip(self._moving_objects, self.moving_centres_m(time_s)):
            obj.setTranslation(centre)
            contact = self._contact_with(obj)
            hit, clearance = hit or contact.in_collision, min(clearance, contact.clearance_m)
        return Contact(hit, clearance)

    def _contact_with(self, obj: fcl.CollisionObject) -> Contact:
        """The robot's contact with one object: its distance when apart, minus the deepest
        penetration when in contact (fcl's signed distance can loop forever on a sphere deep inside
        a box, so contact is asked for first)."""
        result = fcl.CollisionResult()
        if fcl.collide(self._robot, obj, fcl.CollisionRequest(enable_contact=True), result):
            return Contact(True, -max((c.penetration_depth for c in result.contacts), default=0.0))
        return Contact(
            False, float(fcl.distance(self._robot, obj, fcl.DistanceRequest(), fcl.DistanceResult()))
        )


def surface_gaps(positions_m: Array, radii_m: Array) -> Array:
    """The surface-to-surface distance of every pair i < j of spheres of ``radii_m`` (N,) centred at
    ``positions_m`` (..., N, 3): (..., N (N - 1) / 2), negative where two overlap."""
    P = np.asarray(positions_m, dtype=float)
    i, j = np.triu_indices(P.shape[-2], k=1)
    return np.linalg.norm(P[..., i, :] - P[..., j, :], axis=-1) - (radii_m[i] + radii_m[j])


class VehicleContacts:
    """True contacts between the vehicles of a fleet: each vehicle's sphere (its robot radius) at
    its true position, pairs near enough to touch decided by fcl, counted on entering contact, and
    the smallest surface-to-surface separation seen (m; negative: the spheres overlapped)."""

    def __init__(self, radii_m: list[float]) -> None:
        self.radii_m = np.asarray(radii_m, dtype=float)
        self._spheres = [fcl.CollisionObject(fcl.Sphere(r), fcl.Transform()) for r in self.radii_m]
        self._touching: set[tuple[int, int]] = set()
        self.collisions = 0
        self.events: list[dict[str, object]] = []
        self.min_separation_m = float("inf")

    def separation_m(self, positions_m: Array) -> float:
        """The smallest surface-to-surface distance between two vehicles at ``positions_m`` (N, 3)
        (inf for one vehicle)."""
        return float(surface_gaps(positions_m, self.radii_m).min(initial=np.inf))

    def check(self, time_s: float, positions_m: Array) -> list[tuple[int, int]]:
        """The pairs (i, j), i < j, 0-based, that came into contact at ``time_s``."""
        P = np.asarray(positions_m, dtype=float)
        gap = surface_gaps(P, self.radii_m)
        self.min_separation_m = min(self.min_separation_m, self.separation_m(P))
        i, j = np.triu_indices(len(P), k=1)
        touching = set()
        for a, b in zip(i[gap < 0.01], j[gap < 0.01]):  # fcl decides the near ones
            self._spheres[a].setTranslation(P[a])
            self._spheres[b].setTranslation(P[b])
            if fcl.collide(self._spheres[a], self._spheres[b], fcl.CollisionRequest(), fcl.CollisionResult()):
                touching.add((int(a), int(b)))
        entered = sorted(touching - self._touching)
        self._touching = touching
        for a, b in entered:
            self.collisions += 1
            self.events.append({"time_s": time_s, "vehicles": [a + 1, b + 1]})
        return entered
