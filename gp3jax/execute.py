"""Physical pick-and-place execution in CPU MuJoCo with collision counting (paper VI: "more than three collisions"
fail an episode).

One move of an episode (`PhysicalExecutor.__call__`, the executor signature of `planner.run_episode`):

1. the open Robotiq 2F-85 is put just outside the shelf on the straight line from the chosen viewpoint
   (`geometry.viewpoint_xy`) to the object's *current* centre, horizontal, fingers closing horizontally and
   pre-shaped a little wider than the object (as the oracle's corridor assumes), at 45 % of the object's height;
2. it moves straight in until the finger pads' midpoint reaches the centre, and closes;
3. the grasp holds when both finger pads touch the object and the object stayed close to the grasp point; the
   object is then welded to the gripper (a stand-in for friction, which a position-controlled 2F-85 at a 2 ms
   step keeps only fragilely) and pulled straight back out of the shelf, where it is taken away (the paper
   assumes enough free space: the object is teleported to `world.RELOCATED_AT`);
4. a failed grasp opens the fingers and retreats.

Collisions of a move are the objects, other than the moved one, that a gripper geom or the moved object touched,
or that ended more than DISPLACEMENT_TOL away from where they stood (one per object per move); a failed grasp
also counts the object itself, as `planner.kinematic_executor` does. Pushed objects stay where they end up for
the rest of the episode, so a `PhysicalExecutor` holds one episode's world: make one per episode.

The gripper is a free body welded to the mocap body `gripper_mount` (a gripper fixed under a mocap body teleports
every step and never transmits velocity, see data_gen/model.py); the Robotiq model is robosuite's, taken from
`world.gripper_spec`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np

from data_gen.model import GRASP_DEPTH, add_box_gripper
from data_gen.rollout import approach_quat, grasp_height
from gp3jax import world as world_mod
from gp3jax.geometry import PAPER_ANGLES, ROBOTIQ_2F85, VIEW_RADIUS, footprint, grip_width, viewpoint_xy
from gp3jax.planner import MoveOutcome
from gp3jax.types import SceneSpec

TIMESTEP = 0.002  # s
SPEED = 0.5  # m/s of the approach and the retreat
CLOSE_STEPS = 120
SETTLE_STEPS = 40
LIFT = 0.01  # m the held object is raised before the pull-out
DISPLACEMENT_TOL = 0.01  # m: a non-moved object displaced farther than this counts as a collision
HOLD_TOL = 0.03  # m: the grasped object's centre must lie this close to the pads' midpoint (top view)
FRONT_MARGIN = 0.01  # m: the gripper starts with its finger tips this far in front of the shelf
OUT_Y = -0.09  # m: a carried object whose centre is this far in front of the shelf is out of it
CLOSED_CTRL = 0.8  # rad: robosuite's finger actuator range is [0, 0.8]
WELD_SOLREF = [0.01, 1.0]
GRIPPERS = ("robotiq", "box")
"""robotiq: robosuite's 2F-85 meshes (outer fingers about 0.15 m wide when open, wider than the oracle's corridor);
box: data_gen's box gripper, whose top view is exactly `geometry.GripperSpec` (the oracle's and ψ labels' model)."""


@dataclass(frozen=True)
class MoveRecord:
    """What one move did (world frame, metres): the moved object and viewpoint, whether it came out, the objects
    it disturbed, and the top-view displacement of every object during the move ([N], relocated ones 0)."""

    obj: int
    view: int
    grasped: bool
    collided: tuple[int, ...]
    displacement: tuple[float, ...]
    touched: tuple[int, ...]
    steps: int

    def to_dict(self) -> dict:
        return {"obj": self.obj, "view": self.view, "grasped": self.grasped, "collided": list(self.collided),
                "touched": list(self.touched), "max_displacement": round(max(
                    [d for i, d in enumerate(self.displacement) if i != self.obj], default=0.0), 4),
                "displacement": [round(d, 4) for d in self.displacement], "steps": self.steps}


