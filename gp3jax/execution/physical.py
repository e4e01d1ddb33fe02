"""Physical pick-and-place execution in CPU MuJoCo with collision counting (paper VI: "more than three collisions"
fail an episode).

One move of an episode (`PhysicalExecutor.__call__`, the executor signature of `episode.run_episode`) runs exactly
the motion whose outcomes label ψ, `grasp_world.plan_approach`, on the episode's persistent world, planned for the
object's *current* pose (pushed objects stay pushed): the open gripper is put just outside the shelf on the
straight line from the viewpoint to the object's centre, approaches, closes, lifts 1 cm and pulls back until the
object is out past the shelf front. The object came out when `grasp_world.held_at_end` says so; it is then taken
away (teleported to `model.RELOCATED_AT`: the paper assumes enough free space). The gripper is then parked and
the world settles before anything is measured.

Collisions of a move are the objects, other than the moved one, that a gripper geom or the moved object touched,
or that ended more than DISPLACEMENT_TOL away (top view) from where they stood (one per object per move); a failed
grasp also counts the object itself, as `episode.kinematic_executor` does. A `PhysicalExecutor` holds one
episode's world: make one per episode.

Grippers (`GRIPPERS`): "box" (default) is the box gripper of `gp3jax.execution.grasp_world` in the very rollout
world data generation uses (same model, timestep and motion), whose top view is the oracle's footprint
(`geometry.GripperSpec`); "robotiq" is robosuite's 2F-85 in the rollout world of `grasp_world.add_robotiq_gripper`
(the one `gp3 generate --gripper robotiq` labels with). Its fingers move as the real linkage and are set directly:
each move starts them at the preshape for the object's width across the approach and closes them to
`grasp_world.SQUEEZE` inside that width (`grasp_world.robotiq_closing`); `gripper_2f85.planning_spec` is the top
view it then sweeps, wider than the thin-finger footprint (outer fingers about ±0.074 m from the closing axis when
open against its ±0.0545 m).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np

from gp3jax.execution.grasp_world import (HANDS, PARK, ApproachPlan, RolloutModel, build_rollout_model, held_at_end,
                                          open_grasp_depth, plan_approach)
from gp3jax.types import MoveOutcome, ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import model as world_mod
from gp3jax.world.geometry import PAPER_ANGLES, VIEW_RADIUS

SETTLE_STEPS = 60  # steps with the gripper parked after every move (and before the first): pushes come to rest
DISPLACEMENT_TOL = 0.01  # m: a non-moved object displaced farther than this counts as a collision
GRIPPERS = HANDS
"""box: the box gripper of `gp3jax.execution.grasp_world`, whose top view is exactly `geometry.GripperSpec` (the
thin-finger footprint); robotiq: robosuite's 2F-85 meshes (`gripper_2f85.planning_spec` in the top view)."""


@dataclass(frozen=True)
class MoveRecord:
    """What one move did (world frame, metres): the moved object and viewpoint, whether it came out, the objects
    it disturbed (`collided`) and touched, the top-view displacement of every object during the move ([N],
    objects already taken away 0), the steps simulated, whether MuJoCo reported an unstable step, and what caused
    each collision (`causes`, one of CAUSES per entry of `collided`; `collision_causes`)."""

    obj: int
    view: int
    grasped: bool
    collided: tuple[int, ...]
    displacement: tuple[float, ...]
    touched: tuple[int, ...]
    steps: int
    unstable: bool = False
    causes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {"obj": self.obj, "view": self.view, "grasped": self.grasped, "collided": list(self.collided),
                "causes": list(self.causes),
                "touched": list(self.touched), "max_displacement": round(max(
                    [d for i, d in enumerate(self.displacement) if i != self.obj], default=0.0), 4),
                "displacement": [round(d, 4) for d in self.displacement], "steps": self.steps,
                "unstable": self.unstable}


