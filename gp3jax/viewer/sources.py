"""Where a `ViewerScene` comes from: a scenario and seed planned now, or an episode written before.

    from_scenario(2, 0, oracle=True)         # plan and run an episode, keep every move
    load("out/demo/episode.json")            # `gp3 demo`'s episode (scene.json beside it)
    load("out/eval")                         # a `gp3 evaluate` folder: one of its episodes.jsonl records

A replayed episode is observed again move by move, with the seeds, cloud size and depth noise the closed loop
used (`episode.run_episode`), on the scene as sampled: episode files do not record where a physical executor's
pushes left the objects, so replayed objects stand where they were sampled. ψ, the decision and φ at every move
come from a planner's evaluator (`readout`): the geometric oracle, or the shipped ψ/φ networks.

Observation files (the `.npz` of a robot's own data) have no reader yet: `from_observation_file` is where it plugs
in. Every bad input raises ValueError with one message saying what was wrong.
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.evaluation import episode as episode_mod
from gp3jax.evaluation.executors import make_executor
from gp3jax.perception import observation_file, pointcloud, sensing
from gp3jax.perception.sensing import DepthNoise
from gp3jax.planning import observed_plan, planner
from gp3jax.planning.config import PlannerConfig, SearchConfig
from gp3jax.planning.decision import decide_all
from gp3jax.planning.scoring.inputs import TabledData
from gp3jax.types import Cloud, ObjectSpec, Observation, SceneSpec
from gp3jax.viewer.scene import (Camera, Frame, Readout, ViewerScene, cameras, cloud_to_world, corridor,
                                 file_cameras)
from gp3jax.world import model as world_mod, scenes
from gp3jax.world.geometry import PAPER_ANGLES, REAL_ANGLES

DEFAULT_NUM_POINTS = 1024  # episode.run_episode's and EvalConfig's cloud size
VIEWER_EXECUTORS = ("kinematic", "physical")
"""The executors (`executors.EXECUTORS`) an episode is planned and carried out with here: the arm's is not."""


@dataclass(frozen=True)
class Step:
    """One move to show: index; truth: the scene as it stood; present [N]; obj / view; grasped (None: unknown);
    collided; plan ({"objects", "views", "target_view"}) or None; observation: what the cameras saw, or None to
    observe `truth` again; threshold / pessimism: the ψ pass mark and sampling pessimism the plan used (None:
    the planner's config)."""

    index: int
    truth: SceneSpec
    present: np.ndarray
    obj: int
    view: int
    grasped: bool | None = None
    collided: tuple[int, ...] = ()
    plan: dict | None = None
    observation: Observation | None = None
    threshold: float | None = None
    pessimism: float = 0.0


def make_planner(oracle: bool, scene: SceneSpec, angles: Sequence[float], simulations: int = 32):
    """The planner whose evaluator gives the readout (and plans `from_scenario`): on ground truth (the oracle) or
    on the shipped ψ/φ weights. ValueError when the weights are missing."""
    cfg = PlannerConfig(search=SearchConfig(num_simulations=simulations),
                        num_slots=max(PlannerConfig().num_slots, scene.num_objects))
    if oracle:
        return planner.Planner.with_oracle(cfg, tuple(angles))
    try:
        return planner.Planner.pretrained(cfg, viewpoints=sensing.Viewpoints(tuple(angles)), shelf=scene.shelf)
    except FileNotFoundError as e:
        raise ValueError(f"{e}; or pass --oracle") from e


@functools.lru_cache(maxsize=8)
def _compiled(ev) -> tuple[Callable, Callable]:
    return jax.jit(ev.prehensile.score), jax.jit(ev.priority.score)


