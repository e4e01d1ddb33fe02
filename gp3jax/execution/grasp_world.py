"""The grasp world: a scene from `gp3jax.world.model.build_spec` plus a gripper, `HANDS`: a simple parallel-jaw gripper
built from boxes ("box", the default), or robosuite's Robotiq 2F-85 ("robotiq", `add_robotiq_gripper`).

Shared by the data generator (approach rollouts that label ψ) and the physical executor, so that plans are
executed by the same gripper whose outcomes the networks learned.

The box gripper reproduces the thin-finger top-view footprint (`geometry.GripperSpec`) with few, cheap geoms. The
2F-85 is robosuite's model: its collision meshes cost about twice the box gripper's stepping on CPU MuJoCo (it
needs 2 ms steps), and its linkage reaches 0.074 m from the closing axis when open, wider than the thin-finger
footprint (`gripper_2f85.planning_spec` is its measured corridor). Both share the motion below; the box gripper:

* the gripper is a free body `gripper/base` welded to the mocap body `gripper_mount`, so it has a velocity and its
  contacts carry objects by friction (a gripper fixed under a mocap body teleports each step: it can push but
  never grip an object);
* local frame of `gripper/base` (as robosuite's): z from the wrist toward the finger tips (the
  approach direction), y along which the fingers open and close, x completes the right-handed frame (it points
  down when the approach is horizontal);
* the palm face is at local z = 0; the finger pads' centre, the grasp point, is at z = GRASP_DEPTH and the finger
  tips at GRASP_DEPTH + overshoot;
* fully open, the pads are `opening` apart; each finger is `finger` thick outside its pad; a rollout pre-shapes
  the fingers to `min(width + preshape, opening)` around its object, as the oracle's corridor assumes
  (`geometry.corridor_half_width`);
* the palm is PALM_HALF_WIDTH wide on each side, inside the narrowest corridor, so the fingers alone set the
  swept width;
* fingers slide along local y on joints `gripper/finger_l|r` (0 fully open .. opening / 2 closed), driven by
  force-limited position actuators `gripper/finger_l|r` (ctrl in metres of travel).

The motion of one approach (`plan_approach`): the open gripper starts just outside the shelf on the straight line
from the viewpoint (`geometry.viewpoint_xy`) to j's centre, at `grasp_height` of j, approaches horizontally with the
fingers closing horizontally and pre-shaped a little wider than j (as the oracle's corridor assumes), stops with
j's centre between the finger pads, closes, lifts LIFT and pulls back along the same line until j is out past the
shelf front; `held_at_end` says whether j came out held. The 2F-85's fingers follow `robotiq_closing` instead
(driver angles from the preshape to SQUEEZE inside the object's narrowest width), its mount
`ApproachPlan.grasp_depth` behind the grasp point.

Geom groups follow `gp3jax.world.model`: objects 0, shelf 1, gripper collision 3.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np

from gp3jax.execution import gripper_2f85
from gp3jax.types import SceneSpec
from gp3jax.world import model as world_mod
from gp3jax.world.geometry import (FINGER_HALF_HEIGHT, LIFT, PAPER_ANGLES, ROBOTIQ_2F85, VIEW_RADIUS, GripperSpec,
                                   corridor_half_width, footprint, grasp_height, grip_width, narrowest_width,
                                   viewpoint_xy)

GRASP_DEPTH = 0.07
"""Palm face to grasp point (m): a rectangular cylinder held across its short side (long half-side <= 0.06 m)
fits between the fingers without touching the palm."""
PALM_DEPTH = 0.04
PALM_HALF_WIDTH = 0.03
"""Half-width (m) of the palm: less than the corridor half-width of the narrowest object (0.04 m wide)."""
GRIP_FORCE = 30.0  # N per finger: holds a 0.4 kg object against floor friction and inertia
FINGER_KP = 2000.0  # N/m: closes in ~0.1 s; with FINGER_MASS stable at a 4 ms step
FINGER_MASS = 0.5  # kg: heavy fingers make the soft contacts with the objects stiff (penetration ~1 mm)
GRIPPER_SOLREF = [0.008, 1.0]  # the stiffest contact a 4 ms step allows (time constant 2 * timestep)
BASE_MASS = 1.0  # kg: the wrist; with the weld it pushes objects aside as an arm would
WELD_SOLREF = [0.008, 1.0]
TIMESTEP = 0.004
"""Seconds. Stable with implicitfast for these light objects and the 400 N/m fingers (checked in tests)."""
HANDS = gripper_2f85.GRIPPER_NAMES
"""The grippers a rollout world can hold: "box", the box gripper above, or "robotiq", robosuite's 2F-85
(`add_robotiq_gripper`)."""
ROBOTIQ_TIMESTEP = 0.002  # s: the 2F-85's linkage needs a finer step than the box gripper
ROBOTIQ_WELD_SOLREF = [0.01, 1.0]
SQUEEZE = 0.01  # m: the 2F-85 closes on an object to a pad opening this much narrower than the object's narrowest width
ROBOTIQ_GRASP = "squeeze-narrowest"
"""The 2F-85's grasp rule (`robotiq_closing`), named in data manifests and evaluation identities: 2F-85 labels and
episodes made when it squeezed inside the width across the approach only are not resumed with newer ones."""

# The approach motion (`plan_approach`), the one whose outcomes label ψ and which the physical executor runs.
SPEED = 0.4  # m/s of the approach and the retreat
CLOSE_STEPS = 40
LIFT_STEPS = 10
HOLD_STEPS = 10
FRONT_MARGIN = 0.005  # m: the gripper starts this far in front of the shelf's front edge
HOLD_TOL = 0.03  # m: j counts as held when its centre ends this close to the grasp point
PARK = np.array([0.0, -1.5, 0.6])  # m: where the gripper waits between moves (out of everything)


@dataclass
class RolloutModel:
    """A compiled rollout world and the ids the rollout needs.

    object_geom [N], object_body [N], object_qpos [N] (address of each free joint's 7 qpos), shelf_geoms [G_s],
    gripper_geoms [G_g], base_qpos (address of `gripper/base`'s 7 free-joint qpos), base_qvel (address of its 6
    dofs), mocap (mocap index of `gripper_mount`); hand: "box" or "robotiq" (`HANDS`); finger_qpos [F]: the qpos
    address of every finger joint, which stands at finger_coef [F] times the ctrl of actuator finger_driver [F]
    (`finger_pose`: the box gripper's two slides are their actuators' targets; the 2F-85's two drivers and four
    passive linkage joints follow the two driver targets).
    """

    scene: SceneSpec
    gripper: GripperSpec
    model: mujoco.MjModel
    object_geom: np.ndarray
    object_body: np.ndarray
    object_qpos: np.ndarray
    shelf_geoms: np.ndarray
    gripper_geoms: np.ndarray
    finger_qpos: np.ndarray
    base_qpos: int
    base_qvel: int
    mocap: int
    hand: str = "box"
    finger_coef: np.ndarray | None = None
    finger_driver: np.ndarray | None = None

    @property
    def num_objects(self) -> int:
        return self.scene.num_objects

    def finger_pose(self, ctrl: np.ndarray) -> np.ndarray:
        """Finger joint positions [F] (at `finger_qpos`) of the posture the finger ctrls [nu] hold."""
        ctrl = np.asarray(ctrl, np.float64)
        if self.finger_coef is None:
            return ctrl
        return self.finger_coef * ctrl[self.finger_driver]


def add_box_gripper(spec: mujoco.MjSpec, gripper: GripperSpec = ROBOTIQ_2F85, park: np.ndarray | None = None) -> None:
    """Add the box gripper welded to a mocap body `gripper_mount` (see the module docstring)."""
    park = world_mod.GRIPPER_PARK if park is None else park
    finger_t = gripper.finger  # finger thickness across the closing direction
    finger_len = GRASP_DEPTH + gripper.overshoot
    if finger_t <= 0 or gripper.opening <= 0:
        raise ValueError(f"gripper finger thickness {finger_t} and opening {gripper.opening} must be positive")
    spec.worldbody.add_body(name="gripper_mount", pos=park.tolist(), mocap=True)
    mount = spec.worldbody.add_body(name="gripper/base", pos=park.tolist(), gravcomp=1.0)
    mount.add_freejoint(name="gripper/base")
    mount.add_geom(name="gripper/wrist", type=mujoco.mjtGeom.mjGEOM_SPHERE, pos=[0, 0, -PALM_DEPTH], size=[0.01],
                   mass=BASE_MASS, contype=0, conaffinity=0, group=world_mod.GRIPPER_VISUAL_GROUP)
    common = dict(group=world_mod.GRIPPER_GROUP, rgba=[0.3, 0.3, 0.3, 1], friction=[1.5, 0.01, 0.001],
                  solref=GRIPPER_SOLREF)
    mount.add_geom(name="gripper/palm", type=mujoco.mjtGeom.mjGEOM_BOX, pos=[0, 0, -PALM_DEPTH / 2],
                   size=[FINGER_HALF_HEIGHT, PALM_HALF_WIDTH, PALM_DEPTH / 2], density=1000, **common)
    for side, sign in (("l", 1.0), ("r", -1.0)):
        finger = mount.add_body(name=f"gripper/finger_{side}_body", gravcomp=1.0,
                                pos=[0, sign * (gripper.opening / 2 + finger_t / 2), finger_len / 2])
        finger.add_joint(name=f"gripper/finger_{side}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, -sign, 0],
                         range=[0, gripper.opening / 2], damping=50.0)
        finger.add_geom(name=f"gripper/finger_{side}", type=mujoco.mjtGeom.mjGEOM_BOX,
                        size=[FINGER_HALF_HEIGHT, finger_t / 2, finger_len / 2], mass=FINGER_MASS, **common)
        act = spec.add_actuator(name=f"gripper/finger_{side}", target=f"gripper/finger_{side}",
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=FINGER_KP, kv=0.0)
        act.ctrlrange = [0, gripper.opening / 2]
        act.ctrllimited = True
        act.forcerange = [-GRIP_FORCE, GRIP_FORCE]
        act.forcelimited = True
    # The fingers slide past the palm's sides and each other when closing on nothing.
    for a, b in (("gripper/finger_l_body", "gripper/finger_r_body"), ("gripper/base", "gripper/finger_l_body"),
                 ("gripper/base", "gripper/finger_r_body")):
        spec.add_exclude(bodyname1=a, bodyname2=b)
    weld = spec.add_equality(name="gripper/weld", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                             name1="gripper/base", name2="gripper_mount")
    weld.data = np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1], float)  # anchor, relative pose (identity), torquescale
    weld.solref = WELD_SOLREF


def add_robotiq_gripper(spec: mujoco.MjSpec, park: np.ndarray | None = None) -> None:
    """Add robosuite's 2F-85 on a free body `gripper/base` welded to the mocap body `gripper_mount`, gravity
    compensated, its fingers moving as the real linkage (`gripper_2f85.couple_linkage`); collision geoms in group
    GRIPPER_GROUP. Its actuators `gripper/finger_1|2` take the driver angles (rad, 0 open .. 0.8 closed)."""
    park = (world_mod.GRIPPER_PARK if park is None else park).tolist()
    gripper = world_mod.gripper_spec()
    for geom in gripper.geoms:
        if gripper_2f85.out_of_collisions(geom.name):
            geom.contype = geom.conaffinity = 0
        visual = geom.contype == 0 and geom.conaffinity == 0
        geom.group = world_mod.GRIPPER_VISUAL_GROUP if visual else world_mod.GRIPPER_GROUP
    spec.worldbody.add_body(name="gripper_mount", pos=park, mocap=True)
    base = spec.worldbody.add_body(name="gripper/base", pos=park, gravcomp=1.0)
    base.add_freejoint(name="gripper/base")
    # The base carries the arm's inertia, so the weld moves it like an arm would and contacts do not throw it.
    base.add_geom(name="gripper/wrist", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01], pos=[0, 0, -0.02], mass=2.0,
                  contype=0, conaffinity=0, group=world_mod.GRIPPER_VISUAL_GROUP)
    base.add_frame().attach_body(gripper.body("robotiq_85_adapter_link"), "gripper/", "")
    gripper_2f85.couple_linkage(spec, "gripper/")
    for body in spec.bodies:
        if body.name.startswith("gripper/"):
            body.gravcomp = 1.0
    weld = spec.add_equality(name="gripper/weld", type=mujoco.mjtEq.mjEQ_WELD, objtype=mujoco.mjtObj.mjOBJ_BODY,
                             name1="gripper/base", name2="gripper_mount")
    weld.data = np.array([0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 1], float)
    weld.solref = ROBOTIQ_WELD_SOLREF


def check_hand(hand: str) -> None:
    """ValueError unless `hand` names a gripper of HANDS."""
    if hand not in HANDS:
        raise ValueError(f"unknown gripper {hand!r}: expected one of {HANDS}")


def build_rollout_spec(scene: SceneSpec, gripper: GripperSpec | None = None, timestep: float | None = None,
                       round_geom: str = "mesh", hand: str = "box") -> mujoco.MjSpec:
    """MjSpec of the scene with the gripper `hand` (`HANDS`), implicitfast integration at `timestep` seconds
    (default TIMESTEP for the box gripper, ROBOTIQ_TIMESTEP for the 2F-85); round objects as `round_geom`
    (`model.ROUND_GEOMS`). gripper: the box gripper's footprint (default `gripper_2f85.gripper_spec(hand)`); the
    2F-85 is its own model."""
    check_hand(hand)
    if timestep is None:
        timestep = TIMESTEP if hand == "box" else ROBOTIQ_TIMESTEP
    spec = world_mod.build_spec(scene, gripper=False, timestep=timestep, round_geom=round_geom)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    if hand == "box":
        add_box_gripper(spec, gripper_2f85.gripper_spec(hand) if gripper is None else gripper)
    else:
        add_robotiq_gripper(spec)
    return spec


def compile_rollout_model(spec: mujoco.MjSpec, scene: SceneSpec, gripper: GripperSpec | None = None,
                          hand: str = "box") -> RolloutModel:
    """Compile a rollout spec of `hand` and look up the ids; gripper: the footprint its approaches are planned
    with (default `gripper_2f85.gripper_spec(hand)`)."""
    check_hand(hand)
    gripper = gripper_2f85.gripper_spec(hand) if gripper is None else gripper
    model = spec.compile()

    def gid(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    n = scene.num_objects
    object_geom = np.array([gid(f"object_{k}") for k in range(n)], np.int32)
    object_body = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"object_{k}") for k in range(n)],
                           np.int32)
    object_qpos = np.array([model.jnt_qposadr[model.body_jntadr[b]] for b in object_body], np.int32)
    groups = model.geom_group
    coef = driver = None
    if hand == "box":
        joint = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"gripper/finger_{s}") for s in "lr"]
    else:
        drivers = [int(model.actuator_trnid[a, 0]) for a in range(model.nu)]
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in drivers]
        if names != [f"gripper/{d}" for d in gripper_2f85.DRIVERS]:
            raise ValueError(f"the 2F-85's actuators drive {names}, expected {list(gripper_2f85.DRIVERS)}")
        passive = list(gripper_2f85.LINKAGE.items())
        joint = drivers + [model.joint(f"gripper/{p}").id for p, _ in passive]
        coef = np.array([1.0, 1.0] + [c for _, (_, c) in passive])
        driver = np.array([0, 1] + [gripper_2f85.DRIVERS.index(d) for _, (d, _) in passive], np.int32)
    finger_qpos = model.jnt_qposadr[joint].astype(np.int32)
    mount = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "gripper_mount")
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "gripper/base")
    return RolloutModel(
        scene=scene, gripper=gripper, model=model, object_geom=object_geom, object_body=object_body,
        object_qpos=object_qpos, shelf_geoms=np.flatnonzero(groups == world_mod.SHELF_GROUP).astype(np.int32),
        gripper_geoms=np.flatnonzero(groups == world_mod.GRIPPER_GROUP).astype(np.int32),
        finger_qpos=finger_qpos, base_qpos=int(model.jnt_qposadr[base]), base_qvel=int(model.jnt_dofadr[base]),
        mocap=int(model.body_mocapid[mount]), hand=hand, finger_coef=coef, finger_driver=driver,
    )


def build_rollout_model(scene: SceneSpec, gripper: GripperSpec | None = None, timestep: float | None = None,
                        round_geom: str = "mesh", hand: str = "box") -> RolloutModel:
    """The compiled rollout world of a scene with the gripper `hand` (see the module docstring and
    `build_rollout_spec`); round objects as `round_geom`."""
    if scene.num_objects == 0:
        raise ValueError("a scene needs at least one object")
    return compile_rollout_model(build_rollout_spec(scene, gripper, timestep, round_geom, hand), scene, gripper, hand)


def approach_quat(direction: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of the gripper frame for a horizontal approach along `direction` [2]:
    local z = approach, local y = horizontal closing axis, local x = down."""
    d = np.array([direction[0], direction[1], 0.0]) / np.linalg.norm(direction)
    y = np.array([-d[1], d[0], 0.0])
    x = np.cross(y, d)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.stack([x, y, d], axis=1).ravel())
    return q


