"""Checks that turn a broken observation file into one line saying what is wrong and why, for `observation.load`.

Reading (`read_entries`): a file that is not an `.npz` archive is named for what it is (a single `.npy` array, a
PNG, a pickle, text, a point cloud), a damaged archive for its damage (cut short, a bad checksum), a field that
holds pickled Python objects for that.

Fields (`missing_message`, `unknown_fields`, `depth_array_message`, `image_axes`, `shelf_size_units`): a missing
field is told of a similarly named entry the file does hold; depth in integers (a sensor's millimetres), with a
channel axis, or transposed to [K, W, H] against the intrinsics; intrinsics for another resolution, normalised or
transposed; a shelf size in millimetres or centimetres.

Geometry (`plausible`, on the validated observation): camera positions in millimetres, cameras inside the shelf,
cameras whose optical axis points away from it (OpenGL axes, quaternions in (x, y, z, w) order, shelf-to-camera
poses: each named where the alternative reading fits), depth in millimetres or centimetres against how far the
cameras stand, `angles` that disagree with the camera positions, and views whose returns miss the shelf's box.
"""

from __future__ import annotations

import difflib
import os
import zipfile
import zlib

import numpy as np

from gp3jax.perception.observation_fields import KNOWN, ObservationFileError, derived_angles, mat_to_quat
from gp3jax.perception.segmentation import _quat_mat, shelf_points

SHELF_RANGE = (0.05, 3.0)  # m: a shelf compartment's width, depth and height lie in this range
CAMERA_REACH = 5.0  # m: cameras farther than this from the shelf are taken for wrong units or poses
DEPTH_RATIO = 20.0  # depth this many times the cameras' distance to the shelf is in other units
ANGLE_TOL = 5.0  # degrees: given angles may differ this much from the camera positions'
BOX_MARGIN = 0.10  # m: returns this close to the shelf's outer box count as on it
MIN_ON_SHELF = 0.10  # a view must have this share of its returns on or near the shelf
FOV_RANGE = (2.0, 170.0)  # degrees: plausible horizontal fields of view

ALIASES = {
    "depth": ("depths", "depth_images", "depth_image", "depth_map", "depthmap", "z", "range"),
    "intrinsics": ("K", "k", "cam_k", "camera_matrix", "camera_matrices", "intrinsic", "intrinsic_matrix",
                   "cam_intrinsics", "P"),
    "shelf_size": ("shelf_dims", "shelf_dimensions", "shelf", "box_size", "size"),
    "cam_to_shelf": ("extrinsics", "extrinsic", "poses", "cam_poses", "camera_poses", "T", "cam_to_world",
                     "camera_to_world", "world_to_cam", "T_cam", "cam2world", "cam_to_base"),
    "masks": ("mask", "labels", "instance", "instances", "segmentation", "ids", "seg"),
    "cam_pos": ("cam_position", "camera_pos", "camera_positions", "positions", "position", "translation"),
    "cam_quat": ("quat", "quats", "quaternion", "quaternions", "camera_quat", "orientation", "rotation"),
    "angles": ("angle", "view_angles", "viewpoint_angles"),
    "shelf_pose": ("shelf_to_world", "shelf_transform", "shelf_pose_matrix"),
}


class ObservationReadError(ObservationFileError):
    """A file that cannot be read as an observation archive at all (field "file")."""

    def __init__(self, path: str, message: str) -> None:
        ValueError.__init__(self, f"{path}: {message}")
        self.field = "file"


# ---------------------------------------------------------------------------------------------------------------
# Reading