def readout(p, truth: SceneSpec, present: np.ndarray, cloud: Cloud | None, threshold: float | None = None,
            pessimism: float = 0.0) -> Readout:
    """ψ [N, N, K], eq. (2)'s decision and φ [N] of planner `p`'s evaluator on one node: the objects `present`
    of `truth` (the oracle reads them), or `cloud` (all its samplings, as the planner plans on them)."""
    n = truth.num_objects
    removed = ~np.asarray(present, bool)
    if p.needs_scene:
        inp = p.search_input(None, truth.target, scene=truth, removed=removed)
    else:
        inp = p.search_input(cloud, truth.target, removed=removed)
    ev, data = p.evaluator, inp.data
    if getattr(p, "_tabled", False):  # scored once at the root, as the planner does before its search
        data = TabledData(scene=data.with_pessimism(jnp.float32(pessimism)), psi=p.psi_tables([inp])[0])
        ev = p._search_evaluator
    psi_fn, phi_fn = _compiled(ev)
    scores = psi_fn(p.params, data, inp.removed)
    live = inp.valid & ~inp.removed
    thr = float(p.config.search.threshold if threshold is None else threshold)
    ok, views, _ = decide_all(scores, live, p.config.search.decision, thr)
    phi = phi_fn(p.params, data, removed=inp.removed, scores=scores, present=live, target=inp.target)
    return Readout(psi=np.asarray(scores, np.float32)[:n, :n], threshold=thr, prehensile=np.asarray(ok)[:n],
                   free_views=np.asarray(views)[:n], phi=np.asarray(phi, np.float32)[:n],
                   source="oracle" if p.needs_scene else "network")


def _observe(truth: SceneSpec, present: np.ndarray, angles: Sequence[float], noise, seed: int) -> Observation:
    w = world_mod.build(truth)
    world_mod.set_relocated(w, ~np.asarray(present, bool))
    return sensing.observe(w, sensing.Viewpoints(tuple(angles)), noise=noise, seed=seed)


def build(scene: SceneSpec, steps: Sequence[Step], p, angles: Sequence[float], title: str,
          outcome: dict | None = None, num_points: int = DEFAULT_NUM_POINTS, seed: int | None = None,
          noise=None, cams: Sequence[Camera] | None = None) -> ViewerScene:
    """The ViewerScene of `steps`: each move's cloud (its observation merged as the closed loop merges it, seed
    `seed + index`), approach corridor and readout by planner `p` (None: no readout). cams: where the cameras
    stood (default: the viewpoints at `angles`, `scene.cameras`); the clouds are drawn from the front one's frame
    and the approaches start at theirs."""
    seed = scene.seed if seed is None else seed
    cams = list(cams) if cams is not None else cameras(scene.shelf, angles)
    front = cams[int(np.argmin(np.abs(np.asarray(angles))))]
    slots = max(pointcloud.DEFAULT_NUM_SLOTS, scene.num_objects, p.config.num_slots if p is not None else 0)
    samples = getattr(p.config, "cloud_samples", 1) if p is not None and not p.needs_scene else 1
    frames = []
    for s in steps:
        obs = s.observation or _observe(s.truth, s.present, angles, noise, seed + s.index)
        cloud = pointcloud.cloud_from_observation(obs, scene.shelf, num_points=num_points, seed=seed + s.index,
                                                  num_slots=slots, samples=samples)
        xyz, obj = cloud_to_world(cloud, front)
        r = None
        if p is not None:
            try:
                r = readout(p, s.truth, s.present, cloud, s.threshold, s.pessimism)
            except ValueError:  # e.g. the target has no points left in view: nothing to score
                r = None
        cor, cz = corridor(s.truth, s.obj, s.view, angles, view_xy=cams[s.view].position[:2])
        frames.append(Frame(index=s.index, objects=s.truth.objects, present=np.asarray(s.present, bool).copy(),
                            obj=int(s.obj), view=int(s.view), grasped=s.grasped, collided=tuple(s.collided),
                            plan=s.plan, cloud_xyz=xyz, cloud_obj=obj, corridor=cor, corridor_z=cz, readout=r))
    return ViewerScene(scene=scene, title=title, cameras=cams, frames=frames, outcome=dict(outcome or {}))


def _angles(setting: str) -> tuple[float, ...]:
    return REAL_ANGLES if setting == "real" else PAPER_ANGLES


def _sample(scenario: int, seed: int, setting: str) -> SceneSpec:
    return scenes.real_setting(scenario, seed) if setting == "real" else scenes.sample(scenario, seed)


def _plan_dict(plan) -> dict:
    return {"objects": list(plan.objects), "views": list(plan.views), "target_view": plan.target_view}