@dataclass(frozen=True)
class ApproachPlan:
    """Kinematic gripper motion of one approach (world frame, metres).

    mocap_pos [T, 3]: gripper_mount position per step; mocap_quat [4] (w, x, y, z): its constant orientation;
    ctrl [T, 2]: finger targets (m of travel per finger; ctrl[0] is also the pre-shaped start); grasp_xy [2]:
    j's centre; direction [2]: unit approach direction; grasp_z: grasp height; close_step: first step of the
    closing phase; grasp_depth: the grasp point's depth from the mount along the approach (the mount follows the
    line that far behind it). The box gripper's ctrl is metres of travel per finger; the 2F-85's the two driver
    angles (rad).
    """

    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    ctrl: np.ndarray
    grasp_xy: np.ndarray
    direction: np.ndarray
    grasp_z: float
    close_step: int
    grasp_depth: float = GRASP_DEPTH

    @property
    def num_steps(self) -> int:
        return len(self.mocap_pos)


def plan_approach(rm: RolloutModel, j: int, k: int, angles: Sequence[float] = PAPER_ANGLES,
                  radius: float = VIEW_RADIUS, timestep: float | None = None,
                  scene: SceneSpec | None = None) -> ApproachPlan:
    """The straight approach to object j from viewpoint k (angles in degrees, radius in metres), its grasp and the
    retreat (module docstring), sampled every `timestep` seconds (the model's by default).

    scene: where the objects stand now (default `rm.scene`, the poses the model was built with); the physical
    executor passes the current poses of its pushed world."""
    scene = rm.scene if scene is None else scene
    if not 0 <= j < scene.num_objects:
        raise ValueError(f"object {j} is not a slot of a {scene.num_objects}-object scene")
    if not 0 <= k < len(angles):
        raise ValueError(f"viewpoint {k} is not one of the {len(angles)} viewpoints")
    dt = float(rm.model.opt.timestep if timestep is None else timestep)
    obj = scene.objects[j]
    view = viewpoint_xy(scene.shelf, [angles[k]], radius)[0]
    grasp = np.array([obj.x, obj.y])
    d = (grasp - view) / np.linalg.norm(grasp - view)
    if d[1] <= 0.05:
        raise ValueError(f"viewpoint {k} ({angles[k]} deg) does not look into the shelf toward object {j}")
    g = rm.gripper
    poly = footprint(obj, scene.sides)
    preshaped = float(np.minimum(grip_width(poly, d) + g.preshape, g.opening))
    half_width = float(corridor_half_width(grip_width(poly, d), g))
    # Distance s of the grasp point from the viewpoint along the line; start where every gripper point is out of
    # the shelf (tips plus the half-width, conservatively), end where j (at most 0.07 m in any direction) is out.
    s_goal = float(np.linalg.norm(grasp - view))
    s_start = (-FRONT_MARGIN - half_width - view[1]) / d[1] - g.overshoot
    s_start = float(np.clip(s_start, 0.0, s_goal))
    s_out = float(max((-0.075 - view[1]) / d[1], 0.0))
    step = SPEED * dt
    n_in = max(int(np.ceil((s_goal - s_start) / step)), 1)
    n_out = max(int(np.ceil((s_goal - s_out) / step)), 1)
    s = np.concatenate([
        np.linspace(s_start, s_goal, n_in + 1),
        np.full(CLOSE_STEPS + LIFT_STEPS, s_goal),
        np.linspace(s_goal, s_out, n_out + 1)[1:],
        np.full(HOLD_STEPS, s_out),
    ])
    z0 = grasp_height(obj.height)
    z = np.full(len(s), z0)
    lift_from = n_in + 1 + CLOSE_STEPS
    z[lift_from:] = z0 + LIFT
    z[lift_from:lift_from + LIFT_STEPS] = z0 + LIFT * np.arange(1, LIFT_STEPS + 1) / LIFT_STEPS
    ramp = np.clip((np.arange(len(s)) - (n_in + 1)) / (CLOSE_STEPS * 0.5), 0.0, 1.0)
    if rm.hand == "box":
        depth = GRASP_DEPTH
        open_travel = (g.opening - preshaped) / 2
        ctrl = np.repeat((open_travel + ramp * (g.opening / 2 - open_travel))[:, None], 2, axis=1)
    else:
        ctrl, depth = robotiq_closing(float(grip_width(poly, d)), ramp, float(narrowest_width(poly)))
    xy = view[None] + (s[:, None] - depth) * d[None]  # the mount sits `depth` behind the grasp point
    return ApproachPlan(mocap_pos=np.c_[xy, z], mocap_quat=approach_quat(d), ctrl=ctrl, grasp_xy=grasp,
                        direction=d, grasp_z=z0, close_step=n_in + 1, grasp_depth=depth)


