"""Core data types shared by every stage of gp3jax.

Frames and units used throughout:

* **World frame** (metres): origin on the shelf floor at the middle of the front edge; x to the right along
  the shelf width, y into the shelf (away from the robot), z up. The shelf interior spans
  x in [-W/2, W/2], y in [0, D], z in [0, H].
* **Camera frame** of a viewpoint (metres): OpenCV convention, x right, y down, z along the optical axis.
* **Front-view frame**: the camera frame of the 0-degree viewpoint. Every merged point cloud (`Cloud`) is
  expressed in it, as in the paper's "designated viewpoint".
* A **transform vector** `q` (paper eq. (1)) is 7 floats: translation `T` (3) then a unit quaternion
  `(w, x, y, z)` for `R`, and maps points by `x' = R(q) x - T(q)`.
* **Object slots**: objects are indexed 0..N-1 in the order of `SceneSpec.objects`; the index -1 stands for
  background (shelf, nothing).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np

OBJECT_KINDS = ("cylinder", "square", "rect", "large", "mesh")
"""Object kinds: round cylinders and square pillars (graspable from any side), rectangular cylinders with one
side wider than the gripper opening (graspable only at some angles), large objects (never graspable), and
household meshes (`ObjectSpec.mesh`, one of MESH_NAMES)."""
MESH_NAMES = ("milk", "cereal", "can", "bottle", "bread", "lemon")
"""robosuite's household meshes that a "mesh" object can be (`gp3jax.world.meshes`)."""
MESH_SCALES = {
    "milk": (0.8, 1.25),
    "cereal": (0.85, 1.2),
    "can": (1.0, 1.5),
    "bottle": (0.8, 1.25),
    "bread": (1.0, 1.3),
    "lemon": (1.0, 1.6),
}
"""The uniform scale range of each mesh: its objects stay between the gripper's fingers across their narrow side
(at most 0.075 m there; a cereal box is wider than the opening across its broad side, like a "rect")."""


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Cloud:
    """A fixed-size merged point cloud with per-point object indices (a JAX pytree).

    xyz:   [M, 3] float32, metres, front-view frame.
    obj:   [M] int32, object slot of each point, -1 for background (shelf).
    valid: [M] bool, False for padding and for points of removed objects.

    A leading batch axis on all three fields is allowed (vmap over scenes).
    """

    xyz: jax.Array
    obj: jax.Array
    valid: jax.Array

    @property
    def num_points(self) -> int:
        return self.xyz.shape[-2]


@dataclass(frozen=True)
class ShelfSpec:
    """A lateral-access shelf compartment, open at the front (y = 0). Metres."""

    width: float = 0.60
    depth: float = 0.35
    height: float = 0.35
    wall: float = 0.02

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class ObjectSpec:
    """One upright object standing on the shelf floor: a prism, or a household mesh's convex hull. Metres, radians.

    kind:   one of OBJECT_KINDS.
    x, y:   centre of the footprint in the world frame (for a mesh, of its hull's bounding box).
    yaw:    rotation about z of the footprint's local x axis.
    size:   (a, b): radius and radius for round objects, full side lengths along local x and y otherwise (for a
            mesh, its scaled hull's bounding box; `gp3jax.world.meshes.mesh_object` fills it and the height in).
    height: full height.
    round:  True for a circular footprint (modelled as a convex polygon of `sides` sides).
    mesh:   for kind "mesh", one of MESH_NAMES; empty otherwise.
    scale:  for kind "mesh", the uniform scale of the mesh, within MESH_SCALES[mesh].
    """

    kind: str
    x: float
    y: float
    yaw: float
    size: tuple[float, float]
    height: float
    round: bool = False
    mesh: str = ""
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.kind != "mesh" and not self.mesh:
            return
        if self.kind != "mesh":
            raise ValueError(f"ObjectSpec.mesh={self.mesh!r} is only for kind 'mesh', got kind {self.kind!r}")
        if self.mesh not in MESH_NAMES:
            raise ValueError(f"ObjectSpec.mesh: unknown mesh {self.mesh!r}: expected one of {MESH_NAMES}")
        lo, hi = MESH_SCALES[self.mesh]
        if not np.isfinite(self.scale) or self.scale <= 0:
            raise ValueError(f"ObjectSpec.scale of a {self.mesh} must be positive, got {self.scale!r}")
        if not lo - 1e-9 <= self.scale <= hi + 1e-9:
            raise ValueError(f"ObjectSpec.scale={self.scale!r} of a {self.mesh} is outside its range [{lo}, {hi}]")
        if self.round:
            raise ValueError("ObjectSpec.round: a mesh object's footprint is its hull's outline, not round")

    @property
    def is_mesh(self) -> bool:
        return self.kind == "mesh"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["size"] = list(self.size)
        if not self.is_mesh:
            del d["mesh"], d["scale"]
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> "ObjectSpec":
        return ObjectSpec(
            kind=str(d["kind"]),
            x=float(d["x"]),
            y=float(d["y"]),
            yaw=float(d["yaw"]),
            size=(float(d["size"][0]), float(d["size"][1])),
            height=float(d["height"]),
            round=bool(d.get("round", False)),
            mesh=str(d.get("mesh", "")),
            scale=float(d.get("scale", 1.0)),
        )


