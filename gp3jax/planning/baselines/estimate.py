"""Cylinder estimates of the objects from the merged point cloud, the object model of the TAMP baselines.

[5] and ROTS [6] assume every object is a cylinder whose position and size they know. GP3's paper (VI-B) runs them
on estimates from the lateral views instead; this module makes those estimates: per object slot, a top-view centre
and radius (world frame, metres) from the object's cloud points.

The camera sees each object's front and (from above the shelf) part of its top, so the points' centroid lies in
front of the true centre. The centre is an algebraic (Kasa) circle fit of the points' top-view coordinates, kept
when it is consistent with the points' spread and otherwise replaced by the centroid pushed back by half the
radius, away from the front camera; the radius is the points' 95th-percentile distance from that centre (for a
box, about its half-diagonal: the enclosing cylinder the baselines reason with).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from gp3jax.perception import pointcloud, sensing
from gp3jax.types import Cloud, ShelfSpec

MIN_POINTS = 8
"""An object slot with fewer cloud points is treated as not seen."""
MIN_RADIUS = 0.01  # m


@dataclass(frozen=True)
class Cylinders:
    """Estimated objects, one row per object slot: centre [S, 2] (world top view, m), radius [S] (m), seen [S]
    bool (enough points to estimate), points [S] int (cloud points per slot)."""

    centre: np.ndarray
    radius: np.ndarray
    seen: np.ndarray
    points: np.ndarray

    @property
    def num_slots(self) -> int:
        return len(self.radius)


def cloud_to_world(cloud: Cloud, shelf: ShelfSpec, viewpoints: sensing.Viewpoints) -> np.ndarray:
    """The cloud's points [M, 3] in the world frame (clouds are in the front-view camera frame)."""
    pos, quat = viewpoints.poses(shelf)
    front = np.r_[pos[viewpoints.front_index], quat[viewpoints.front_index]].astype(np.float32)
    to_world = pointcloud.relative_transform(jnp.asarray(front), jnp.asarray([0.0, 0, 0, 1, 0, 0, 0], jnp.float32))
    return np.asarray(pointcloud.transform(jnp.asarray(cloud.xyz, jnp.float32), to_world))


def fit_circle(xy: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Least-squares (Kasa) circle through points [P, 2]: (centre [2], radius), or None when degenerate."""
    if len(xy) < 3:
        return None
    a = np.c_[2 * xy, np.ones(len(xy))]
    b = (xy ** 2).sum(1)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
    if not np.isfinite(r2) or r2 <= 0:
        return None
    return sol[:2], float(np.sqrt(r2))


def estimate_one(xy: np.ndarray, eye_xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre [2] and radius of one object from its top-view points [P, 2]; eye_xy: the front camera [2]."""
    centroid = xy.mean(0)
    spread = xy - centroid
    # Half the widest extent along the principal axes: about the radius for a cylinder.
    _, _, axes = np.linalg.svd(spread, full_matrices=False)
    proj = spread @ axes.T
    half = 0.5 * float((proj.max(0) - proj.min(0)).max())
    away = centroid - eye_xy
    away /= max(np.linalg.norm(away), 1e-9)
    centre = centroid + 0.5 * half * away
    fit = fit_circle(xy)
    if fit is not None:
        c, r = fit
        if 0.7 * half <= r <= 1.6 * half + 0.005 and np.linalg.norm(c - centroid) <= r and (c - centroid) @ away >= 0:
            centre = c
    radius = float(np.percentile(np.linalg.norm(xy - centre, axis=1), 95))
    return centre, max(radius, MIN_RADIUS)


def estimate_cylinders(cloud: Cloud, shelf: ShelfSpec, viewpoints: sensing.Viewpoints, num_slots: int,
                       removed: np.ndarray | None = None, min_points: int = MIN_POINTS) -> Cylinders:
    """Cylinder estimates [num_slots] of every object slot with at least `min_points` valid cloud points and not
    marked in `removed` [<= num_slots] bool."""
    xyz = cloud_to_world(cloud, shelf, viewpoints)
    obj = np.asarray(cloud.obj)
    valid = np.asarray(cloud.valid) & (obj >= 0) & (obj < num_slots)
    counts = np.bincount(obj[valid], minlength=num_slots)[:num_slots]
    seen = counts >= min_points
    if removed is not None:
        rem = np.zeros(num_slots, bool)
        rem[: len(removed)] = np.asarray(removed, bool)
        seen &= ~rem
    eye = viewpoints.poses(shelf)[0][viewpoints.front_index, :2]
    centre = np.zeros((num_slots, 2))
    radius = np.zeros(num_slots)
    for k in np.flatnonzero(seen):
        centre[k], radius[k] = estimate_one(xyz[valid & (obj == k), :2].astype(np.float64), eye)
    return Cylinders(centre=centre, radius=radius, seen=seen, points=counts)
