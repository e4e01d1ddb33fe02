"""GP3's pick-and-place moves carried out by the UR5e of the robosuite `LateralShelf` environment.

`ArmExecutor.__call__` is an executor of `episode.run_episode`, like `physical.PhysicalExecutor`, and runs the same
motion: `grasp_world.plan_approach`'s straight line from the viewpoint to the object's current centre, the grasp,
a 1 cm lift and the pull back out of the shelf front. Here the gripper is carried by the arm: every control
step's point of the line is solved by damped least-squares inverse kinematics (warm-started from the previous
step's solution, so the joint path is continuous) and tracked by robosuite's JOINT_POSITION controller with
absolute targets; the gripper's one action is an absolute finger target (`robosuite_env.Robotiq85Preshaped`,
`robosuite_env.BoxGripper`), set to the plan's preshape and closing schedule. The arm's own links, its tracking
error and the gripper's real shape all take part.

Between moves the arm waits at `READY` (shelf frame), facing the shelf opening; a move goes from there to the
start of its line, along the line, back out, and home again. Grippers (`GRIPPERS`): robosuite's 2F-85 (default)
as the floating executor and `gp3 generate --gripper robotiq` hold it (the linkage coupled, the fingers preshaped
to the object's width and closed SQUEEZE inside it), or `robosuite_env.BoxGripper`, the thin-finger box gripper,
which isolates what the arm itself changes (its links, its tracking) from what the 2F-85's wider linkage changes.
Collisions follow `physical.move_collisions`: an object other than the moved one that an arm or gripper geom or
the carried object touched, or that ended more than `physical.DISPLACEMENT_TOL` from where it stood, once per
object per move; a failed grasp counts the object itself. Contacts are sampled at every simulator step.

`ArmExecutor.allowed_moves` tells the planner, before each plan, which moves the arm's links allow (IK along each
move's hand way, its links against the shelf boards and the objects): `episode.run_episode` hands it to GP3.

Observation: the paper's viewpoints sit 0.325 m in front of the shelf on a 0.5 m arc, a pose the eye-in-hand
camera of a UR5e standing 0.5 m in front of the shelf cannot take without folding onto its own base. The executor
keeps `world`, a gp3jax world whose objects mirror the robosuite objects' full poses after every move;
`episode.run_episode` observes that one: what the fixed `view_<k>` cameras of the environment see with the arm out
of the way (the environment's tests check robosuite's depth and ids against `gp3jax.perception.sensing` to millimetres).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Any, Sequence

import mujoco
import numpy as np
import robosuite
from robosuite.controllers import load_composite_controller_config

from gp3jax.execution import grasp_world
from gp3jax.execution.grasp_world import PALM_DEPTH, build_rollout_model, held_at_end, open_grasp_depth, plan_approach
from gp3jax.execution.physical import MoveRecord, collision_causes, inside_shelf, move_collisions
from gp3jax.execution.robosuite_env import Robotiq85Preshaped, mat_to_quat, quat_to_mat, version_problem
from gp3jax.types import MoveOutcome, SceneSpec
from gp3jax.world import model as world_mod
from gp3jax.world.geometry import PAPER_ANGLES, ROBOTIQ_2F85, VIEW_RADIUS

CONTROL_FREQ = 50  # Hz: a 0.02 s control period, 10 simulator steps of 2 ms
KP = 600.0  # 1/s^2 of robosuite's computed-torque joint controller (critically damped): ~25 rad/s bandwidth
LINE_SPEED = 0.2  # m/s of the grip point along the approach line
FREE_SPEED = 0.4  # m/s between READY and the line's start
SETTLE_S = 0.2  # s the arm holds still at the end of every straight segment
CLOSE_STEPS = 15  # control steps of the closing ramp and of the pads pressing on at its end
PRESHAPE_STEPS = 10  # control steps at READY for the fingers to reach the preshape
IK_TOL = 0.003  # m (and rad): a waypoint IK cannot reach closer than this is unreachable
READY = np.array([0.0, -0.10, 0.17])
"""Shelf-frame grip point (m) between moves: in front of the shelf opening, at mid-height."""
REACH_STEP = 0.02  # m between the waypoints of a move that `ArmExecutor.allowed_moves` solves and checks


GRIPPERS = {"robotiq": "Robotiq85Preshaped", "box": "BoxGripper"}
"""robotiq: robosuite's 2F-85 with its linkage coupled and absolute finger targets
(`robosuite_env.Robotiq85Preshaped`; it reaches 0.074 m from the closing axis when open, 0.032 m outside the pads,
`gripper_2f85.planning_spec` in the top view); box: `robosuite_env.BoxGripper`, the thin-finger footprint."""
_HAND_BODY = {"robotiq": "gripper0_right_robotiq_85_adapter_link", "box": "gripper0_right_box_hand"}
_READY_POSTURES: dict[tuple, np.ndarray] = {}
"""Arm joints at the ready pose, per (gripper, ready pose, home posture, mount): `ArmExecutor._place_at_ready`."""


def _rotation_error(cur: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Rotation error [3] (rad, small angles) from rotation `cur` [3, 3] to `goal` [3, 3]: half the sum of the
    columns' cross products, cur_i x goal_i, read off the skew-symmetric goal cur^T - cur goal^T."""
    s = goal @ cur.T - cur @ goal.T
    return 0.5 * np.array([s[2, 1], s[0, 2], s[1, 0]])