def _what_it_is(head: bytes) -> str | None:
    """What a file that is not a zip archive looks like, from its first bytes (None: nothing known)."""
    if head.startswith(b"\x93NUMPY"):
        return ("is a single .npy array, not an .npz archive of named fields: write one with "
                "np.savez(path, depth=..., intrinsics=..., shelf_size=..., cam_to_shelf=...)")
    kinds = ((b"\x89PNG", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"), (b"\x89HDF", "an HDF5 file"),
             (b"\x1f\x8b", "a gzip file"), (b"%PDF", "a PDF document"), (b"GIF8", "a GIF image"),
             (b"II*\x00", "a TIFF image"), (b"MM\x00*", "a TIFF image"), (b"BZh", "a bzip2 file"))
    for magic, kind in kinds:
        if head.startswith(magic):
            return f"is {kind}, not an .npz observation archive"
    if head.startswith(b"ply"):
        return "is a PLY point cloud, not an .npz observation archive: plan it with --cloud"
    if head.lstrip().startswith((b"# .PCD", b"VERSION")):
        return "is a PCD point cloud, not an .npz observation archive: plan it with --cloud"
    if head[:1] == b"\x80" and head[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"):
        return "is a Python pickle, not an .npz observation archive (which holds plain arrays only)"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return None
    if text and all(c.isprintable() or c in "\r\n\t" for c in text):
        first = text.strip().splitlines()[0][:40] if text.strip() else ""
        return f"is a text file (it begins {first!r}), not an .npz observation archive"
    return None


def read_entries(path: str) -> dict[str, np.ndarray]:
    """The arrays of an observation archive by field name, or an ObservationFileError saying what the file is
    instead, or which field is damaged."""
    if not os.path.exists(path):
        raise FileNotFoundError(f"no observation file at {path}")
    if os.path.isdir(path):
        raise ObservationReadError(path, "is a folder, not an .npz observation file")
    with open(path, "rb") as f:
        head = f.read(512)
    if not head:
        raise ObservationReadError(path, "is empty (0 bytes): it was not written completely")
    if not head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        what = _what_it_is(head)
        raise ObservationReadError(path, what or "is not an .npz observation archive (a zip of .npy arrays): "
                                   f"it begins with bytes {head[:8].hex(' ')}")
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        raise ObservationReadError(path, "is cut short or damaged: it begins as an .npz (zip) archive but its "
                                   "directory at the end is missing or broken; write or copy it again") from None
    if not names:
        raise ObservationReadError(path, "is an empty .npz archive: it holds no fields")
    odd = [n for n in names if not n.endswith(".npy")]
    if odd:
        raise ObservationReadError(path, f"holds {odd[0]!r}, which is not a numpy array: an .npz observation holds "
                                   ".npy arrays only (np.savez writes them)")
    out = {}
    try:
        z = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise ObservationReadError(path, f"cannot be opened as an .npz archive ({_one_line(e)})") from None
    with z:
        for name in z.files:
            try:
                out[name] = np.asarray(z[name])
            except ValueError as e:
                if "pickle" in str(e):
                    raise ObservationFileError(name, "holds Python objects (a pickled object array), which are "
                                               "not read: store it as a plain numeric array") from None
                raise ObservationFileError(name, f"cannot be read as a numpy array ({_one_line(e)})") from None
            except (zipfile.BadZipFile, zlib.error) as e:
                why = "bad CRC-32 checksum" if "CRC" in str(e) else _one_line(e)
                raise ObservationFileError(name, f"its data in the archive is damaged ({why}): the file was "
                                           "corrupted in writing or copying; write or copy it again") from None
            except (EOFError, OSError) as e:
                raise ObservationFileError(name, f"its data in the archive is cut short ({_one_line(e)}): write "
                                           "or copy the file again") from None
    return out


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


# ---------------------------------------------------------------------------------------------------------------
# Fields


def _similar(name: str, d: dict) -> str | None:
    """An entry of `d` that looks like a misnamed `name`."""
    unknown = [k for k in d if k not in _known()]
    for k in unknown:
        if k in ALIASES.get(name, ()) or k.lower() == name.lower():
            return k
    hit = difflib.get_close_matches(name, unknown, n=1, cutoff=0.75)
    return hit[0] if hit else None


def _known() -> tuple[str, ...]:

    return KNOWN


def missing_message(name: str, d: dict) -> str:
    """The end of a 'missing' error for field `name`: a similarly named entry the file holds, where one is."""
    k = _similar(name, d)
    return f"; the file holds {k!r}: name it {name!r} if it is that" if k else ""


def unknown_fields(d: dict) -> None:
    """An error for an entry that looks like a misnamed optional field the file lacks, by its name and shape (it
    would be ignored)."""
    shape = np.shape(d["depth"])
    k_views = shape[0] if len(shape) == 3 else None
    fits = {"masks": lambda s: s == shape, "angles": lambda s: s == (k_views,), "shelf_pose": lambda s: s == (4, 4),
            "target": lambda s: s == (), "cam_to_shelf": lambda s: s == (k_views, 4, 4)}
    for name, fit in fits.items():
        if name in d or (name == "cam_to_shelf" and "cam_pos" in d):
            continue
        k = _similar(name, d)
        if k is not None and fit(np.shape(d[k])):
            raise ObservationFileError(k, f"is not a field of the format and would be ignored: name it {name!r} "
                                       "if it is that (docs/observation_format.md)")


def depth_array_message(depth: np.ndarray) -> str | None:
    """Why `depth` (as stored) is not [K, H, W] floating-point metres, or None."""
    if np.issubdtype(depth.dtype, np.integer) and depth.size:
        top = int(depth.max())
        unit = "millimetres, as depth sensors write them" if top > 20 else "integers"
        return (f"has dtype {depth.dtype}: that looks like {unit} (values up to {top}); give float metres, "
                "e.g. depth / 1000 for millimetres")
    if not np.issubdtype(depth.dtype, np.floating):
        return f"must be floating-point metres, got dtype {depth.dtype}"
    shape = list(depth.shape)
    if depth.ndim == 2:
        return f"must have shape [K, H, W], got {shape}: for a single view add a leading axis (depth[None])"
    if depth.ndim == 4 and depth.shape[-1] == 1:
        return f"must have shape [K, H, W], got {shape}: drop the trailing channel axis (depth[..., 0])"
    if depth.ndim == 4 and depth.shape[-1] in (3, 4):
        return (f"must have shape [K, H, W], got {shape}: that looks like colour images or per-pixel points; "
                "depth is one distance per pixel")
    if depth.ndim != 3 or min(depth.shape) == 0:
        return f"must have shape [K, H, W] with K, H, W > 0, got {shape}"
    return None


def intrinsics_message(m: np.ndarray, view: int) -> str:
    """Why one camera matrix is not [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (it is not)."""
    form = f"view {view}: expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, got {np.round(m, 4).tolist()}"
    t = m.T
    if np.allclose(t[2], [0, 0, 1]) and t[1, 0] == 0 and t[0, 1] == 0 and t[0, 0] > 0 and t[1, 1] > 0:
        return form + ": it is transposed"
    if (m[0, 0] < 0 or m[1, 1] < 0) and np.allclose(m[2], [0, 0, 1]):
        return form + ": a negative focal length flips the image; give positive fx and fy"
    return form


def image_axes(shape: tuple[int, int, int], intr: tuple) -> None:
    """Errors for intrinsics that do not fit depth images of `shape` [K, H, W]: depth stored [K, W, H] (the
    principal point fits the image transposed), intrinsics of another resolution, normalised ones."""
    _, h, w = shape
    for v, i in enumerate(intr):
        fov = np.degrees(2 * np.arctan(w / (2 * i.fx)))
        if i.cx <= 2 and i.cy <= 2 and i.fx <= 4 and w > 8:
            raise ObservationFileError("intrinsics", f"view {v}: fx {i.fx:.3g}, cx {i.cx:.3g}, cy {i.cy:.3g} look "
                                       "normalised by the image size: give them in pixels (multiply by width "
                                       "and height)")
        inside = 0 < i.cx < w and 0 < i.cy < h
        off = abs(i.cx - w / 2) + abs(i.cy - h / 2)
        swapped = abs(i.cx - h / 2) + abs(i.cy - w / 2)
        if h != w and (swapped < 0.25 * off or (not inside and 0 < i.cx < h and 0 < i.cy < w)) \
                and off > 0.1 * (w + h) / 2:
            raise ObservationFileError("depth", f"has images of {h} rows x {w} columns but the intrinsics' "
                                       f"principal point ({i.cx:.1f}, {i.cy:.1f}) fits {w} rows x {h} columns: "
                                       "depth is likely stored [K, W, H]; transpose it to [K, H, W]")
        if not inside:
            raise ObservationFileError("intrinsics", f"view {v}: the principal point ({i.cx:.1f}, {i.cy:.1f}) "
                                       f"lies outside the {w} x {h} image: the intrinsics are likely for another "
                                       "resolution (scale fx, fy, cx, cy with the image)")
        if not FOV_RANGE[0] < fov < FOV_RANGE[1]:
            raise ObservationFileError("intrinsics", f"view {v}: fx {i.fx:.4g} gives a {fov:.1f} degree field of "
                                       f"view across {w} pixels: the intrinsics are likely for another resolution "
                                       "or in other units than pixels")


def masks_shape_message(masks: np.ndarray, k: int, h: int, w: int) -> str:
    want = f"must have shape [{k}, {h}, {w}] (as depth), got {list(masks.shape)}"
    if masks.shape == (k, w, h):
        return want + ": it is transposed to [K, W, H]"
    if masks.ndim == 4 and masks.shape[:3] == (k, h, w):
        return want + ": drop the trailing channel axis"
    return want


def _unit_of(values: np.ndarray, low: float, high: float) -> str | None:
    for unit, scale in (("millimetres", 1000.0), ("centimetres", 100.0)):
        if np.all((values / scale >= low) & (values / scale <= high)):
            return unit
    return None


def shelf_size_units(size: np.ndarray) -> None:
    """An error for a shelf size outside the plausible range, naming the likely unit."""
    low, high = SHELF_RANGE
    if np.all((size >= low) & (size <= high)):
        return
    unit = _unit_of(size, low, high) if size.max() > high else None
    vals = ", ".join(f"{x:g}" for x in size)
    if unit:
        raise ObservationFileError("shelf_size", f"[{vals}] looks like {unit}: give the width, depth and height "
                                   "in metres")
    raise ObservationFileError("shelf_size", f"[{vals}] is not a plausible shelf compartment: width, depth and "
                               f"height must each lie between {low} and {high} m")


# ---------------------------------------------------------------------------------------------------------------
# Geometry of the validated observation


def _pose_field(d: dict) -> str:
    return "cam_to_shelf" if "cam_to_shelf" in d else "cam_pos"


def _rot(q: np.ndarray) -> np.ndarray:

    return _quat_mat(q)


def _box(shelf, margin: float) -> tuple[np.ndarray, np.ndarray]:
    t = shelf.wall
    lo = np.array([-shelf.width / 2 - t - margin, -margin, -t - margin])
    hi = np.array([shelf.width / 2 + t + margin, shelf.depth + t + margin, shelf.height + t + margin])
    return lo, hi


def on_shelf(depth: np.ndarray, intr: tuple, pos: np.ndarray, quat: np.ndarray, shelf) -> np.ndarray:
    """The share [K] of each view's returns that land on or near the shelf's outer box (`BOX_MARGIN`)."""

    pts, ok = shelf_points(depth, intr, pos, quat)
    lo, hi = _box(shelf, BOX_MARGIN)
    inside = np.all((pts >= lo) & (pts <= hi), axis=-1) & ok
    return inside.reshape(len(pos), -1).sum(1) / np.maximum(ok.reshape(len(pos), -1).sum(1), 1)


def _looks_at_shelf(pos: np.ndarray, quat: np.ndarray, shelf) -> np.ndarray:
    """Whether each camera's optical axis (+z) points towards the shelf's centre [K]."""
    centre = np.array([0.0, shelf.depth / 2, shelf.height / 2])
    return np.array([_rot(q)[:, 2] @ (centre - p) > 0 for p, q in zip(pos, quat)])


def _alternatives(obs, d: dict) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Other readings of the file's camera poses: (what they would mean, positions, quaternions)."""

    flip = np.diag([1.0, -1.0, -1.0])
    out = [("the camera axes look like OpenGL's (x right, y up, z backward): GP3 needs OpenCV's (x right, y "
            "down, z forward), the rotation turned 180 degrees about the camera's x axis",
            obs.cam_pos, np.stack([mat_to_quat(_rot(q) @ flip) for q in obs.cam_quat]))]
    if "cam_quat" in d and "cam_to_shelf" not in d:
        q = obs.cam_quat[:, [3, 0, 1, 2]]
        out.append(("the quaternions look like (x, y, z, w) order: GP3 reads (w, x, y, z)", obs.cam_pos, q))
    inv_pos = np.stack([-(_rot(q).T @ p) for p, q in zip(obs.cam_pos, obs.cam_quat)])
    inv_quat = np.stack([mat_to_quat(_rot(q).T) for q in obs.cam_quat])
    out.append(("the poses look inverted (shelf-to-camera): GP3 needs camera-to-shelf poses", inv_pos, inv_quat))
    return out


def _diagnosis(obs, d: dict) -> str:
    """The alternative reading of the poses under which every view sees the shelf, as a clause, or ''."""
    for what, pos, quat in _alternatives(obs, d):
        if _looks_at_shelf(pos, quat, obs.shelf).all() and \
                (on_shelf(obs.depth, obs.intrinsics, pos, quat, obs.shelf) >= 0.5).all():
            return "; " + what
    return ""


def _span(x: np.ndarray) -> str:
    lo, hi = f"{x.min():.3g}", f"{x.max():.3g}"
    return lo if lo == hi else f"{lo} to {hi}"


def plausible(obs, d: dict) -> None:
    """Errors for a validated observation whose numbers cannot describe cameras looking into a shelf
    (module docstring). d: the file's entries."""

    shelf, field = obs.shelf, _pose_field(d)
    moved = "shelf_pose" in d and not np.allclose(np.asarray(d["shelf_pose"], np.float64), np.eye(4))
    also = " (or shelf_pose's)" if moved else ""
    if "cam_to_shelf" in d and "cam_pos" in d:
        given = np.asarray(d["cam_pos"], np.float64)
        mats = np.asarray(d["cam_to_shelf"], np.float64)
        if given.shape == mats[:, :3, 3].shape and np.abs(given - mats[:, :3, 3]).max() > 1e-3:
            raise ObservationFileError("cam_pos", "disagrees with cam_to_shelf's translations by up to "
                                       f"{np.abs(given - mats[:, :3, 3]).max():.3g}: give one of the two")
    centre = np.array([0.0, shelf.depth / 2, shelf.height / 2])
    dist = np.linalg.norm(obs.cam_pos - centre, axis=1)
    if dist.max() > CAMERA_REACH:
        unit = _unit_of(dist, 0.05, CAMERA_REACH)
        why = f"look like {unit}" if unit else "are implausible: camera positions must be metres"
        raise ObservationFileError(field, f"the cameras{also} stand {_span(dist)} from the shelf's centre: the "
                                   f"positions {why}")
    lo, hi = _box(shelf, -shelf.wall)
    inside = np.flatnonzero(np.all((obs.cam_pos > lo + 1e-9) & (obs.cam_pos < hi), axis=1))
    if inside.size:
        k = int(inside[0])
        raise ObservationFileError(field, f"view {k}'s camera stands inside the shelf at "
                                   f"{np.round(obs.cam_pos[k], 3).tolist()}{_diagnosis(obs, d) or ''}; camera "
                                   "poses must be camera-to-shelf, in front of its open side")
    away = np.flatnonzero(~_looks_at_shelf(obs.cam_pos, obs.cam_quat, shelf))
    if away.size:
        qfield = "cam_quat" if field == "cam_pos" else field
        why = _diagnosis(obs, d) or ("; camera axes must be OpenCV's (x right, y down, z forward along the "
                                     "optical axis)")
        raise ObservationFileError(qfield, f"view{'s' if away.size > 1 else ''} {away.tolist()} "
                                   f"look{'' if away.size > 1 else 's'} away from the shelf (the camera's +z axis "
                                   f"points away from it){why}")
    depth_med = np.array([np.nanmedian(v) for v in obs.depth])
    ratio = np.median(depth_med / np.maximum(dist, 1e-6))
    if ratio > DEPTH_RATIO:
        unit = "millimetres" if ratio > 200 else "centimetres"
        raise ObservationFileError("depth", f"looks like {unit}: values up to {np.nanmax(obs.depth):.4g}, while "
                                   f"the cameras stand {_span(dist)} m from the shelf's centre; give metres")
    share = on_shelf(obs.depth, obs.intrinsics, obs.cam_pos, obs.cam_quat, shelf)
    off = np.flatnonzero(share < MIN_ON_SHELF)
    if off.size:
        k = int(off[0])
        base = "" if moved else " (poses in a robot's base frame need the shelf's pose there, shelf_pose)"
        why = _diagnosis(obs, d) or (f": the camera poses{also}{base}, the shelf size or the depth images "
                                     "(their axis order or units) are likely wrong")
        raise ObservationFileError(field, f"only {100 * share[k]:.0f}% of view {k}'s depth returns land on or "
                                   f"near the {shelf.width:g} x {shelf.depth:g} x {shelf.height:g} m shelf{why}")
    derived = derived_angles(obs.cam_pos, shelf)
    if "angles" in d and np.abs(obs.angles - derived).max() > ANGLE_TOL:
        got = [round(float(a), 1) for a in obs.angles]
        want = [round(float(a), 1) for a in derived]
        drop = "drop angles (they are derived from the camera positions)"
        hint = f"; correct or {drop}"
        if np.abs(np.degrees(obs.angles) - derived).max() <= ANGLE_TOL:
            hint = f"; they look like radians: give degrees, or {drop}"
        elif np.abs(np.sort(obs.angles) - np.sort(derived)).max() <= ANGLE_TOL:
            hint = f"; they are listed in another order than the views: list them view by view, or {drop}"
        raise ObservationFileError("angles", f"the file gives {got} degrees but the cameras stand at {want} (about "
                                   f"the shelf floor's centre, from the camera poses){hint}")
