"""Object instances from depth alone: shelf removal by its known box, clustering of the merged cloud, labels back
to every view's pixels. numpy and scipy only.

Steps (`segment`):

1. Every view's returns are deprojected and put in the shelf frame (`shelf_points`); each keeps its pixel.
2. Depth noise is damped per view by a 3 x 3 median over neighbours within `SegmentConfig.smooth_band` of a
   pixel's depth (`smooth_depth`), so that depth edges between objects stay sharp.
3. The shelf is removed by its box, refined on the data (`refine_box`): each inner face (floor, top, side and
   back walls) is re-fitted as a plane to the points near where the box says it is, so that a shelf pose off by
   a few millimetres and degrees still removes the shelf. Points within `wall_margin` of a fitted face, or
   outside it, are background.
4. The remaining points of all views together are clustered on a voxel grid (`cluster`): voxels holding at
   least `min_voxel_points` points are joined with their 26 neighbours (Euclidean clustering at the voxel
   size), in the top view or in 3-D (`SegmentConfig.mode`). Shelf objects stand upright, so the top view joins
   an object's faces seen from different heights; separate objects stay apart where their gap is wider than a
   voxel. In the top view two neighbour cells stay apart where their heights (the highest point of each cell's
   3 x 3 neighbourhood) differ by more than `height_step`: touching objects of different heights; two clusters
   so parted whose highest points agree within `height_step` join again (one object's sparsely seen rim).
   Clusters of fewer than `min_points` points are background.
5. Top-view clusters of touching objects are split along the depth views' edges (`segmentation_edges.split`,
   `SegmentConfig.edges`): steps and concave creases in each view, and valleys of each view's front profile.
6. Clustering the views' points in one frame associates them across views: every pixel takes the label of its
   point. Labels are numbered 0.. by the clusters' centroid x (left to right), -1 background.
"""

from __future__ import annotations

from dataclasses import dataclass, replace as dataclasses_replace

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from gp3jax.perception.segmentation_edges import EdgeConfig, split as split_edges
from gp3jax.types import Intrinsics, ShelfSpec

MODES = ("density", "topview", "voxel")


@dataclass(frozen=True)
class SegmentConfig:
    """voxel: grid cell (metres); mode: "topview" (cells over x, y, all heights together) or "voxel" (3-D);
    min_voxel_points: a cell needs this many points to join a cluster (sparser cells are noise, and their points
    take the label of an occupied neighbour cell where there is one); min_points: smaller clusters are background;
    split_levels: how many occupancy thresholds above
    the base one a cluster is re-labelled at to find cores of several objects bridged by noise (0: never split);
    wall_margin: points this close to a fitted shelf face are shelf (metres); fit_band: points this close to
    where the box puts a face are used to re-fit it; smooth_band: the depth median's neighbourhood (metres),
    0 for no smoothing. radius, link, min_density: the "density" mode's (`_density_cluster`), a top-view
    density clustering kept for comparison. height_step: top-view neighbour cells whose heights differ by more
    stay apart (metres, 0: never; module docstring, step 4); edges: the split of touching objects along the
    views' edges ("topview" mode; None: no split)."""

    voxel: float = 0.005
    mode: str = "topview"
    min_voxel_points: int = 2
    min_points: int = 30
    wall_margin: float = 0.006
    fit_band: float = 0.03
    smooth_band: float = 0.0
    split_levels: int = 0
    radius: float = 0.005
    link: float = 0.004
    min_density: float = 10.0
    height_step: float = 0.008
    edges: EdgeConfig | None = EdgeConfig()

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown segmentation mode {self.mode!r}: expected one of {MODES}")
        if self.voxel <= 0 or self.wall_margin < 0 or self.fit_band <= 0 or self.smooth_band < 0 \
                or self.height_step < 0:
            raise ValueError("voxel and fit_band must be positive, wall_margin, smooth_band and height_step >= 0")
        if self.min_voxel_points < 1 or self.min_points < 1 or self.split_levels < 0:
            raise ValueError("min_voxel_points and min_points must be at least 1, split_levels >= 0")


@dataclass(frozen=True)
class Segmentation:
    """labels [K, H, W] int32: segment of each pixel, -1 background or no return; centroids [N, 3] (shelf frame,
    metres) and point counts [N] of the segments 0..N-1."""

    labels: np.ndarray
    centroids: np.ndarray
    counts: np.ndarray

    @property
    def num_segments(self) -> int:
        return int(len(self.counts))