def make_env(scene: SceneSpec, gripper: str = "robotiq", render_camera: str | None = None, **kwargs: Any) -> Any:
    """A `LateralShelf` environment of `scene` whose arm takes absolute joint-position targets [6] (rad), with
    gripper "robotiq" or "box" (`GRIPPERS`).

    render_camera: also render this camera offscreen for `ArmExecutor.frames` (needs a GL that renders offscreen:
    `robosuite_env.rendering_problem()` says whether this one does)."""
    if gripper not in GRIPPERS:
        raise ValueError(f"unknown gripper {gripper!r}: expected one of {tuple(GRIPPERS)}")
    problem = version_problem()
    if problem is not None:
        raise RuntimeError(problem)
    cfg = load_composite_controller_config(controller="BASIC", robot="UR5e")
    cfg["body_parts"]["right"] = {"type": "JOINT_POSITION", "input_type": "absolute", "kp": KP, "damping_ratio": 1.0,
                                  "impedance_mode": "fixed", "input_max": 1, "input_min": -1, "output_max": 0.05,
                                  "output_min": -0.05, "kp_limits": [0, 1000], "damping_ratio_limits": [0, 10],
                                  "qpos_limits": None, "interpolation": None, "ramp_ratio": 0.2,
                                  "gripper": {"type": "GRIP"}}
    render = render_camera is not None
    return robosuite.make("LateralShelf", robots="UR5e", scene=scene, gripper_types=GRIPPERS[gripper],
                          has_renderer=False,
                          has_offscreen_renderer=render, use_camera_obs=False, use_object_obs=True,
                          controller_configs=cfg, control_freq=CONTROL_FREQ, ignore_done=True, hard_reset=False,
                          **kwargs)


@dataclass
class _Frames:
    camera: str
    every: int
    size: int
    images: list[np.ndarray] = field(default_factory=list)


