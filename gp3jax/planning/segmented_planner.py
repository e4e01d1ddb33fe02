"""The closed loop on segmented depth: a GP3 planner that sees objects as depth segmentation finds them
(`gp3jax.perception.segmentation`) instead of by the simulator's instance ids, for `episode.run_episode`.

`SegmentingPlanner` wraps a network `planner.Planner`. Each `plan` call observes the shelf as the episode left
it (the same depth `run_episode` draws, noise included), segments it from depth alone, plans over the segments,
and translates the plan back to the simulator's object slots so that an executor can carry it out:

* the target is the segment holding most of the true target's pixels (a user pointing at the target); a
  target glimpsed too little to form a cluster is a segment of its visible pixels (`pointed_segment`);
* a segment stands for the object most of its pixels belong to (a segment of two touching objects is a grasp
  of the larger part);
* where there are more segments than the planner has slots, the smallest give way (`segmentation.largest`):
  they are the glimpses of deep objects seen through gaps, which split into several small segments;
* a plan that names a segment of shelf pixels only, or a scene where no segment holds the target, is reported
  as no plan;
* a robot's limits on the moves (`allowed`, an executor's [N, N, K] table over the true objects,
  `episode.run_episode(robot_limits=True)`) reach the planner through the segments' owners
  (`segment_allowed`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gp3jax.perception import pointcloud, segmentation as seg_mod, sensing
from gp3jax.planning.planner import PlanResult
from gp3jax.types import Observation, SceneSpec
from gp3jax.world import model as world_mod


def segment_owners(labels: np.ndarray, ids: np.ndarray, num_segments: int) -> np.ndarray:
    """The true object [num_segments] most pixels of each segment belong to (-1 for a segment of background
    pixels only); labels, ids: [K, H, W] (-1 background)."""
    owners = np.full(num_segments, -1, np.int64)
    for s in range(num_segments):
        hit = ids[(labels == s) & (ids >= 0)]
        if hit.size:
            owners[s] = int(np.bincount(hit).argmax())
    return owners


def segment_allowed(allowed: np.ndarray, owners: np.ndarray) -> np.ndarray:
    """A robot's allowed-move table over true objects [N, N, K] (`[j, i, k]`: moving j from viewpoint k while i is
    on the shelf; `[j, j, k]`: the move at all) as a table over segments [S, S, K] through their owners [S]:
    segment a moving past segment b is the owner of a moving past the owner of b; two segments of one object
    take that object's own move, and a segment of background pixels only (owner -1) limits nothing."""
    allowed = np.asarray(allowed, bool)
    owners = np.asarray(owners, np.int64)
    n = allowed.shape[0]
    if allowed.ndim != 3 or allowed.shape[1] != n:
        raise ValueError(f"allowed must be [N, N, K] bool, got shape {allowed.shape}")
    if (owners >= n).any():
        raise ValueError(f"segment owners {owners.tolist()} name objects beyond the table's {n}")
    known = owners >= 0
    o = np.where(known, owners, 0)
    out = allowed[o[:, None], o[None, :]]  # [S, S, K]
    out[~known] = True
    out[:, ~known] = True
    return out


def target_segment(labels: np.ndarray, ids: np.ndarray, target: int) -> int:
    """The segment holding most pixels of the true target, or -1 when none holds any."""
    hit = labels[(ids == target) & (labels >= 0)]
    return int(np.bincount(hit).argmax()) if hit.size else -1


def pointed_segment(seg: seg_mod.Segmentation, obs: Observation, target: int) -> tuple[seg_mod.Segmentation, int]:
    """(segmentation, target segment) with the target's unlabelled pixels made a segment of their own, or (seg,
    -1) where the target shows none. A glimpse of a target too small to be a cluster is still what a user points
    at; the simulator's ids stand in for that pointing."""
    mask = (obs.ids == target) & (seg.labels < 0)
    if not mask.any():
        return seg, -1
    pts, ok = seg_mod.shelf_points(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat)
    inside = mask & ok
    centroid = pts[inside].mean(axis=0) if inside.any() else np.full(3, np.nan)
    n = seg.num_segments
    labels = np.where(mask, n, seg.labels).astype(np.int32)
    return seg_mod.Segmentation(labels=labels, centroids=np.vstack([seg.centroids.reshape(-1, 3), centroid]),
                                counts=np.append(seg.counts, int(inside.sum()))), n


