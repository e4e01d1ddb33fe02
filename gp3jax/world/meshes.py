"""robosuite's household meshes as shelf objects: each one a single convex hull, the same for collision, depth and
the oracle's footprint.

A mesh object (`ObjectSpec` of kind "mesh") is one of `MESH_NAMES` scaled uniformly within `MESH_SCALES`. Its
shape is the convex hull of robosuite's .stl mesh, reduced to at most HULL_VERTICES vertices (farthest-point
sampling of the hull's vertices, then their hull again) and centred on its bounding box, so the body origin sits
at half the object's height as for the prisms. The MuJoCo geom *is* that hull, so contacts, `mj_multiRay` depth
and the top-view outline (`outline`, the oracle's footprint) all describe one solid. One hull per mesh, no convex
decomposition: the bottle's neck and shoulders are filled in to a cone, the other five are close to convex.

The assets are found through the robosuite package's location (`robosuite_asset`), without importing robosuite.
"""

from __future__ import annotations

import functools
import importlib.util
import os

import numpy as np
import trimesh

from gp3jax.types import MESH_NAMES, MESH_SCALES, ObjectSpec

HULL_VERTICES = 48
"""At most this many vertices in a mesh object's hull (MJX's convex collision slows down with vertex count)."""


def robosuite_asset(*parts: str) -> str:
    """Path of a file inside robosuite's model assets, found without importing robosuite (its import is slow)."""
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("robosuite is not installed: it provides the Robotiq 2F-85 gripper and household meshes")
    path = os.path.join(list(spec.submodule_search_locations)[0], "models", "assets", *parts)
    if not os.path.exists(path):
        raise RuntimeError(f"robosuite asset not found: {path}")
    return path


def _check_name(name: str) -> None:
    if name not in MESH_NAMES:
        raise ValueError(f"mesh: unknown mesh {name!r}: expected one of {MESH_NAMES}")


def _farthest_points(points: np.ndarray, count: int) -> np.ndarray:
    """Indices of `count` points chosen greedily, each the farthest from those chosen before (first: index 0)."""
    chosen = [0]
    dist = np.linalg.norm(points - points[0], axis=-1)
    for _ in range(count - 1):
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, np.linalg.norm(points - points[i], axis=-1))
    return np.asarray(chosen)


