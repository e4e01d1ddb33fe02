"""Approach rollouts on CPU MuJoCo and the ψ labels they give (paper IV-B).

One rollout tries object j from viewpoint k: the open gripper starts just outside the shelf on the straight line
from the viewpoint (`geometry.viewpoint_xy`) to j's centre, at a grasp height of 45 % of j's height, approaches
horizontally with the fingers closing horizontally and pre-shaped a little wider than j (as the oracle's corridor
assumes), stops with j's centre between the finger pads, closes, lifts
1 cm and pulls back along the same line until j is out past the shelf front. What it records labels every object
at once. ψ's state P_{j,i} shows one pair (j, i), so a label must say what approaching j does to i itself:

  label[i] (i != j), clean approach (the gripper touched no object but j): 1 if i was not disturbed, i.e. not
                      touched by j, moved < MOVE_TOL in the top view and tilted < TILT_TOL;
  label[i] (i != j), colliding approach (the gripper hit some other object): 1 if the gripper never touched i.
                      Movements and j-contacts then follow from pushing the blockers through the shelf (chains
                      of pushes the pair state cannot see), so only the gripper's own sweep, the question the
                      oracle's corridor test asks, decides;
  label[j]          = 1 if j came out held and the gripper never touched the shelf, in a solo rollout with the
                      other objects moved away when the approach collided (P_{j,j} asks whether j itself can be
                      taken at this angle).

The motion (`gp3jax.execution.grasp_world.plan_approach`) is plain numpy arrays, shared with the MJX backend and
with the physical executor (`gp3jax.execution.physical`), so all three run the same trajectory.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np

from data_gen.neighbourhood import Neighbourhood, object_gaps, simulated_objects, widen
from gp3jax.world.geometry import PAPER_ANGLES, VIEW_RADIUS
from gp3jax.execution.grasp_world import PARK, RolloutModel, build_rollout_model, held_at_end, plan_approach
from gp3jax.types import SceneSpec

MOVE_TOL = 0.01  # m: top-view displacement above which an object counts as disturbed
TILT_TOL = np.deg2rad(10.0)  # rad
SETTLE_STEPS = 60


def solo_park(i: int) -> np.ndarray:
    """Where object i waits during a solo rollout: far from the shelf and from every other parked object."""
    return np.array([3.0 + 0.5 * i, 3.0, 1.0])


@dataclass(frozen=True)
class RolloutResult:
    """What one rollout of (j, k) observed, per object slot of its model ([N] each).

    touched: contact with a gripper geom or (i != j) with j; touched_gripper: contact with a gripper geom only;
    displacement: top-view distance moved (m);
    tilt: angle of the object's axis from vertical at the end (rad); held: j ended between the fingers out of
    the shelf; hit_shelf: a gripper geom touched a shelf geom; labels: int8 ψ labels (module docstring).
    """

    target: int
    viewpoint: int
    touched: np.ndarray
    displacement: np.ndarray
    tilt: np.ndarray
    held: bool
    hit_shelf: bool
    labels: np.ndarray
    touched_gripper: np.ndarray


def labels_from_outcome(j: int, touched_gripper: np.ndarray, touched_target: np.ndarray, displacement: np.ndarray,
                        tilt: np.ndarray, held: bool, hit_shelf: bool) -> np.ndarray:
    """ψ labels [N] int8 of one rollout of target j (module docstring).

    touched_gripper / touched_target [N] bool: contact with a gripper geom / with j; displacement [N] (m) and
    tilt [N] (rad) at the end; held / hit_shelf: j's outcome (of the solo rollout when the approach collided)."""
    others = np.arange(len(touched_gripper)) != j
    collided = bool((touched_gripper & others).any())
    moved = touched_target | (displacement > MOVE_TOL) | (tilt > TILT_TOL)
    disturbed = touched_gripper | (moved & (not collided))
    labels = ~disturbed
    labels[j] = bool(held) and not bool(hit_shelf)
    return labels.astype(np.int8)


def tilt_of(xquat: np.ndarray) -> np.ndarray:
    """Angle (rad) between each body's z axis and the world's z axis, from quaternions [..., 4] (w, x, y, z)."""
    x, y = xquat[..., 1], xquat[..., 2]
    return np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0))