def inside_shelf(shelf: ShelfSpec, xyz: np.ndarray) -> np.ndarray:
    """[N] bool: object centres xyz [N, 3] (world frame, metres) inside the shelf compartment, above its floor."""
    return ((np.abs(xyz[:, 0]) < shelf.width / 2) & (xyz[:, 1] > 0.0) & (xyz[:, 1] < shelf.depth)
            & (xyz[:, 2] > 0.0))


def move_collisions(obj: int, grasped: bool, touched: np.ndarray, moved: np.ndarray, on_shelf: np.ndarray
                    ) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The collisions of one move of object `obj` and the other objects it touched.

    touched [N] bool: objects a gripper (or arm) geom or `obj` touched; moved [N]: top-view displacement (m);
    on_shelf [N] bool: objects on the shelf when the move began. A collision is another object on the shelf that
    was touched or moved more than DISPLACEMENT_TOL, and `obj` itself when it did not come out."""
    others = np.arange(len(touched)) != obj
    touched = np.asarray(touched, bool) & others & on_shelf
    collided = [int(i) for i in np.flatnonzero(others & on_shelf & (touched | (moved > DISPLACEMENT_TOL)))]
    if not grasped:
        collided.append(int(obj))
    return tuple(collided), tuple(int(i) for i in np.flatnonzero(touched))


CAUSES = ("arm", "finger", "carried", "pushed", "grasp")
"""What a collision was, in this order of precedence: an arm link touched the object (robosuite only); a gripper
geom (finger, pad or palm) touched it; the carried object touched it; it moved more than DISPLACEMENT_TOL with no
direct touch (pushed on by another object); the moved object itself did not come out (a failed grasp)."""


def collision_causes(obj: int, grasped: bool, collided: Sequence[int], by_arm: np.ndarray | None,
                     by_finger: np.ndarray, by_carried: np.ndarray) -> tuple[str, ...]:
    """The cause (`CAUSES`) of each collision of `move_collisions`. by_arm / by_finger / by_carried [N] bool:
    objects an arm link / a gripper geom / the moved object `obj` touched during the move (by_arm None without an
    arm)."""
    causes = []
    for i in collided:
        if i == obj and not grasped:
            causes.append("grasp")
        elif by_arm is not None and by_arm[i]:
            causes.append("arm")
        elif by_finger[i]:
            causes.append("finger")
        elif by_carried[i]:
            causes.append("carried")
        else:
            causes.append("pushed")
    return tuple(causes)


def build_world(scene: SceneSpec, gripper: str = "box", timestep: float | None = None
                ) -> tuple[world_mod.World, RolloutModel]:
    """The executor's world of the scene and the rollout model its motions are planned on: one model,
    `grasp_world.build_rollout_model(scene, hand=gripper)`, the data generator's world of that gripper (the box
    gripper at TIMESTEP, the 2F-85 at ROBOTIQ_TIMESTEP unless `timestep` says otherwise)."""
    if gripper not in GRIPPERS:
        raise ValueError(f"unknown gripper {gripper!r}: expected one of {GRIPPERS}")
    if scene.num_objects == 0:
        raise ValueError("a scene needs at least one object")
    rm = build_rollout_model(scene, timestep=timestep, hand=gripper)
    model = rm.model
    data = mujoco.MjData(model)
    geom_object = np.full(model.ngeom, -1, np.int32)
    object_body = np.zeros(scene.num_objects, np.int32)
    for k in range(scene.num_objects):
        geom_object[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"object_{k}")] = k
        object_body[k] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"object_{k}")
    return world_mod.World(scene=scene, model=model, data=data, geom_object=geom_object, object_body=object_body,
                           has_gripper=True), rm


class PhysicalExecutor:
    """Pick-and-place moves of one episode in CPU MuJoCo; `__call__` is an executor of `episode.run_episode`.

    gripper: "box" (default) or "robotiq" (`GRIPPERS`); radius: viewpoint distance (m); timestep: seconds (the
    gripper's default). records: a MoveRecord per move; last_plan / last_mocap [T, 3] / last_ctrl [T, nu]: the
    plan of the latest move and the mocap positions and finger ctrls actually applied at each of its steps;
    last_grasp_depth: the grasp point's depth (m) from the gripper base in that move (the 2F-85's pads sit deeper
    the more it is closed). The world keeps every push between moves."""

    def __init__(self, scene: SceneSpec, gripper: str = "box", radius: float = VIEW_RADIUS,
                 timestep: float | None = None) -> None:
        self.scene = scene
        self.radius = radius
        self.gripper = gripper
        self.world, self.rm = build_world(scene, gripper, timestep)
        self.records: list[MoveRecord] = []
        self.last_plan: ApproachPlan | None = None
        self.last_mocap = np.zeros((0, 3))
        self.last_ctrl = np.zeros((0, 0))
        m = self.world.model
        self._mocap = int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "gripper_mount")])
        jnt = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "gripper/base")
        self._base_qpos = int(m.jnt_qposadr[jnt])
        self.last_grasp_depth = open_grasp_depth(gripper)
        # Every gripper dof (base and fingers) is zeroed when the gripper is teleported.
        gripper_bodies = [b for b in range(m.nbody) if mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)
                          .startswith("gripper/")]
        self._gripper_dofs = np.flatnonzero(np.isin(m.dof_bodyid, gripper_bodies))
        self._is_gripper = m.geom_group == world_mod.GRIPPER_GROUP
        self._gone = np.zeros(scene.num_objects, bool)
        self._park()
        self._settle()

    # -- state --------------------------------------------------------------------------------------------------

    def current_scene(self) -> SceneSpec:
        """The scene as it stands now: every object on the shelf at its current centre (x, y) and yaw (rad); the
        ones taken away (grasped, or fallen out of the shelf) far outside it at `model.RELOCATED_AT`, where they
        block nothing. Objects are assumed upright: a tipped-over one keeps its spec's footprint about its centre."""
        far = [dataclasses.replace(o, x=float(world_mod.RELOCATED_AT[0] + 0.5 * k), y=float(world_mod.RELOCATED_AT[1]))
               for k, o in enumerate(self.scene.objects)]
        return dataclasses.replace(self.scene, objects=tuple(
            far[k] if self._gone[k] else self._pose(k) for k in range(self.scene.num_objects)))

    def _pose(self, k: int) -> ObjectSpec:
        d, b = self.world.data, self.world.object_body[k]
        rot = d.xmat[b].reshape(3, 3)
        return dataclasses.replace(self.scene.objects[k], x=float(d.xpos[b, 0]), y=float(d.xpos[b, 1]),
                                   yaw=float(np.arctan2(rot[1, 0], rot[0, 0])))

    @property
    def unstable_steps(self) -> int:
        """How often MuJoCo found a bad acceleration and reset the data (then the episode's world is lost)."""
        return int(self.world.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number)

    # -- low-level helpers --------------------------------------------------------------------------------------

    def _set_gripper(self, pos: np.ndarray, quat: np.ndarray, ctrl: np.ndarray) -> None:
        """Teleport the gripper (mount and base) to `pos`, `quat` at rest, the fingers at `ctrl`."""
        d = self.world.data
        d.mocap_pos[self._mocap] = pos
        d.mocap_quat[self._mocap] = quat
        d.qpos[self._base_qpos:self._base_qpos + 3] = pos
        d.qpos[self._base_qpos + 3:self._base_qpos + 7] = quat
        d.qpos[self.rm.finger_qpos] = self.rm.finger_pose(ctrl)
        d.ctrl[:] = ctrl
        d.qvel[self._gripper_dofs] = 0.0
        mujoco.mj_forward(self.world.model, d)

    def _park(self) -> None:
        self._set_gripper(PARK, np.array([1.0, 0, 0, 0]), np.zeros(self.world.model.nu))

    def _settle(self) -> None:
        for _ in range(SETTLE_STEPS):
            mujoco.mj_step(self.world.model, self.world.data)

    def _take_away(self, k: int) -> None:
        """Put object k in the free space outside the working area, at rest."""
        m, d = self.world.model, self.world.data
        jnt = m.body_jntadr[self.world.object_body[k]]
        adr, dof = m.jnt_qposadr[jnt], m.jnt_dofadr[jnt]
        d.qpos[adr:adr + 3] = world_mod.RELOCATED_AT + np.array([0.5 * k, 0.0, 0.0])
        d.qpos[adr + 3:adr + 7] = [1.0, 0, 0, 0]
        d.qvel[dof:dof + 6] = 0.0
        self._gone[k] = True
        mujoco.mj_forward(m, d)

    def _left_shelf(self) -> np.ndarray:
        """[N] bool: objects still in the world whose centre is no longer inside the shelf (pushed out of its open
        front, where nothing holds them, or through its floor)."""
        return ~self._gone & ~inside_shelf(self.scene.shelf, self.world.object_positions())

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
        n = scene.num_objects
        if self._gone[obj]:
            # Pushed out of the shelf by an earlier move and taken away then: nothing is left to do.
            record = MoveRecord(obj=obj, view=view, grasped=True, collided=(), displacement=(0.0,) * n, touched=(),
                                steps=0)
            self.records.append(record)
            return MoveOutcome(collided=(), grasped=True)
        now = self.current_scene()
        plan = plan_approach(self.rm, obj, view, angles, self.radius, scene=now)
        ctrl, mocap = plan.ctrl, plan.mocap_pos
        self.last_grasp_depth = plan.grasp_depth
        start = w.object_positions()
        on_shelf = ~self._gone.copy()
        unstable0 = self.unstable_steps
        by_finger = np.zeros(n + 1, bool)  # index n collects "not an object"
        by_carried = np.zeros(n + 1, bool)
        slot = np.where(w.geom_object >= 0, w.geom_object, n)
        self._set_gripper(mocap[0], plan.mocap_quat, ctrl[0])
        for t in range(plan.num_steps):
            d.mocap_pos[self._mocap] = mocap[t]
            d.ctrl[:] = ctrl[t]
            mujoco.mj_step(m, d)
            if d.ncon:
                g = d.contact.geom[: d.ncon]
                sa, sb = slot[g[:, 0]], slot[g[:, 1]]
                ga, gb = self._is_gripper[g[:, 0]], self._is_gripper[g[:, 1]]
                by_finger[np.where(ga, sb, n)] = True
                by_finger[np.where(gb, sa, n)] = True
                by_carried[np.where(sa == obj, sb, n)] = True
                by_carried[np.where(sb == obj, sa, n)] = True
        self.last_plan, self.last_mocap, self.last_ctrl = plan, mocap.copy(), ctrl.copy()
        grasped = held_at_end(w.object_positions()[obj], plan, plan.mocap_pos[-1])
        if grasped:
            self._take_away(obj)
        self._park()
        self._settle()
        end = w.object_positions()
        moved = np.linalg.norm(end[:, :2] - start[:, :2], axis=-1)
        moved[~on_shelf] = 0.0
        if grasped:
            moved[obj] = 0.0
        # Objects pushed out of the shelf fall off its open front: they count (moved) and are taken away.
        for k in np.flatnonzero(self._left_shelf()):
            self._take_away(int(k))
        touched = by_finger[:n] | by_carried[:n]
        collided, touched_objs = move_collisions(obj, grasped, touched, moved, on_shelf)
        record = MoveRecord(obj=obj, view=view, grasped=grasped, collided=collided,
                            displacement=tuple(float(x) for x in moved), touched=touched_objs,
                            steps=plan.num_steps + SETTLE_STEPS, unstable=self.unstable_steps > unstable0,
                            causes=collision_causes(obj, grasped, collided, None, by_finger[:n], by_carried[:n]))
        self.records.append(record)
        return MoveOutcome(collided=record.collided, grasped=grasped)