def _rays(intr: Intrinsics) -> np.ndarray:
    u = (np.arange(intr.width) + 0.5 - intr.cx) / intr.fx
    v = (np.arange(intr.height) + 0.5 - intr.cy) / intr.fy
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv, np.ones_like(uu)], axis=-1)


def _quat_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def smooth_depth(depth: np.ndarray, band: float) -> np.ndarray:
    """Depth [..., H, W] with each valid pixel replaced by the median of its 3 x 3 neighbours (itself included)
    whose depth lies within `band` metres of its own; NaN stays NaN."""
    if band <= 0:
        return depth
    pad = np.pad(depth, [(0, 0)] * (depth.ndim - 2) + [(1, 1), (1, 1)], constant_values=np.nan)
    h, w = depth.shape[-2:]
    stack = np.stack([pad[..., i:i + h, j:j + w] for i in range(3) for j in range(3)], axis=-1)
    near = np.abs(stack - depth[..., None]) <= band
    with np.errstate(all="ignore"):
        med = np.nanmedian(np.where(near, stack, np.nan), axis=-1)
    return np.where(np.isnan(depth), np.nan, med).astype(depth.dtype)


def shelf_points(depth: np.ndarray, intrinsics: tuple[Intrinsics, ...] | Intrinsics, cam_pos: np.ndarray,
                 cam_quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shelf-frame points [K, H, W, 3] of depth [K, H, W] (NaN = no return) and which pixels returned [K, H, W];
    cam_pos [K, 3], cam_quat [K, 4] camera-to-shelf, OpenCV axes."""
    k = depth.shape[0]
    intr = (intrinsics,) * k if isinstance(intrinsics, Intrinsics) else tuple(intrinsics)
    ok = np.isfinite(depth) & (depth > 0)
    pts = np.empty(depth.shape + (3,), np.float64)
    for v in range(k):
        cam = np.where(ok[v], depth[v], 0.0)[..., None] * _rays(intr[v])
        pts[v] = cam @ _quat_mat(cam_quat[v]).T + np.asarray(cam_pos[v], np.float64)
    return pts, ok


# Inner faces of the shelf box: (axis, side) with side -1 for the face at the low end of that axis.
_FACES = (("floor", 2, -1), ("top", 2, 1), ("left", 0, -1), ("right", 0, 1), ("back", 1, 1))


def _face_offset(shelf: ShelfSpec, axis: int, side: int) -> float:
    if axis == 0:
        return side * shelf.width / 2
    if axis == 1:
        return shelf.depth
    return 0.0 if side < 0 else shelf.height


def refine_box(points: np.ndarray, shelf: ShelfSpec, band: float = 0.03, iters: int = 3
               ) -> list[tuple[np.ndarray, float]]:
    """The shelf's inner faces fitted to points [P, 3] (shelf frame): a list of (unit normal n [3] pointing into
    the shelf, offset c) with n . x + c = 0 on the face. A face is started where the box puts it and re-fitted by
    least squares to the points within `band` of it (then within band / 3, `iters` times); a face with too
    few points nearby keeps the box's plane."""
    faces = []
    for _, axis, side in _FACES:
        n = np.zeros(3)
        n[axis] = -side  # into the shelf
        c = -float(n @ (np.eye(3)[axis] * _face_offset(shelf, axis, side)))
        width = band
        for _ in range(iters):
            d = points @ n + c
            near = points[np.abs(d) < width]
            if len(near) < 50:
                break
            centre = near.mean(axis=0)
            _, _, vt = np.linalg.svd(near - centre, full_matrices=False)
            m = vt[-1] * np.sign(vt[-1] @ n)
            if m @ n < np.cos(np.radians(10)):  # not this face: keep the last fit
                break
            n, c = m, -float(m @ centre)
            width = band / 3
        faces.append((n, c))
    return faces


def inside_box(points: np.ndarray, faces: list[tuple[np.ndarray, float]], margin: float) -> np.ndarray:
    """Which points [P, 3] lie more than `margin` inside every face."""
    keep = np.ones(len(points), bool)
    for n, c in faces:
        keep &= points @ n + c > margin
    return keep


