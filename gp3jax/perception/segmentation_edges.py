"""Touching objects apart: the depth views' edges cut the pixels of one top-view cluster, and a cluster whose
views' surfaces fall apart along the cuts is split. numpy and scipy only; `segmentation.segment` calls `split`.

The top view (`segmentation.cluster`) joins objects closer than about a grid cell, and on a shelf objects touch.
Each depth view still shows most such pairs apart: one object occludes the other (a step in depth), or their
faces meet in a concave crease (a valley; shelf objects are convex, so a valley is where two meet). Steps:

1. Cuts between horizontally or vertically adjacent pixels of one cluster:
   * a step or a crease (`link_cuts`, each view on its own, in inverse depth, where a plane is a straight line
     along any image row or column): the line through the `step_width` pixels on each side of the link misses
     the pixel across it by more than `k_step` noise std (the camera's depth noise, `noise_sigma0 +
     noise_sigma2 * z^2`), the two misses of opposite sign (an occluding contour), or both pixels lie nearer the
     camera than the other side's line by more than `k_valley` std (a concave crease);
   * a profile valley (`profile_cuts`): objects are upright prisms, so every row of a face at one azimuth about
     the camera lies at one horizontal range. Per view and cluster, the front range in each azimuth bin (one pixel
     wide) is the median of its nearest points, tens of them; where two straight runs of `profile_width` bins
     (rms below `profile_linearity` metres) meet in a valley deeper than `profile_valley` metres, every link of
     the cluster's pixels across that azimuth is cut.
2. Patches: connected components of a cluster's pixels through uncut links, view by view, leaving out the pixels
   within `grow` pixels of a step or crease cut, so that a gap of a pixel or two in a cut line does not join two
   objects (a profile valley cuts every row, and leaves out no pixel).
3. Parts: patches of `min_patch` pixels or more join, across views, where their points share at least `overlap`
   of the smaller patch's voxels (cells of `voxel` metres: one surface seen twice); joined patches of `min_part`
   pixels in all are a part. A cluster with fewer than two parts stays whole.
4. Every pixel of a split cluster takes the part of the nearest point (3-D) of the parts' patches.
5. Two parts whose boundary in the views holds at least `remerge` times as many uncut links as cut ones join
   again (the pieces of one object that no view saw whole, such as the two sides of an object behind a post).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from gp3jax.types import Intrinsics


@dataclass(frozen=True)
class EdgeConfig:
    """noise_sigma0, noise_sigma2: the depth noise model (std sigma0 + sigma2 z^2, metres; as `sensing.DepthNoise`)
    the thresholds k_step and k_valley are counted in; step_width, profile_width: pixels (azimuth bins) on each
    side of a link that its lines are fitted to; profile_valley, profile_linearity: metres;
    profile_min_points: the points an azimuth bin needs to have a front range; grow: pixels next to a cut left out
    of the patches; voxel (metres), overlap, min_patch, min_part, remerge: module docstring, steps 3 and 5."""

    noise_sigma0: float = 0.001
    noise_sigma2: float = 0.0025
    step_width: int = 2
    k_step: float = 2.0
    k_valley: float = 3.0
    profile_width: int = 3
    profile_valley: float = 0.002
    profile_linearity: float = 0.0015
    profile_min_points: int = 3
    grow: int = 1
    voxel: float = 0.008
    overlap: float = 0.25
    min_patch: int = 20
    min_part: int = 40
    remerge: float = 1.0

    def __post_init__(self) -> None:
        if self.step_width < 2 or self.profile_width < 2:
            raise ValueError("step_width and profile_width must be at least 2")
        if self.voxel <= 0 or not 0 < self.overlap <= 1 or self.noise_sigma0 <= 0 or self.noise_sigma2 < 0:
            raise ValueError("voxel and noise_sigma0 must be positive, overlap in (0, 1], noise_sigma2 >= 0")
        if self.grow < 0 or self.min_patch < 1 or self.min_part < 1 or self.remerge <= 0:
            raise ValueError("grow must be >= 0, min_patch and min_part >= 1, remerge > 0")


def _links(shape: tuple[int, ...], axis: int) -> tuple[tuple[slice, ...], tuple[slice, ...]]:
    """Index pairs (a, b) of the links along `axis`: a[...] and b[...] are the pixels i and i + 1."""
    a, b = [slice(None)] * len(shape), [slice(None)] * len(shape)
    a[axis], b[axis] = slice(0, shape[axis] - 1), slice(1, shape[axis])
    return tuple(a), tuple(b)


def _runs(q: np.ndarray, w: int) -> dict[str, np.ndarray]:
    """Line fits over the w values on each side of every link along the last axis of q [..., n] (NaN = no value):
    for link i (values i and i + 1) the left run is i - w + 1 .. i, the right one i + 1 .. i + w. Returns
    [..., n - 1] arrays of each run's mean (qL, qR) and slope per pixel (bL, bR), NaN where a run runs off the axis
    or holds a NaN."""
    n = q.shape[-1]
    ok = np.isfinite(q)
    q0 = np.where(ok, q, 0.0)
    zero = np.zeros(q.shape[:-1] + (1,))
    # Sums over the runs starting at 0 .. n - w, from prefix sums: count, sum of q, sum of index * q.
    cnt, s1, sj = (p[..., w:] - p[..., :-w] for p in (np.concatenate([zero, np.cumsum(x, axis=-1)], axis=-1)
                                                     for x in (ok.astype(np.float64), q0, q0 * np.arange(n))))
    start = np.arange(n - w + 1, dtype=np.float64)
    full = cnt == w
    mean = np.where(full, s1 / w, np.nan)
    slope = np.where(full, (sj - (start + (w - 1) / 2.0) * s1) / (w * (w * w - 1) / 12.0), np.nan)
    pad = np.full(mean.shape[:-1] + (w - 1,), np.nan)
    out = {}
    for name, x in (("q", mean), ("b", slope)):
        out[name + "L"] = np.concatenate([pad, x[..., :n - w]], axis=-1)  # link i: the run from i - w + 1
        out[name + "R"] = np.concatenate([x[..., 1:], pad], axis=-1)  # link i: the run from i + 1
    return out


def link_cuts(depth: np.ndarray, cfg: EdgeConfig, axis: int) -> np.ndarray:
    """Which links along `axis` (2: horizontal, 1: vertical) of depth [K, H, W] (metres, NaN = no return) show a
    step or a crease (module docstring, step 1): bool [K, H, W - 1] or [K, H - 1, W]."""
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.moveaxis(1.0 / depth, axis, -1)
        sig = np.moveaxis((cfg.noise_sigma0 + cfg.noise_sigma2 * depth ** 2) / depth ** 2, axis, -1)
    s = np.fmax(sig[..., :-1], sig[..., 1:])
    qa, qb = q[..., :-1], q[..., 1:]
    w = cfg.step_width
    st = _runs(q, w)
    # Each side's line at the pixel across the link (w + 1) / 2 pixels past its window's centre.
    ahead = (w + 1) / 2.0
    sd = np.sqrt(1.0 + 1.0 / w + ahead * ahead * 12.0 / (w * (w * w - 1)))
    with np.errstate(invalid="ignore"):
        rl = (qb - (st["qL"] + st["bL"] * ahead)) / (s * sd)  # > 0: pixel i + 1 nearer than the left line
        rr = (qa - (st["qR"] - st["bR"] * ahead)) / (s * sd)
        step = (np.sign(rl) != np.sign(rr)) & (np.minimum(np.abs(rl), np.abs(rr)) > cfg.k_step)
        crease = (rl > cfg.k_valley) & (rr > cfg.k_valley)
        full = np.isfinite(rl) & np.isfinite(rr)
        cut = np.where(full, step | crease, np.abs(qa - qb) / s > 3 * cfg.k_step)
    return np.moveaxis(cut, -1, axis)


def _lines(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """Total least-squares lines through points (x, y) [..., n]: centre (cx, cy), unit normal (nx, ny) pointing
    to the origin's side, and rms distance of the points from the line."""
    cx, cy = x.mean(-1), y.mean(-1)
    dx, dy = x - cx[..., None], y - cy[..., None]
    sxx, syy, sxy = (dx * dx).sum(-1), (dy * dy).sum(-1), (dx * dy).sum(-1)
    lam = (sxx + syy) / 2 - np.sqrt(np.maximum((sxx - syy) ** 2 / 4 + sxy * sxy, 0.0))  # smallest eigenvalue
    nx, ny = sxy, lam - sxx
    flat = np.abs(nx) + np.abs(ny) < 1e-300
    nx, ny = np.where(flat, lam - syy, nx), np.where(flat, sxy, ny)
    norm = np.hypot(nx, ny)
    norm = np.where(norm > 0, norm, 1.0)
    nx, ny = nx / norm, ny / norm
    away = nx * cx + ny * cy > 0
    nx, ny = np.where(away, -nx, nx), np.where(away, -ny, ny)
    return cx, cy, nx, ny, np.sqrt(np.maximum(lam, 0.0) / x.shape[-1])


