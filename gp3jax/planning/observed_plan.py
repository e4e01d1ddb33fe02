"""Planning from an observation file (`gp3jax.perception.observation_file`): instance labels from the file's masks
or from depth alone (`gp3jax.perception.segmentation`), the target from a pixel, a point or an index, GP3's plan, and
each move's approach pose in the shelf frame for a motion planner.

    from gp3jax import observation, observed_plan
    obs = observation.load("scene.npz")
    result = observed_plan.plan_observation(obs, "pixel:3,70,64")
    result.to_dict()["moves"]   # object, centroid, approach (start, direction, grasp_point, opening), view

Slots: the planner numbers objects 0..N-1. With masks, slot s is the s-th smallest mask id present
(`ObservedPlan.slot_ids` maps back); with depth segmentation, slot s is segment s (left to right).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.perception import pointcloud, segmentation as seg_mod
from gp3jax.perception.observation_fields import ObservationFileError
from gp3jax.perception.observation_file import ShelfObservation
from gp3jax.perception.observed_viewpoints import viewpoints_of
from gp3jax.planning import planner
from gp3jax.planning.config import PlannerConfig
from gp3jax.types import Cloud
from gp3jax.world import geometry
from gp3jax.world.geometry import ROBOTIQ_2F85, VIEW_RADIUS, corridor_half_width, grip_width, viewpoint_xy

SEGMENTATIONS = ("auto", "masks", "depth")
FRONT_MARGIN = 0.005  # m: an approach starts this far in front of the shelf's front edge (as the executors do)
POINT_RADIUS = 0.03  # m: a target point names the object with a point this close to it


@dataclass(frozen=True)
class Labels:
    """Per-pixel slots [K, H, W] (-1 background), the source ("masks" or "depth"), slot_ids [N] (the mask id or
    segment of each slot) and the shelf-frame points [K, H, W, 3] with their return mask [K, H, W]."""

    slots: np.ndarray
    source: str
    slot_ids: np.ndarray
    points: np.ndarray
    returned: np.ndarray

    @property
    def num_objects(self) -> int:
        return int(len(self.slot_ids))


def label(obs: ShelfObservation, segmentation: str = "auto",
          cfg: seg_mod.SegmentConfig = seg_mod.SegmentConfig()) -> Labels:
    """Slots of every pixel: from the file's masks ("masks", or "auto" when it has them) or segmented from depth
    ("depth", or "auto" without masks)."""
    if segmentation not in SEGMENTATIONS:
        raise ValueError(f"unknown segmentation {segmentation!r}: expected one of {SEGMENTATIONS}")
    if segmentation == "masks" and obs.masks is None:
        raise ObservationFileError("masks", "missing, and segmentation 'masks' needs them (or use 'depth')")
    points, returned = seg_mod.shelf_points(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat)
    if segmentation == "depth" or (segmentation == "auto" and obs.masks is None):
        seg = seg_mod.segment(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat, obs.shelf, cfg)
        return Labels(seg.labels, "depth", np.arange(seg.num_segments), points, returned)
    ids = np.unique(obs.masks[obs.masks >= 0])
    lut = np.full(int(obs.masks.max(initial=-1)) + 2, -1, np.int32)
    lut[ids] = np.arange(len(ids))
    return Labels(lut[obs.masks], "masks", ids, points, returned)


def parse_target(text: str) -> tuple[str, tuple]:
    """'pixel:VIEW,ROW,COL', 'point:X,Y,Z' (metres, shelf frame) or 'INDEX' (also 'index:N') -> (kind, values)."""
    kind, _, rest = text.strip().partition(":")
    if not rest:
        kind, rest = "index", kind
    kind = kind.lower()
    try:
        if kind == "index":
            return kind, (int(rest),)
        if kind == "pixel":
            v = tuple(int(x) for x in rest.split(","))
            if len(v) == 3:
                return kind, v
        if kind == "point":
            p = tuple(float(x) for x in rest.split(","))
            if len(p) == 3 and all(np.isfinite(p)):
                return kind, p
    except ValueError:
        pass
    raise ValueError(f"target {text!r}: expected pixel:VIEW,ROW,COL, point:X,Y,Z or an object index")


def resolve_target(target: str | int, labels: Labels) -> int:
    """The slot a target names (`parse_target`); an index is a mask id (masks) or a segment (depth). A
    ValueError that names the target when it names no object."""
    kind, v = ("index", (int(target),)) if isinstance(target, (int, np.integer)) else parse_target(target)
    if kind == "index":
        hit = np.flatnonzero(labels.slot_ids == v[0])
        if hit.size == 0:
            what = {"masks": "mask id", "labels": "label"}.get(labels.source, "segment")
            raise ValueError(f"target: no object with {what} {v[0]} (there are {list(map(int, labels.slot_ids))})")
        return int(hit[0])
    if kind == "pixel":
        k, r, c = v
        shape = labels.slots.shape
        if not (0 <= k < shape[0] and 0 <= r < shape[1] and 0 <= c < shape[2]):
            raise ValueError(f"target pixel {v} lies outside the {shape[0]} views of {shape[1]} x {shape[2]}")
        s = int(labels.slots[k, r, c])
        if s < 0:
            why = "no depth return" if not labels.returned[k, r, c] else "the shelf or background"
            raise ValueError(f"target pixel (view {k}, row {r}, column {c}) is on {why}, not on an object")
        return s
    pts, slots = labels.points[labels.slots >= 0], labels.slots[labels.slots >= 0]
    d = np.linalg.norm(pts - np.asarray(v), axis=-1) if len(pts) else np.zeros(0)
    if d.size == 0 or d.min() > POINT_RADIUS:
        raise ValueError(f"target point {v}: no object point within {POINT_RADIUS} m of it")
    return int(slots[np.argmin(d)])


@dataclass(frozen=True)
class Approach:
    """A straight horizontal approach in the shelf frame (metres): from `start` along the unit `direction` to
    `grasp_point`, the fingers opened to `opening`."""

    start: np.ndarray
    direction: np.ndarray
    grasp_point: np.ndarray
    opening: float

    def to_dict(self) -> dict[str, Any]:
        r = lambda a: [round(float(x), 5) for x in a]  # noqa: E731
        return {"start": r(self.start), "direction": r(self.direction), "grasp_point": r(self.grasp_point),
                "opening": round(float(self.opening), 5)}


def approach(points: np.ndarray, view_xy: np.ndarray, gripper=ROBOTIQ_2F85) -> Approach:
    """The approach from a viewpoint (top-view position [2]) to an object seen as points [P, 3] (shelf frame):
    aimed at their centroid at 45 % of their height, started in front of the shelf, opened to the points' width
    across the direction plus the gripper's preshape (at most its opening)."""
    centre = points.mean(axis=0)
    d = centre[:2] - view_xy
    d = d / max(np.linalg.norm(d), 1e-9)
    width = float(grip_width(points[:, :2], d))
    half = float(corridor_half_width(width, gripper))
    top = float(np.percentile(points[:, 2], 98))
    z = float(np.clip(0.45 * top, 0.02, max(top - 0.02, 0.02)))
    s = (-FRONT_MARGIN - half - view_xy[1]) / d[1] if d[1] > 1e-6 else 0.0
    start = view_xy + max(s - gripper.overshoot, 0.0) * d
    return Approach(start=np.r_[start, z], direction=np.r_[d, 0.0], grasp_point=np.r_[centre[:2], z],
                    opening=float(min(width + gripper.preshape, gripper.opening)))


