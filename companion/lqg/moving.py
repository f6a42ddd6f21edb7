"""Obstacles on trajectories with uncertain positions, as the selection sees them: sampled at the
prediction's grid times, each with the relative Gaussian of robot and obstacle (S(t) + Sigma_j(t))."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Union

import numpy as np
from numpy.typing import NDArray

from companion.geometry import MovingObstacle, MovingSpheres, ObstacleUnion, Sphere, interpolated

Array = NDArray[np.float64]
Moving = Union[MovingObstacle, MovingSpheres]  # obstacles on trajectories, one or stacked


@dataclass(frozen=True)
class MovingSet:
    """Moving obstacles sampled at the prediction's T grid times: each sphere's mean centre
    m_j(t) (T, ns, c), each box's face offsets b_i + n_i . m_j(t) (T, nb, 2c) (its normals do not
    turn), and every obstacle's position covariance Sigma_j(t). The chance constraint tests the
    relative Gaussian of the robot and the obstacle, N(mean - m_j(t), S(t) + Sigma_j(t)), with the
    static obstacles' formulas: a sphere inflated by kappa sqrt(lambda_max(S + Sigma_j)), a face by
    kappa sqrt(n^T (S + Sigma_j) n)."""

    sphere_center: Array  # (T, ns, c)
    sphere_radius: Array  # (ns,)
    sphere_cov: Array  # (T, ns, c, c)
    box_normals: Array  # (nb, 2c, c)
    box_offsets: Array  # (T, nb, 2c)
    box_cov: Array  # (T, nb, c, c)

    @classmethod
    def of(cls, obs: tuple[Moving, ...], times_s: Array, dim: int) -> "MovingSet":
        """``obs`` at ``times_s`` (T,), on the clock of their knots (checked by ``select_target``:
        :func:`validated_moving`)."""
        spheres = [o for o in obs if isinstance(o, MovingObstacle) and isinstance(o.shape, Sphere)]
        moving_boxes = [o for o in obs if isinstance(o, MovingObstacle) and not isinstance(o.shape, Sphere)]
        T = len(times_s)
        centers: list[Array] = []
        covs: list[Array] = []
        radii: list[Array] = []
        if spheres:
            m_s, S_s = _sampled(spheres, times_s, dim)
            centers.append(m_s + np.array([o.shape.center for o in spheres])[None])
            covs.append(S_s)
            radii.append(np.array([o.shape.radius for o in spheres]))
        for group in (o for o in obs if isinstance(o, MovingSpheres)):
            m, S = group.at(times_s)  # (n, T, ...)
            centers.append(m.transpose(1, 0, 2))
            covs.append(S.transpose(1, 0, 2, 3))
            radii.append(group.radius_m)
        if moving_boxes:  # (a fleet's neighbours are all spheres: no union to pack)
            m_b, S_b = _sampled(moving_boxes, times_s, dim)
            boxes = ObstacleUnion.of([o.shape for o in moving_boxes], dim)
            normals = boxes.box_normals
            offsets = boxes.box_offsets[None] + np.einsum("bfc,tbc->tbf", normals, m_b)
        else:
            normals, offsets = np.zeros((0, 2 * dim, dim)), np.zeros((T, 0, 2 * dim))
            S_b = np.zeros((T, 0, dim, dim))
        return cls(
            sphere_center=_joined(centers, 1, (T, 0, dim)),
            sphere_radius=_joined(radii, 0, (0,)),
            sphere_cov=_joined(covs, 1, (T, 0, dim, dim)),
            box_normals=normals,
            box_offsets=offsets,
            box_cov=S_b,
        )

    def chance(self, S: Array, k: float) -> tuple[Array, Array]:
        """The inflated sphere radii (T, ns) and box face offsets (T, nb, 2c) for the robot's S(t)."""
        radius = self.sphere_radius[None]
        if self.sphere_radius.size:
            from companion.lqg import spheres  # compiled: loaded at the first sphere

            radius = spheres.inflated_radii(self.sphere_radius, S, self.sphere_cov, k)  # (T, ns)
        return radius, self.box_margin(S, k)

    def box_margin(self, S: Array, k: float) -> Array:
        """The boxes' inflated face offsets (T, nb, 2c) for the robot's S(t):
        b_i + n_i . m_j(t) + kappa sqrt(n_i^T (S + Sigma_j) n_i)."""
        if not len(self.box_normals):
            return self.box_offsets
        Nrm = self.box_normals
        face_var = np.einsum("bfc,tbcd,bfd->tbf", Nrm, S[:, None] + self.box_cov, Nrm)
        return self.box_offsets + k * np.sqrt(np.maximum(face_var, 0.0))


def validated_moving(moving: Iterable[Moving], dim: int) -> tuple[Moving, ...]:
    obs = tuple(moving)
    for i, o in enumerate(obs):
        if not isinstance(o, (MovingObstacle, MovingSpheres)) or o.dim != dim:
            kinds = "MovingObstacle or MovingSpheres"
            raise ValueError(f"moving[{i}] must be a {dim}-D {kinds}, got {o!r:.80}")
    return obs


def _joined(parts: list[Array], axis: int, empty: tuple[int, ...]) -> Array:
    """``parts`` concatenated along ``axis``, without a copy when there is one; zeros of shape
    ``empty`` when there are none."""
    if not parts:
        return np.zeros(empty)
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=axis)


def _sampled(moving: list[MovingObstacle], times_s: Array, dim: int) -> tuple[Array, Array]:
    """The mean translations (T, n, c) and covariances (T, n, c, c) of ``moving`` at ``times_s``,
    those with as many knots as each other interpolated together (a fleet's neighbours)."""
    T = len(times_s)
    means, covs = np.empty((T, len(moving), dim)), np.empty((T, len(moving), dim, dim))
    groups: dict[int, list[int]] = {}
    for i, o in enumerate(moving):
        groups.setdefault(len(o.times_s), []).append(i)
    for idx in groups.values():
        knots = np.stack([moving[i].times_s for i in idx])
        mean = np.stack([moving[i].translation_m for i in idx])
        cov = np.stack([moving[i].cov_m2 for i in idx])
        m, S = interpolated(knots, mean, cov, times_s)  # (g, T, ...)
        means[:, idx], covs[:, idx] = m.transpose(1, 0, 2), S.transpose(1, 0, 2, 3)
    return means, covs