def profile_cuts(labels: np.ndarray, points: np.ndarray, cam_xy: np.ndarray, fx: np.ndarray, cfg: EdgeConfig
                 ) -> np.ndarray:
    """Horizontal links [K, H, W - 1] across a valley of their cluster's front profile (module docstring, step 1):
    labels [K, H, W] (cluster, -1 none), points [K, H, W, 3] (shelf frame, metres), cam_xy [K, 2] the cameras'
    positions in the top view, fx [K] their focal lengths (pixels: an azimuth bin is 1 / fx radians)."""
    fg = labels >= 0
    k, h, w = labels.shape
    if not fg.any():
        return np.zeros((k, h, w - 1), bool)
    d = points[..., :2] - cam_xy[:, None, None, :]
    theta = np.arctan2(d[..., 0], d[..., 1])  # azimuth about the shelf's depth axis, radians
    rho = np.hypot(d[..., 0], d[..., 1])
    dth = 1.0 / np.asarray(fx, np.float64)
    t0 = np.array([theta[v][fg[v]].min() if fg[v].any() else 0.0 for v in range(k)])
    _, cid = np.unique(labels[fg], return_inverse=True)
    nc = int(cid.max()) + 1
    cl = np.zeros(labels.shape, np.int64)
    cl[fg] = cid
    bins = np.where(fg, np.floor((theta - t0[:, None, None]) / dth[:, None, None]), 0).astype(np.int64)
    nb = int(bins[fg].max()) + 1
    view = np.broadcast_to(np.arange(k)[:, None, None], fg.shape)
    key = (view[fg] * nc + cl[fg]) * nb + bins[fg]
    r = rho[fg]
    order = np.lexsort((r, key))
    key, r = key[order], r[order]
    uk, start, cnt = np.unique(key, return_index=True, return_counts=True)
    # Front range of a bin: the median of its points within 5 mm of its 10th-percentile range (sorted: a prefix).
    lo = r[start + (0.1 * (cnt - 1)).astype(np.int64)]
    group = np.repeat(np.arange(len(uk)), cnt)
    near = np.bincount(group, weights=r <= lo[group] + 0.005, minlength=len(uk)).astype(np.int64)
    front = 0.5 * (r[start + (near - 1) // 2] + r[start + near // 2])
    prof = np.full(k * nc * nb, np.nan)
    good = cnt >= cfg.profile_min_points
    prof[uk[good]] = front[good]
    prof = prof.reshape(k, nc, nb)
    centre = t0[:, None, None] + (np.arange(nb) + 0.5) * dth[:, None, None]  # [K, 1, nb]
    x, y = prof * np.sin(centre), prof * np.cos(centre)  # the front points, camera at the origin
    pw = cfg.profile_width

    def window(a: np.ndarray, offsets: range) -> np.ndarray:
        pad = np.pad(a, ((0, 0), (0, 0), (pw, pw)), constant_values=np.nan)
        return np.stack([pad[:, :, pw + o: pw + o + nb - 1] for o in offsets], axis=-1)

    left, right = range(-pw + 1, 1), range(1, pw + 1)
    lx, ly, rx, ry = window(x, left), window(y, left), window(x, right), window(y, right)
    with np.errstate(invalid="ignore"):
        lcx, lcy, lnx, lny, lrms = _lines(lx, ly)
        rcx, rcy, rnx, rny, rrms = _lines(rx, ry)
        # > 0: the other run's points lie nearer the camera than this run's line.
        from_left = (rx.mean(-1) - lcx) * lnx + (ry.mean(-1) - lcy) * lny
        from_right = (lx.mean(-1) - rcx) * rnx + (ly.mean(-1) - rcy) * rny
        valley = (from_left > cfg.profile_valley) & (from_right > cfg.profile_valley) \
            & (lrms <= cfg.profile_linearity) & (rrms <= cfg.profile_linearity)
    # A link crosses boundary b (between bins b and b + 1) when its pixels' bins lie on either side of it.
    crossed = np.concatenate([np.zeros((k, nc, 1), np.int64), np.cumsum(valley, axis=-1)], axis=-1)
    ba, bb = bins[:, :, :-1], bins[:, :, 1:]
    same = fg[:, :, :-1] & fg[:, :, 1:] & (cl[:, :, :-1] == cl[:, :, 1:])
    v, c = view[:, :, :-1], cl[:, :, :-1]
    return same & (crossed[v, c, np.maximum(ba, bb)] - crossed[v, c, np.minimum(ba, bb)] > 0)


def _remerge(part: np.ndarray, cuts: dict[int, np.ndarray], n: int, ratio: float) -> np.ndarray:
    """Parts [K, H, W] (0..n-1, -1 other) with the pairs whose image boundary holds at least `ratio` times as many
    uncut links as cut ones joined, the pair of the highest ratio first; returns each part's new part [n]."""
    join, cut = np.zeros((n, n)), np.zeros((n, n))
    for axis, c in cuts.items():
        a, b = _links(part.shape, axis)
        pa, pb = part[a], part[b]
        m = (pa >= 0) & (pb >= 0) & (pa != pb)
        np.add.at(join, (pa[m & ~c], pb[m & ~c]), 1)
        np.add.at(cut, (pa[m & c], pb[m & c]), 1)
    join, cut = join + join.T, cut + cut.T
    owner = np.arange(n)
    while True:
        score = np.where(join > 0, join / (cut + 1e-9), 0.0)  # no cut at all: the most joins first
        np.fill_diagonal(score, 0.0)
        i, j = np.unravel_index(int(np.argmax(score)), score.shape)
        if score[i, j] < ratio:
            return owner
        for m in (join, cut):
            m[i] += m[j]
            m[:, i] += m[:, j]
            m[j], m[:, j], m[i, i] = 0, 0, 0
        owner[owner == j] = i


def split(labels: np.ndarray, depth: np.ndarray, points: np.ndarray,
          intrinsics: tuple[Intrinsics, ...] | Intrinsics, cam_pos: np.ndarray, cfg: EdgeConfig = EdgeConfig()
          ) -> np.ndarray:
    """Clusters of touching objects split along the views' edges (module docstring): labels [K, H, W] int (cluster
    of each pixel, -1 none), depth [K, H, W] (metres along the optical axis, NaN = no return), points
    [K, H, W, 3] (the pixels' points, shelf frame, metres), cam_pos [K, 3] (shelf frame). Returns labels
    [K, H, W] int64: a split cluster keeps its number for the part of its first pixel, the other parts get
    numbers after the largest."""
    labels = np.asarray(labels, np.int64)
    fg = labels >= 0
    if not fg.any():
        return labels.copy()
    intr = (intrinsics,) * labels.shape[0] if isinstance(intrinsics, Intrinsics) else tuple(intrinsics)
    # Work on the image box of the clusters' pixels and as many pixels around as the widest run reads.
    pad = cfg.step_width + 1
    rows, cols = np.flatnonzero(fg.any(axis=(0, 2))), np.flatnonzero(fg.any(axis=(0, 1)))
    box = (slice(None), slice(max(rows[0] - pad, 0), rows[-1] + pad + 1),
           slice(max(cols[0] - pad, 0), cols[-1] + pad + 1))
    out = np.full(labels.shape, -1, np.int64)
    out[box] = _split(labels[box], np.asarray(depth, np.float64)[box], np.asarray(points, np.float64)[box],
                      np.array([i.fx for i in intr]), np.asarray(cam_pos, np.float64)[:, :2], cfg)
    return out


def _split(labels: np.ndarray, depth: np.ndarray, points: np.ndarray, fx: np.ndarray, cam_xy: np.ndarray,
           cfg: EdgeConfig) -> np.ndarray:
    """`split` on the image box of the clusters: fx [K] focal lengths (pixels), cam_xy [K, 2] (shelf frame)."""
    cuts, edge = {}, np.zeros(labels.shape, bool)
    for axis in (2, 1):
        a, b = _links(labels.shape, axis)
        c = link_cuts(depth, cfg, axis) & (labels[a] >= 0) & (labels[b] >= 0)
        edge[a] |= c
        edge[b] |= c
        cuts[axis] = c
    if cfg.grow:
        edge = ndimage.binary_dilation(edge, structure=np.ones((1, 3, 3), bool), iterations=cfg.grow)
    # A profile valley cuts whole columns of links, with no gaps to guard against.
    cuts[2] |= profile_cuts(labels, points, cam_xy, fx, cfg)
    node = np.arange(labels.size).reshape(labels.shape)
    rows, cols = [], []
    for axis, c in cuts.items():
        a, b = _links(labels.shape, axis)
        j = (labels[a] >= 0) & (labels[a] == labels[b]) & ~c & ~edge[a] & ~edge[b]
        rows.append(node[a][j])
        cols.append(node[b][j])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = sparse.coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(labels.size, labels.size))
    patch = csgraph.connected_components(graph, directed=False)[1].reshape(labels.shape)
    fg = labels >= 0
    pts, lab = points[fg], labels[fg]
    _, pinv = np.unique(patch[fg], return_inverse=True)  # patch of every cluster pixel, 0..P-1
    npatch = int(pinv.max()) + 1
    psize = np.bincount(pinv, minlength=npatch)
    pclus = np.zeros(npatch, np.int64)
    pclus[pinv] = lab
    big = psize >= cfg.min_patch
    # Patches sharing voxels: one surface seen from two views.
    cell = np.floor((pts - pts.min(axis=0)) / cfg.voxel).astype(np.int64)
    _, vinv = np.unique(np.ravel_multi_index(cell.T, tuple(cell.max(axis=0) + 1)), return_inverse=True)
    inc = sparse.csr_matrix((np.ones(len(pinv)), (pinv, vinv)), shape=(npatch, int(vinv.max()) + 1))
    inc.data[:] = 1.0
    nvox = np.asarray(inc.sum(axis=1)).ravel()
    shared = (inc @ inc.T).tocoo()
    pa, pb = shared.row, shared.col
    keep = (pa < pb) & big[pa] & big[pb] & (pclus[pa] == pclus[pb]) \
        & (shared.data >= cfg.overlap * np.minimum(nvox[pa], nvox[pb]))
    joined = sparse.coo_matrix((np.ones(int(keep.sum())), (pa[keep], pb[keep])), shape=(npatch, npatch))
    comp = csgraph.connected_components(joined, directed=False)[1]
    out = lab.copy()
    nxt = int(labels.max()) + 1
    flat_index = np.flatnonzero(fg.ravel())
    for cluster in np.unique(pclus[big]):
        mine = np.flatnonzero((pclus == cluster) & big)
        parts, inv = np.unique(comp[mine], return_inverse=True)
        parts = parts[np.bincount(inv, weights=psize[mine]) >= cfg.min_part]
        if len(parts) < 2:
            continue
        members = np.flatnonzero(lab == cluster)
        part_of = np.searchsorted(parts, comp[pinv[members]])
        seed = big[pinv[members]] & np.isin(comp[pinv[members]], parts)
        if not seed.all():
            part_of[~seed] = part_of[seed][cKDTree(pts[members[seed]]).query(pts[members[~seed]])[1]]
        image = np.full(labels.size, -1, np.int64)
        image[flat_index[members]] = part_of
        owner = _remerge(image.reshape(labels.shape), cuts, len(parts), cfg.remerge)[part_of]
        for o in np.unique(owner):
            if o != owner[0]:
                out[members[owner == o]] = nxt
                nxt += 1
    result = np.full(labels.shape, -1, np.int64)
    result[fg] = out
    return result
