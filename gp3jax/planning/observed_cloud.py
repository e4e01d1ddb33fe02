"""Planning from a point-cloud file (`cloud_file`: `.ply` or `.pcd`), as `observed_plan` plans from depth views.

A cloud file holds points, not views: there are no cameras, so GP3 observes and approaches from the default
viewpoints (`sensing.Viewpoints(angles)`: the 0.5 m arc, 0.25 m high) about the given shelf box, and the cloud is
expressed in the front viewpoint's camera frame, as the planner's networks read it.

    pts = cloud_file.read("scan.ply")                     # points and per-point instance labels, if any
    result = observed_cloud.plan_cloud(pts, ShelfSpec(0.4, 0.28, 0.3), "point:0.02,0.15,0.05")

Frames: the points are in the shelf frame (`docs/observation_format.md`), or in a frame where the shelf stands at
`shelf_pose` ([4, 4] shelf-to-cloud). Objects come from the file's labels (an instance id per point, negative
for background; slot s is the s-th smallest id on the shelf) or, without labels, from the points' geometry
(`segment_points`: the shelf's faces re-fitted and removed, the rest clustered as `segmentation` clusters
depth). Only points inside the shelf box count (`pointcloud.shelf_bounds`: floor and top board cropped).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.perception import pointcloud, segmentation as seg_mod, sensing
from gp3jax.perception.cloud_file import CloudFileError, PointFile
from gp3jax.perception.observation_checks import shelf_size_units
from gp3jax.perception.observed_viewpoints import check_trained
from gp3jax.planning import planner as planner_mod
from gp3jax.planning.config import PlannerConfig
from gp3jax.planning.observed_plan import Labels, ObservedPlan, _moves, parse_target, resolve_target
from gp3jax.types import Cloud, ShelfSpec
from gp3jax.world.geometry import PAPER_ANGLES, VIEW_RADIUS

SEGMENTATIONS = ("auto", "masks", "depth")  # as `gp3 plan --segmentation`: masks = the file's labels
BOX_MARGIN = 0.10  # m: points this close to the shelf's outer box count as on it
MIN_ON_SHELF = 0.10  # share of a cloud's points that must lie on or near the shelf


def parse_shelf(text: str) -> ShelfSpec:
    """'W,D,H' (metres) -> the shelf's inner box."""
    try:
        w, d, h = (float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"--shelf {text!r}: expected WIDTH,DEPTH,HEIGHT in metres, e.g. 0.40,0.28,0.30") from None
    size = np.array([w, d, h])
    if not np.all(np.isfinite(size)) or (size <= 0).any():
        raise ValueError(f"--shelf {text!r}: width, depth and height must be positive")

    try:
        shelf_size_units(size)
    except ValueError as e:
        raise ValueError(f"--shelf {text!r}: {str(e).split(': ', 1)[1]}") from None
    return ShelfSpec(width=w, depth=d, height=h)


def parse_pose(text: str) -> np.ndarray:
    """'X,Y,Z,QW,QX,QY,QZ' or 16 numbers of a row-major [4, 4] -> the shelf's pose [4, 4] in the cloud's frame."""
    try:
        v = np.array([float(x) for x in text.split(",")])
    except ValueError:
        v = np.zeros(0)
    if v.size == 7 and np.all(np.isfinite(v)) and abs(np.linalg.norm(v[3:]) - 1) < 1e-3:
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = seg_mod._quat_mat(v[3:]), v[:3]
        return m
    if v.size == 16 and np.all(np.isfinite(v)):
        m = v.reshape(4, 4)
        r = m[:3, :3]
        if np.allclose(m[3], [0, 0, 0, 1]) and np.allclose(r.T @ r, np.eye(3), atol=1e-3) and np.linalg.det(r) > 0:
            return m
    raise ValueError(f"--shelf-pose {text!r}: expected X,Y,Z,QW,QX,QY,QZ (a unit quaternion) or the 16 numbers of "
                     "a rigid [4, 4] pose, row by row")


def to_shelf_frame(xyz: np.ndarray, shelf_pose: np.ndarray | None) -> np.ndarray:
    """Points [P, 3] of a frame where the shelf stands at `shelf_pose` [4, 4] (None: the shelf frame) in the
    shelf frame."""
    if shelf_pose is None:
        return np.asarray(xyz, np.float64)
    return (np.asarray(xyz, np.float64) - shelf_pose[:3, 3]) @ shelf_pose[:3, :3]


def _on_shelf(xyz: np.ndarray, shelf: ShelfSpec) -> float:
    t, m = shelf.wall, BOX_MARGIN
    lo = np.array([-shelf.width / 2 - t - m, -m, -t - m])
    hi = np.array([shelf.width / 2 + t + m, shelf.depth + t + m, shelf.height + t + m])
    return float(np.all((xyz >= lo) & (xyz <= hi), axis=-1).mean())