@dataclass(frozen=True)
class SceneSpec:
    """A complete scene: shelf, objects and which of them is the target. Ground truth for simulation."""

    shelf: ShelfSpec
    objects: tuple[ObjectSpec, ...]
    target: int
    scenario: int = 0
    seed: int = 0
    sides: int = 20
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def num_objects(self) -> int:
        return len(self.objects)

    def to_json(self) -> str:
        return json.dumps(
            {
                "shelf": self.shelf.to_dict(),
                "objects": [o.to_dict() for o in self.objects],
                "target": self.target,
                "scenario": self.scenario,
                "seed": self.seed,
                "sides": self.sides,
                "meta": self.meta,
            },
            indent=1,
        )

    @staticmethod
    def from_json(text: str) -> "SceneSpec":
        d = json.loads(text)
        return SceneSpec(
            shelf=ShelfSpec(**{k: float(v) for k, v in d["shelf"].items()}),
            objects=tuple(ObjectSpec.from_dict(o) for o in d["objects"]),
            target=int(d["target"]),
            scenario=int(d.get("scenario", 0)),
            seed=int(d.get("seed", 0)),
            sides=int(d.get("sides", 20)),
            meta=dict(d.get("meta", {})),
        )


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics. Pixel (row v, col u) has its centre at (u + 0.5, v + 0.5) in image coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @staticmethod
    def from_fov(width: int, height: int, fovy_deg: float) -> "Intrinsics":
        f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
        return Intrinsics(width, height, float(f), float(f), width / 2.0, height / 2.0)


@dataclass(frozen=True)
class Observation:
    """Depth and instance ids from K viewpoints (numpy arrays).

    depth:   [K, H, W] float32, metres along the optical axis, NaN where no ray hit.
    ids:     [K, H, W] int32, object slot hit, -1 for shelf or nothing.
    cam_pos: [K, 3] float64, camera positions, world frame.
    cam_quat:[K, 4] float64, camera-to-world rotations as (w, x, y, z), OpenCV camera axes.
    angles:  [K] float64, viewpoint angles in degrees.
    intrinsics: the shared pinhole model.
    """

    depth: np.ndarray
    ids: np.ndarray
    cam_pos: np.ndarray
    cam_quat: np.ndarray
    angles: np.ndarray
    intrinsics: Intrinsics


@dataclass(frozen=True)
class MoveOutcome:
    """What executing one pick-and-place did, as every executor reports it (`gp3jax.evaluation.episode.Executor`).
    collided: objects the gripper or the carried object disturbed; grasped: the object came out of the shelf."""

    collided: tuple[int, ...]
    grasped: bool