@dataclass(frozen=True)
class ObservedPlan:
    """A plan on an observation: `plan` (a planner.PlanResult over slots), the target slot, the labels it was made
    on, and `moves`: one dict per relocation, then the target's grasp (`to_dict`)."""

    plan: Any
    target: int
    labels: Labels
    moves: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self, angles: Sequence[float] | None = None) -> dict[str, Any]:
        sid = self.labels.slot_ids
        return {"found": bool(self.plan.found), "segmentation": self.labels.source,
                "num_objects": self.labels.num_objects, "target": self.target, "target_id": int(sid[self.target]),
                "moves": self.moves, "plan": self.plan.to_dict(angles)}


def _moves(plan: Any, target: int, labels: Labels, angles: Sequence[float], shelf: Any, radius: float,
           view_xy: np.ndarray | None = None) -> list[dict]:
    if not plan.found:
        return []
    steps = list(zip(plan.objects, plan.views)) + [(target, plan.target_view)]
    out = []
    for obj, view in steps:
        pts = labels.points[labels.slots == obj]
        vxy = viewpoint_xy(shelf, [angles[view]], radius)[0] if view_xy is None else np.asarray(view_xy[view])
        out.append({"object": int(obj), "object_id": int(labels.slot_ids[obj]), "is_target": obj == target,
                    "view": int(view), "angle": float(angles[view]),
                    "centroid": [round(float(x), 5) for x in pts.mean(axis=0)],
                    "approach": approach(pts, vxy).to_dict()})
    return out


