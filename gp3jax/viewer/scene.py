"""The viewer's scene description: plain numpy data built from a scene and the moves of an episode.

Nothing here needs a viewer library. A `ViewerScene` holds, in the world frame (metres, z up; see `gp3jax.types`):

* the shelf as boxes, the objects' footprints and heights, a colour per object and the target's slot;
* one camera frustum per viewpoint (position, camera-to-world quaternion in OpenCV axes, field of view);
* one `Frame` per move of the episode: the objects still on the shelf and where they stood, the merged cloud as
  the planner saw it then (world frame, each point's object slot), the move's object and viewpoint with the
  straight approach corridor the gripper sweeps, the plan of that move, and a `Readout`: ψ over every
  (object j, other object i, viewpoint k), eq. (2)'s decision and φ of every object at that move.

`ViewerScene.to_dict()` is what the browser sees (`record.py`, `server.py`); `psi_row` says, for one object at one
move, which pairs block it from which viewpoints.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from gp3jax.perception import sensing
from gp3jax.types import Cloud, ObjectSpec, Observation, SceneSpec, ShelfSpec
from gp3jax.world import meshes
from gp3jax.world.geometry import (FINGER_HALF_HEIGHT, ROBOTIQ_2F85, VIEW_RADIUS, approach_corridor,
                                   corridor_half_width, footprint, grasp_height, grip_width, shelf_boards,
                                   viewpoint_xy)

PALETTE = np.array([
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [148, 103, 189], [140, 86, 75], [227, 119, 194],
    [188, 189, 34], [23, 190, 207], [174, 199, 232], [255, 187, 120], [152, 223, 138], [197, 176, 213],
    [196, 156, 148], [247, 182, 210], [219, 219, 141], [158, 218, 229],
], np.uint8)
"""Object colours (RGB), slot k takes PALETTE[k % len]; none of them is the target's red."""
TARGET_COLOUR = np.array([214, 39, 40], np.uint8)
BACKGROUND_COLOUR = np.array([150, 150, 150], np.uint8)
SHELF_COLOUR = np.array([191, 166, 128], np.uint8)


def object_colours(n: int, target: int) -> np.ndarray:
    """RGB [n, 3] uint8: a palette colour per slot, the target red."""
    c = PALETTE[np.arange(n) % len(PALETTE)].copy()
    if 0 <= target < n:
        c[target] = TARGET_COLOUR
    return c


def point_colours(obj: np.ndarray, colours: np.ndarray) -> np.ndarray:
    """RGB [M, 3] uint8 of points whose object slots are `obj` [M] (-1 or out of range: background grey)."""
    obj = np.asarray(obj)
    known = (obj >= 0) & (obj < len(colours))
    return np.where(known[:, None], colours[np.clip(obj, 0, max(len(colours) - 1, 0))], BACKGROUND_COLOUR)


