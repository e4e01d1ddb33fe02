"""The exact geometric oracle: from a SceneSpec's ground truth, can object j be grasped from viewpoint k without
touching object i?

It answers the question that the prehensile network ψ learns (paper IV-B) from the scene's true footprints: the
gripper moves in a straight line from the viewpoint to j's centre (finger tips a little past it), its fingers
pre-shaped a little wider than j, so the approach sweeps a corridor as wide as the open fingers. It serves as a fast
labeller, a check of the simulated labels, the "perfect ψ" upper bound of the planners, and the test oracle of the
search.

`pair_table(scene)[j, i, k]` plays the role of ψ(P_{j,i}^{X_{q_k}}) > 0.5:
  i != j: the corridor to j from viewpoint k keeps at least `clearance` from i's footprint. For a mesh object i
          (or any i lower than the gripper), only the part of i at the heights the gripper sweeps
          (`gripper_band`: about j's `geometry.grasp_height`, `GripperSpec.half_height`) must miss the corridor
          (none when the gripper passes over i: a lemon under a tall target's grasp), and all of i the footprint
          that j sweeps when carried out along the approach line (`carried_sweep`);
  i == j: j fits between the fingers across the approach direction (a mesh where the fingers close on it) and
          the corridor misses the shelf walls.

Prisms are upright prisms of their footprint; a mesh object is its hull, whose top-view outline is its footprint
(`geometry.footprint`) and whose slabs are cut by `geometry.band_footprint`.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from gp3jax.types import SceneSpec
from gp3jax.world.geometry import (LIFT, PAPER_ANGLES, ROBOTIQ_2F85, VIEW_RADIUS, GripperSpec, approach_corridor,
                                   band_footprint, corridor_half_width, footprints, grasp_height, grip_width,
                                   separation, viewpoint_xy, wall_polygons)
from gp3jax.world.meshes import convex_outline


def gripper_band(height: float, gripper: GripperSpec = ROBOTIQ_2F85) -> tuple[float, float]:
    """Heights (m above the floor) that the gripper sweeps to grasp an object of `height` and carry it out: its
    vertical extent about `grasp_height`, the top raised by LIFT, each side `clearance` wider."""
    z = grasp_height(height)
    return z - gripper.half_height - gripper.clearance, z + gripper.half_height + LIFT + gripper.clearance


def passed_over(scene: SceneSpec, gripper: GripperSpec = ROBOTIQ_2F85) -> np.ndarray:
    """[N(j), N(i)] bool: object i is lower than the gripper's underside, less `clearance`, when it approaches j."""
    heights = np.array([o.height for o in scene.objects])
    under = np.array([gripper_band(h, gripper)[0] for h in heights])
    out = heights[None, :] < under[:, None]
    np.fill_diagonal(out, False)
    return out


def carried_sweep(poly: np.ndarray, centre: np.ndarray, view: np.ndarray) -> np.ndarray:
    """The region [V, 2] (convex, counter-clockwise) that footprint `poly` [P, 2] of an object at `centre` sweeps
    when carried straight back toward `view` until its centre reaches it."""
    return convex_outline(np.concatenate([poly, poly + (view - centre)]))


def _stack(polys: list[np.ndarray]) -> np.ndarray:
    v = max(len(p) for p in polys)
    return np.stack([np.concatenate([p, np.repeat(p[-1:], v - len(p), 0)]) for p in polys])


def pair_table(
    scene: SceneSpec,
    angles: Sequence[float] = PAPER_ANGLES,
    gripper: GripperSpec = ROBOTIQ_2F85,
    radius: float = VIEW_RADIUS,
) -> np.ndarray:
    """Oracle answers [N, N, K] bool for every (object j, object i, viewpoint k); see the module docstring."""
    n = scene.num_objects
    objs = scene.objects
    polys = footprints(objs, scene.sides)  # [N, V, 2]
    centres = np.array([[o.x, o.y] for o in objs])  # [N, 2]
    views = viewpoint_xy(scene.shelf, angles, radius)  # [K, 2]
    width = grip_width(polys[:, None], centres[:, None, :] - views[None])  # [N(j), K]
    cor = approach_corridor(views[None, :, :], centres[:, None, :], corridor_half_width(width, gripper), gripper)
    clear = separation(cor[:, None], polys[None, :, None]) >= gripper.clearance  # [N(j), N(i), K]
    fits = width <= gripper.opening - gripper.grip_margin
    for j in (j for j in range(n) if objs[j].is_mesh):  # the fingers hold a mesh where they close on it
        z = grasp_height(objs[j].height)
        held = band_footprint(objs[j], z - gripper.half_height, z + gripper.half_height, scene.sides)
        if held is not None:
            fits[j] = grip_width(held, centres[j] - views) <= gripper.opening - gripper.grip_margin
    walls = (separation(cor[:, :, None], wall_polygons(scene.shelf)[None, None]) >= gripper.clearance).all(-1)
    clear[np.arange(n), np.arange(n)] = fits & walls
    # Meshes narrower at the gripper's height than their outline, and objects it passes over: the gripper must miss
    # the object's slab at its height, and the carried object (from LIFT up) its whole outline.
    over = passed_over(scene, gripper)
    for j in range(n):
        lo, hi = gripper_band(objs[j].height, gripper)
        cut = [i for i in range(n) if i != j and (objs[i].is_mesh or over[j, i])]
        if not cut:
            continue
        sweeps = _stack([carried_sweep(polys[j], centres[j], v) for v in views])  # [K, V', 2]
        carried = separation(sweeps[None], polys[cut, None]) >= gripper.clearance  # [len(cut), K]
        for c, i in enumerate(cut):
            swept = clear[j, i].copy()
            if not swept.all():  # a slab inside the outline can only clear what the outline blocked
                slab = band_footprint(objs[i], lo, hi, scene.sides)
                swept |= True if slab is None else separation(cor[j], slab) >= gripper.clearance
            clear[j, i] = carried[c] & swept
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
