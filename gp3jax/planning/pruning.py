"""Which ψ pair states a node can skip: objects nowhere near an approach's corridor (an optional approximation).

ψ(P_{j,i}^{X_{q_k}}) asks whether object i is in the way of grasping j from viewpoint k. The gripper sweeps a
corridor from the viewpoint to j (`geometry.approach_corridor`): at most the full opening plus a finger on each
side wide, reaching a fingertip's overshoot past j. An object none of whose points lies within that corridor,
widened by a margin, cannot be touched by the gripper, so the pair needs no network: it scores 1. What this
changes against scoring every pair is measured, not assumed (`benchmarks/plan_check.py --prune`): ψ may have
learned that a near-miss pushes a neighbour, and a cloud sees only the camera side of each object.

All in the top view of the world frame: the merged cloud (front-view camera frame) is mapped to the world by the
front camera's pose. Pure JAX, vmap-able over clouds.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.perception.pointcloud import quat_to_mat
from gp3jax.types import Cloud
from gp3jax.world.geometry import ROBOTIQ_2F85, GripperSpec

DEFAULT_MARGIN = 0.03
"""Metres added to the corridor's half-width and reach: the visible points of an object lie up to its radius from
its centre, and ψ's labels count a neighbour that j itself pushes."""


def corridor_reach(gripper: GripperSpec = ROBOTIQ_2F85, margin: float = DEFAULT_MARGIN) -> tuple[float, float]:
    """(half-width, overshoot) in metres of the widest corridor an approach can sweep, widened by `margin`."""
    if not margin >= 0:
        raise ValueError(f"the corridor margin must be >= 0 metres, got {margin}")
    return gripper.opening / 2 + gripper.finger + margin, gripper.overshoot + margin


def top_view(cloud: Cloud, front_pose: jax.Array) -> jax.Array:
    """xy [M, 2]: the cloud's points (front-view frame) in the world's top view, metres.
    front_pose: [7] the front camera's camera-to-world pose (position, quaternion w x y z)."""
    return (cloud.xyz @ quat_to_mat(front_pose[3:]).T + front_pose[:3])[:, :2]


def _approach_lines(cloud: Cloud, front_pose: jax.Array, num_slots: int) -> tuple[jax.Array, jax.Array, jax.Array,
                                                                                   Callable]:
    """(member [S, M], count [S], centre [S, 2], lines): each slot's valid points, their number and top-view
    centroid (metres), and lines(v) -> (d [S, 2], along [S, M], across [S, M]): the unit direction from
    viewpoint v ([2]) to each slot's centroid, and every point's distance along and signed offset across it."""
    xy = top_view(cloud, front_pose)  # [M, 2]
    member = (cloud.obj[None, :] == jnp.arange(num_slots)[:, None]) & cloud.valid[None, :]
    count = member.sum(-1)
    centre = (member[..., None] * xy[None]).sum(1) / jnp.maximum(count, 1)[:, None]

    def lines(v: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        d = centre - v
        d = d / jnp.maximum(jnp.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
        rel = xy[None] - v  # [1, M, 2]
        return d, (rel * d[:, None]).sum(-1), rel[..., 1] * d[:, None, 0] - rel[..., 0] * d[:, None, 1]

    return member, count, centre, lines


def relevant_pairs(cloud: Cloud, front_pose: jax.Array, view_xy: jax.Array, num_slots: int, half_width: float,
                   overshoot: float) -> jax.Array:
    """relevant [S, S, K] bool: [j, i, k] when some valid point of object i lies in the corridor of approaching j
    from viewpoint k, and always for i == j. A slot without points is relevant to nothing: it is no candidate,
    and blocks none.

    cloud: [M] fields, front-view frame; front_pose: [7] the front camera's camera-to-world pose (position,
    quaternion w x y z); view_xy: [K, 2] viewpoint positions in the world's top view (metres); half_width,
    overshoot: `corridor_reach`. The corridor of (j, k) runs from the viewpoint along the line to j's visible
    centroid and ends `overshoot` past the farthest point of j along that line."""
    member, _, _, lines = _approach_lines(cloud, front_pose, num_slots)

    def one_view(v: jax.Array) -> jax.Array:  # [S, S] for one viewpoint
        _, along, across = lines(v)
        far = jnp.max(jnp.where(member, along, -jnp.inf), axis=-1)  # [S(j)]: j's farthest point along its line
        inside = (jnp.abs(across) < half_width) & (along > 0) & (along < far[:, None] + overshoot)  # [S(j), M]
        hit = jnp.any(inside[:, None, :] & member[None, :, :], axis=-1)  # [S(j), S(i)]
        return hit | jnp.eye(num_slots, dtype=bool)

    return jnp.moveaxis(jax.vmap(one_view)(view_xy), 0, -1)


def blocked_pairs(cloud: Cloud, front_pose: jax.Array, view_xy: jax.Array, num_slots: int, margin: float,
                  min_points: int, gripper: GripperSpec = ROBOTIQ_2F85) -> jax.Array:
    """blocked [S, S, K] bool: [j, i, k] when at least `min_points` valid points of object i (i != j) lie inside
    the corridor the pre-shaped fingers sweep on the way to j from viewpoint k, narrowed by `margin` on each side:
    a collision the cloud shows, whatever ψ says.

    The corridor is the oracle's (`geometry.approach_corridor`) read off the cloud: it runs from the viewpoint
    along the line to j's visible centroid and ends there, its half-width `corridor_half_width` of j's visible
    width across that line. Every estimate errs short of the true corridor (a cloud sees the camera side of j,
    so its centroid and width fall short of j's), so a point inside is inside the true corridor.

    cloud: [M] fields, front-view frame; front_pose, view_xy: as `relevant_pairs`; margin: metres (>= 0)."""
    member, count, centre, lines = _approach_lines(cloud, front_pose, num_slots)

    def one_view(v: jax.Array) -> jax.Array:  # [S, S] for one viewpoint
        d, along, across = lines(v)
        lo = jnp.min(jnp.where(member, across, jnp.inf), axis=-1)
        hi = jnp.max(jnp.where(member, across, -jnp.inf), axis=-1)
        width = jnp.where(count > 0, hi - lo, 0.0)  # [S(j)]
        half = jnp.minimum(width + gripper.preshape, gripper.opening) / 2 + gripper.finger - margin
        end = ((centre - v) * d).sum(-1)  # [S(j)]: j's visible centroid along its line
        inside = (jnp.abs(across) < half[:, None]) & (along > 0) & (along < end[:, None])  # [S(j), M]
        hits = (inside[:, None, :] & member[None, :, :]).sum(-1)  # [S(j), S(i)]
        return (hits >= min_points) & ~jnp.eye(num_slots, dtype=bool) & (count[:, None] > 0)

    return jnp.moveaxis(jax.vmap(one_view)(view_xy), 0, -1)


def front_pose_and_views(viewpoints, shelf) -> tuple[np.ndarray, np.ndarray]:
    """(front camera pose [7], viewpoint top-view positions [K, 2]) of `sensing.Viewpoints` about a shelf."""
    pos, quat = viewpoints.poses(shelf)
    f = viewpoints.front_index
    return np.r_[pos[f], quat[f]].astype(np.float32), pos[:, :2].astype(np.float32)