def shelf_boxes(shelf: ShelfSpec) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, centre [3], full size [3]) of the floor, top, side and back boards, as the simulated shelf has them."""
    return [(name, np.array(c, float), 2 * np.array(s, float)) for name, (c, s) in shelf_boards(shelf).items()]


@dataclass(frozen=True)
class Camera:
    """One viewpoint's camera: angle (degrees), position [3], camera-to-world quaternion wxyz [4] (OpenCV axes:
    z along the optical axis, y down), vertical field of view (radians) and width / height."""

    angle: float
    position: np.ndarray
    wxyz: np.ndarray
    fov: float
    aspect: float


def cameras(shelf: ShelfSpec, angles: Sequence[float], fov_deg: float | None = None, width: int | None = None,
            height: int | None = None) -> list[Camera]:
    """The cameras of the viewpoints at `angles` about `shelf` (`sensing.Viewpoints`, `sensing.FOV_DEG`)."""
    fov_deg = sensing.FOV_DEG if fov_deg is None else fov_deg
    width, height = width or sensing.IMAGE_SIZE, height or sensing.IMAGE_SIZE
    pos, quat = sensing.Viewpoints(tuple(float(a) for a in angles)).poses(shelf)
    return [Camera(float(a), pos[k], quat[k], float(np.deg2rad(fov_deg)), width / height)
            for k, a in enumerate(angles)]


def file_cameras(obs) -> list[Camera]:
    """The cameras of an observation file (`observation.ShelfObservation`): its own poses and each view's
    intrinsics, wherever they stood."""
    return [Camera(float(a), np.asarray(obs.cam_pos[k], float), np.asarray(obs.cam_quat[k], float),
                   float(2 * np.arctan(0.5 * i.height / i.fy)), i.width / i.height)
            for k, (a, i) in enumerate(zip(obs.angles, obs.intrinsics))]


def cameras_of(obs: Observation) -> list[Camera]:
    """The cameras an Observation was taken from."""
    intr = obs.intrinsics
    fov = 2 * np.arctan(0.5 * intr.height / intr.fy)
    return [Camera(float(a), obs.cam_pos[k], obs.cam_quat[k], float(fov), intr.width / intr.height)
            for k, a in enumerate(obs.angles)]


def quat_to_matrix(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix [3, 3] of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(wxyz, float) / np.linalg.norm(wxyz)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def cloud_to_world(cloud: Cloud, front: Camera) -> tuple[np.ndarray, np.ndarray]:
    """The valid points of a Cloud (front-view frame; of several samplings, the first) as world xyz [M, 3]
    float32 and their object slots [M] int32."""
    xyz, obj, valid = (np.asarray(a) for a in (cloud.xyz, cloud.obj, cloud.valid))
    if xyz.ndim == 3:
        xyz, obj, valid = xyz[0], obj[0], valid[0]
    world = xyz[valid] @ quat_to_matrix(front.wxyz).T + np.asarray(front.position)
    return world.astype(np.float32), obj[valid].astype(np.int32)


def corridor(scene: SceneSpec, obj: int, view: int, angles: Sequence[float],
             radius: float = VIEW_RADIUS, view_xy: np.ndarray | None = None
             ) -> tuple[np.ndarray, tuple[float, float]]:
    """The top-view rectangle [4, 2] the gripper sweeps approaching `obj` from viewpoint `view` (the oracle's
    corridor, finger tips included) and its vertical extent (z low, z high) about the object's grasp height.
    view_xy: the viewpoint's top-view position (default: on the arc of `radius` at its angle)."""
    o = scene.objects[obj]
    poly = footprint(o, scene.sides)
    v = viewpoint_xy(scene.shelf, [angles[view]], radius)[0] if view_xy is None else np.asarray(view_xy, float)
    centre = np.array([o.x, o.y])
    half = corridor_half_width(grip_width(poly, centre - v), ROBOTIQ_2F85)
    z = grasp_height(o.height)
    return approach_corridor(v, centre, half, ROBOTIQ_2F85), (z - FINGER_HALF_HEIGHT, z + FINGER_HALF_HEIGHT)


@dataclass(frozen=True)
class Readout:
    """What the planner's evaluator says at one move, object slots 0..N-1 of the scene.

    psi [N, N, K]: ψ(P_{j,i}^{X_{q_k}}) (the oracle: 1 passes, 0 blocks; i == j: j graspable from k at all);
    threshold: the pass mark the plan used; prehensile [N]: eq. (2)'s decision over the present objects;
    free_views [N, K]: viewpoints from which every present object passes; phi [N]: φ(Q_{t,i}^X) of every slot
    (meaningful for present objects); source: "oracle" (ground truth) or "network" (ψ/φ weights)."""

    psi: np.ndarray
    threshold: float
    prehensile: np.ndarray
    free_views: np.ndarray
    phi: np.ndarray
    source: str


@dataclass(frozen=True)
class Frame:
    """One move of an episode: index (0-based); objects: the scene's objects where they stood then (a physical
    executor's pushes included where they were known); present [N]: still on the shelf; obj / view: the move;
    grasped: whether it came out (None where unknown); collided: objects it disturbed; plan: the planned
    sequence at that move ({"objects", "views", "target_view"}) or None; cloud_xyz [M, 3] (world) and cloud_obj
    [M]: the merged cloud the planner saw, or what the cameras saw for a planner on ground truth; corridor [4, 2]
    and corridor_z (low, high): the approach; readout: ψ, the decision and φ at that move, or None."""

    index: int
    objects: tuple
    present: np.ndarray
    obj: int
    view: int
    grasped: bool | None
    collided: tuple[int, ...]
    plan: dict | None
    cloud_xyz: np.ndarray
    cloud_obj: np.ndarray
    corridor: np.ndarray
    corridor_z: tuple[float, float]
    readout: Readout | None = None