def _grid(points: np.ndarray, cfg: SegmentConfig) -> tuple[np.ndarray, np.ndarray]:
    """Cell index of every point [P] (flat) and the point count of every cell (an array of the grid's shape)."""
    dims = 2 if cfg.mode == "topview" else 3
    lo = points[:, :dims].min(axis=0)
    cell = np.floor((points[:, :dims] - lo) / cfg.voxel).astype(np.int64)
    shape = tuple(cell.max(axis=0) + 1)
    flat = np.ravel_multi_index(cell.T, shape)
    return flat, np.bincount(flat, minlength=int(np.prod(shape))).reshape(shape)


def _split(count: np.ndarray, member: np.ndarray, cfg: SegmentConfig) -> np.ndarray | None:
    """Cells of one cluster (`member`, grid-shaped bool) relabelled 1.. when raising the occupancy threshold
    leaves two or more cores of `min_points` points each; every cell then joins its nearest core. None when no
    threshold up to `split_levels` above the base one splits the cluster."""
    structure = np.ones((3,) * count.ndim)
    for t in range(cfg.min_voxel_points + 1, cfg.min_voxel_points + 1 + cfg.split_levels):
        cores, n = ndimage.label(member & (count >= t), structure=structure)
        if n < 2:
            if n == 0:
                return None
            continue
        size = ndimage.sum(count, cores, index=np.arange(1, n + 1))
        big = np.flatnonzero(size >= cfg.min_points) + 1
        if len(big) < 2:
            continue
        core = np.where(np.isin(cores, big), cores, 0)
        _, nearest = ndimage.distance_transform_edt(core == 0, return_indices=True)
        out = core[tuple(nearest)]
        return np.where(member, out, 0)
    return None


def _disk(radius_cells: float) -> np.ndarray:
    r = int(np.floor(radius_cells))
    y, x = np.mgrid[-r:r + 1, -r:r + 1]
    return (x * x + y * y <= radius_cells ** 2 + 1e-9)


def _density_cluster(points: np.ndarray, cfg: SegmentConfig) -> np.ndarray:
    """Top-view density clustering on a grid of `cfg.voxel` cells: a cell is a core where the points within
    `cfg.radius` of it number at least `cfg.min_density`; cores closer than `cfg.link` join; other points take
    the label of the nearest core within `cfg.radius`."""
    flat, count = _grid(points, dataclasses_replace(cfg, mode="topview"))
    dens = ndimage.convolve(count.astype(np.float64), _disk(cfg.radius / cfg.voxel).astype(np.float64),
                            mode="constant")
    core = (count > 0) & (dens >= cfg.min_density)
    linked = ndimage.binary_dilation(core, structure=_disk(cfg.link / cfg.voxel / 2))
    lab, _ = ndimage.label(linked, structure=np.ones((3, 3)))
    lab = np.where(core, lab, 0)
    dist, ind = ndimage.distance_transform_edt(lab == 0, return_indices=True)
    lab = np.where(dist * cfg.voxel <= cfg.radius, lab[tuple(ind)], 0)
    return lab.ravel()[flat].astype(np.int32) - 1


def _height_components(points: np.ndarray, flat: np.ndarray, count: np.ndarray, occ: np.ndarray, step: float
                       ) -> tuple[np.ndarray, int]:
    """Top-view components (as `ndimage.label`: grid-shaped labels 1..n on the occupied cells `occ`, 0 elsewhere)
    of occupied cells joined with their 8 neighbours unless their heights differ by more than `step` metres. A
    cell's height is the highest point of the cells with points in its 3 x 3 neighbourhood, so that a cell whose
    few points all lie low takes its object's height from a neighbour. Two components parted only by such cuts
    join again where their highest points lie within `step` of each other: what parted them was a low-sampled rim
    of one object, not a step between two objects."""
    shape = count.shape
    top = np.full(count.size, -np.inf)
    np.maximum.at(top, flat, points[:, 2])
    top = top.reshape(shape)
    height = ndimage.grey_dilation(np.where(count > 0, top, -1.0), size=(3, 3), mode="constant", cval=-1.0)
    ids = np.arange(count.size).reshape(shape)
    keep, cut = [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = (slice(0, shape[0] - di), slice(max(0, -dj), shape[1] - max(0, dj)))
        b = (slice(di, shape[0]), slice(max(0, dj), shape[1] + min(0, dj)))
        both = occ[a] & occ[b]
        near = both & (np.abs(height[a] - height[b]) <= step)
        keep.append((ids[a][near], ids[b][near]))
        cut.append((ids[a][both & ~near], ids[b][both & ~near]))

    def components(pairs: list[tuple[np.ndarray, np.ndarray]], size: int) -> np.ndarray:
        r = np.concatenate([p[0] for p in pairs])
        c = np.concatenate([p[1] for p in pairs])
        graph = sparse.coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(size, size))
        return csgraph.connected_components(graph, directed=False)[1]

    comp = components(keep, count.size)
    highest = np.full(int(comp.max()) + 1, -np.inf)
    np.maximum.at(highest, comp[occ.ravel()], top.ravel()[occ.ravel()])
    ca, cb = comp[np.concatenate([p[0] for p in cut])], comp[np.concatenate([p[1] for p in cut])]
    same = (ca != cb) & (np.abs(highest[ca] - highest[cb]) <= step)
    comp = components([(ca[same], cb[same])], len(highest))[comp]
    _, number = np.unique(np.where(occ.ravel(), comp, -1), return_inverse=True)
    number = number.reshape(shape)
    if occ.all():  # no unoccupied cell (-1, sorted first) took number 0
        number = number + 1
    return number, int(number.max())