class _Recording:
    """An executor that records each move's outcome and otherwise is the executor it wraps (its world and
    current poses stay visible to `episode.run_episode`)."""

    def __init__(self, executor: Callable) -> None:
        self.inner, self.outcomes = executor, []

    def __call__(self, *args, **kwargs):
        out = self.inner(*args, **kwargs)
        self.outcomes.append(out)
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def from_scenario(scenario: int, seed: int, setting: str = "paper", oracle: bool = False,
                  num_points: int = DEFAULT_NUM_POINTS, simulations: int = 32, executor: str = "kinematic",
                  max_moves: int = 12, log: Callable[[str], None] | None = None) -> ViewerScene:
    """Sample scene (scenario, seed), run a closed-loop episode (`episode.run_episode`) with the oracle or the
    shipped networks, moves carried out by geometry ("kinematic") or by CPU MuJoCo ("physical"), and keep every
    move: what the planner saw, the plan and the outcome."""
    if executor not in VIEWER_EXECUTORS:
        raise ValueError(f"unknown executor {executor!r}: expected one of {', '.join(VIEWER_EXECUTORS)}")
    scene = _sample(scenario, seed, setting)
    angles = _angles(setting)
    p = make_planner(oracle, scene, angles, simulations)
    run = _Recording(make_executor(executor, scene))
    views = []
    noise = None
    if setting == "real":
        noise = DepthNoise()
    result = episode_mod.run_episode(scene, p, executor=run, max_moves=max_moves, num_points=num_points, seed=seed,
                                     on_move=views.append, log=log, noise=noise)
    steps = [Step(index=mv.index, truth=mv.truth, present=mv.present, obj=mv.obj, view=mv.view,
                  grasped=bool(out.grasped), collided=tuple(int(c) for c in out.collided), plan=_plan_dict(mv.plan),
                  observation=mv.observation, threshold=mv.plan.threshold, pessimism=mv.plan.pessimism)
             for mv, out in zip(views, run.outcomes)]
    title = (f"scenario {scenario}, seed {seed}: {'oracle' if oracle else 'GP3'} planner, "
             f"{'success' if result.success else 'failure'} ({result.reason})")
    outcome = {"success": result.success, "reason": result.reason, "collisions": result.collisions,
               "pick_and_places": result.pick_and_places, "planner": "gp3-oracle" if oracle else "gp3"}
    return build(scene, steps, p, angles, title, outcome, num_points, seed, noise)


# ---------------------------------------------------------------------------------------------------------------
# Episode files


def replay_steps(scene: SceneSpec, moves: Sequence[Sequence[int]], grasped: Sequence[bool | None] | None = None,
                 collided: Sequence[Sequence[int]] | None = None, plans: Sequence[dict] | None = None,
                 success: bool | None = None) -> list[Step]:
    """Steps of recorded moves [(object, viewpoint), ...] on `scene` as sampled. Where `grasped` is not recorded,
    a move's object counts as taken out unless it is moved again later (the target: when the episode succeeded)."""
    n = scene.num_objects
    present = np.ones(n, bool)
    steps = []
    for m, (obj, view) in enumerate(moves):
        obj, view = int(obj), int(view)
        if not (0 <= obj < n and 0 <= view):
            raise ValueError(f"move {m + 1} ({obj}, {view}) is not an object slot and viewpoint of the scene")
        g = grasped[m] if grasped is not None and m < len(grasped) else None
        out = g if g is not None else (obj not in [int(o) for o, _ in moves[m + 1:]]
                                       and (obj != scene.target or success is not False))
        rec = plans[m] if plans is not None and m < len(plans) and isinstance(plans[m], dict) else None
        plan = None if rec is None else {k: rec.get(k) for k in ("objects", "views", "target_view")}
        steps.append(Step(index=m, truth=scene, present=present.copy(), obj=obj, view=view, grasped=g,
                          collided=tuple(collided[m]) if collided is not None and m < len(collided) else (),
                          plan=plan, threshold=None if rec is None else rec.get("threshold"),
                          pessimism=0.0 if rec is None else float(rec.get("pessimism", 0.0))))
        if out:
            present[obj] = False
    return steps


def _read_json(path: str) -> Any:
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not a JSON file: {e}") from e


def _read_records(path: str) -> list[dict]:
    records = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut off by an interrupted run
            if isinstance(r, dict) and "moves" in r:
                records.append(r)
    return records


def _eval_config(folder: str) -> dict:
    path = os.path.join(folder, "summary.json")
    if os.path.exists(path):
        try:
            return dict(_read_json(path).get("config", {}))
        except (ValueError, AttributeError):
            return {}
    return {}