@dataclass(frozen=True)
class ViewerScene:
    """A scene, its cameras and the frames of an episode (see the module docstring). outcome: the episode's
    summary ({"success", "reason", "collisions", ...}) or {} for a single plan."""

    scene: SceneSpec
    title: str
    cameras: list[Camera]
    frames: list[Frame]
    outcome: dict = field(default_factory=dict)

    @property
    def angles(self) -> list[float]:
        return [c.angle for c in self.cameras]

    @property
    def colours(self) -> np.ndarray:
        return object_colours(self.scene.num_objects, self.scene.target)

    def psi_row(self, frame: int, j: int) -> dict[str, Any]:
        """Object j at move `frame`: ψ's row as a list of the (object i, viewpoint) pairs that block it (score at
        or below the threshold) among the objects present, the viewpoints free of every one of them, eq. (2)'s
        decision and φ. ValueError for a slot that is not an object or a frame without a readout."""
        f = self.frames[frame]
        n = self.scene.num_objects
        if not 0 <= j < n:
            raise ValueError(f"object {j} is not a slot of this scene (0..{n - 1})")
        r = f.readout
        if r is None:
            raise ValueError(f"move {frame + 1} has no ψ/φ readout")
        rows = np.asarray(r.psi[j])  # [N, K]
        blockers = [{"object": int(i), "viewpoint": k, "angle": self.angles[k], "score": round(float(rows[i, k]), 4)}
                    for i in range(n) if f.present[i] or i == j for k in range(rows.shape[1])
                    if rows[i, k] <= r.threshold]
        return {"object": j, "kind": self.scene.objects[j].kind, "target": j == self.scene.target,
                "present": bool(f.present[j]), "prehensile": bool(r.prehensile[j]),
                "free_viewpoints": [self.angles[k] for k in np.flatnonzero(r.free_views[j])],
                "blocked_by": blockers, "phi": round(float(r.phi[j]), 4), "threshold": r.threshold,
                "source": r.source}

    def to_dict(self) -> dict[str, Any]:
        """The whole description as JSON-ready lists and numbers (coordinates rounded to 0.1 mm)."""
        s = self.scene
        col = self.colours
        r4 = lambda a: np.round(np.asarray(a, float), 4).tolist()

        def objects(objs) -> list[dict]:
            return [{"slot": k, "kind": o.kind, "height": round(o.height, 4), "round": o.round,
                     "footprint": r4(footprint(o, s.sides)), "colour": col[k].tolist()} for k, o in enumerate(objs)]

        frames = []
        for f in self.frames:
            d = {"index": f.index, "obj": f.obj, "view": f.view, "angle": self.angles[f.view],
                 "present": [bool(p) for p in f.present], "grasped": f.grasped, "collided": list(f.collided),
                 "plan": f.plan, "objects": objects(f.objects),
                 "cloud": {"xyz": r4(f.cloud_xyz), "obj": np.asarray(f.cloud_obj).tolist()},
                 "corridor": r4(f.corridor), "corridor_z": r4(f.corridor_z)}
            if f.readout is not None:
                d["rows"] = [self.psi_row(f.index, j) for j in range(s.num_objects)]
            frames.append(d)
        return {"title": self.title, "target": s.target, "scenario": s.scenario, "seed": s.seed,
                "shelf": {**s.shelf.to_dict(), "boxes": [{"name": n, "centre": r4(c), "size": r4(z)}
                                                          for n, c, z in shelf_boxes(s.shelf)]},
                "colours": {"objects": col.tolist(), "background": BACKGROUND_COLOUR.tolist(),
                            "shelf": SHELF_COLOUR.tolist()},
                "cameras": [{"angle": c.angle, "position": r4(c.position), "wxyz": r4(c.wxyz),
                             "fov": round(c.fov, 5), "aspect": round(c.aspect, 5)} for c in self.cameras],
                "frames": frames, "outcome": self.outcome}


