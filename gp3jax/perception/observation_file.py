"""Observation files: a robot's (or the simulator's) multi-view depth of a shelf in one `.npz`, read and validated.

The format is documented in `docs/observation_format.md`. In short (K views of H x W pixels):

  depth        [K, H, W] float, metres along the optical axis; NaN or 0 where the camera got no return.
  intrinsics   [3, 3] pinhole matrix shared by every view, or [K, 3, 3] one per view.
  cam_to_shelf [K, 4, 4] camera-to-reference poses, or cam_pos [K, 3] with cam_quat [K, 4] (w, x, y, z).
  masks        optional [K, H, W] int, instance ids >= 0, -1 background.
  shelf_size   [3] width, depth, height of the shelf's inner box (metres).
  shelf_pose   optional [4, 4] shelf-to-reference pose; identity (the default) when the camera poses are
               camera-to-shelf.
  angles       optional [K] viewpoint angles in degrees (derived from the camera positions when absent).
  target       optional int, the mask id of the object to retrieve (a simulated file's ground truth).

Frames: a camera has OpenCV axes (x right, y down, z along the optical axis). The shelf frame is gp3jax's world
frame (`gp3jax.types`): origin on the shelf floor at the middle of the front edge, x right, y into the shelf,
z up. Pixel (row v, column u) has its centre at (u + 0.5, v + 0.5), so an OpenCV camera matrix's cx and cy (pixel
centres at integers) need 0.5 added.

`load` returns a `ShelfObservation` whose camera poses are camera-to-shelf, depth NaN where there is no return,
or raises `ObservationFileError` (a ValueError) that names the offending field.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from gp3jax.perception import observation_checks as checks
from gp3jax.perception.observation_checks import missing_message, read_entries
from gp3jax.perception.observation_fields import (REQUIRED, ObservationFileError, derived_angles, mat_to_quat,
                                                  quat_to_mat)
from gp3jax.types import Intrinsics, Observation, ShelfSpec

QUAT_TOL = 1e-3
ROT_TOL = 1e-3


@dataclass(frozen=True)
class ShelfObservation:
    """A validated observation. depth [K, H, W] float32 metres (NaN = no return); intrinsics: one per view;
    cam_pos [K, 3], cam_quat [K, 4] (w, x, y, z) camera-to-shelf, OpenCV axes; masks [K, H, W] int32 (-1
    background) or None; shelf: its inner box; angles [K] degrees; target: a mask id or None."""

    depth: np.ndarray
    intrinsics: tuple[Intrinsics, ...]
    cam_pos: np.ndarray
    cam_quat: np.ndarray
    masks: np.ndarray | None
    shelf: ShelfSpec
    angles: np.ndarray
    target: int | None = None

    @property
    def num_views(self) -> int:
        return int(self.depth.shape[0])

    @property
    def shared_intrinsics(self) -> bool:
        return all(i == self.intrinsics[0] for i in self.intrinsics)

    def to_observation(self, ids: np.ndarray | None = None) -> Observation:
        """The pipeline's Observation, with `ids` [K, H, W] (default: the masks, or -1 everywhere). Needs one
        intrinsics shared by every view (`pointcloud` deprojects with one)."""
        if not self.shared_intrinsics:
            raise ObservationFileError("intrinsics", "the views have different intrinsics; an Observation holds one")
        if ids is None:
            ids = self.masks if self.masks is not None else np.full(self.depth.shape, -1, np.int32)
        ids = np.where(np.isnan(self.depth), -1, ids).astype(np.int32)
        return Observation(depth=self.depth, ids=ids, cam_pos=self.cam_pos, cam_quat=self.cam_quat,
                           angles=self.angles, intrinsics=self.intrinsics[0])


# ---------------------------------------------------------------------------------------------------------------
# Writing


def camera_matrix(intr: Intrinsics) -> np.ndarray:
    """The [3, 3] pinhole matrix of `intr` (this format's pixel-centre convention)."""
    return np.array([[intr.fx, 0.0, intr.cx], [0.0, intr.fy, intr.cy], [0.0, 0.0, 1.0]])


def arrays_of(obs: Observation, shelf: ShelfSpec, masks: np.ndarray | None = None, target: int | None = None
              ) -> dict[str, np.ndarray]:
    """The file entries of an in-memory Observation: camera poses taken as camera-to-shelf, `masks` [K, H, W]
    written as they are (pass `obs.ids` for a simulated file's ground truth, None for none)."""
    out = {"depth": np.asarray(obs.depth, np.float32), "intrinsics": camera_matrix(obs.intrinsics),
           "cam_pos": np.asarray(obs.cam_pos, np.float64), "cam_quat": np.asarray(obs.cam_quat, np.float64),
           "shelf_size": np.array([shelf.width, shelf.depth, shelf.height]), "shelf_pose": np.eye(4),
           "angles": np.asarray(obs.angles, np.float64)}
    if masks is not None:
        out["masks"] = np.asarray(masks, np.int32)
    if target is not None:
        out["target"] = np.int64(target)
    return out


def save(path: str, obs: Observation, shelf: ShelfSpec, masks: np.ndarray | None = None,
         target: int | None = None, **extra: np.ndarray) -> str:
    """Write an observation file (`arrays_of`; `extra` entries are stored too and ignored by `load`)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
    np.savez_compressed(path, **arrays_of(obs, shelf, masks, target), **extra)
    return path


# ---------------------------------------------------------------------------------------------------------------
# Reading and validation


def _array(d: dict, name: str, dtype_kind: str = "f") -> np.ndarray:
    a = np.asarray(d[name])
    if dtype_kind == "f" and not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ObservationFileError(name, f"must be numbers, got dtype {a.dtype}")
    if dtype_kind == "i" and not np.issubdtype(a.dtype, np.integer):
        raise ObservationFileError(name, f"must be integers, got dtype {a.dtype}")
    if dtype_kind == "f" and not np.all(np.isfinite(a)):
        raise ObservationFileError(name, "holds NaN or infinite values")
    return a


def _shape(name: str, a: np.ndarray, want: str, ok: bool) -> None:
    if not ok:
        raise ObservationFileError(name, f"must have shape {want}, got {list(a.shape)}")


def _rotation_ok(rot: np.ndarray) -> bool:
    return bool(np.allclose(rot.T @ rot, np.eye(3), atol=ROT_TOL) and abs(np.linalg.det(rot) - 1) < ROT_TOL)


def _check_pose(name: str, pose: np.ndarray) -> None:
    for k, m in enumerate(pose.reshape(-1, 4, 4)):
        where = f"pose {k}" if pose.ndim == 3 else "the pose"
        if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-6):
            raise ObservationFileError(name, f"{where}: last row must be [0, 0, 0, 1], got {m[3].tolist()}")
        if not _rotation_ok(m[:3, :3]):
            raise ObservationFileError(name, f"{where}: the upper-left 3 x 3 block is not a rotation")


def _intrinsics(d: dict, k: int, h: int, w: int) -> tuple[Intrinsics, ...]:

    a = _array(d, "intrinsics").astype(np.float64)
    _shape("intrinsics", a, f"[3, 3] or [{k}, 3, 3]", a.shape == (3, 3) or a.shape == (k, 3, 3))
    mats = np.broadcast_to(a, (k, 3, 3))
    out = []
    for v, m in enumerate(mats):
        if not (np.allclose(m[2], [0, 0, 1]) and m[1, 0] == 0 and m[0, 1] == 0 and m[0, 0] > 0 and m[1, 1] > 0):
            raise ObservationFileError("intrinsics", checks.intrinsics_message(m, v))
        out.append(Intrinsics(w, h, float(m[0, 0]), float(m[1, 1]), float(m[0, 2]), float(m[1, 2])))
    return tuple(out)


def _poses(d: dict, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-reference positions [K, 3] and quaternions [K, 4] from either pose encoding."""
    if "cam_to_shelf" in d:
        m = _array(d, "cam_to_shelf").astype(np.float64)
        _shape("cam_to_shelf", m, f"[{k}, 4, 4]", m.shape == (k, 4, 4))
        _check_pose("cam_to_shelf", m)
        return m[:, :3, 3].copy(), np.stack([mat_to_quat(r) for r in m[:, :3, :3]])
    missing = [f for f in ("cam_pos", "cam_quat") if f not in d]
    if missing:

        raise ObservationFileError(missing[0], "missing: give camera poses as cam_to_shelf [K, 4, 4], or as "
                                   "cam_pos [K, 3] with cam_quat [K, 4]" + missing_message("cam_to_shelf", d))
    pos = _array(d, "cam_pos").astype(np.float64)
    quat = _array(d, "cam_quat").astype(np.float64)
    _shape("cam_pos", pos, f"[{k}, 3]", pos.shape == (k, 3))
    _shape("cam_quat", quat, f"[{k}, 4]", quat.shape == (k, 4))
    norm = np.linalg.norm(quat, axis=-1)
    bad = np.flatnonzero(np.abs(norm - 1) > QUAT_TOL)
    if bad.size:
        raise ObservationFileError("cam_quat", f"view {int(bad[0])} has norm {norm[bad[0]]:.4f}: quaternions "
                                   "(w, x, y, z) must have unit norm")
    return pos, quat / norm[:, None]


def validate(d: dict) -> ShelfObservation:
    """A ShelfObservation from the entries of an observation file (a mapping of name -> array), or an
    ObservationFileError naming the field at fault."""

    for name in REQUIRED:
        if name not in d:
            raise ObservationFileError(name, "missing (required: " + ", ".join(REQUIRED) + ", and camera poses)"
                                       + checks.missing_message(name, d))
    checks.unknown_fields(d)
    depth = np.asarray(d["depth"])
    problem = checks.depth_array_message(depth)
    if problem:
        raise ObservationFileError("depth", problem)
    k, h, w = depth.shape
    depth = depth.astype(np.float32)
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    if np.asarray(d["depth"])[np.isinf(np.asarray(d["depth"]))].size or (np.asarray(d["depth"]) < 0).any():
        raise ObservationFileError("depth", "holds infinite or negative values (use NaN or 0 for no return)")
    empty = np.isnan(depth).reshape(k, -1).all(axis=1)
    if empty.all():
        raise ObservationFileError("depth", "has no return at all (NaN or 0 everywhere)")
    if empty.any():
        raise ObservationFileError("depth", f"views {np.flatnonzero(empty).tolist()} have no return at all")
    intr = _intrinsics(d, k, h, w)
    checks.image_axes(depth.shape, intr)
    size = _array(d, "shelf_size").astype(np.float64)
    _shape("shelf_size", size, "[3] (width, depth, height)", size.shape == (3,))
    if (size <= 0).any():
        raise ObservationFileError("shelf_size", f"width, depth and height must be positive, got {size.tolist()}")
    checks.shelf_size_units(size)
    shelf = ShelfSpec(width=float(size[0]), depth=float(size[1]), height=float(size[2]))
    pos, quat = _poses(d, k)
    if "shelf_pose" in d:
        sp = _array(d, "shelf_pose").astype(np.float64)
        _shape("shelf_pose", sp, "[4, 4]", sp.shape == (4, 4))
        _check_pose("shelf_pose", sp)
        inv_r, t = sp[:3, :3].T, sp[:3, 3]
        pos = (pos - t) @ inv_r.T
        quat = np.stack([mat_to_quat(inv_r @ quat_to_mat(q)) for q in quat])
    masks = None
    if "masks" in d:
        masks = _array(d, "masks", "i")
        if masks.shape != (k, h, w):
            raise ObservationFileError("masks", checks.masks_shape_message(masks, k, h, w))
        if masks.min() < -1:
            raise ObservationFileError("masks", f"ids must be >= 0, or -1 for background; got {int(masks.min())}")
        masks = np.where(np.isnan(depth), -1, masks).astype(np.int32)
    if "angles" in d:
        angles = _array(d, "angles").astype(np.float64)
        _shape("angles", angles, f"[{k}]", angles.shape == (k,))
    else:
        angles = derived_angles(pos, shelf)
    if (np.abs(angles) >= 90).any():
        raise ObservationFileError("angles", f"viewpoint angles must lie in (-90, 90) degrees, got {angles.tolist()}")
    target = None
    if "target" in d:
        t = np.asarray(d["target"])
        if t.shape != () or not np.issubdtype(t.dtype, np.integer) or int(t) < 0:
            raise ObservationFileError("target", f"must be one mask id >= 0, got {t.tolist()!r}")
        target = int(t)
    obs = ShelfObservation(depth=depth, intrinsics=intr, cam_pos=pos, cam_quat=quat, masks=masks, shelf=shelf,
                           angles=angles, target=target)
    checks.plausible(obs, d)
    return obs


def load(path: str) -> ShelfObservation:
    """Read and validate an observation file (.npz)."""

    return validate(read_entries(path))