def cloud_of(obs: ShelfObservation, slots: np.ndarray, num_points: int, num_slots: int, seed: int, samples: int,
             front_index: int | None = None) -> Cloud:
    """The merged Cloud of an observation with per-pixel slots [K, H, W], as `pointcloud.cloud_from_observation`
    builds it (per-view intrinsics too)."""
    if obs.shared_intrinsics:
        return pointcloud.cloud_from_observation(obs.to_observation(slots), obs.shelf, num_points=num_points,
                                                 num_slots=num_slots, seed=seed, samples=samples,
                                                 front_index=front_index)
    ids = np.where(np.isnan(obs.depth), -1, slots).astype(np.int32)
    front = int(np.argmin(np.abs(obs.angles))) if front_index is None else front_index
    rays = np.stack([geometry.pixel_rays(i) for i in obs.intrinsics])
    views = (jnp.asarray(obs.depth), jnp.asarray(ids), jnp.asarray(np.c_[obs.cam_pos, obs.cam_quat], jnp.float32),
             jnp.asarray(rays), jnp.asarray(pointcloud.shelf_bounds(obs.shelf)))
    key = jax.random.key(seed)
    keys = [key] + [jax.random.fold_in(key, r) for r in range(1, samples)]
    clouds = [pointcloud.merge_views(*views, k, num_points=num_points, num_slots=num_slots, front_index=front)
              for k in keys]
    return clouds[0] if samples == 1 else jax.tree.map(lambda *x: jnp.stack(x), *clouds)


def planner_for(obs: ShelfObservation, num_objects: int = 0, **config: Any):
    """The shipped GP3 planner for an observation's viewpoints and shelf (`PlannerConfig(**config)`),
    with object slots for `num_objects` (at least the config's). The viewpoints are the file's camera poses
    (`observed_viewpoints.viewpoints_of`); views outside the angles the networks learned are refused."""
    viewpoints = viewpoints_of(obs)
    cfg = PlannerConfig(**config)
    if num_objects > cfg.num_slots:
        cfg = PlannerConfig(**{**config, "num_slots": int(num_objects)})
    return planner.Planner.pretrained(cfg, viewpoints=viewpoints, shelf=obs.shelf)


def plan_observation(obs: ShelfObservation, target: str | int, planner: Any = None, segmentation: str = "auto",
                     num_points: int = 1024, seed: int = 0, segment_config: seg_mod.SegmentConfig | None = None,
                     labels: Labels | None = None) -> ObservedPlan:
    """Label an observation (or take `labels` from `label`), find the target, plan with `planner` (default
    `planner_for(obs)`) and describe every move. ValueError (ObservationFileError for a field of the file) for
    input that cannot be planned."""
    labels = labels or label(obs, segmentation, segment_config or seg_mod.SegmentConfig())
    if labels.num_objects == 0:
        raise ValueError("no objects: " + ("the masks hold no id >= 0" if labels.source == "masks"
                                           else "depth segmentation found nothing on the shelf"))
    slot = resolve_target(target, labels)
    planner = planner or planner_for(obs, labels.num_objects)
    s = planner.config.num_slots
    if labels.num_objects > s:
        if labels.source == "masks":
            raise ObservationFileError("masks", f"{labels.num_objects} mask ids but the planner has {s} object "
                                       "slots")
        raise ValueError(f"depth segmentation found {labels.num_objects} objects but the planner has {s} slots")
    if len(planner.angles) != obs.num_views or not np.allclose(planner.angles, obs.angles, atol=1e-6):
        raise ObservationFileError("angles", f"the views are at {np.round(obs.angles, 3).tolist()} deg but the "
                                   f"planner approaches from {list(planner.angles)}")
    views = getattr(planner, "_views", None)  # a network planner's viewpoint positions (top view)
    if views is not None and np.abs(np.asarray(views) - obs.cam_pos[:, :2]).max() > 0.005:
        raise ObservationFileError("cam_pos", "the file's cameras stand elsewhere than the planner's viewpoints: "
                                   "make the planner with observed_plan.planner_for(obs), which takes the file's "
                                   "camera poses")
    cloud = cloud_of(obs, labels.slots, num_points, s, seed, planner.config.cloud_samples)
    plan = planner.plan(cloud, slot, seed=seed)
    return ObservedPlan(plan=plan, target=slot, labels=labels,
                        moves=_moves(plan, slot, labels, planner.angles, obs.shelf, VIEW_RADIUS,
                                     view_xy=obs.cam_pos[:, :2]))