def _add_welded_gripper(spec: mujoco.MjSpec) -> None:
    """The robosuite 2F-85 on a free body `gripper/base` welded to the mocap body `gripper_mount`, gravity
    compensated; collision geoms in group GRIPPER_GROUP."""
    gripper = world_mod.gripper_spec()
    for geom in gripper.geoms:
        if geom.name.endswith("inner_knuckle_collision"):
            # robosuite couples the inner knuckles only by a soft tendon, so at full opening they hang straight
            # into the gap between the fingers (up to the pads' depth); on the real 2F-85 they are linkage bars
            # inside the fingers' envelope. They are left out of collisions.
            geom.contype = geom.conaffinity = 0
        visual = geom.contype == 0 and geom.conaffinity == 0
        geom.group = world_mod.GRIPPER_VISUAL_GROUP if visual else world_mod.GRIPPER_GROUP
    park = world_mod.GRIPPER_PARK.tolist()
    spec.worldbody.add_body(name="gripper_mount", pos=park, mocap=True)
    base = spec.worldbody.add_body(name="gripper/base", pos=park, gravcomp=1.0)
    base.add_freejoint(name="gripper/base")
    # The base carries the arm's inertia, so the weld moves it like an arm would and contacts do not throw it.
    base.add_geom(name="gripper/wrist", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01], pos=[0, 0, -0.02], mass=2.0,
                  contype=0, conaffinity=0, group=world_mod.GRIPPER_VISUAL_GROUP)
    base.add_frame().attach_body(gripper.body("robotiq_85_adapter_link"), "gripper/", "")
    for body in spec.bodies:
        if body.name.startswith("gripper/"):
            body.gravcomp = 1.0
    weld = spec.add_equality(name="gripper/weld", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                             name1="gripper/base", name2="gripper_mount")
    weld.data = np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1], float)
    weld.solref = WELD_SOLREF


def _add_carry_welds(spec: mujoco.MjSpec, num_objects: int) -> None:
    """One inactive weld per object to `gripper/base`, switched on when that object is grasped."""
    for k in range(num_objects):
        weld = spec.add_equality(name=f"carry_{k}", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                                 name1="gripper/base", name2=f"object_{k}", active=False)
        weld.solref = WELD_SOLREF


def _add_gripper(spec: mujoco.MjSpec, kind: str) -> None:
    if kind not in GRIPPERS:
        raise ValueError(f"unknown gripper {kind!r}: expected one of {GRIPPERS}")
    if kind == "robotiq":
        _add_welded_gripper(spec)
    else:
        add_box_gripper(spec, ROBOTIQ_2F85)


def build_world(scene: SceneSpec, timestep: float = TIMESTEP, gripper: str = "robotiq") -> world_mod.World:
    """`world.World` of the scene with a welded gripper (`GRIPPERS`) and the carry welds (module docstring)."""
    if scene.num_objects == 0:
        raise ValueError("a scene needs at least one object")
    spec = world_mod.build_spec(scene, gripper=False, timestep=timestep)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    _add_gripper(spec, gripper)
    _add_carry_welds(spec, scene.num_objects)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geom_object = np.full(model.ngeom, -1, np.int32)
    object_body = np.zeros(scene.num_objects, np.int32)
    for k in range(scene.num_objects):
        geom_object[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"object_{k}")] = k
        object_body[k] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"object_{k}")
    return world_mod.World(scene=scene, model=model, data=data, geom_object=geom_object, object_body=object_body,
                           has_gripper=True)


@dataclass(frozen=True)
class GripperGeometry:
    """Measured in the gripper base frame (z = approach, y = closing axis): the pads' midpoint depth along z,
    the finger tips' reach along z, the pad gap (m) for each finger ctrl of `ctrl_grid`, and the ctrl that closes
    the fingers fully (2F-85: rad of the knuckle; box gripper: m of travel per finger)."""

    grasp_depth: float
    tip_depth: float
    ctrl_grid: np.ndarray
    pad_gap: np.ndarray
    closed_ctrl: float

    def ctrl_for_gap(self, gap: float) -> float:
        """Finger ctrl (rad) that opens the pads `gap` metres apart (fully open if wider than the gripper)."""
        return float(np.interp(gap, self.pad_gap[::-1], self.ctrl_grid[::-1]))