class CpuRollouts:
    """Approach rollouts of one scene on CPU MuJoCo: the model is compiled and the objects settled once, then each
    (j, k) rollout restarts from the settled state."""

    def __init__(self, scene: SceneSpec, angles: Sequence[float] = PAPER_ANGLES, radius: float = VIEW_RADIUS,
                 rm: RolloutModel | None = None, hand: str = "box") -> None:
        self.rm = build_rollout_model(scene, hand=hand) if rm is None else rm
        self.angles = tuple(angles)
        self.radius = radius
        m = self.rm.model
        self.data = mujoco.MjData(m)
        self.data.mocap_pos[self.rm.mocap] = PARK
        for _ in range(SETTLE_STEPS):
            mujoco.mj_step(m, self.data)
        self.qpos0 = self.data.qpos.copy()
        self.xpos0 = self.data.xpos[self.rm.object_body].copy()
        n = scene.num_objects
        self.geom_slot = np.full(m.ngeom + 1, -1, np.int32)  # index ngeom stands for "no geom"
        self.geom_slot[self.rm.object_geom] = np.arange(n)
        self.is_gripper = np.zeros(m.ngeom + 1, bool)
        self.is_gripper[self.rm.gripper_geoms] = True
        self.is_shelf = np.zeros(m.ngeom + 1, bool)
        self.is_shelf[self.rm.shelf_geoms] = True

    def start_as(self, full: "CpuRollouts", members: Sequence[int], slots: Sequence[int]) -> None:
        """Start this world's objects at `slots` where `full`'s objects `members` settled (a world of some of
        full's objects, `NeighbourhoodRollouts.world` and `MjxRollouts.prepare_subset`)."""
        for i, c in zip(members, slots):
            a, b = full.rm.object_qpos[i], self.rm.object_qpos[c]
            self.qpos0[b:b + 7] = full.qpos0[a:a + 7]
            self.xpos0[c] = full.xpos0[i]

    def widen(self, j: int, members: Sequence[int], slots: Sequence[int], outcome: dict,
              clearance: float) -> dict | None:
        """An outcome of target slot j in a world of some of these objects (members, at that world's slots) as
        this world's, or None when it escaped (`neighbourhood.widen`), from this world's settled start."""
        quat0 = np.stack([self.qpos0[a + 3:a + 7] for a in self.rm.object_qpos])
        return widen(self.rm.scene, j, self.xpos0[:, :2], quat0, tilt_of(quat0), np.asarray(members),
                     np.asarray(slots), outcome, clearance)

    def __getstate__(self) -> dict:
        # The MjData is scratch (every rollout resets it) and several times the model's size: a pickled copy
        # (a world prepared in a worker process) leaves it behind and makes a fresh one.
        return {k: v for k, v in self.__dict__.items() if k != "data"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.data = mujoco.MjData(self.rm.model)

    def simulate(self, j: int, k: int, solo: bool = False) -> dict[str, np.ndarray | bool]:
        """One rollout of (j, k); with `solo` every other object is first moved far out of the way.

        Returns touched_gripper [N] (contact with a gripper geom), touched_target [N] (contact with j),
        displacement [N] (m), tilt [N] (rad), held, hit_shelf, and the objects' end poses end_xy [N, 2] (m) and
        end_xquat [N, 4]."""
        rm, m, d = self.rm, self.rm.model, self.data
        plan = plan_approach(rm, j, k, self.angles, self.radius)
        n = rm.num_objects
        mujoco.mj_resetData(m, d)
        d.qpos[:] = self.qpos0
        if solo:
            for i in range(n):
                if i != j:
                    d.qpos[rm.object_qpos[i]:rm.object_qpos[i] + 3] = solo_park(i)
        d.qpos[rm.finger_qpos] = rm.finger_pose(plan.ctrl[0])
        d.qpos[rm.base_qpos:rm.base_qpos + 3] = plan.mocap_pos[0]
        d.qpos[rm.base_qpos + 3:rm.base_qpos + 7] = plan.mocap_quat
        d.mocap_pos[rm.mocap] = plan.mocap_pos[0]
        d.mocap_quat[rm.mocap] = plan.mocap_quat
        mujoco.mj_forward(m, d)
        by_gripper = np.zeros(n + 1, bool)  # index n collects "not an object"
        by_target = np.zeros(n + 1, bool)
        hit_shelf = False
        gslot, grip, shelf = self.geom_slot, self.is_gripper, self.is_shelf
        for t in range(plan.num_steps):
            d.mocap_pos[rm.mocap] = plan.mocap_pos[t]
            d.ctrl[:] = plan.ctrl[t]
            mujoco.mj_step(m, d)
            if d.ncon:
                geom = d.contact.geom[: d.ncon]
                a, b = geom[:, 0], geom[:, 1]
                sa, sb = gslot[a], gslot[b]
                ga, gb = grip[a], grip[b]
                by_gripper[np.where(ga, sb, n)] = True
                by_gripper[np.where(gb, sa, n)] = True
                by_target[np.where(sa == j, sb, n)] = True
                by_target[np.where(sb == j, sa, n)] = True
                hit_shelf |= bool(((ga & shelf[b]) | (gb & shelf[a])).any())
        xpos = d.xpos[rm.object_body]
        by_target[j] = False
        return dict(touched_gripper=by_gripper[:n], touched_target=by_target[:n],
                    displacement=np.linalg.norm(xpos[:, :2] - self.xpos0[:, :2], axis=-1),
                    tilt=tilt_of(d.xquat[rm.object_body]), held=held_at_end(xpos[j], plan, plan.mocap_pos[-1]),
                    hit_shelf=hit_shelf, end_xy=xpos[:, :2].copy(), end_xquat=d.xquat[rm.object_body].copy())

    def run(self, j: int, k: int) -> RolloutResult:
        """Roll out the approach to object j from viewpoint k and label every object.

        label[j] asks, as the oracle's P_{j,j} does, whether j itself can be taken at this angle: when the
        approach touched another object, a second, solo rollout with the others moved away decides it."""
        out = self.simulate(j, k)
        others = np.arange(self.rm.num_objects) != j
        touched = out["touched_gripper"] | out["touched_target"]
        held, hit_shelf = bool(out["held"]), bool(out["hit_shelf"])
        solo_held, solo_hit = held, hit_shelf
        if (out["touched_gripper"] & others).any():
            solo = self.simulate(j, k, solo=True)
            solo_held, solo_hit = bool(solo["held"]), bool(solo["hit_shelf"])
        labels = labels_from_outcome(j, out["touched_gripper"], out["touched_target"], out["displacement"],
                                     out["tilt"], solo_held, solo_hit)
        return RolloutResult(target=j, viewpoint=k, touched=touched, displacement=out["displacement"],
                             tilt=out["tilt"], held=held, hit_shelf=hit_shelf, labels=labels,
                             touched_gripper=out["touched_gripper"])

    def run_all(self, pairs: Sequence[tuple[int, int]] | None = None) -> list[RolloutResult]:
        """Rollouts of the given (j, k) pairs, all pairs of the scene by default."""
        if pairs is None:
            pairs = [(j, k) for j in range(self.rm.num_objects) for k in range(len(self.angles))]
        return [self.run(j, k) for j, k in pairs]


class NeighbourhoodRollouts(CpuRollouts):
    """CPU MuJoCo rollouts of one scene with each approach stepped in a world of the objects it can reach
    (`data_gen.neighbourhood`), from the full world's settled state; a clean approach that reached a left-out
    object runs again in the full world, solo rollouts run as `CpuRollouts` runs them. Labels as `CpuRollouts`
    gives them in 0.997-0.999 of entries (`benchmarks/neighbourhood_check.py`), for about 0.6 of its stepping
    time."""

    def __init__(self, scene: SceneSpec, hood: Neighbourhood = Neighbourhood(), angles: Sequence[float] = PAPER_ANGLES,
                 radius: float = VIEW_RADIUS, rm: RolloutModel | None = None, hand: str = "box") -> None:
        super().__init__(scene, angles, radius, rm, hand)
        self.hood = hood
        self._gaps = object_gaps(self.rm.scene)  # the same for every (j, k): once a scene
        self._worlds: dict[tuple[int, ...], CpuRollouts] = {}
        self.local = 0  # approaches stepped in a neighbourhood world
        self.escaped = 0  # of those, the ones that ran again in full

    def world(self, members: tuple[int, ...]) -> CpuRollouts:
        """The world of the objects `members` (slots, ascending) at their settled poses here, made once."""
        if members not in self._worlds:
            rm = self.rm
            sub = dataclasses.replace(rm.scene, objects=tuple(rm.scene.objects[i] for i in members), target=0)
            cpu = CpuRollouts(sub, self.angles, self.radius, hand=rm.hand)
            cpu.start_as(self, members, range(len(members)))
            self._worlds[members] = cpu
        return self._worlds[members]

    def simulate(self, j: int, k: int, solo: bool = False) -> dict[str, np.ndarray | bool]:
        n = self.rm.num_objects
        members = tuple(int(i) for i in np.flatnonzero(
            simulated_objects(self.rm.scene, j, k, self.hood, self.angles, self.radius, gaps=self._gaps)))
        if solo or len(members) == n:
            return super().simulate(j, k, solo)
        self.local += 1
        out = self.world(members).simulate(members.index(j), k)
        wide = self.widen(j, members, range(len(members)), out, self.hood.clearance)
        if wide is None:
            self.escaped += 1
            return super().simulate(j, k)
        return wide
