"""Top-view (2-D) geometry of the shelf: object footprints, the gripper's straight approach corridor, and
the tests built on them. numpy, broadcasting over leading axes.

Every object is an upright prism taller than the gripper's fingers are high, so in the top view a collision
between the gripper (or a carried object) and an object is an overlap of 2-D convex polygons. Polygons are
[..., V, 2] arrays of vertices in counter-clockwise order; shorter polygons are padded by repeating their last
vertex, which leaves the separating-axis test unchanged (a zero-length edge contributes no axis).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from gp3jax.types import Intrinsics, ObjectSpec, ShelfSpec
from gp3jax.world import meshes


FINGER_HALF_HEIGHT = 0.012
"""Vertical half-extent (m) of the box gripper's fingers and palm (`gp3jax.execution.grasp_world`)."""
LIFT = 0.01
"""How far (m) the closed gripper rises before it pulls the object back out (`grasp_world.plan_approach`)."""


def grasp_height(height: float) -> float:
    """Grasp height (m) for an object of `height`: 45 % of it, kept clear of the floor and the object's top."""
    return float(np.clip(0.45 * height, FINGER_HALF_HEIGHT + 0.02, height - FINGER_HALF_HEIGHT - 0.01))


@dataclass(frozen=True)
class GripperSpec:
    """Robotiq 2F-85 in the top view. Metres.

    opening:      maximum distance between the finger pads.
    preshape:     the fingers open this much wider than the object they approach (never past `opening`).
    finger:       thickness of a finger outside its pad: the swept corridor is the pre-shaped opening plus a
                  finger on each side.
    overshoot:    how far the finger tips reach past the grasp point (the object's centre) along the approach.
    grip_margin:  clearance the object needs inside the opening (opening - width must exceed it).
    clearance:    distance below which a passing finger counts as touching an object.
    half_widths:  optional measured corridor: ((object width, half-width), ...) at ascending widths, the
                  half-width the gripper really sweeps when pre-shaped around an object of that width. When
                  given it replaces `opening`/`preshape`/`finger` in `corridor_half_width` (a width between two
                  samples gets the larger of their half-widths; widths outside the samples the nearest end's).
    """

    opening: float = 0.085
    preshape: float = 0.02
    finger: float = 0.012
    overshoot: float = 0.02
    grip_margin: float = 0.005
    clearance: float = 0.003
    half_widths: tuple[tuple[float, float], ...] = ()
    half_height: float = FINGER_HALF_HEIGHT


ROBOTIQ_2F85 = GripperSpec()

PAPER_ANGLES = (-30.0, -20.0, -10.0, 0.0, 10.0, 20.0, 30.0)
REAL_ANGLES = (-20.0, -10.0, 0.0, 10.0, 20.0)
VIEW_RADIUS = 0.50
"""Viewpoints lie on an arc of this radius (metres) about the shelf's floor centre, in the top view."""


def viewpoint_xy(shelf: ShelfSpec, angles_deg: Sequence[float], radius: float = VIEW_RADIUS) -> np.ndarray:
    """Top-view positions [K, 2] of viewpoints at the given angles (0 = straight in front, positive to the right)."""
    a = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    return np.stack([radius * np.sin(a), shelf.depth / 2 - radius * np.cos(a)], -1)


def footprint(obj: ObjectSpec, sides: int = 20, pad_to: int | None = None) -> np.ndarray:
    """Convex footprint polygon [V, 2] of an object in the world frame, counter-clockwise.

    Round objects are regular `sides`-gons with the radius as circumradius (the same vertices as the simulated
    convex mesh); mesh objects the top-view outline of their hull (`meshes.outline`); other objects are their
    rectangle. `pad_to` repeats the last vertex up to that many vertices.
    """
    if obj.is_mesh:
        local = meshes.outline(obj)
    elif obj.round:
        ang = 2 * np.pi * np.arange(sides) / sides
        local = np.stack([obj.size[0] * np.cos(ang), obj.size[1] * np.sin(ang)], -1)
    else:
        a, b = obj.size[0] / 2, obj.size[1] / 2
        local = np.array([[a, b], [-a, b], [-a, -b], [a, -b]])
    c, s = np.cos(obj.yaw), np.sin(obj.yaw)
    poly = local @ np.array([[c, s], [-s, c]]) + np.array([obj.x, obj.y])
    if pad_to is not None:
        if pad_to < len(poly):
            raise ValueError(f"cannot pad a {len(poly)}-gon to {pad_to} vertices")
        poly = np.concatenate([poly, np.repeat(poly[-1:], pad_to - len(poly), 0)])
    return poly