@functools.lru_cache(maxsize=None)
def unit_hull(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The convex hull of mesh `name` at scale 1: vertices [V, 3] (metres, centred on the bounding box, z up) and
    triangles [F, 3]. V <= HULL_VERTICES."""
    _check_name(name)
    mesh = trimesh.load(robosuite_asset("objects", "meshes", f"{name}.stl"), force="mesh")
    hull = mesh.convex_hull
    if len(hull.vertices) > HULL_VERTICES:
        verts = np.asarray(hull.vertices)
        hull = trimesh.Trimesh(vertices=verts[_farthest_points(verts, HULL_VERTICES)]).convex_hull
    verts = np.asarray(hull.vertices, np.float64)
    verts = verts - (verts.min(0) + verts.max(0)) / 2
    verts.setflags(write=False)
    faces = np.asarray(hull.faces, np.int32)
    faces.setflags(write=False)
    return verts, faces


def convex_outline(points: np.ndarray) -> np.ndarray:
    """The 2-D convex hull [V, 2] of points [P, 2], counter-clockwise, without collinear vertices (monotone chain)."""
    pts = np.unique(np.round(np.asarray(points, np.float64), 12), axis=0)
    if len(pts) < 3:
        raise ValueError(f"an outline needs at least 3 distinct points, got {len(pts)}")

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    def chain(seq: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in seq:
            while len(out) >= 2 and cross(out[-2], out[-1], p) <= 1e-15:
                out.pop()
            out.append(p)
        return out

    lower, upper = chain(pts), chain(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


@functools.lru_cache(maxsize=None)
def _unit_outline(name: str) -> np.ndarray:
    out = convex_outline(unit_hull(name)[0][:, :2])
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=None)
def _unit_extents(name: str) -> tuple[float, float, float]:
    verts = unit_hull(name)[0]
    return tuple(float(e) for e in verts.max(0) - verts.min(0))


def unit_extents(name: str) -> np.ndarray:
    """Full size [3] (metres) of mesh `name`'s hull at scale 1 along its local x, y and z."""
    return np.array(_unit_extents(name))


def mesh_object(name: str, scale: float, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> ObjectSpec:
    """A mesh object of mesh `name` at uniform `scale` (within MESH_SCALES[name]), size and height from its hull.
    Raises ValueError naming `mesh` or `scale` for an unknown mesh or a scale out of range."""
    _check_name(name)
    scale = float(scale)
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale of a {name} must be positive, got {scale!r}")
    lo, hi = MESH_SCALES[name]
    if not lo - 1e-9 <= scale <= hi + 1e-9:
        raise ValueError(f"scale={scale!r} of a {name} is outside its range [{lo}, {hi}]")
    ext = unit_extents(name) * scale
    return ObjectSpec("mesh", float(x), float(y), float(yaw), (float(ext[0]), float(ext[1])), float(ext[2]),
                      mesh=name, scale=scale)


def check(obj: ObjectSpec) -> None:
    """Raise ValueError unless a mesh object's height and size are those of its scaled hull (`mesh_object`)."""
    ext = [e * obj.scale for e in _unit_extents(obj.mesh)]
    if abs(obj.height - ext[2]) > 1e-6:
        raise ValueError(f"height={obj.height!r} of a {obj.mesh} at scale {obj.scale} should be {ext[2]:.6f} "
                         "(make mesh objects with gp3jax.world.meshes.mesh_object)")
    if abs(obj.size[0] - ext[0]) > 1e-6 or abs(obj.size[1] - ext[1]) > 1e-6:
        raise ValueError(f"size={tuple(obj.size)!r} of a {obj.mesh} at scale {obj.scale} should be "
                         f"{tuple(np.round(ext[:2], 6))} (make mesh objects with gp3jax.world.meshes.mesh_object)")


def outline(obj: ObjectSpec) -> np.ndarray:
    """The top-view outline [V, 2] of a mesh object's hull in its local frame (metres, counter-clockwise)."""
    check(obj)
    return _unit_outline(obj.mesh) * obj.scale


@functools.lru_cache(maxsize=None)
def _unit_edges(name: str) -> np.ndarray:
    faces = unit_hull(name)[1]
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(edges, axis=0)


def section_outline(obj: ObjectSpec, z_lo: float, z_hi: float) -> np.ndarray | None:
    """The top-view outline [V, 2] (local frame, counter-clockwise) of a mesh object's hull cut to heights z_lo..z_hi
    above the floor (metres; the hull stands on the floor from 0 to its height), None when the slab misses it. A
    slab that only touches the hull (fewer than three distinct points) gives a 1 mm square about them."""
    check(obj)
    lo, hi = max(float(z_lo), 0.0), min(float(z_hi), obj.height)
    if lo > hi:
        return None
    verts = unit_hull(obj.mesh)[0] * obj.scale
    z = verts[:, 2] + obj.height / 2
    pts = [verts[(z >= lo) & (z <= hi), :2]]
    a, b = _unit_edges(obj.mesh).T
    for plane in (lo, hi):
        cut = (z[a] - plane) * (z[b] - plane) < 0
        t = (plane - z[a][cut]) / (z[b][cut] - z[a][cut])
        pts.append(verts[a[cut], :2] + t[:, None] * (verts[b[cut], :2] - verts[a[cut], :2]))
    p = np.concatenate(pts)
    if not len(p):
        return None
    if len(np.unique(np.round(p, 9), axis=0)) < 3:
        p = (p[:, None] + 0.0005 * np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]])).reshape(-1, 2)
    return convex_outline(p)


def hull_mesh(obj: ObjectSpec) -> trimesh.Trimesh:
    """A mesh object's hull in its body frame (origin at the hull's bounding-box centre), scaled."""
    check(obj)
    verts, faces = unit_hull(obj.mesh)
    return trimesh.Trimesh(vertices=verts * obj.scale, faces=faces, process=False)
