"""Lee et al. [5] (ICRA 2019, "Efficient Obstacle Rearrangement for Object Manipulation Tasks in Cluttered
Environments"), reconstructed from GP3's description of it (paper II-A, VI-B): a VFH+-style polar histogram of
obstacle influence around the target over the approach directions; if a direction is free the target is
reachable, otherwise the obstacle closest to the lowest-cost direction is relocated. Their paper's exact
constants are not available here; the ones below are this reconstruction's.

Histogram (VFH+ [16] with the gripper as the robot): seen from object j's estimated centre, obstacle i at
distance d_i and bearing β_i, enlarged by the gripper's corridor half-width w (`geometry.corridor_half_width` of
j's diameter), covers the bearings within γ_i = asin(min(1, (r_i + w) / d_i)) of β_i with magnitude
m_i = max(0, 1 - d_i / D_MAX) (closer obstacles weigh more). The approach directions are the bearings of the K
viewpoints from j; a direction is free when no obstacle covers it (histogram value 0, VFH+'s binary histogram at
threshold 0). A straight approach whose corridor crosses a shelf wall costs infinity (the shelf is known).

Reachability is recursive, as in [5]: the obstacle chosen for relocation must itself be reachable; otherwise the
obstacle blocking *its* lowest-cost direction is relocated first (depth-limited, cycles broken by taking the
obstacle anyway). Everything is computed on `estimate.Cylinders`, never on ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gp3jax.planning.baselines.estimate import Cylinders
from gp3jax.types import ShelfSpec
from gp3jax.world.geometry import (ROBOTIQ_2F85, GripperSpec, approach_corridor, corridor_half_width, separation,
                                   wall_polygons)

D_MAX = 0.7  # m: obstacles farther than this from the object carry no weight
MAX_DEPTH = 6  # recursion depth of the reachability chain


@dataclass(frozen=True)
class Histogram:
    """Polar histogram of object j at the K approach directions: cost [K] (inf: the wall is in the way),
    covers [K, S] bool (obstacle i covers direction k), weight [S] (obstacle magnitudes m_i), gap [K, S]
    (angular distance of direction k from obstacle i's bearing, rad)."""

    cost: np.ndarray
    covers: np.ndarray
    weight: np.ndarray
    gap: np.ndarray

    @property
    def free(self) -> np.ndarray:
        """Directions [K] that no obstacle covers and the walls leave open."""
        return self.cost == 0.0


def histogram(cyl: Cylinders, j: int, present: np.ndarray, views_xy: np.ndarray, shelf: ShelfSpec,
              gripper: GripperSpec = ROBOTIQ_2F85) -> Histogram:
    """The polar histogram of object j (module docstring). present: [S] bool obstacles to consider (j itself is
    ignored); views_xy: [K, 2] viewpoint positions (m)."""
    c = cyl.centre[j]
    w = float(corridor_half_width(np.asarray(2 * cyl.radius[j]), gripper))
    rel = cyl.centre - c  # [S, 2]
    dist = np.maximum(np.linalg.norm(rel, axis=1), 1e-6)
    bearing = np.arctan2(rel[:, 1], rel[:, 0])
    half = np.arcsin(np.clip((cyl.radius + w) / dist, 0.0, 1.0))
    to_view = views_xy - c
    theta = np.arctan2(to_view[:, 1], to_view[:, 0])  # [K]
    gap = np.abs((theta[:, None] - bearing[None, :] + np.pi) % (2 * np.pi) - np.pi)  # [K, S]
    others = np.asarray(present, bool) & (np.arange(cyl.num_slots) != j)
    covers = (gap <= half[None, :]) & others[None, :]
    weight = np.maximum(0.0, 1.0 - dist / D_MAX)
    cost = (covers * np.maximum(weight, 1e-3)[None, :]).sum(1)
    corridor = approach_corridor(views_xy, np.broadcast_to(c, views_xy.shape), w, gripper)
    hits_wall = (separation(corridor[:, None], wall_polygons(shelf)[None]) < gripper.clearance).any(1)
    return Histogram(cost=np.where(hits_wall, np.inf, cost), covers=covers, weight=weight, gap=gap)


def best_direction(h: Histogram) -> int:
    """The lowest-cost direction; among free ones, the one farthest (in angle) from any obstacle's bearing."""
    if h.free.any():
        clearance = np.where(h.covers | (h.weight[None, :] > 0), h.gap, np.inf).min(1)
        return int(np.argmax(np.where(h.free, clearance, -np.inf)))
    return int(np.argmin(h.cost))


def closest_blocker(h: Histogram, k: int) -> int:
    """The obstacle covering direction k whose bearing is closest to it."""
    return int(np.argmin(np.where(h.covers[k], h.gap[k], np.inf)))


def reachable(cyl: Cylinders, j: int, present: np.ndarray, views_xy: np.ndarray, shelf: ShelfSpec) -> bool:
    """Whether object j has a free approach direction among the present obstacles."""
    return bool(histogram(cyl, j, present, views_xy, shelf).free.any())


def relocation_chain(cyl: Cylinders, j: int, present: np.ndarray, views_xy: np.ndarray, shelf: ShelfSpec,
                     visited: frozenset[int] = frozenset(), depth: int = 0) -> list[tuple[int, int]]:
    """[5]'s plan for object j: the moves [(object, direction), ...] that end with j's own grasp.

    If j has a free direction, [(j, that direction)]. Otherwise the obstacle closest to j's lowest-cost
    direction must go first, itself by the same rule (the chain of moves it needs precedes it)."""
    h = histogram(cyl, j, present, views_xy, shelf)
    k = best_direction(h)
    if h.free[k] or not h.covers[k].any():  # free, or only the walls are in the way
        return [(j, k)]
    b = closest_blocker(h, k)
    if b in visited or depth >= MAX_DEPTH:
        hb = histogram(cyl, b, present, views_xy, shelf)
        return [(b, best_direction(hb)), (j, k)]
    return relocation_chain(cyl, b, present, views_xy, shelf, visited | {j}, depth + 1) + [(j, k)]
