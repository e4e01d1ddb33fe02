"""The exact geometric oracle: from a SceneSpec's ground truth, can object j be grasped from viewpoint k without
touching object i?

It answers the question that the prehensile network ψ learns (paper IV-B) from the scene's true footprints: the
gripper moves in a straight line from the viewpoint to j's centre (finger tips a little past it), so the approach
sweeps a corridor as wide as the open fingers. It serves as a fast labeller, a check of the simulated labels, the
"perfect ψ" upper bound of the planners, and the test oracle of the search.

`pair_table(scene)[j, i, k]` plays the role of ψ(P_{j,i}^{X_{q_k}}) > 0.5:
  i != j: the corridor to j from viewpoint k keeps at least `clearance` from i's footprint;
  i == j: j fits between the fingers across the approach direction and the corridor misses the shelf walls.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from gp3jax.geometry import (
    PAPER_ANGLES,
    ROBOTIQ_2F85,
    VIEW_RADIUS,
    GripperSpec,
    approach_corridor,
    footprints,
    grip_width,
    separation,
    viewpoint_xy,
    wall_polygons,
)
from gp3jax.types import SceneSpec


def pair_table(
    scene: SceneSpec,
    angles: Sequence[float] = PAPER_ANGLES,
    gripper: GripperSpec = ROBOTIQ_2F85,
    radius: float = VIEW_RADIUS,
) -> np.ndarray:
    """Oracle answers [N, N, K] bool for every (object j, object i, viewpoint k); see the module docstring."""
    n = scene.num_objects
    polys = footprints(scene.objects, scene.sides)  # [N, V, 2]
    centres = np.array([[o.x, o.y] for o in scene.objects])  # [N, 2]
    views = viewpoint_xy(scene.shelf, angles, radius)  # [K, 2]
    cor = approach_corridor(views[None, :, :], centres[:, None, :], gripper)  # [N(j), K, 4, 2]
    clear = separation(cor[:, None], polys[None, :, None]) >= gripper.clearance  # [N(j), N(i), K]
    fits = grip_width(polys[:, None], centres[:, None, :] - views[None]) <= gripper.opening - gripper.grip_margin
    walls = (separation(cor[:, :, None], wall_polygons(scene.shelf)[None, None]) >= gripper.clearance).all(-1)
    clear[np.arange(n), np.arange(n)] = fits & walls
    return clear


def prehensile_views(table: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Viewpoints [N, K] from which each object can be grasped with the objects in `present` [N] still there:
    the physical reading of eq. (2), one straight approach free of every object (there exists k for all i)."""
    others = present[None, :, None] | np.eye(len(present), dtype=bool)[:, :, None]
    return np.where(others, table, True).all(axis=1)
