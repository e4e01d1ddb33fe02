"""The closed loop: plan, relocate the first planned object, re-observe and re-plan (`run_episode`), with the
interfaces it asks of a planner (`EpisodePlanner`) and of an executor (`Executor`, `LiveExecutor`), and the
executor by geometry alone (`kinematic_executor`).

Executors and planners satisfy these protocols by their shape; none of them imports this module.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Protocol, Sequence, runtime_checkable

import numpy as np

from gp3jax.perception import pointcloud, sensing
from gp3jax.types import Cloud, MoveOutcome, Observation, SceneSpec
from gp3jax.world import model as world_mod, oracle
from gp3jax.world.geometry import PAPER_ANGLES

if TYPE_CHECKING:
    from gp3jax.perception.sensing import DepthNoise
    from gp3jax.planning.planner import PlanResult
    from gp3jax.world.model import World


class Executor(Protocol):
    """Carries out one move: executor(scene, present [N] bool, obj, view, angles) -> MoveOutcome."""

    def __call__(self, scene: SceneSpec, present: np.ndarray, obj: int, view: int,
                 angles: Sequence[float] = ...) -> MoveOutcome: ...


@runtime_checkable
class LiveExecutor(Protocol):
    """An executor that keeps the episode's world (pushed objects stay pushed): the episode observes `world` and
    gives the planners on ground truth `current_scene()`, the poses as they are now."""

    world: World

    def __call__(self, scene: SceneSpec, present: np.ndarray, obj: int, view: int,
                 angles: Sequence[float] = ...) -> MoveOutcome: ...

    def current_scene(self) -> SceneSpec: ...


@runtime_checkable
class LimitedExecutor(Protocol):
    """An executor whose robot forbids some moves the gripper alone could make: `allowed_moves(present, angles)`
    is [N, N, K] bool in the layout of `oracle.pair_table` (`ArmExecutor.allowed_moves`, the UR5e's links)."""

    def allowed_moves(self, present: np.ndarray, angles: Sequence[float] = ...) -> np.ndarray: ...


class EpisodeSettings(Protocol):
    """What the episode reads of a planner's config: its object slots and its samplings per observation."""

    @property
    def num_slots(self) -> int: ...

    @property
    def cloud_samples(self) -> int: ...


class EpisodePlanner(Protocol):
    """A planner the episode can run: GP3's `planner.Planner` or a baseline. needs_scene: it plans on ground truth
    (and observes nothing); angles: the viewpoints, degrees."""

    @property
    def needs_scene(self) -> bool: ...

    @property
    def angles(self) -> tuple[float, ...]: ...

    @property
    def config(self) -> EpisodeSettings: ...

    def plan(self, cloud: Cloud | None, target: int, scene: SceneSpec | None = None,
             removed: np.ndarray | None = None, seed: int = 0) -> PlanResult: ...


def kinematic_executor(scene: SceneSpec, present: np.ndarray, obj: int, view: int,
                       angles: Sequence[float] = PAPER_ANGLES) -> MoveOutcome:
    """Execute a move by geometry alone: the straight approach from `view` touches every present object whose
    footprint enters its corridor, and lifts `obj` out when it fits the gripper and the corridor misses the walls
    (a failed grasp counts as a collision with the object itself). Nothing else moves."""
    table = oracle.pair_table(scene, angles)
    hit = [int(i) for i in np.flatnonzero(present & ~table[obj, :, view]) if i != obj]
    grasped = bool(table[obj, obj, view])
    return MoveOutcome(collided=tuple(hit) if grasped else tuple(hit) + (obj,), grasped=grasped)


@dataclass
class EpisodeResult:
    """success: the target came out; moves: (object, viewpoint) of every pick-and-place, the target's last;
    collisions: disturbed objects summed over moves; reason: why the episode ended."""

    success: bool
    moves: list[tuple[int, int]]
    collisions: int
    reason: str
    plans: list[PlanResult]
    plan_seconds: list[float]

    @property
    def pick_and_places(self) -> int:
        return len(self.moves)

    def to_dict(self) -> dict[str, Any]:
        return {"success": self.success, "moves": [list(m) for m in self.moves], "collisions": self.collisions,
                "pick_and_places": self.pick_and_places, "reason": self.reason,
                "plan_seconds": [round(t, 4) for t in self.plan_seconds],
                "plans": [p.to_dict() for p in self.plans]}


@dataclass(frozen=True)
class MoveView:
    """What an episode knew when it chose a move: the move's number (0-based), the scene as it stood (`truth`: the
    executor's current poses where it can tell them), the objects still on the shelf `present` [N], the move
    (object, viewpoint index), the plan, and the observation and merged cloud the planner saw (None for planners on
    ground truth)."""

    index: int
    truth: SceneSpec
    present: np.ndarray
    obj: int
    view: int
    plan: PlanResult
    cloud: Cloud | None
    observation: Observation | None = None


def run_episode(scene: SceneSpec, planner: EpisodePlanner, executor: Executor | None = None,
                max_moves: int = 12, max_collisions: int = 3, num_points: int = 1024, seed: int = 0,
                log: Callable[[str], None] | None = None,
                on_move: Callable[[MoveView], None] | None = None,
                noise: DepthNoise | None = None, robot_limits: bool = True) -> EpisodeResult:
    """Plan, relocate the first planned object, re-observe and re-plan until the target is retrieved, more than
    `max_collisions` collisions happened, the planner finds no plan, the observed cloud has no point of the target
    (reason "target not seen"), or `max_moves` pick-and-places were made.

    executor(scene, present [N] bool, obj, view, angles) -> MoveOutcome; default `kinematic_executor`.
    Network planners observe the shelf (relocated objects are gone from it) and plan on the merged cloud, drawn
    `planner.config.cloud_samples` times. A `LiveExecutor`'s world is the one observed, and its current poses
    are the ground truth a planner on ground truth sees.
    on_move(MoveView) is called before every move is executed (e.g. to draw it). noise: depth noise of every
    observation (`sensing.DepthNoise`, drawn afresh per observation from seed + move number), None for exact depth.
    robot_limits: give a planner that `takes_allowed` (GP3's) a `LimitedExecutor`'s `allowed_moves`, taken
    afresh before every plan; the planner's time includes it."""
    executor = executor or kinematic_executor
    present = np.ones(scene.num_objects, bool)
    moves: list[tuple[int, int]] = []
    plans: list[PlanResult] = []
    times: list[float] = []
    collisions = 0
    # A physical executor keeps the episode's world (pushed objects stay pushed): observe that one.
    live = executor.world if isinstance(executor, LiveExecutor) else None
    w = live if live is not None or planner.needs_scene else world_mod.build(scene)
    viewpoints = sensing.Viewpoints(planner.angles)
    say = log or (lambda _: None)
    while True:
        if len(moves) >= max_moves:
            return EpisodeResult(False, moves, collisions, "move budget spent", plans, times)
        cloud = obs = None
        if w is not None and not planner.needs_scene:
            if live is None:
                world_mod.set_relocated(w, ~present)
            obs = sensing.observe(w, viewpoints, noise=noise, seed=seed + len(moves))
            cloud = pointcloud.cloud_from_observation(obs, scene.shelf, num_points=num_points, seed=seed + len(moves),
                                                      num_slots=planner.config.num_slots,
                                                      samples=planner.config.cloud_samples)
            if not (np.asarray(cloud.valid) & (np.asarray(cloud.obj) == scene.target)).any():
                # Hidden behind others from every viewpoint, or pushed out of view: nothing to plan for.
                say("the target is not seen from any viewpoint: the episode ends unsolved")
                return EpisodeResult(False, moves, collisions, "target not seen", plans, times)
        t0 = time.perf_counter()
        # The oracle plans on ground truth: a physical executor's pushed poses when it can tell them.
        truth = executor.current_scene() if isinstance(executor, LiveExecutor) else scene
        limits = {}
        if robot_limits and isinstance(executor, LimitedExecutor) and getattr(planner, "takes_allowed", False):
            limits["allowed"] = executor.allowed_moves(present, planner.angles)
        plan = planner.plan(cloud, scene.target, scene=truth if planner.needs_scene else None, removed=~present,
                            seed=seed + len(moves), **limits)
        times.append(time.perf_counter() - t0)
        plans.append(plan)
        if not plan.found:
            say("no valid plan: the episode ends unsolved")
            return EpisodeResult(False, moves, collisions, "no plan", plans, times)
        obj, view = (plan.objects[0], plan.views[0]) if plan.objects else (scene.target, plan.target_view)
        if on_move is not None:
            shown = None if cloud is None else pointcloud.first_sampling(cloud)
            on_move(MoveView(len(moves), truth, present.copy(), int(obj), int(view), plan, shown, obs))
        outcome = executor(scene, present, obj, view, planner.angles)
        moves.append((obj, view))
        collisions += len(outcome.collided)
        say(f"move {len(moves)}: {'target' if obj == scene.target else 'object'} {obj} from viewpoint "
            f"{planner.angles[view]:+.0f} deg, plan {plan.objects} -> "
            f"{'grasped' if outcome.grasped else 'not grasped'}, collided with {list(outcome.collided)}")
        if outcome.grasped:
            present[obj] = False
        if collisions > max_collisions:
            return EpisodeResult(False, moves, collisions, "too many collisions", plans, times)
        if obj == scene.target and outcome.grasped:
            return EpisodeResult(True, moves, collisions, "target retrieved", plans, times)