class ArmExecutor:
    """Pick-and-place moves of one episode with the UR5e; `__call__` is an executor of `episode.run_episode`.

    scene: the episode's scene; gripper: "robotiq" or "box" (`GRIPPERS`); env: a `make_env(scene, gripper)`
    environment (built when omitted); radius: viewpoint distance (m); seed: robosuite's seed; render_camera /
    frame_every: keep an image of that camera every `frame_every` control steps in `frames` (needs offscreen GL).
    records: a MoveRecord per move; tracking: per move, the largest distance (m) of the hand from the approach line
    while on it (in, lift, out); reached: per move, whether IK reached every waypoint (an unreachable one leaves the
    arm at the last reachable joints)."""

    def __init__(self, scene: SceneSpec, gripper: str = "robotiq", env: Any = None, radius: float = VIEW_RADIUS,
                 seed: int = 0, render_camera: str | None = None, frame_every: int = 10, frame_size: int = 192
                 ) -> None:
        if scene.num_objects == 0:
            raise ValueError("a scene needs at least one object")
        self.scene = scene
        self.radius = radius
        self.gripper = gripper
        self.env = env if env is not None else make_env(scene, gripper, render_camera=render_camera, seed=seed)
        self.env.reset()
        # The motions are planned on the floating gripper's rollout model of the same gripper.
        self.rm = build_rollout_model(scene, hand=gripper)
        # Hand (the gripper's root body) origin to the grasp point along the approach (m), fully open; for the
        # 2F-85 a move's plan says where its pads meet the object (`ApproachPlan.grasp_depth`).
        # The box hand (robosuite_env.BoxGripper's root) sits PALM_DEPTH behind the floating box gripper's mount.
        self.grasp_depth = open_grasp_depth(gripper) + (PALM_DEPTH if gripper == "box" else 0.0)
        self.world = world_mod.build(scene)
        self.records: list[MoveRecord] = []
        self.tracking: list[float] = []
        self.reached: list[bool] = []
        self.frames = _Frames(render_camera, frame_every, frame_size) if render_camera else None
        self._gone = np.zeros(scene.num_objects, bool)
        self._steps = 0
        sim = self.env.sim
        m = sim.model._model
        robot = self.env.robots[0]
        self._hand = sim.model.body_name2id(_HAND_BODY[gripper])
        joints = [m.joint(name).id for name in robot.robot_joints]
        self._mount = int(m.body_parentid[m.jnt_bodyid[joints[0]]])  # the body the arm stands on
        self._qadr = np.array([m.jnt_qposadr[j] for j in joints])
        self._dadr = np.array([m.jnt_dofadr[j] for j in joints])
        self._qlim = m.jnt_range[joints].copy()
        self._ik_data = mujoco.MjData(m)
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b)) or "" for b in m.geom_bodyid]
        self._is_arm = np.array([n.startswith("robot0_") for n in names])
        self._is_gripper = np.array([n.startswith("gripper0_") for n in names])
        geoms = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(m.ngeom)]
        self._is_board = np.array([n.startswith("shelf_") for n in geoms])  # robosuite_env.LateralShelf's boards
        body_slot = {int(b): k for k, b in enumerate(self.env.object_body_ids)}
        self._geom_slot = np.array([body_slot.get(int(b), -1) for b in m.geom_bodyid], np.int32)
        self._q_ready = self._q_goal = self._place_at_ready()
        self._sync_world()

    # -- state --------------------------------------------------------------------------------------------------

    def object_positions(self) -> np.ndarray:
        """Object centres [N, 3] in the shelf frame (metres)."""
        return self.env.object_positions()

    def current_scene(self) -> SceneSpec:
        """The scene as it stands now (see `physical.PhysicalExecutor.current_scene`)."""
        pos = self.object_positions()
        rot = self.env.shelf_to_world[:3, :3]
        objs = []
        for k, o in enumerate(self.scene.objects):
            if self._gone[k]:
                objs.append(dataclasses.replace(o, x=float(world_mod.RELOCATED_AT[0] + 0.5 * k),
                                                y=float(world_mod.RELOCATED_AT[1])))
                continue
            r = rot.T @ self.env.sim.data.body_xmat[self.env.object_body_ids[k]].reshape(3, 3)
            objs.append(dataclasses.replace(o, x=float(pos[k, 0]), y=float(pos[k, 1]),
                                            yaw=float(np.arctan2(r[1, 0], r[0, 0]))))
        return dataclasses.replace(self.scene, objects=tuple(objs))

    def _sync_world(self) -> None:
        """Mirror every object's full pose (and the taken-away ones) into `world`, the one run_episode observes."""
        w, d = self.world, self.env.sim.data
        rot = self.env.shelf_to_world[:3, :3]
        pos = self.object_positions()
        for k in range(self.scene.num_objects):
            adr = w.model.jnt_qposadr[w.model.body_jntadr[w.object_body[k]]]
            q = mat_to_quat(rot.T @ d.body_xmat[self.env.object_body_ids[k]].reshape(3, 3))
            w.data.qpos[adr:adr + 3] = world_mod.RELOCATED_AT + [0.5 * k, 0, 0] if self._gone[k] else pos[k]
            w.data.qpos[adr + 3:adr + 7] = [1.0, 0, 0, 0] if self._gone[k] else q
        mujoco.mj_kinematics(w.model, w.data)

    def _take_away(self, k: int) -> None:
        """Put object k at rest on the arena floor far from the shelf."""
        sim = self.env.sim
        joint = self.env.objects[k].joints[0]
        sim.data.set_joint_qpos(joint, np.array([3.0 + 0.3 * k, 3.0, 0.1, 1.0, 0.0, 0.0, 0.0]))
        sim.data.set_joint_qvel(joint, np.zeros(6))
        self._gone[k] = True
        sim.forward()

    # -- what the arm can reach ----------------------------------------------------------------------------------

    def allowed_moves(self, present: np.ndarray, angles: Sequence[float] = PAPER_ANGLES) -> np.ndarray:
        """What the arm allows of each move as the scene stands now, [N, N, K] bool in the layout of
        `oracle.pair_table`: [j, i, k] (i != j) whether the arm's links keep off object i on the move (object j,
        viewpoint k), and [j, j, k] whether the arm can make that move at all. Rows of objects not in `present` [N]
        are True.

        The hand's way is followed by inverse kinematics from the ready posture every REACH_STEP metres (READY to
        the line's start, along the line to the grasp, the lift; the way out retraces it). A move is made when
        every waypoint is reached with no arm link overlapping a shelf board. The gripper's own way is ψ's
        business; this is what the arm adds: on a deep reach from a side viewpoint the forearm can meet the
        shelf's side board, or the wrist an object the fingers pass, while the gripper's corridor is free.
        Kinematic only: the executor may still track an allowed line less well."""
        scene = self.current_scene()
        n = scene.num_objects
        present = np.asarray(present, bool)[:n]
        out = np.ones((n, n, len(angles)), bool)
        for j in np.flatnonzero(present & ~self._gone):
            for k in range(len(angles)):
                try:
                    plan = plan_approach(self.rm, int(j), k, angles, self.radius, scene=scene)
                except ValueError:  # the viewpoint does not look into the shelf toward j
                    out[j, j, k] = False
                    continue
                out[j, j, k], touched = self._arm_way(plan)
                touched[j] = False
                out[j, touched, k] = False
        return out

    def _arm_way(self, plan: Any) -> tuple[bool, np.ndarray]:
        """(whether IK follows `plan`'s hand way with no arm link in a shelf board, objects [N] bool an arm link
        overlaps on the way), as `allowed_moves` follows it."""
        m, d = self.env.sim.model._model, self._ik_data
        n = self.scene.num_objects
        touched = np.zeros(n + 1, bool)  # the last: not an object
        path = self.hand_path(plan)
        rot = quat_to_mat(plan.mocap_quat)
        close_at = path[plan.close_step]
        corners = [self._ready_pose()[0], path[0], close_at, close_at + [0.0, 0.0, path[-1][2] - close_at[2]]]
        q = self._q_ready
        for a, b in zip(corners[:-1], corners[1:]):
            steps = max(int(np.ceil(np.linalg.norm(b - a) / REACH_STEP)), 1)
            for t in range(1, steps + 1):
                q, ep, er = self.ik(a + (b - a) * t / steps, rot, q)
                if ep > IK_TOL or er > IK_TOL:
                    return False, touched[:n]
                d.qpos[self._qadr] = q
                mujoco.mj_kinematics(m, d)
                mujoco.mj_collision(m, d)
                g = d.contact.geom[: d.ncon][d.contact.dist[: d.ncon] < 0]
                for arm, other in ((g[:, 0], g[:, 1]), (g[:, 1], g[:, 0])):
                    hit = other[self._is_arm[arm]]
                    if self._is_board[hit].any():
                        return False, touched[:n]
                    slots = self._geom_slot[hit]
                    touched[np.where(slots >= 0, slots, n)] = True
        return True, touched[:n]

    # -- arm motion ---------------------------------------------------------------------------------------------

    def _hand_shelf(self) -> tuple[np.ndarray, np.ndarray]:
        """The hand (the gripper's root body)'s pose now: position [3] and rotation [3, 3] in the shelf frame."""
        d = self.env.sim.data
        return self.env.to_shelf(d.body_xpos[self._hand]), \
            self.env.shelf_to_world[:3, :3].T @ d.body_xmat[self._hand].reshape(3, 3)

    def ik(self, pos: np.ndarray, rot: np.ndarray, q0: np.ndarray, iterations: int = 100
           ) -> tuple[np.ndarray, float, float]:
        """Arm joints [6] (rad) that put the hand at `pos` [3] with rotation `rot` [3, 3] (shelf frame), by
        damped least squares from `q0` within the joint limits. Returns (q, position error m, rotation error rad)."""
        m, d = self.env.sim.model._model, self._ik_data
        d.qpos[:] = self.env.sim.data._data.qpos
        d.qpos[self._qadr] = q0
        pos_w = self.env.to_world(pos)
        rot_w = self.env.shelf_to_world[:3, :3] @ rot
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for _ in range(iterations):
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            cur = d.xmat[self._hand].reshape(3, 3)
            e = np.r_[pos_w - d.xpos[self._hand], _rotation_error(cur, rot_w)]
            if np.abs(e).max() < 1e-5:
                break
            mujoco.mj_jacBody(m, d, jp, jr, self._hand)
            jac = np.r_[jp, jr][:, self._dadr]
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), e)
            d.qpos[self._qadr] = np.clip(d.qpos[self._qadr] + dq, self._qlim[:, 0], self._qlim[:, 1])
        mujoco.mj_kinematics(m, d)
        cur = d.xmat[self._hand].reshape(3, 3)
        err_rot = float(np.linalg.norm(_rotation_error(cur, rot_w)))
        return d.qpos[self._qadr].copy(), float(np.linalg.norm(pos_w - d.xpos[self._hand])), err_rot

    def _place_at_ready(self) -> np.ndarray:
        """Start the arm at rest at READY on the IK branch of robosuite's home posture; returns its joints [6].

        The choice does not depend on the episode: every later move continues the branch it starts on, and the
        others (shoulder turned the other way, elbow down) put the forearm into the shelf's boards."""
        pos, rot = self._ready_pose()
        q_home = np.asarray(self.env.robots[0].init_qpos, np.float64)
        sim = self.env.sim
        # The posture depends on the ready pose and the arm's mount only: solved once per process for each.
        key = (self.gripper, pos.tobytes(), rot.tobytes(), q_home.tobytes(), self.env.shelf_to_world.tobytes(),
               sim.data._data.xpos[self._mount].tobytes(), sim.data._data.xquat[self._mount].tobytes())
        if key not in _READY_POSTURES:
            _READY_POSTURES[key] = self._solve_ready(pos, rot, q_home)
        q = _READY_POSTURES[key].copy()
        sim.data.qpos[self._qadr] = q
        sim.data.qvel[self._dadr] = 0.0
        sim.forward()
        self.env.robots[0].part_controllers["right"].reset_goal()
        for _ in range(int(SETTLE_S * CONTROL_FREQ)):
            self._step(q, -1.0, None, -1)
        return q

    def _solve_ready(self, pos: np.ndarray, rot: np.ndarray, q_home: np.ndarray) -> np.ndarray:
        """Arm joints [6] at the ready pose (`pos`, `rot`, shelf frame) on the branch of the home posture `q_home`,
        by IK from it and from 40 random starts."""
        rng = np.random.default_rng(0)
        found = []
        for s in [q_home] + [q_home + rng.uniform(-3.0, 3.0, 6) for _ in range(40)]:
            q, ep, er = self.ik(pos, rot, s, 300)
            if ep <= IK_TOL and er <= IK_TOL:
                found.append(q)
        if not found:
            raise RuntimeError(f"the UR5e cannot reach its ready pose {pos} (shelf frame)")
        # The branch of robosuite's home posture (shoulder, upper arm and elbow as there: elbow up, arm on the
        # home side); the wrist joints follow from the hand's pose.
        # Each joint's angle is taken within pi of home, away from the +-2 pi limits that would stop later moves.
        found = [q_home + (q - q_home + np.pi) % (2 * np.pi) - np.pi for q in found]
        return found[int(np.argmin([np.abs(q[:3] - q_home[:3]).sum() for q in found]))]

    def _step(self, q: np.ndarray, grip: float, touched: np.ndarray | None, obj: int) -> None:
        """One control step toward arm joints `q` [6] with gripper action `grip` (-1 opens, +1 closes, 0 holds,
        GRIP_STEP of the finger range per step); contacts of the arm or of `obj` with other objects are marked in
        `touched` at every simulator step."""
        sim = self.env.sim
        action = np.r_[q, grip]
        if touched is None:
            self.env.step(action)
        else:
            # env.step runs all the control period's simulator steps at once and refreshes its observables after
            # each: look at the contacts there.
            update = self.env._update_observables

            def update_and_look(*args: Any, **kwargs: Any) -> None:
                self._look(touched, obj)
                update(*args, **kwargs)

            self.env._update_observables = update_and_look
            try:
                self.env.step(action)
            finally:
                del self.env._update_observables
        self._steps += 1
        if self.frames is not None and self._steps % self.frames.every == 0:
            self.frames.images.append(np.asarray(sim.render(camera_name=self.frames.camera, width=self.frames.size,
                                                            height=self.frames.size))[::-1].copy())

    def _look(self, touched: np.ndarray, obj: int) -> None:
        """Mark in touched [3, N + 1] (rows: by an arm link, by a gripper geom, by the carried object `obj`;
        column N collects "not an object") the objects in contact now."""
        d = self.env.sim.data._data
        if not d.ncon:
            return
        n = self.scene.num_objects
        g = d.contact.geom[: d.ncon]
        sa, sb = self._geom_slot[g[:, 0]], self._geom_slot[g[:, 1]]
        for row, (a, b) in enumerate(((self._is_arm[g[:, 0]], self._is_arm[g[:, 1]]),
                                      (self._is_gripper[g[:, 0]], self._is_gripper[g[:, 1]]),
                                      (sa == obj, sb == obj))):
            touched[row, np.where(a & (sb >= 0), sb, n)] = True
            touched[row, np.where(b & (sa >= 0), sa, n)] = True

    def _move_to(self, pos: np.ndarray, rot: np.ndarray, speed: float, grip: float,
                 touched: np.ndarray | None = None, obj: int = -1) -> tuple[float, bool]:
        """Move the hand in a straight line (and a slerp of its rotation) from its pose now to (pos, rot),
        shelf frame, at `speed` m/s, then hold for SETTLE_S. Returns the largest distance (m) of the hand from
        the line on the way, and whether IK reached every waypoint."""
        p0, r0 = self._hand_shelf()
        n = max(int(np.ceil(np.linalg.norm(pos - p0) / (speed / CONTROL_FREQ))), 1)
        q0, q1 = mat_to_quat(r0), mat_to_quat(rot)
        if np.dot(q0, q1) < 0:
            q1 = -q1
        u = (pos - p0) / max(float(np.linalg.norm(pos - p0)), 1e-9)
        worst, reached = 0.0, True
        for t in range(1, n + 1 + int(SETTLE_S * CONTROL_FREQ)):
            a = min(t / n, 1.0)
            q = (1 - a) * q0 + a * q1
            goal, ep, er = self.ik(p0 + a * (pos - p0), quat_to_mat(q / np.linalg.norm(q)), self._q_goal)
            if ep > IK_TOL or er > IK_TOL:
                reached = False
            else:
                self._q_goal = goal
            self._step(self._q_goal, grip, touched, obj)
            p = self._hand_shelf()[0] - p0
            worst = max(worst, float(np.linalg.norm(p - np.dot(p, u) * u)))
        return worst, reached

    def hand_path(self, plan: Any) -> np.ndarray:
        """Hand positions [T, 3] (shelf frame, m) along a plan: its grasp point moves as the floating gripper's
        does (the 2F-85's hand is the floating one's mount; the box hand sits PALM_DEPTH behind it)."""
        depth = plan.grasp_depth if self.gripper == "robotiq" else self.grasp_depth
        return plan.mocap_pos + (plan.grasp_depth - depth) * np.r_[plan.direction, 0.0]

    def _actions(self, plan: Any) -> tuple[float, np.ndarray]:
        """Gripper actions of a plan: the preshape held on the way in, and one per closing control step
        (CLOSE_STEPS, the last held on the way out): the plan's finger ctrl at its start and along its closing
        ramp, as the gripper's absolute action.

        box: travel per finger (m) scaled to [-1, 1] over the opening (`robosuite_env.BoxGripper`). robotiq: the
        driver angle (rad) over [0, 0.8] (`robosuite_env.Robotiq85Preshaped.action_for`)."""
        if self.gripper == "box":
            to_action = lambda c: float(np.clip(4 * c / ROBOTIQ_2F85.opening - 1, -1, 1))  # noqa: E731
        else:
            to_action = Robotiq85Preshaped.action_for
        closing = plan.ctrl[plan.close_step:plan.close_step + grasp_world.CLOSE_STEPS, 0]
        at = np.linspace(0, len(closing) - 1, CLOSE_STEPS).round().astype(int)
        return to_action(float(plan.ctrl[0, 0])), np.array([to_action(float(c)) for c in closing[at]])

    def _ready_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """READY for the hand (shelf frame): facing into the shelf, closing axis horizontal."""
        rot = quat_to_mat(np.array([0.5, -0.5, 0.5, 0.5]))  # local z = +y (into the shelf), local x = down
        return READY - self.grasp_depth * rot[:, 2], rot

    def _go_ready(self, touched: np.ndarray | None = None, obj: int = -1) -> tuple[float, bool]:
        pos, rot = self._ready_pose()
        return self._move_to(pos, rot, FREE_SPEED, -1.0, touched=touched, obj=obj)

    # -- one move -----------------------------------------------------------------------------------------------

    def __call__(self, scene: SceneSpec, present: np.ndarray, obj: int, view: int,
                 angles: Sequence[float] = PAPER_ANGLES) -> MoveOutcome:
        """Pick object `obj` from viewpoint `view` with the arm and take it out of the shelf (module docstring)."""
        if scene is not self.scene and scene != self.scene:
            raise ValueError("this ArmExecutor belongs to another scene: make one per episode")
        if not 0 <= obj < scene.num_objects or not 0 <= view < len(angles):
            raise ValueError(f"move ({obj}, {view}) is outside {scene.num_objects} objects x {len(angles)} views")
        for k in np.flatnonzero(~np.asarray(present, bool) & ~self._gone):
            self._take_away(int(k))
        n = scene.num_objects
        if self._gone[obj]:
            self.records.append(MoveRecord(obj=obj, view=view, grasped=True, collided=(), displacement=(0.0,) * n,
                                           touched=(), steps=0))
            return MoveOutcome(collided=(), grasped=True)
        plan = plan_approach(self.rm, obj, view, angles, self.radius, scene=self.current_scene())
        rot = quat_to_mat(plan.mocap_quat)
        path = self.hand_path(plan)
        start, on_shelf, steps0 = self.object_positions(), ~self._gone.copy(), self._steps
        touched = np.zeros((3, n + 1), bool)  # by an arm link, a gripper geom, the carried object
        close_at = path[plan.close_step]
        lift = close_at + [0.0, 0.0, path[-1][2] - close_at[2]]
        hold, closing = self._actions(plan)
        for _ in range(PRESHAPE_STEPS):
            self._step(self._q_goal, hold, touched, obj)
        legs = [self._move_to(path[0], rot, FREE_SPEED, hold, touched, obj),
                self._move_to(close_at, rot, LINE_SPEED, hold, touched, obj)]
        for g in closing:
            self._step(self._q_goal, float(g), touched, obj)
        legs += [self._move_to(lift, rot, LINE_SPEED, float(closing[-1]), touched, obj),
                 self._move_to(path[-1], rot, LINE_SPEED, float(closing[-1]), touched, obj)]
        grasped = held_at_end(self.object_positions()[obj], plan, plan.mocap_pos[-1])
        if grasped:
            self._take_away(obj)
        legs.append(self._go_ready(touched, obj))
        end = self.object_positions()
        moved = np.linalg.norm(end[:, :2] - start[:, :2], axis=-1)
        moved[~on_shelf] = 0.0
        if grasped:
            moved[obj] = 0.0
        # Objects pushed out of the shelf fall off its open front: they count (moved) and are taken away.
        for k in np.flatnonzero(~self._gone & ~inside_shelf(scene.shelf, end)):
            self._take_away(int(k))
        collided, touched_objs = move_collisions(obj, grasped, touched[:, :n].any(0), moved, on_shelf)
        self.tracking.append(max(t for t, _ in legs[1:4]))
        self.reached.append(all(r for _, r in legs))
        record = MoveRecord(obj=obj, view=view, grasped=grasped, collided=collided,
                            displacement=tuple(float(x) for x in moved), touched=touched_objs,
                            steps=self._steps - steps0, causes=collision_causes(obj, grasped, collided,
                                                                                *touched[:, :n]))
        self.records.append(record)
        self._sync_world()
        return MoveOutcome(collided=collided, grasped=grasped)

    def save_frames(self, path: str, columns: int = 8) -> str:
        """Write the kept frames as one strip image (PNG) at `path`; returns the path."""
        if self.frames is None or not self.frames.images:
            raise ValueError("no frames were kept: make the executor with render_camera=... on a machine with GL")
        import matplotlib.image  # only where a contact sheet is written

        imgs = self.frames.images
        step = max(len(imgs) // (columns * 2), 1)
        imgs = imgs[::step][: columns * 2]
        rows = [np.concatenate(imgs[i:i + columns] + [np.zeros_like(imgs[0])] * (columns - len(imgs[i:i + columns])),
                               axis=1) for i in range(0, len(imgs), columns)]
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        matplotlib.image.imsave(path, np.concatenate(rows, axis=0))
        return path


__all__ = ["ArmExecutor", "GRIPPERS", "make_env"]
