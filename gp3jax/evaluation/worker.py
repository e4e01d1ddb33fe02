"""One episode of `gp3 evaluate`, as a worker process runs it: the scene (`make_scene`), the planner
(`make_planner`, GP3's compiled once per process), the executor, and the episode's JSON record (`run_one`).
`gp3jax.evaluation.harness` sequences these over scenarios, episodes and planners; `cfg` is its `EvalConfig`,
of which a worker reads the settings of `RunSettings` (the harness imports this module, not the reverse)."""

from __future__ import annotations

import os
import time
from typing import TYPE_CHECKING, Any, Protocol, Sequence

from gp3jax.evaluation.episode import LiveExecutor, run_episode
from gp3jax.evaluation.executors import make_executor
from gp3jax.execution import gripper_2f85
from gp3jax.execution.physical import CAUSES
from gp3jax.perception import sensing
from gp3jax.planning.planners import PlannerRequest, planner_spec
from gp3jax.planning.segmented_planner import SegmentingPlanner
from gp3jax.world import model as world_mod, scenes
from gp3jax.world.geometry import PAPER_ANGLES, REAL_ANGLES

if TYPE_CHECKING:
    from gp3jax.planning.config import PlannerConfig


class RunSettings(Protocol):
    """What a worker reads of the run's `harness.EvalConfig`."""

    seed: int
    executor: str
    gripper: str
    setting: str
    psi: str
    weights: str
    max_moves: int
    max_collisions: int
    num_points: int
    render: str | None
    segmentation: str
    robot_limits: bool
    gp3: PlannerConfig


_GP3_CACHE: dict[tuple, Any] = {}


def make_scene(cfg: RunSettings, scenario: int, episode: int):
    seed = cfg.seed + episode
    # The scene's target is retrievable by the gripper that carries the plan out (the sampler's oracle check).
    gripper = planning_gripper(cfg)
    return (scenes.real_setting(scenario, seed, gripper=gripper) if cfg.setting == "real"
            else scenes.sample(scenario, seed, gripper=gripper))


def angles_of(cfg: RunSettings) -> tuple[float, ...]:
    return REAL_ANGLES if cfg.setting == "real" else PAPER_ANGLES


def planning_gripper(cfg: RunSettings):
    """The footprint the oracle plans for (`gripper_2f85.gripper_spec`): the executor's gripper, or the box
    gripper's thin-finger one for the kinematic executor."""
    return gripper_2f85.gripper_spec("box" if cfg.executor == "kinematic" else cfg.gripper)


def make_planner(cfg: RunSettings, name: str, scene, current=None):
    """The planner object of `name` (`planners.PLANNERS`) for one scene; GP3's planners are cached per process:
    they compile once."""
    spec = planner_spec(name)
    angles = angles_of(cfg)
    footprint = planning_gripper(cfg)
    # Depth segmentation can split an object in two: room for a few more segments than objects.
    slots = max(16 if cfg.segmentation == "depth" else 12, scene.num_objects)
    request = PlannerRequest(scene=scene, angles=angles, num_slots=slots, gripper=footprint,
                             config=cfg.gp3 if spec.search else spec.default_config(), weights=cfg.weights,
                             psi=cfg.psi, current=current)
    if not spec.search:
        return spec.make(request)
    key = (name, angles, slots, scene.shelf, cfg.gp3, None if spec.networks else footprint)
    if key not in _GP3_CACHE:
        _GP3_CACHE[key] = spec.make(request)
    return _GP3_CACHE[key]


def run_one(cfg: RunSettings, name: str, scenario: int, episode: int) -> dict[str, Any]:
    """One episode of planner `name` on scene (scenario, episode) -> its JSON record."""
    scene = make_scene(cfg, scenario, episode)
    executor = make_executor(cfg.executor, scene, cfg.gripper, cfg.seed + episode)
    live = isinstance(executor, LiveExecutor)  # a simulated world, and its record of every move
    p = make_planner(cfg, name, scene, current=executor.current_scene if live else None)
    on_move = None
    if cfg.render:
        on_move = _move_renderer(os.path.join(cfg.render, f"{name}_s{scenario}_e{episode:03d}"),
                                 f"{name}, scenario {scenario}, episode {episode}", p.angles)
    t0 = time.perf_counter()
    # The Table II set-up observes through a structured-light camera's depth noise, as the real robot did.
    noise = sensing.DepthNoise() if cfg.setting == "real" else None
    if cfg.segmentation == "depth":
        p = SegmentingPlanner(p, scene, executor=executor, noise=noise, num_points=cfg.num_points)
    result = run_episode(scene, p, executor=executor, max_moves=cfg.max_moves, max_collisions=cfg.max_collisions,
                         num_points=cfg.num_points, seed=cfg.seed + episode, on_move=on_move, noise=noise,
                         robot_limits=cfg.robot_limits)
    record = {"planner": name, "scenario": scenario, "episode": episode, "scene_seed": scene.seed,
              "num_objects": scene.num_objects, "target": scene.target,
              "min_relocations": scene.meta.get("min_relocations"), "executor": cfg.executor,
              "gripper": cfg.gripper if cfg.executor != "kinematic" else None,
              "setting": cfg.setting, "segmentation": cfg.segmentation, "success": result.success,
              "pick_and_places": result.pick_and_places,
              "collisions": result.collisions, "reason": result.reason, "moves": [list(m) for m in result.moves],
              "plan_seconds": [round(t, 4) for t in result.plan_seconds],
              "episode_seconds": round(time.perf_counter() - t0, 3)}
    if live:
        record["move_records"] = [r.to_dict() for r in executor.records]
        causes = [c for r in executor.records for c in r.causes]
        record["collision_causes"] = {c: causes.count(c) for c in CAUSES if c in causes}
    if cfg.executor == "robosuite":
        record["arm_tracking_mm"] = [round(1000 * t, 2) for t in executor.tracking]
        record["arm_reached"] = list(executor.reached)
    return record


def _move_renderer(folder: str, title: str, angles: Sequence[float]):
    """An `on_move` for `episode.run_episode` that draws every move to folder/move_NN.png (`pictures.save_move`)."""
    from gp3jax.perception import pictures  # matplotlib loads only where moves are drawn

    viewpoints = sensing.Viewpoints(tuple(angles))

    def draw(mv) -> None:
        obs = mv.observation
        if obs is None:  # a planner on ground truth observed nothing: render the scene as it stood
            w = world_mod.build(mv.truth)
            world_mod.set_relocated(w, ~mv.present)
            obs = sensing.observe(w, viewpoints)
        pictures.save_move(os.path.join(folder, f"move_{mv.index + 1:02d}.png"), mv.truth, mv.present, mv.obj, mv.view,
                           list(angles), obs, mv.cloud, title=f"{title}: move {mv.index + 1}")

    return draw


def worker(args: tuple) -> dict[str, Any]:
    return run_one(*args)