def check_points(path: str, xyz: np.ndarray, shelf: ShelfSpec) -> None:
    """A CloudFileError for a cloud (shelf frame) that mostly misses the shelf, naming millimetres or centimetres
    where the points fit them."""
    share = _on_shelf(xyz, shelf)
    if share >= MIN_ON_SHELF:
        return
    lo, hi = np.percentile(xyz, [1, 99], axis=0)
    span = float((hi - lo).max())  # how far the points spread (m, were they metres)
    for unit, scale in (("millimetres", 1000.0), ("centimetres", 100.0)):
        if 0.05 <= span / scale <= 5.0 and _on_shelf(xyz / scale, shelf) >= 0.5:
            raise CloudFileError(path, f"the points look like {unit} (they span up to {np.abs(xyz).max():.4g}): "
                                 "give metres")
    raise CloudFileError(path, f"only {100 * share:.0f}% of the {len(xyz)} points lie on or near the "
                         f"{shelf.width:g} x {shelf.depth:g} x {shelf.height:g} m shelf: give them in the shelf "
                         "frame (origin on the floor at the middle of the front edge, x right, y in, z up) or pass "
                         "the shelf's pose in the cloud's frame (--shelf-pose)")


def inside_crop(xyz: np.ndarray, shelf: ShelfSpec) -> np.ndarray:
    """Which points [P, 3] (shelf frame) lie in the box the planner's clouds keep (`pointcloud.shelf_bounds`)."""
    lo, hi = pointcloud.shelf_bounds(shelf)
    return np.all((xyz >= lo) & (xyz <= hi), axis=-1)


def segment_points(xyz: np.ndarray, shelf: ShelfSpec, cfg: seg_mod.SegmentConfig = seg_mod.SegmentConfig()
                   ) -> np.ndarray:
    """Instance labels [P] (0.. left to right by centroid x, -1 background) of points [P, 3] in the shelf frame
    from geometry alone: the shelf's inner faces re-fitted to the points and removed (`segmentation.refine_box`),
    the rest clustered (`segmentation.cluster`), clusters under `cfg.min_points` points background."""
    p = np.asarray(xyz, np.float64)
    rough = (np.abs(p[:, 0]) < shelf.width / 2 + cfg.fit_band) & (p[:, 1] > -cfg.fit_band) \
        & (p[:, 1] < shelf.depth + cfg.fit_band) & (p[:, 2] > -cfg.fit_band) & (p[:, 2] < shelf.height + cfg.fit_band)
    faces = seg_mod.refine_box(p[rough], shelf, cfg.fit_band)
    keep = rough & seg_mod.inside_box(p, faces, cfg.wall_margin) & (p[:, 1] > 0.0)
    lab = np.full(len(p), -1, np.int64)
    lab[keep] = seg_mod.cluster(p[keep], cfg)
    n = int(lab.max()) + 1
    counts = np.bincount(lab[lab >= 0], minlength=n)
    big = np.flatnonzero(counts >= cfg.min_points)
    cx = np.array([p[lab == s, 0].mean() for s in big])
    remap = np.full(n + 1, -1, np.int64)
    remap[big[np.argsort(cx, kind="stable")]] = np.arange(len(big))
    return remap[lab]


def label_points(pf: PointFile, shelf: ShelfSpec, segmentation: str = "auto", shelf_pose: np.ndarray | None = None,
                 cfg: seg_mod.SegmentConfig = seg_mod.SegmentConfig(), path: str = "the cloud") -> Labels:
    """Slots [P] of a cloud's points (shelf frame, `Labels.points` [P, 3]): from the file's labels ("masks", or
    "auto" where it has them; source "labels") or from geometry ("depth", or "auto" without labels)."""
    if segmentation not in SEGMENTATIONS:
        raise ValueError(f"unknown segmentation {segmentation!r}: expected one of {SEGMENTATIONS}")
    xyz = to_shelf_frame(pf.xyz, shelf_pose)
    check_points(path, xyz, shelf)
    inside = inside_crop(xyz, shelf)
    if segmentation == "masks" and pf.labels is None:
        raise CloudFileError(path, "has no per-point label property (one of label, instance, segment, ...), and "
                             "segmentation 'masks' needs one (or use 'depth': segments from the points' geometry)")
    if segmentation == "depth" or pf.labels is None:
        slots = np.where(inside, segment_points(xyz, shelf, cfg), -1)
        return Labels(slots, "depth", np.arange(int(slots.max(initial=-1)) + 1), xyz, np.ones(len(xyz), bool))
    lab = np.where(inside, pf.labels, -1)
    ids = np.unique(lab[lab >= 0])
    slots = np.full(len(lab), -1, np.int64)
    slots[lab >= 0] = np.searchsorted(ids, lab[lab >= 0])
    return Labels(slots, "labels", ids, xyz, np.ones(len(xyz), bool))