PAD_GEOMS = {"robotiq": (("gripper/left_fingerpad_collision", "gripper/left_fingertip_collision",
                             "gripper/left_inner_finger_collision"),
                            ("gripper/right_fingerpad_collision", "gripper/right_fingertip_collision",
                             "gripper/right_inner_finger_collision")),
             "box": (("gripper/finger_l",), ("gripper/finger_r",))}
"""The geoms of each finger that count as gripping the object."""


@functools.lru_cache(maxsize=2)
def gripper_geometry(kind: str = "robotiq") -> GripperGeometry:
    """Measure a gripper: the box gripper from its construction; the 2F-85 alone (floating, no gravity) at a
    sweep of finger ctrls. Cached per process."""
    if kind == "box":
        g = ROBOTIQ_2F85
        travel = np.linspace(0.0, g.opening / 2, 9)
        return GripperGeometry(grasp_depth=GRASP_DEPTH, tip_depth=GRASP_DEPTH + g.overshoot, ctrl_grid=travel,
                               pad_gap=g.opening - 2 * travel, closed_ctrl=g.opening / 2)
    spec = mujoco.MjSpec()
    spec.option.gravity = [0, 0, 0]
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    _add_welded_gripper(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    pads = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"gripper/{s}_fingerpad_collision")
            for s in ("left", "right")]
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "gripper/base")
    grid = np.linspace(0.0, CLOSED_CTRL, 17)
    gaps, depth, tips = [], 0.0, 0.0
    for c in grid:
        data.ctrl[:] = c
        for _ in range(150):
            mujoco.mj_step(model, data)
        rot = data.xmat[base].reshape(3, 3)
        local = (data.geom_xpos[pads] - data.xpos[base]) @ rot
        half = model.geom_size[pads][:, 1]  # pad half-thickness across the closing axis
        gaps.append(abs(local[0, 1] - local[1, 1]) - 2 * half.mean())
        if c == 0.0:
            depth = float(local[:, 2].mean())
            tips = depth + float(model.geom_size[pads][:, 2].max())
    gaps = np.array(gaps)
    # Past some ctrl the fingers meet and the gap stops shrinking: keep the monotone part.
    stop = int(np.argmax(np.diff(gaps) >= 0)) + 1 if (np.diff(gaps) >= 0).any() else len(gaps)
    return GripperGeometry(grasp_depth=depth, tip_depth=tips, ctrl_grid=grid[:stop], pad_gap=gaps[:stop],
                           closed_ctrl=CLOSED_CTRL)