def from_record(record: dict, oracle: bool | None = None, num_points: int | None = None,
                source: str = "") -> ViewerScene:
    """The ViewerScene of one `gp3 evaluate` record (a line of episodes.jsonl). oracle: the readout's source
    (None: the oracle for "gp3-oracle" episodes, the networks otherwise)."""
    try:
        scenario, seed = int(record["scenario"]), int(record["scene_seed"])
        moves = record["moves"]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{source or 'the record'} is not a gp3 evaluate episode record (missing {e})") from e
    setting = record.get("setting", "paper")
    scene = _sample(scenario, seed, setting)
    angles = _angles(setting)
    name = record.get("planner", "?")
    oracle = (name == "gp3-oracle" or not name.startswith("gp3")) if oracle is None else oracle
    mr = record.get("move_records")
    steps = replay_steps(scene, moves, [r.get("grasped") for r in mr] if mr else None,
                         [r.get("collided", []) for r in mr] if mr else None, success=record.get("success"))
    noise = None
    if setting == "real":
        noise = DepthNoise()
    title = (f"{name}, scenario {scenario}, episode {record.get('episode', '?')} (seed {seed}): "
             f"{'success' if record.get('success') else 'failure'} ({record.get('reason', '?')})")
    outcome = {k: record.get(k) for k in ("planner", "success", "reason", "collisions", "pick_and_places")}
    return build(scene, steps, make_planner(oracle, scene, angles), angles, title, outcome,
                 num_points or DEFAULT_NUM_POINTS, seed, noise)


def from_episode_json(path: str, scenario: int | None = None, seed: int | None = None, oracle: bool = False,
                      num_points: int | None = None) -> ViewerScene:
    """`gp3 demo`'s episode.json (its scene from scene.json beside it, or from `scenario` and `seed`), or one
    `gp3 evaluate` record saved as JSON."""
    d = _read_json(path)
    if not isinstance(d, dict) or "moves" not in d:
        raise ValueError(f"{path} is not an episode: it has no moves")
    if "scene_seed" in d:
        return from_record(d, None if not oracle else True, num_points, path)
    beside = os.path.join(os.path.dirname(os.path.abspath(path)), "scene.json")
    if scenario is not None and seed is not None:
        scene = _sample(scenario, seed, "paper")
    elif os.path.exists(beside):
        with open(beside) as f:
            scene = SceneSpec.from_json(f.read())
    else:
        raise ValueError(f"{path} does not name its scene: put its scene.json beside it or pass --scenario and "
                         f"--seed")
    angles = tuple(float(a) for a in scene.meta.get("angles", _angles("paper")))
    steps = replay_steps(scene, d["moves"], plans=d.get("plans"), success=d.get("success"))
    title = (f"{os.path.basename(path)}: scenario {scene.scenario}, seed {scene.seed}, "
             f"{'success' if d.get('success') else 'failure'} ({d.get('reason', '?')})")
    outcome = {k: d.get(k) for k in ("success", "reason", "collisions", "pick_and_places")}
    return build(scene, steps, make_planner(oracle, scene, angles), angles, title, outcome,
                 num_points or DEFAULT_NUM_POINTS, scene.seed)


def from_evaluate_folder(folder: str, planner: str | None = None, scenario: int | None = None,
                         episode: int | None = None, oracle: bool | None = None,
                         records_file: str = "episodes.jsonl") -> ViewerScene:
    """One episode of a `gp3 evaluate` folder: the first of its episodes.jsonl records (or `records_file`'s) that
    matches `planner`, `scenario` and `episode` (each None: any)."""
    path = os.path.join(folder, records_file)
    records = _read_records(path) if os.path.exists(path) else []
    if not records:
        raise ValueError(f"{folder} holds no episodes: no episode records in {path}")
    keep = [r for r in records if (planner is None or r.get("planner") == planner)
            and (scenario is None or r.get("scenario") == scenario)
            and (episode is None or r.get("episode") == episode)]
    if not keep:
        have = sorted({(str(r.get("planner")), r.get("scenario")) for r in records})
        raise ValueError(f"{folder} holds no episode of planner {planner or 'any'}, scenario {scenario or 'any'}, "
                         f"episode {'any' if episode is None else episode}; it holds (planner, scenario) {have}")
    cfg = _eval_config(folder)
    return from_record(keep[0], oracle, cfg.get("num_points"), path)


