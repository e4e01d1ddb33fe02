"""The MuJoCo world of a SceneSpec: shelf, free objects and (optionally) a floating Robotiq 2F-85 gripper.

Built with MjSpec. Round objects are convex trimesh meshes (MJX has no cylinder-box or cylinder-mesh collision and
`mjx.ray` never hits a cylinder primitive), household mesh objects their convex hull (`gp3jax.world.meshes`), the
others are boxes, so the same model is accepted by
`mjx.put_model`; rollout worlds for MJX's Warp implementation and their CPU MuJoCo twins may ask for cylinder
primitives instead (`ROUND_GEOMS`). Geom groups say what a geom is and which rays see it:

  group 0: objects     group 1: shelf     group 3: gripper collision     group 4: gripper visual

The gripper hangs from a mocap body (`gripper_mount`), so later stages move it kinematically along an approach
line; its fingers keep their joints and the robosuite tendons that couple them.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np
import trimesh

from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import meshes
from gp3jax.world.geometry import shelf_boards
from gp3jax.world.meshes import robosuite_asset

OBJECT_GROUP, SHELF_GROUP, GRIPPER_GROUP, GRIPPER_VISUAL_GROUP = 0, 1, 3, 4
SENSED_GROUPS = np.array([1, 1, 0, 0, 0, 0], dtype=np.uint8)
"""Geom groups that depth sensing sees: objects and shelf, never the gripper."""
GRIPPER_PARK = np.array([0.0, -1.5, 0.6])
"""Where the gripper waits, far outside the shelf and every camera's view (world frame, metres)."""
OBJECT_DENSITY = 400.0  # kg / m^3: light household objects


def object_mesh(obj: ObjectSpec, sides: int) -> trimesh.Trimesh:
    """Convex prism mesh of a round object, centred at its body origin; its footprint is `geometry.footprint`."""
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([obj.size[0] * np.cos(ang), obj.size[1] * np.sin(ang)], -1)
    h = obj.height / 2
    verts = np.concatenate([np.c_[ring, np.full(sides, -h)], np.c_[ring, np.full(sides, h)]])
    return trimesh.Trimesh(vertices=verts).convex_hull


def yaw_quat(yaw: float) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _add_shelf(spec: mujoco.MjSpec, shelf: ShelfSpec) -> None:
    for name, (pos, size) in shelf_boards(shelf).items():
        spec.worldbody.add_geom(name=f"shelf_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=pos, size=size,
                                group=SHELF_GROUP, rgba=[0.75, 0.65, 0.5, 1])


ROUND_GEOMS = ("mesh", "cylinder")
"""How a round object is modelled: a convex prism mesh of `SceneSpec.sides` sides (every backend takes it), or
a MuJoCo cylinder primitive of the object's radius (CPU MuJoCo and MJX's Warp implementation collide it; MJX's
JAX implementation does not)."""


def _add_object(spec: mujoco.MjSpec, k: int, obj: ObjectSpec, sides: int, round_geom: str = "mesh") -> None:
    body = spec.worldbody.add_body(name=f"object_{k}", pos=[obj.x, obj.y, obj.height / 2], quat=yaw_quat(obj.yaw))
    body.add_freejoint(name=f"object_{k}_joint")
    rgba = [0.2, 0.5, 0.9, 1] if obj.kind != "large" else [0.5, 0.5, 0.5, 1]
    if obj.is_mesh:
        mesh = meshes.hull_mesh(obj)
        spec.add_mesh(name=f"object_{k}_mesh", uservert=mesh.vertices.astype(np.float32).ravel().tolist(),
                      userface=mesh.faces.astype(np.int32).ravel().tolist())
        body.add_geom(name=f"object_{k}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"object_{k}_mesh",
                      group=OBJECT_GROUP, density=OBJECT_DENSITY, rgba=[0.85, 0.55, 0.2, 1])
    elif obj.round and round_geom == "cylinder":
        if obj.size[0] != obj.size[1]:
            raise ValueError(f"object {k} has an elliptical footprint {obj.size}: a cylinder primitive is circular")
        body.add_geom(name=f"object_{k}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[obj.size[0], obj.height / 2, 0],
                      group=OBJECT_GROUP, density=OBJECT_DENSITY, rgba=rgba)
    elif obj.round:
        mesh = object_mesh(obj, sides)
        spec.add_mesh(name=f"object_{k}_mesh", uservert=mesh.vertices.astype(np.float32).ravel().tolist(),
                      userface=mesh.faces.astype(np.int32).ravel().tolist())
        body.add_geom(name=f"object_{k}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"object_{k}_mesh",
                      group=OBJECT_GROUP, density=OBJECT_DENSITY, rgba=rgba)
    else:
        body.add_geom(name=f"object_{k}", type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[obj.size[0] / 2, obj.size[1] / 2, obj.height / 2],
                      group=OBJECT_GROUP, density=OBJECT_DENSITY, rgba=rgba)