def robotiq_closing(width: float, ramp: np.ndarray, narrowest: float) -> tuple[np.ndarray, float]:
    """The 2F-85's driver targets [T, 2] (rad) and grasp depth (m) for an object `width` metres wide across the
    fingers and `narrowest` metres at its narrowest (`geometry.narrowest_width`): the preshape
    (`gripper_2f85.preshape_targets`; fully open for an object too wide to fit, whose grasp then fails), closing
    along `ramp` [T] (0 .. 1) to a pad opening SQUEEZE narrower than the narrowest width. A box met corner-first
    turns between the closing pads until a face lies flat on them; squeezing only inside the width across would
    then leave it loose. The pads swing forward as they close, so the grasp point is the pads' midpoint where they
    meet the object (opening = width), a few millimetres deeper than at the preshape: centred there the object is
    squeezed, not pushed out ahead of the pads."""
    om = gripper_2f85.opening_map()
    start = float(gripper_2f85.preshape_targets(width)[0]) if gripper_2f85.fits(width) else 0.0
    contact = om.joint_target(float(np.clip(width, om.min_opening, om.max_opening)))
    squeeze = om.joint_target(float(np.clip(min(width, narrowest) - SQUEEZE, om.min_opening, om.max_opening)))
    c = start + np.asarray(ramp, np.float64) * (squeeze - start)
    return np.repeat(c[:, None], 2, axis=1), float(om.pad_depth(contact))


def open_grasp_depth(hand: str) -> float:
    """The grasp point's depth (m) from the mount along the approach with the fingers fully open: GRASP_DEPTH
    for the box gripper, the 2F-85's pads' midpoint at driver angle 0 (`gripper_2f85.opening_map`)."""
    check_hand(hand)
    return GRASP_DEPTH if hand == "box" else float(gripper_2f85.opening_map().pad_depth(0.0))


def held_at_end(obj_xyz: np.ndarray, plan: ApproachPlan, mocap_pos_end: np.ndarray, front_y: float = 0.0) -> bool:
    """j is held when its centre ends within HOLD_TOL (top view) of the grasp point and out of the shelf."""
    grasp_end = mocap_pos_end[:2] + plan.grasp_depth * plan.direction
    return bool(np.linalg.norm(obj_xyz[:2] - grasp_end) < HOLD_TOL and obj_xyz[1] < front_y)