def band_footprint(obj: ObjectSpec, z_lo: float, z_hi: float, sides: int = 20) -> np.ndarray | None:
    """Top-view outline [V, 2] (world frame, counter-clockwise) of the part of an object between heights z_lo and
    z_hi above the floor, None when it has none. A prism's is its footprint; a mesh object's the outline of its hull
    cut to that slab (`meshes.section_outline`), narrower where the hull tapers (a bottle's neck, a lemon's ends)."""
    if z_lo > obj.height or z_hi < 0.0:
        return None
    if not obj.is_mesh:
        return footprint(obj, sides)
    local = meshes.section_outline(obj, z_lo, z_hi)
    if local is None:
        return None
    c, s = np.cos(obj.yaw), np.sin(obj.yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.array([obj.x, obj.y])


def footprint_vertices(objects: Sequence[ObjectSpec], sides: int = 20) -> int:
    """The vertex count that every footprint of `objects` pads to: max(sides, 4), or more for a mesh's outline."""
    return max([max(sides, 4)] + [len(meshes.outline(o)) for o in objects if o.is_mesh])


def footprints(objects: tuple[ObjectSpec, ...] | list[ObjectSpec], sides: int = 20) -> np.ndarray:
    """All footprints stacked [N, V, 2], V = `footprint_vertices(objects, sides)`."""
    v = footprint_vertices(objects, sides)
    return np.stack([footprint(o, sides, pad_to=v) for o in objects]) if objects else np.zeros((0, v, 2))


def polygon_area(poly: np.ndarray) -> float:
    """Area (m^2) of a simple polygon [V, 2] (shoelace formula; repeated padding vertices add nothing)."""
    x, y = poly[:, 0], poly[:, 1]
    return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def polygon_diameter(poly: np.ndarray) -> float:
    """Largest width (m) of a convex polygon [V, 2] over all directions: its largest vertex distance."""
    return float(np.linalg.norm(poly[:, None] - poly[None], axis=-1).max())


def _edge_normals(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit outward normals [..., V, 2] of the edges v_k -> v_{k+1} of CCW polygons, and which edges exist."""
    edge = np.roll(poly, -1, axis=-2) - poly
    length = np.linalg.norm(edge, axis=-1, keepdims=True)
    normal = np.stack([edge[..., 1], -edge[..., 0]], -1) / np.maximum(length, 1e-12)
    return normal, length[..., 0] > 1e-9


def separation(poly_a: np.ndarray, poly_b: np.ndarray) -> np.ndarray:
    """Largest gap between two convex polygons over the edge normals of both (separating-axis theorem).

    poly_a: [..., Va, 2], poly_b: [..., Vb, 2] (broadcast). Returns [...]: > 0 means disjoint, and the true
    Euclidean distance is at least this value; <= 0 means the polygons overlap (or touch).
    """
    lead = np.broadcast_shapes(poly_a.shape[:-2], poly_b.shape[:-2])
    poly_a = np.broadcast_to(poly_a, lead + poly_a.shape[-2:])
    poly_b = np.broadcast_to(poly_b, lead + poly_b.shape[-2:])
    gaps = []
    for p, q in ((poly_a, poly_b), (poly_b, poly_a)):
        normal, exists = _edge_normals(p)
        pa = np.einsum("...vd,...ed->...ev", p, normal).max(-1)
        qa = np.einsum("...vd,...ed->...ev", q, normal).min(-1)
        gaps.append(np.where(exists, qa - pa, -np.inf))
    return np.concatenate(gaps, axis=-1).max(-1)


def corridor(start: np.ndarray, end: np.ndarray, half_width: np.ndarray | float) -> np.ndarray:
    """The rectangle [..., 4, 2] swept by a gripper of half-width `half_width` (scalar or [...]) moving from
    `start` to `end` ([..., 2] each), counter-clockwise."""
    d = end - start
    d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    n = np.stack([-d[..., 1], d[..., 0]], -1) * np.asarray(half_width)[..., None]
    return np.stack([start - n, end - n, end + n, start + n], axis=-2)


def corridor_half_width(width: np.ndarray, gripper: GripperSpec = ROBOTIQ_2F85) -> np.ndarray:
    """Half-width of the corridor swept by fingers pre-shaped around an object `width` wide (metres): the
    thin-finger formula, or the gripper's measured `half_widths` where it has them."""
    if gripper.half_widths:
        table = np.asarray(gripper.half_widths, np.float64)
        w = np.asarray(width, np.float64)
        idx = np.searchsorted(table[:, 0], w)
        hi = np.minimum(idx, len(table) - 1)
        lo = np.where(idx >= len(table), hi, np.maximum(idx - 1, 0))
        exact = np.isclose(table[hi, 0], w, rtol=0.0, atol=1e-12)
        return np.where(exact, table[hi, 1], np.maximum(table[lo, 1], table[hi, 1]))
    return np.minimum(width + gripper.preshape, gripper.opening) / 2 + gripper.finger


def approach_corridor(
    viewpoint_xy: np.ndarray, target_xy: np.ndarray, half_width: np.ndarray | float,
    gripper: GripperSpec = ROBOTIQ_2F85,
) -> np.ndarray:
    """Corridor [..., 4, 2] of a straight approach from a viewpoint to an object's centre, finger tips included.
    half_width: scalar or [...] (see `corridor_half_width`)."""
    d = target_xy - viewpoint_xy
    d = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    return corridor(viewpoint_xy, target_xy + gripper.overshoot * d, half_width)


def grip_width(poly: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Width [...] of polygons [..., V, 2] across the approach `direction` [..., 2]: what the fingers must span."""
    d = direction / np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-12)
    n = np.stack([-d[..., 1], d[..., 0]], -1)
    proj = np.einsum("...vd,...d->...v", poly, n)
    return proj.max(-1) - proj.min(-1)


def narrowest_width(poly: np.ndarray) -> np.ndarray:
    """Smallest width [...] of convex polygons [..., V, 2] over all directions (taken across an edge's normal):
    what fingers that turn the object until a face lies flat on a pad end up holding."""
    normal, valid = _edge_normals(poly)
    proj = np.einsum("...vd,...ed->...ev", poly, normal)
    width = proj.max(-1) - proj.min(-1)
    return np.where(valid, width, np.inf).min(-1)


def wall_polygons(shelf: ShelfSpec) -> np.ndarray:
    """The left, right and back walls as rectangles [3, 4, 2] (they extend well past the walls' thickness, so a
    corridor cannot slip through a thin wall)."""
    w, d, t = shelf.width / 2, shelf.depth, max(shelf.wall, 0.05)

    def box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        return np.array([[x1, y1], [x0, y1], [x0, y0], [x1, y0]])

    return np.stack([box(-w - t, 0.0, -w, d + t), box(w, 0.0, w + t, d + t), box(-w - t, d, w + t, d + t)])


def segment_blocked(p: np.ndarray, q: np.ndarray, polys: np.ndarray) -> np.ndarray:
    """Whether the segment p -> q ([2] each) crosses each polygon of polys [N, V, 2]. Returns [N] bool."""
    seg = np.stack([p, q, q, p])
    return separation(seg[None], polys) <= 0.0


def pixel_rays(intr: Intrinsics) -> np.ndarray:
    """Camera-frame ray directions [H, W, 3] scaled to unit z, one per pixel centre."""
    u = (np.arange(intr.width) + 0.5 - intr.cx) / intr.fx
    v = (np.arange(intr.height) + 0.5 - intr.cy) / intr.fy
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv, np.ones_like(uu)], axis=-1).astype(np.float32)


def shelf_boards(shelf: ShelfSpec) -> dict[str, tuple[list[float], list[float]]]:
    """Board name ("floor", "top", "left", "right", "back") -> (centre [3], half size [3]) in metres, world frame:
    the boards of `shelf.wall` thickness around the inner box of `shelf.width` x `shelf.depth` x `shelf.height`."""
    w, d, h, t = shelf.width / 2, shelf.depth, shelf.height, shelf.wall
    return {
        "floor": ([0, d / 2, -t / 2], [w + t, d / 2, t / 2]),
        "top": ([0, d / 2, h + t / 2], [w + t, d / 2, t / 2]),
        "left": ([-w - t / 2, d / 2, h / 2], [t / 2, d / 2, h / 2 + t]),
        "right": ([w + t / 2, d / 2, h / 2], [t / 2, d / 2, h / 2 + t]),
        "back": ([0, d + t / 2, h / 2], [w + t, t / 2, h / 2 + t]),
    }