def build_cloud(xyz: np.ndarray, slots: np.ndarray, viewpoints: Any, shelf: ShelfSpec, num_points: int,
                num_slots: int, seed: int = 0, samples: int = 1) -> Cloud:
    """The planner's Cloud of points [P, 3] (shelf frame) with slots [P]: in the front viewpoint's camera frame,
    cropped as `pointcloud.merge_views` crops, `num_points` of them drawn by `pointcloud.sample_balanced` (all of
    them, in the file's order, where there are no more; every sampling is then the same)."""
    pos, quat = viewpoints.poses(shelf)
    f = viewpoints.front_index
    rot = seg_mod._quat_mat(quat[f])
    front = (np.asarray(xyz, np.float64) - pos[f]) @ rot  # camera frame: R^T (p - t)
    ok = inside_crop(xyz, shelf) & (slots < num_slots)
    obj = np.where(ok, slots, -1).astype(np.int32)
    if ok.sum() <= num_points:
        idx = np.flatnonzero(ok)
        valid = np.zeros(num_points, bool)
        valid[: len(idx)] = True
        pad = lambda a, fill: np.concatenate([a, np.full((num_points - len(a),) + a.shape[1:], fill, a.dtype)])  # noqa: E731
        one = Cloud(xyz=jnp.asarray(pad(front[idx].astype(np.float32), 0.0)),
                    obj=jnp.asarray(pad(obj[idx], -1)), valid=jnp.asarray(valid))
        return one if samples == 1 else jax.tree.map(lambda x: jnp.stack([x] * samples), one)
    key = jax.random.key(seed)
    keys = [key] + [jax.random.fold_in(key, r) for r in range(1, samples)]
    xyz_j, obj_j, ok_j = jnp.asarray(front, jnp.float32), jnp.asarray(obj), jnp.asarray(ok)
    clouds = []
    for k in keys:
        idx = pointcloud.sample_balanced(k, obj_j, ok_j, num_points, num_slots)
        valid = ok_j[idx]
        clouds.append(Cloud(xyz=jnp.where(valid[:, None], xyz_j[idx], 0.0), obj=jnp.where(valid, obj_j[idx], -1),
                            valid=valid))
    return clouds[0] if samples == 1 else jax.tree.map(lambda *x: jnp.stack(x), *clouds)


def planner_for(shelf: ShelfSpec, angles, num_objects: int = 0, **config: Any):
    """The shipped GP3 planner on the default viewpoints at `angles` about `shelf`, with object slots for
    `num_objects` (at least the config's)."""
    check_trained(angles, "--angles")
    cfg = PlannerConfig(**config)
    if num_objects > cfg.num_slots:
        cfg = PlannerConfig(**{**config, "num_slots": int(num_objects)})
    return planner_mod.Planner.pretrained(cfg, viewpoints=sensing.Viewpoints(tuple(float(a) for a in angles)),
                                          shelf=shelf)


def plan_cloud(pf: PointFile, shelf: ShelfSpec, target: str | int, planner: Any = None, angles=None,
               segmentation: str = "auto", shelf_pose: np.ndarray | None = None, num_points: int = 1024,
               seed: int = 0, labels: Labels | None = None, path: str = "the cloud") -> ObservedPlan:
    """Label a cloud's points (or take `labels` from `label_points`), find the target (`point:X,Y,Z` or an index:
    a label id, or a segment), plan with `planner` (default `planner_for(shelf, angles)`, angles default the
    paper's) and describe every move, approaches from the default viewpoints."""

    labels = labels or label_points(pf, shelf, segmentation, shelf_pose, path=path)
    if labels.num_objects == 0:
        raise ValueError("no objects: " + (f"no labelled point ({pf.label_field} >= 0) lies on the shelf"
                                           if labels.source == "labels" else
                                           "segmenting the points found nothing on the shelf"))
    if not isinstance(target, (int, np.integer)) and parse_target(target)[0] == "pixel":
        raise ValueError(f"target {target!r}: a point cloud has no pixels: give point:X,Y,Z (metres, shelf frame) "
                         "or an object index")
    slot = resolve_target(target, labels)
    angles = tuple(float(a) for a in (planner.angles if planner is not None else angles or PAPER_ANGLES))
    planner = planner or planner_for(shelf, angles, labels.num_objects)
    s = planner.config.num_slots
    if labels.num_objects > s:
        raise ValueError(f"{labels.num_objects} objects in the cloud but the planner has {s} object slots")
    viewpoints = sensing.Viewpoints(angles)
    cloud = build_cloud(labels.points, labels.slots, viewpoints, shelf, num_points, s, seed,
                        planner.config.cloud_samples)
    plan = planner.plan(cloud, slot, seed=seed)
    return ObservedPlan(plan=plan, target=slot, labels=labels,
                        moves=_moves(plan, slot, labels, angles, shelf, VIEW_RADIUS,
                                     view_xy=viewpoints.poses(shelf)[0][:, :2]))