def object_mesh(o: ObjectSpec, sides: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh (vertices [V, 3] float32 in the world frame, faces [F, 3] int32) of an object as the simulator
    has it: a mesh object's convex hull, else the prism over its footprint."""
    if not o.is_mesh:
        return prism(footprint(o, sides), 0.0, o.height)
    hull = meshes.hull_mesh(o)
    c, s = np.cos(o.yaw), np.sin(o.yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    verts = np.asarray(hull.vertices) @ rot.T + np.array([o.x, o.y, o.height / 2])
    return verts.astype(np.float32), np.asarray(hull.faces, np.int32)


def prism(poly: np.ndarray, z0: float, z1: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh (vertices [2V, 3] float32, faces [4V - 4, 3] int32, outward) of the upright prism over a
    convex counter-clockwise polygon [V, 2] from height z0 to z1 (repeated trailing vertices are dropped)."""
    poly = np.asarray(poly, float)
    keep = np.r_[True, np.linalg.norm(np.diff(poly, axis=0), axis=1) > 1e-9]
    poly = poly[keep]
    v = len(poly)
    verts = np.concatenate([np.c_[poly, np.full(v, z0)], np.c_[poly, np.full(v, z1)]]).astype(np.float32)
    k = np.arange(v)
    n = (k + 1) % v
    sides = np.concatenate([np.stack([k, n, n + v], 1), np.stack([k, n + v, k + v], 1)])
    fan = np.arange(1, v - 1)
    top = np.stack([np.full(v - 2, v), fan + v, fan + 1 + v], 1)
    bottom = np.stack([np.zeros(v - 2, int), fan + 1, fan], 1)
    return verts, np.concatenate([sides, top, bottom]).astype(np.int32)


def describe_move(vs: ViewerScene, frame: int) -> str:
    """One move in words (markdown): which object comes out from which viewpoint, what happened, the plan."""
    f = vs.frames[frame]
    a = vs.angles
    what = "the target" if f.obj == vs.scene.target else f"object {f.obj} ({vs.scene.objects[f.obj].kind})"
    done = {True: "taken out", False: "not grasped", None: "outcome not recorded"}[f.grasped]
    text = f"**Move {f.index + 1} of {len(vs.frames)}**: {what} from {degrees(a[f.view])}, {done}"
    if f.collided:
        text += f"; disturbed {', '.join(str(c) for c in f.collided)}"
    if f.plan is not None:
        seq = ", ".join(f"{o} from {degrees(a[v])}" for o, v in zip(f.plan["objects"], f.plan["views"]))
        tv = f.plan.get("target_view")
        end = f"the target from {degrees(a[tv])}" if tv is not None and tv >= 0 else "the target"
        text += f".  \nPlan: {seq + ', then ' if seq else ''}{end}"
    return text + "."


def degrees(a: float) -> str:
    """A viewpoint angle as text: "-30°", "0°", "+10°"."""
    return f"{a:+.0f}°" if round(a) != 0 else "0°"


def format_psi_row(row: dict, angles: Sequence[float]) -> str:
    """A `ViewerScene.psi_row` as markdown: φ, the decision, and per viewpoint the objects blocking it."""
    name = "the target" if row["target"] else f"object {row['object']}"
    if not row["present"]:
        return f"**{name.capitalize()}** ({row['kind']}) is no longer on the shelf."
    per_view: dict[int, list[str]] = {}
    for b in row["blocked_by"]:
        who = "cannot be grasped at this angle" if b["object"] == row["object"] else f"{b['object']}"
        per_view.setdefault(b["viewpoint"], []).append(f"{who} (ψ {b['score']:.2f})")
    lines = [f"**{name.capitalize()}** ({row['kind']}): "
             f"{'prehensile' if row['prehensile'] else 'not prehensile'}, φ = {row['phi']:.3f} "
             f"(ψ from the {row['source']}, pass mark {row['threshold']:.2f})", "",
             "| viewpoint | blocked by |", "|---|---|"]
    for k, a in enumerate(angles):
        lines.append(f"| {degrees(a)} | {', '.join(per_view[k]) if k in per_view else 'free'} |")
    return "\n".join(lines)