def cluster(points: np.ndarray, cfg: SegmentConfig) -> np.ndarray:
    """Cluster labels [P] (0.., -1 noise) of points [P, 3] by connected occupied cells (module docstring)."""
    if len(points) == 0:
        return np.zeros(0, np.int32)
    if cfg.mode == "density":
        return _density_cluster(points, cfg)
    flat, count = _grid(points, cfg)
    occ = count >= cfg.min_voxel_points
    if cfg.mode == "topview" and cfg.height_step > 0:
        grid, n = _height_components(points, flat, count, occ, cfg.height_step)
    else:
        grid, n = ndimage.label(occ, structure=np.ones((3,) * count.ndim))
    # Points of sparse cells take the label of an occupied cell next to theirs, where one is.
    near = ndimage.grey_dilation(grid, size=(3,) * count.ndim)
    grid = np.where(occ, grid, np.where(count > 0, near, 0))
    if cfg.split_levels:
        nxt = n + 1
        for c, box in enumerate(ndimage.find_objects(grid), start=1):
            if box is None:
                continue
            member = grid[box] == c
            parts = _split(count[box], member, cfg)
            if parts is None:
                continue
            sub = grid[box]
            for part in range(2, int(parts.max()) + 1):
                if (parts == part).any():
                    sub[parts == part] = nxt
                    nxt += 1
    return grid.ravel()[flat].astype(np.int32) - 1


def segment(depth: np.ndarray, intrinsics: tuple[Intrinsics, ...] | Intrinsics, cam_pos: np.ndarray,
            cam_quat: np.ndarray, shelf: ShelfSpec, cfg: SegmentConfig = SegmentConfig()) -> Segmentation:
    """Instance labels of every pixel of depth [K, H, W] (metres, NaN = no return) seen from camera-to-shelf
    poses cam_pos [K, 3], cam_quat [K, 4] (module docstring)."""
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    smoothed = smooth_depth(depth, cfg.smooth_band)
    pts, ok = shelf_points(smoothed, intrinsics, cam_pos, cam_quat)
    flat, okf = pts.reshape(-1, 3), ok.reshape(-1)
    idx = np.flatnonzero(okf)
    p = flat[idx]
    rough = (np.abs(p[:, 0]) < shelf.width / 2 + cfg.fit_band) & (p[:, 1] > -cfg.fit_band) \
        & (p[:, 1] < shelf.depth + cfg.fit_band) & (p[:, 2] > -cfg.fit_band) & (p[:, 2] < shelf.height + cfg.fit_band)
    faces = refine_box(p[rough], shelf, cfg.fit_band)
    keep = rough & inside_box(p, faces, cfg.wall_margin) & (p[:, 1] > 0.0)
    lab = np.full(len(p), -1, np.int32)
    lab[keep] = cluster(p[keep], cfg)
    if cfg.edges is not None and cfg.mode == "topview" and (lab >= 0).any():
        image = np.full(len(flat), -1, np.int64)
        image[idx] = lab
        image = split_edges(image.reshape(depth.shape), smoothed, pts, intrinsics, cam_pos, cfg.edges)
        lab = image.reshape(-1)[idx].astype(np.int32)
    n = int(lab.max()) + 1
    counts = np.bincount(lab[lab >= 0], minlength=n)
    big = np.flatnonzero(counts >= cfg.min_points)
    cent = np.array([p[lab == s].mean(axis=0) for s in big]).reshape(-1, 3)
    order = big[np.argsort(cent[:, 0], kind="stable")] if len(big) else big
    remap = np.full(n + 1, -1, np.int32)
    remap[order] = np.arange(len(order), dtype=np.int32)
    labels = np.full(len(flat), -1, np.int32)
    labels[idx] = remap[lab]
    cent = cent[np.argsort(cent[:, 0], kind="stable")] if len(big) else cent
    return Segmentation(labels=labels.reshape(depth.shape), centroids=cent,
                        counts=counts[order].astype(np.int64))


