"""The exact geometric oracle: from a SceneSpec's ground truth, can object j be grasped from viewpoint k without
touching object i?

It answers the question that the prehensile network ψ learns (paper IV-B) from the scene's true footprints: the
gripper moves in a straight line from the viewpoint to j's centre (finger tips a little past it), its fingers
pre-shaped a little wider than j, so the approach sweeps a corridor as wide as the open fingers. It serves as a fast
labeller, a check of the simulated labels, the "perfect ψ" upper bound of the planners, and the test oracle of the
search.

`pair_table(scene)[j, i, k]` plays the role of ψ(P_{j,i}^{X_{q_k}}) > 0.5:
  i != j: the corridor to j from viewpoint k keeps at least `clearance` from i's footprint, or, when i is lower
          than the gripper's underside at j's grasp height (`geometry.grasp_height`, `GripperSpec.half_height`:
          a lemon or a loaf under a tall target's grasp), the gripper passes over i and only j carried out
          along the approach line must miss it;
  i == j: j fits between the fingers across the approach direction and the corridor misses the shelf walls.

Objects are upright prisms of their footprint (a mesh object's footprint is its hull's top-view outline).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from gp3jax.types import SceneSpec
from gp3jax.world.geometry import (PAPER_ANGLES, ROBOTIQ_2F85, VIEW_RADIUS, GripperSpec, approach_corridor,
                                   corridor_half_width, footprints, grasp_height, grip_width, separation, viewpoint_xy,
                                   wall_polygons)
from gp3jax.world.meshes import convex_outline


def passed_over(scene: SceneSpec, gripper: GripperSpec = ROBOTIQ_2F85) -> np.ndarray:
    """[N(j), N(i)] bool: object i is lower than the gripper's underside, less `clearance`, when it approaches j."""
    heights = np.array([o.height for o in scene.objects])
    under = np.array([grasp_height(h) for h in heights]) - gripper.half_height - gripper.clearance
    out = heights[None, :] < under[:, None]
    np.fill_diagonal(out, False)
    return out


def carried_sweep(poly: np.ndarray, centre: np.ndarray, view: np.ndarray) -> np.ndarray:
    """The region [V, 2] (convex, counter-clockwise) that footprint `poly` [P, 2] of an object at `centre` sweeps
    when carried straight back toward `view` until its centre reaches it."""
    return convex_outline(np.concatenate([poly, poly + (view - centre)]))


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
    width = grip_width(polys[:, None], centres[:, None, :] - views[None])  # [N(j), K]
    cor = approach_corridor(views[None, :, :], centres[:, None, :], corridor_half_width(width, gripper), gripper)
    clear = separation(cor[:, None], polys[None, :, None]) >= gripper.clearance  # [N(j), N(i), K]
    fits = width <= gripper.opening - gripper.grip_margin
    walls = (separation(cor[:, :, None], wall_polygons(scene.shelf)[None, None]) >= gripper.clearance).all(-1)
    clear[np.arange(n), np.arange(n)] = fits & walls
    over = passed_over(scene, gripper)
    for j in np.flatnonzero(over.any(1)):
        hulls = [carried_sweep(polys[j], centres[j], v) for v in views]
        v = max(len(h) for h in hulls)
        sweeps = np.stack([np.concatenate([h, np.repeat(h[-1:], v - len(h), 0)]) for h in hulls])  # [K, V', 2]
        low = np.flatnonzero(over[j])
        clear[j, low] = (separation(sweeps[None], polys[low, None]) >= gripper.clearance)
    return clear


def prehensile_views(table: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Viewpoints [N, K] from which each object can be grasped with the objects in `present` [N] still there:
    the physical reading of eq. (2), one straight approach free of every object (there exists k for all i)."""
    others = present[None, :, None] | np.eye(len(present), dtype=bool)[:, :, None]
    return np.where(others, table, True).all(axis=1)


def min_relocations(table: np.ndarray, target: int, present: np.ndarray | None = None,
                    max_depth: int = 8) -> tuple[int | None, list[int]]:
    """Exhaustive breadth-first search over removal sets: the fewest relocations, each of a prehensile object,
    after which the target is prehensile, and one such sequence. (None, []) when none exists within max_depth.

    table: pair_table answers [N, N, K]; present: [N] bool objects on the shelf (default all)."""
    n = table.shape[0]
    present = np.ones(n, bool) if present is None else np.asarray(present, bool)
    start = tuple(np.flatnonzero(~present))
    frontier: list[tuple[int, ...]] = [()]
    seen = {frozenset(start)}
    for depth in range(max_depth + 1):
        nxt: list[tuple[int, ...]] = []
        for seq in frontier:
            now = present.copy()
            now[list(seq)] = False
            ok = prehensile_views(table, now).any(axis=1) & now
            if ok[target]:
                return depth, list(seq)
            for i in np.flatnonzero(ok):
                if i == target:
                    continue
                key = frozenset(start + seq + (int(i),))
                if key not in seen:
                    seen.add(key)
                    nxt.append(seq + (int(i),))
        frontier = nxt
        if not frontier:
            break
    return None, []