def estimated_scene(obs, labels, target: int) -> SceneSpec:
    """A SceneSpec standing in for the ground truth of an observation: one upright box per slot over the top-view
    extent of its points (shelf frame, metres; at least 1 cm a side), as tall as its highest point."""
    objects = []
    for k in range(labels.num_objects):
        pts = labels.points[(labels.slots == k) & labels.returned]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        size = np.maximum(hi[:2] - lo[:2], 0.01)
        objects.append(ObjectSpec(kind="box", x=float((lo[0] + hi[0]) / 2), y=float((lo[1] + hi[1]) / 2), yaw=0.0,
                                  size=(float(size[0]), float(size[1])), height=float(max(hi[2], 0.01))))
    return SceneSpec(shelf=obs.shelf, objects=tuple(objects), target=int(target), meta={"estimated": True})


def from_observation_file(path: str, target: str | int | None = None, segmentation: str = "auto",
                          num_points: int | None = None, planner: Any = None) -> ViewerScene:
    """An observation file (`gp3jax.perception.observation_file`: a robot's depth views, camera poses, masks or
    none), planned with the shipped networks (`observed_plan.plan_observation`): the cloud as the planner sees it,
    the plan's first move and the readout, drawn from the file's own cameras (`scene.file_cameras`). There is no
    ground truth, so each object is drawn as the box over its points (`estimated_scene`). target: as `gp3 plan
    --target` takes it, default the file's own. ValueError (naming the field) for a file that cannot be planned.
    planner: default `observed_plan.planner_for` the file."""
    obs = observation_file.load(path)
    if target is None:
        if obs.target is None:
            raise ValueError(f"{path} names no target: pass --target pixel:VIEW,ROW,COL, point:X,Y,Z or an index")
        target = int(obs.target)
    labels = observed_plan.label(obs, segmentation)
    n = num_points or DEFAULT_NUM_POINTS
    p = planner or observed_plan.planner_for(obs, labels.num_objects)
    result = observed_plan.plan_observation(obs, target, planner=p, labels=labels, num_points=n)
    scene = estimated_scene(obs, labels, result.target)
    plan = result.plan
    obj, view = (plan.objects[0], plan.views[0]) if plan.found and plan.objects else (
        result.target, max(int(plan.target_view), 0))
    step = Step(index=0, truth=scene, present=np.ones(scene.num_objects, bool), obj=int(obj), view=int(view),
                plan=_plan_dict(plan), observation=obs.to_observation(labels.slots), threshold=plan.threshold,
                pessimism=plan.pessimism)
    title = (f"{os.path.basename(path)}: GP3 planner on {labels.source} "
             f"({labels.num_objects} objects), {'plan found' if plan.found else 'no plan'}")
    return build(scene, [step], p, [float(a) for a in obs.angles], title, {"planner": "gp3", "found": plan.found},
                 n, cams=file_cameras(obs))


def load(path: str, scenario: int | None = None, seed: int | None = None, oracle: bool | None = None,
         planner: str | None = None, episode: int | None = None, num_points: int | None = None,
         target: str | int | None = None, segmentation: str = "auto") -> ViewerScene:
    """A ViewerScene from an episode.json, an episodes.jsonl, a `gp3 evaluate` or `gp3 demo` folder, or an
    observation .npz. ValueError with one message for anything else."""
    if os.path.isdir(path):
        if os.path.exists(os.path.join(path, "episodes.jsonl")):
            return from_evaluate_folder(path, planner, scenario, episode, oracle)
        if os.path.exists(os.path.join(path, "episode.json")):
            return from_episode_json(os.path.join(path, "episode.json"), None, None, bool(oracle), num_points)
        raise ValueError(f"{path} holds no episodes: it has neither episodes.jsonl (gp3 evaluate) nor episode.json "
                         f"(gp3 demo)")
    if not os.path.exists(path):
        raise ValueError(f"no such file or folder: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npz":
        return from_observation_file(path, target, segmentation, num_points)
    if ext == ".jsonl":
        return from_evaluate_folder(os.path.dirname(os.path.abspath(path)), planner, scenario, episode, oracle,
                                    os.path.basename(path))
    if ext == ".json":
        return from_episode_json(path, scenario, seed, bool(oracle), num_points)
    raise ValueError(f"{path}: unknown file type {ext or '(none)'}: gp3 view reads an episode.json, an "
                     f"episodes.jsonl or a gp3 evaluate folder")