def largest(seg: Segmentation, n: int, keep: int = -1) -> Segmentation:
    """The n segments of the most points (segment `keep` always among them, where >= 0), the others turned to
    background; the kept ones numbered 0..n-1 in their order. For a planner of n slots: the fragments left out are
    the small glimpses of objects seen only through gaps."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if seg.num_segments <= n:
        return seg
    rank = np.argsort(-seg.counts, kind="stable")
    if keep >= 0 and keep not in rank[:n]:
        rank = np.concatenate([[keep], rank[rank != keep]])
    kept = np.sort(rank[:n])
    remap = np.full(seg.num_segments + 1, -1, np.int32)  # index -1 (background) stays -1
    remap[kept] = np.arange(n, dtype=np.int32)
    return Segmentation(labels=remap[seg.labels], centroids=seg.centroids[kept], counts=seg.counts[kept])


# ---------------------------------------------------------------------------------------------------------------
# Scoring against ground truth


def iou_matrix(labels: np.ndarray, truth: np.ndarray, num_pred: int, num_true: int) -> np.ndarray:
    """Pixel IoU [num_pred, num_true] between predicted segments and true objects (any shape, -1 background)."""
    p, t = labels.ravel(), truth.ravel()
    both = (p >= 0) & (t >= 0)
    inter = np.zeros((num_pred, num_true))
    np.add.at(inter, (p[both], t[both]), 1)
    ps = np.bincount(p[p >= 0], minlength=num_pred)[:num_pred]
    ts = np.bincount(t[t >= 0], minlength=num_true)[:num_true]
    union = ps[:, None] + ts[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1), 0.0)


def match(labels: np.ndarray, truth: np.ndarray, num_true: int, iou: float = 0.5, min_true_pixels: int = 1
          ) -> dict:
    """Object-level agreement of predicted labels with true ids (same shape, -1 background): a predicted
    segment and a true object match when their pixel IoU is at least `iou` (above 0.5 a match is one-to-one).
    True objects with fewer than `min_true_pixels` pixels do not count. Returns matched (pred -> true, -1 none),
    per-object iou_best [num_true], true_pixels [num_true], counts tp / num_pred / num_true, precision, recall
    and point_accuracy (returned pixels labelled right: background as background, an object's pixels with the
    segment matched to it)."""
    num_pred = int(labels.max()) + 1 if labels.size else 0
    m = iou_matrix(labels, truth, num_pred, num_true)
    true_px = np.bincount(truth[truth >= 0].ravel(), minlength=num_true)[:num_true]
    seen = true_px >= min_true_pixels
    matched = np.full(num_pred, -1, np.int64)
    for s in range(num_pred):
        j = int(np.argmax(m[s])) if num_true else -1
        if j >= 0 and m[s, j] >= iou and seen[j]:
            matched[s] = j
    tp = int((matched >= 0).sum())
    # Every prediction matched to an unseen object is neither right nor wrong: leave it out of precision.
    pred_counted = int(num_pred - sum(1 for s in range(num_pred) if matched[s] < 0 and num_true
                                      and not seen[int(np.argmax(m[s]))] and m[s].max() >= iou))
    lab = np.where(labels >= 0, np.append(matched, -2)[np.where(labels >= 0, labels, num_pred)], -1)
    returned = (truth >= 0) | (labels >= 0)
    correct = (lab == truth) & returned
    return {"matched": matched, "iou_best": m.max(axis=0) if num_pred else np.zeros(num_true),
            "true_pixels": true_px, "tp": tp, "num_pred": pred_counted, "num_true": int(seen.sum()),
            "precision": tp / pred_counted if pred_counted else 1.0,
            "recall": tp / int(seen.sum()) if seen.any() else 1.0,
            "point_accuracy": float(correct.sum() / max(returned.sum(), 1))}