class PhysicalExecutor:
    """Pick-and-place moves of one episode in CPU MuJoCo; `__call__` is an executor of `planner.run_episode`.

    records: a MoveRecord per move. The world keeps every push between moves."""

    def __init__(self, scene: SceneSpec, gripper: str = "robotiq", radius: float = VIEW_RADIUS,
                 speed: float = SPEED) -> None:
        self.scene = scene
        self.radius = radius
        self.speed = speed
        self.gripper = gripper
        self.world = build_world(scene, gripper=gripper)
        self.geometry = gripper_geometry(gripper)
        self.records: list[MoveRecord] = []
        m = self.world.model
        self._mocap = int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "gripper_mount")])
        self._base_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "gripper/base")
        jnt = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "gripper/base")
        self._base_qpos = int(m.jnt_qposadr[jnt])
        self._base_dof = int(m.jnt_dofadr[jnt])
        self._carry = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"carry_{k}")
                                for k in range(scene.num_objects)])
        self._is_gripper = np.zeros(m.ngeom, bool)
        self._is_gripper[m.geom_group == world_mod.GRIPPER_GROUP] = True
        self._pads = [np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in side])
                      for side in PAD_GEOMS[gripper]]
        self._gone = np.zeros(scene.num_objects, bool)
        self._park()
        for _ in range(SETTLE_STEPS):
            mujoco.mj_step(m, self.world.data)

    # -- low-level helpers --------------------------------------------------------------------------------------

    def _set_gripper(self, pos: np.ndarray, quat: np.ndarray) -> None:
        d = self.world.data
        d.mocap_pos[self._mocap] = pos
        d.mocap_quat[self._mocap] = quat
        d.qpos[self._base_qpos:self._base_qpos + 3] = pos
        d.qpos[self._base_qpos + 3:self._base_qpos + 7] = quat
        d.qvel[self._base_dof:self._base_dof + 6] = 0.0

    def _park(self) -> None:
        self._set_gripper(world_mod.GRIPPER_PARK, np.array([1.0, 0, 0, 0]))
        self.world.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.world.model, self.world.data)

    def _take_away(self, k: int) -> None:
        """Put object k in the free space outside the working area, at rest."""
        m, d = self.world.model, self.world.data
        adr = m.jnt_qposadr[m.body_jntadr[self.world.object_body[k]]]
        dof = m.jnt_dofadr[m.body_jntadr[self.world.object_body[k]]]
        d.qpos[adr:adr + 3] = world_mod.RELOCATED_AT + np.array([0.5 * k, 0.0, 0.0])
        d.qpos[adr + 3:adr + 7] = [1.0, 0, 0, 0]
        d.qvel[dof:dof + 6] = 0.0
        self._gone[k] = True

    def _step(self, touched: np.ndarray, obj: int) -> None:
        """One physics step; marks in `touched` [N] every object that a gripper geom or `obj` touches."""
        m, d = self.world.model, self.world.data
        mujoco.mj_step(m, d)
        if d.ncon:
            g = d.contact.geom[: d.ncon]
            slot = self.world.geom_object[g]  # [C, 2]
            grip = self._is_gripper[g]
            for a, b in ((0, 1), (1, 0)):
                hit = slot[:, b] >= 0
                touched[slot[hit & (grip[:, a] | (slot[:, a] == obj)), b]] = True

    def _pads_touch(self, obj: int) -> bool:
        """Both fingers (pad, tip or inner finger) are in contact with object `obj`."""
        d = self.world.data
        g = d.contact.geom[: d.ncon]
        on = set()
        for side in range(2):
            for a, b in ((0, 1), (1, 0)):
                if np.any(np.isin(g[:, a], self._pads[side]) & (self.world.geom_object[g[:, b]] == obj)):
                    on.add(side)
        return len(on) == 2

    def _grasp_point(self) -> np.ndarray:
        d = self.world.data
        rot = d.xmat[self._base_body].reshape(3, 3)
        return d.xpos[self._base_body] + rot[:, 2] * self.geometry.grasp_depth

    # -- one move -----------------------------------------------------------------------------------------------

    def __call__(self, scene: SceneSpec, present: np.ndarray, obj: int, view: int,
                 angles: Sequence[float] = PAPER_ANGLES) -> MoveOutcome:
        """Pick object `obj` from viewpoint `view` and take it out of the shelf (module docstring).

        present: [N] bool objects still on the shelf by the episode's account; angles: viewpoint angles (deg)."""
        if scene is not self.scene and scene != self.scene:
            raise ValueError("this PhysicalExecutor belongs to another scene: make one per episode")
        if not 0 <= obj < scene.num_objects or not 0 <= view < len(angles):
            raise ValueError(f"move ({obj}, {view}) is outside {scene.num_objects} objects x {len(angles)} views")
        w, m, d = self.world, self.world.model, self.world.data
        for k in np.flatnonzero(~np.asarray(present, bool) & ~self._gone):
            self._take_away(int(k))
        if self._gone[obj]:
            raise ValueError(f"object {obj} was already taken out of the shelf")
        n = scene.num_objects
        mujoco.mj_forward(m, d)
        start = w.object_positions()
        centre = start[obj, :2]
        vp = viewpoint_xy(scene.shelf, [angles[view]], self.radius)[0]
        u = (centre - vp) / np.linalg.norm(centre - vp)
        geo, spec = self.geometry, scene.objects[obj]
        quat = approach_quat(u)
        width = float(grip_width(footprint(spec, scene.sides), u))
        open_ctrl = geo.ctrl_for_gap(min(width + ROBOTIQ_2F85.preshape, ROBOTIQ_2F85.opening))
        z = grasp_height(spec.height) + (start[obj, 2] - spec.height / 2)
        dist = float(np.linalg.norm(centre - vp))
        # Distance s of the pads' midpoint from the viewpoint: the tips start outside the shelf front.
        s_start = float(np.clip((-FRONT_MARGIN - vp[1]) / u[1] - (geo.tip_depth - geo.grasp_depth), 0.0, dist))

        def mount_at(s: float, lift: float = 0.0) -> np.ndarray:
            return np.r_[vp + (s - geo.grasp_depth) * u, z + lift]

        touched = np.zeros(n, bool)
        self._set_gripper(mount_at(s_start), quat)
        d.qpos[[m.jnt_qposadr[m.actuator_trnid[a, 0]] for a in range(m.nu)]] = open_ctrl
        d.ctrl[:] = open_ctrl
        mujoco.mj_forward(m, d)
        steps = 0
        step_len = self.speed * m.opt.timestep
        for s in np.linspace(s_start, dist, max(int(np.ceil((dist - s_start) / step_len)), 1) + 1)[1:]:
            d.mocap_pos[self._mocap] = mount_at(s)
            self._step(touched, obj)
            steps += 1
        grasped = False
        for t in range(CLOSE_STEPS):
            d.ctrl[:] = open_ctrl + (geo.closed_ctrl - open_ctrl) * (t + 1) / CLOSE_STEPS
            self._step(touched, obj)
            steps += 1
            # Hold the object as soon as both fingers touch it: squeezing on with position-controlled fingers
            # tends to fling a light object sideways.
            if self._pads_touch(obj):
                grasped = bool(np.linalg.norm(w.object_positions()[obj, :2] - self._grasp_point()[:2]) < HOLD_TOL)
                break
        if grasped:
            m.eq_data[self._carry[obj], 3:10] = _relative_pose(d, self._base_body, w.object_body[obj])
            d.eq_active[self._carry[obj]] = 1
        else:
            d.ctrl[:] = open_ctrl
        # Pull straight back until the object (held) or the finger tips (not held) are out of the shelf.
        s_out = min((OUT_Y - vp[1]) / u[1], s_start)
        n_out = max(int(np.ceil((dist - s_out) / step_len)), 1)
        for i, s in enumerate(np.linspace(dist, s_out, n_out + 1)[1:]):
            d.mocap_pos[self._mocap] = mount_at(s, LIFT * min(1.0, (i + 1) / 20))
            self._step(touched, obj)
            steps += 1
        grasped = bool(grasped and w.object_positions()[obj, 1] < 0.0)
        d.eq_active[self._carry[obj]] = 0
        if grasped:
            self._take_away(obj)
        self._park()
        for _ in range(SETTLE_STEPS):
            self._step(touched, obj)
            steps += 1
        end = w.object_positions()
        moved = np.linalg.norm(end[:, :2] - start[:, :2], axis=-1)
        moved[self._gone] = 0.0
        others = np.arange(n) != obj
        on_shelf = ~self._gone | (np.arange(n) == obj)
        collided = [int(i) for i in np.flatnonzero(others & on_shelf & (touched | (moved > DISPLACEMENT_TOL)))]
        if not grasped:
            collided.append(obj)
        record = MoveRecord(obj=obj, view=view, grasped=grasped, collided=tuple(collided),
                            displacement=tuple(float(x) for x in moved),
                            touched=tuple(int(i) for i in np.flatnonzero(touched & others)), steps=steps)
        self.records.append(record)
        return MoveOutcome(collided=record.collided, grasped=grasped)


def _relative_pose(d: mujoco.MjData, body1: int, body2: int) -> np.ndarray:
    """Pose (pos [3], quat [4]) of body2 in body1's frame: the weld's `relpose` that holds them as they are now."""
    rot1 = d.xmat[body1].reshape(3, 3)
    pos = rot1.T @ (d.xpos[body2] - d.xpos[body1])
    q1inv = np.zeros(4)
    mujoco.mju_negQuat(q1inv, d.xquat[body1])
    quat = np.zeros(4)
    mujoco.mju_mulQuat(quat, q1inv, d.xquat[body2])
    return np.r_[pos, quat]