def gripper_spec() -> mujoco.MjSpec:
    """robosuite's Robotiq 2F-85 as an MjSpec.

    robosuite's XML declares the mesh "robotiq_arg2f_base_link" twice, the second time from a visual file that
    the package does not ship; robosuite's own loader keeps the first, and so does this one. Mesh paths are made
    absolute so that the spec compiles from anywhere."""
    path = robosuite_asset("grippers", "robotiq_gripper_85.xml")
    root = ET.parse(path).getroot()
    seen: set[str] = set()
    for asset in root.iter("asset"):
        for mesh in list(asset.iter("mesh")):
            if mesh.get("name") in seen:
                asset.remove(mesh)
                continue
            seen.add(mesh.get("name", ""))
            mesh.set("file", os.path.join(os.path.dirname(path), mesh.get("file", "")))
    spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    spec.compiler.degree = False  # robosuite writes joint ranges in radians without saying so
    return spec


def _add_gripper(spec: mujoco.MjSpec) -> None:
    gripper = gripper_spec()
    for geom in gripper.geoms:
        visual = geom.contype == 0 and geom.conaffinity == 0
        geom.group = GRIPPER_VISUAL_GROUP if visual else GRIPPER_GROUP
    mount = spec.worldbody.add_body(name="gripper_mount", pos=GRIPPER_PARK.tolist(), mocap=True)
    frame = mount.add_frame()
    frame.attach_body(gripper.body("robotiq_85_adapter_link"), "gripper/", "")


def build_spec(scene: SceneSpec, gripper: bool = False, timestep: float = 0.002,
               round_geom: str = "mesh") -> mujoco.MjSpec:
    """An MjSpec of the scene (not compiled); round objects as `round_geom` (ROUND_GEOMS)."""
    if round_geom not in ROUND_GEOMS:
        raise ValueError(f"unknown round_geom {round_geom!r}: expected one of {ROUND_GEOMS}")
    spec = mujoco.MjSpec()
    spec.modelname = f"gp3_shelf_s{scene.scenario}_seed{scene.seed}"
    spec.option.timestep = timestep
    _add_shelf(spec, scene.shelf)
    for k, obj in enumerate(scene.objects):
        _add_object(spec, k, obj, scene.sides, round_geom)
    if gripper:
        _add_gripper(spec)
    return spec


@dataclass
class World:
    """A compiled scene. `geom_object[g]` is the object slot of geom g, or -1 for shelf and gripper geoms."""

    scene: SceneSpec
    model: mujoco.MjModel
    data: mujoco.MjData
    geom_object: np.ndarray
    object_body: np.ndarray
    has_gripper: bool

    @property
    def num_objects(self) -> int:
        return self.scene.num_objects

    def object_positions(self) -> np.ndarray:
        """Current object centres [N, 3] (world frame, metres)."""
        return self.data.xpos[self.object_body].copy()


def build(scene: SceneSpec, gripper: bool = False, timestep: float = 0.002) -> World:
    """Compile the scene into a MuJoCo model and data at rest (positions of the SceneSpec)."""
    if scene.num_objects == 0:
        raise ValueError("a scene needs at least one object")
    if not 0 <= scene.target < scene.num_objects:
        raise ValueError(f"target {scene.target} is not an object slot of a {scene.num_objects}-object scene")
    model = build_spec(scene, gripper, timestep).compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geom_object = np.full(model.ngeom, -1, np.int32)
    object_body = np.zeros(scene.num_objects, np.int32)
    for k in range(scene.num_objects):
        geom_object[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"object_{k}")] = k
        object_body[k] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"object_{k}")
    return World(scene=scene, model=model, data=data, geom_object=geom_object, object_body=object_body,
                 has_gripper=gripper)


RELOCATED_AT = np.array([10.0, 10.0, -5.0])
"""Where relocated objects are put: far outside the shelf and below every camera's range (world frame, metres)."""


def set_relocated(w: World, relocated: np.ndarray) -> None:
    """Teleport the objects marked in `relocated` [N] bool out of the scene (the paper's placement in free space)
    and put the others back at their SceneSpec poses; updates kinematics."""
    for k, obj in enumerate(w.scene.objects):
        adr = w.model.jnt_qposadr[w.model.body_jntadr[w.object_body[k]]]
        pos = RELOCATED_AT + np.array([0.5 * k, 0.0, 0.0]) if relocated[k] else np.array(
            [obj.x, obj.y, obj.height / 2])
        w.data.qpos[adr:adr + 3] = pos
        w.data.qpos[adr + 3:adr + 7] = yaw_quat(obj.yaw)
    w.data.qvel[:] = 0
    mujoco.mj_kinematics(w.model, w.data)