def fit_segments(seg: seg_mod.Segmentation, obs: Observation, target: int, slots: int
                 ) -> tuple[seg_mod.Segmentation, int]:
    """(segmentation, target segment) for a planner of `slots` object slots: the target's segment (its pixels
    made one where it formed no cluster, `pointed_segment`), then, where there are more segments than slots, the
    smallest give way (fragments of objects seen through gaps; `segmentation.largest`, the target's kept).
    Target segment -1 where no pixel shows the target."""
    t = target_segment(seg.labels, obs.ids, target)
    if t < 0:
        seg, t = pointed_segment(seg, obs, target)
    if t >= 0 and seg.num_segments > slots:
        seg = seg_mod.largest(seg, slots, keep=t)
        t = target_segment(seg.labels, obs.ids, target)
    return seg, t


class SegmentingPlanner:
    """A GP3 planner on depth segmentation for the closed loop (module docstring). inner: a network Planner;
    executor: the episode's executor (its `world` is observed where it keeps one, else a world of `scene` with
    the relocated objects taken away); noise: the episode's depth noise; num_points: the cloud's size."""

    def __init__(self, inner: Any, scene: SceneSpec, executor: Any = None, noise: sensing.DepthNoise | None = None,
                 num_points: int = 1024, config: seg_mod.SegmentConfig = seg_mod.SegmentConfig()) -> None:
        if inner.needs_scene:
            raise ValueError("depth segmentation needs a planner on networks; the oracle plans on ground truth")
        self.inner, self.scene, self.noise, self.num_points, self.seg_config = inner, scene, noise, num_points, config
        self._live = getattr(executor, "world", None)
        self._world = self._live if self._live is not None else world_mod.build(scene)
        self.angles = inner.angles
        self.config = inner.config
        self.needs_scene = False
        self.takes_allowed = getattr(inner, "takes_allowed", False)
        self.last: dict[str, Any] = {}

    def observe(self, removed: np.ndarray | None, seed: int) -> Observation:
        if self._live is None:
            gone = np.zeros(self.scene.num_objects, bool) if removed is None else np.asarray(removed, bool)
            world_mod.set_relocated(self._world, gone)
        return sensing.observe(self._world, sensing.Viewpoints(self.angles), noise=self.noise, seed=seed)

    def plan(self, cloud: Any, target: int, scene: SceneSpec | None = None, removed: np.ndarray | None = None,
             seed: int = 0, allowed: np.ndarray | None = None) -> PlanResult:
        """Plan on the segments of the shelf as it stands (module docstring). allowed: the robot's limits on
        the moves over the true objects [N, N, K], mapped to the segments (`segment_allowed`)."""
        obs = self.observe(removed, seed)
        seg = seg_mod.segment(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat, self.scene.shelf,
                              self.seg_config)
        s = self.inner.config.num_slots
        found = seg.num_segments
        seg, t = fit_segments(seg, obs, target, s)
        owners = segment_owners(seg.labels, obs.ids, seg.num_segments)
        self.last = {"segments": found, "owners": owners.tolist(), "target_segment": t}
        none = PlanResult(objects=[], views=[], target_view=-1, found=False, value=0.0, stats={})
        if t < 0:
            self.last["why"] = "target not segmented"
            return none
        segmented = Observation(depth=obs.depth, ids=seg.labels, cam_pos=obs.cam_pos, cam_quat=obs.cam_quat,
                                angles=obs.angles, intrinsics=obs.intrinsics)
        c = pointcloud.cloud_from_observation(segmented, self.scene.shelf, num_points=self.num_points, seed=seed,
                                              num_slots=s, samples=self.inner.config.cloud_samples)
        limits = {} if allowed is None else {"allowed": segment_allowed(allowed, owners)}
        plan = self.inner.plan(c, t, seed=seed, **limits)
        if not plan.found:
            return plan
        objects = [int(owners[o]) for o in plan.objects]
        if any(o < 0 for o in objects):
            self.last["why"] = "a planned segment is shelf only"
            return none
        return PlanResult(objects=objects, views=list(plan.views), target_view=plan.target_view, found=True,
                          value=plan.value, stats=dict(plan.stats, segments=seg.num_segments),
                          threshold=plan.threshold, pessimism=plan.pessimism)

