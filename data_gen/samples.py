"""What one scene contributes to the training data: ψ samples from approach rollouts (paper IV-B) and φ
transitions from a random-policy episode (paper IV-C, eq. (3)).

A scene is drawn from its index and the run's seed alone (`scene_for_index`), so any shard can be regenerated
identically. Clouds are `pointcloud.cloud_from_observation` of a ray-cast observation; objects that were taken
out of the shelf are simply not built (`subscene`), and object slots always refer to the original scene.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from data_gen.neighbourhood import Neighbourhood
from data_gen.rollout import CpuRollouts, NeighbourhoodRollouts, RolloutResult
from gp3jax.execution import gripper_2f85
from gp3jax.world import oracle, scenes
from gp3jax.perception import pointcloud, sensing
from gp3jax.execution.grasp_world import ROBOTIQ_GRASP, check_hand
from gp3jax.types import SceneSpec

TRAIN_SCENARIOS = (1, 2)
"""Scenario 3's large objects must stay unseen in training."""
NUM_OBJECTS = (6, 12)
"""Inclusive range of object counts of generated scenes."""
PENALTY = 0.1
"""The reward -p of eq. (3) for a failed or useless relocation."""
MAX_EPISODE_STEPS = 8


@dataclass(frozen=True)
class SceneConfig:
    """What every scene of a run is built with (part of the manifest: a resumed run must use the same)."""

    num_points: int = pointcloud.DEFAULT_NUM_POINTS
    num_slots: int = pointcloud.DEFAULT_NUM_SLOTS
    pairs_per_scene: int = 0  # 0: every (j, k) pair of the scene
    min_objects: int = NUM_OBJECTS[0]
    max_objects: int = NUM_OBJECTS[1]
    penalty: float = PENALTY
    gripper: str = "box"  # the rollouts' gripper (`grasp_world.HANDS`); scenes are sampled retrievable by it

    def __post_init__(self) -> None:
        if self.num_points <= 0 or self.pairs_per_scene < 0:
            raise ValueError(f"num_points must be positive and pairs_per_scene >= 0, got {self}")
        if not 2 <= self.min_objects <= self.max_objects <= self.num_slots:
            raise ValueError(f"need 2 <= min_objects <= max_objects <= num_slots, got {self}")
        check_hand(self.gripper)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        if d["gripper"] == "box":  # runs made before the 2F-85 option name no gripper: the box gripper
            del d["gripper"]
        else:
            d["grasp"] = ROBOTIQ_GRASP
        return d

    @staticmethod
    def from_dict(d: dict) -> "SceneConfig":
        """The config of a manifest's "config" (`to_dict`). ValueError for 2F-85 data labelled under another
        grasp rule than this version's (`grasp_world.ROBOTIQ_GRASP`)."""
        d = dict(d)
        grasp = d.pop("grasp", None)
        cfg = SceneConfig(**d)
        if cfg.gripper == "robotiq" and grasp != ROBOTIQ_GRASP:
            raise ValueError(f"these 2F-85 labels were made under grasp rule {grasp!r}, not {ROBOTIQ_GRASP!r}: "
                             "regenerate them")
        return cfg


@dataclass
class SceneCloud:
    """A merged cloud as stored: xyz [M, 3] float16 (m, front-view frame), obj [M] int8 (-1 background),
    valid [M] bool."""

    xyz: np.ndarray
    obj: np.ndarray
    valid: np.ndarray


def scene_seed(seed: int, index: int) -> int:
    """Seed of everything random about scene `index` besides its layout (cloud sampling, pair choice)."""
    return int(np.random.default_rng([int(seed), int(index), 3]).integers(2**31))


def scene_for_index(seed: int, index: int, cfg: SceneConfig) -> SceneSpec:
    """The index-th scene of a run: a random training scenario and object count, reproducible from (seed, index).
    Layouts the sampler cannot make are skipped deterministically."""
    rng = np.random.default_rng([int(seed), int(index), 7])
    for _ in range(20):
        scenario = int(rng.choice(TRAIN_SCENARIOS))
        n = int(rng.integers(cfg.min_objects, cfg.max_objects + 1))
        try:
            return scenes.sample(scenario, int(rng.integers(2**31)), num_objects=n,
                                 gripper=gripper_2f85.gripper_spec(cfg.gripper))
        except ValueError:
            continue
    raise ValueError(f"could not sample scene {index} of seed {seed} in 20 tries")


def subscene(scene: SceneSpec, present: np.ndarray) -> tuple[SceneSpec, np.ndarray]:
    """The scene with only the `present` [N] objects, and slots [N'] mapping its object indices to the original."""
    slots = np.flatnonzero(present).astype(np.int32)
    if scene.target not in slots:
        raise ValueError("the target must stay in the scene")
    sub = dataclasses.replace(scene, objects=tuple(scene.objects[i] for i in slots),
                              target=int(np.flatnonzero(slots == scene.target)[0]))
    return sub, slots


def observe_cloud(scene: SceneSpec, present: np.ndarray, cfg: SceneConfig, seed: int) -> SceneCloud:
    """Ray-cast the present objects from the paper's viewpoints and merge the views into a stored cloud."""
    sub, slots = subscene(scene, present)
    obs = sensing.observe(sub)
    obs = dataclasses.replace(obs, ids=np.where(obs.ids >= 0, slots[np.clip(obs.ids, 0, None)], -1).astype(np.int32))
    cloud = pointcloud.cloud_from_observation(obs, scene.shelf, cfg.num_points, cfg.num_slots, seed)
    return SceneCloud(xyz=np.asarray(cloud.xyz, np.float16), obj=np.asarray(cloud.obj, np.int8),
                      valid=np.asarray(cloud.valid, bool))


def choose_pairs(scene: SceneSpec, num_views: int, count: int, rng: np.random.Generator) -> list[tuple[int, int]]:
    """(j, k) pairs to roll out: all of them when count is 0 or at least their number, else a random subset."""
    pairs = [(j, k) for j in range(scene.num_objects) for k in range(num_views)]
    if count == 0 or count >= len(pairs):
        return pairs
    return [pairs[i] for i in sorted(rng.choice(len(pairs), size=count, replace=False))]


def padded(values: np.ndarray, slots: np.ndarray, num_slots: int, fill: float | int, dtype) -> np.ndarray:
    """Scatter per-object values [N'] of a sub-scene into [num_slots] original slots."""
    out = np.full(num_slots, fill, dtype)
    out[slots] = values
    return out


def prehensile_records(scene: SceneSpec, results: Sequence[RolloutResult], num_slots: int,
                       angles: Sequence[float] = sensing.PAPER_VIEWPOINTS.angles,
                       gripper: str = "box") -> dict[str, np.ndarray]:
    """ψ sample arrays of one scene's rollouts (B = len(results)) from viewpoints at `angles`: target [B] int8,
    viewpoint [B] int8, labels [B, S] int8 (-1 absent slots), oracle [B, S] int8 (the geometric oracle's answer to
    the same approach, laid out as labels), displacement [B, S] float16 (m), tilt [B, S] float16 (rad),
    held [B] bool, hit_shelf [B] bool. gripper: the rollouts' gripper, whose footprint the oracle answers for."""
    slots = np.arange(scene.num_objects)
    table = oracle.pair_table(scene, angles, gripper_2f85.gripper_spec(gripper))
    return {
        "oracle": np.stack([padded(table[r.target, :, r.viewpoint], slots, num_slots, -1, np.int8)
                            for r in results]),
        "target": np.array([r.target for r in results], np.int8),
        "viewpoint": np.array([r.viewpoint for r in results], np.int8),
        "labels": np.stack([padded(r.labels, slots, num_slots, -1, np.int8) for r in results]),
        "displacement": np.stack([padded(r.displacement, slots, num_slots, 0, np.float16) for r in results]),
        "tilt": np.stack([padded(r.tilt, slots, num_slots, 0, np.float16) for r in results]),
        "held": np.array([r.held for r in results], bool),
        "hit_shelf": np.array([r.hit_shelf for r in results], bool),
    }


def oracle_labels(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """The geometric oracle's answers [B, S] int8 to the ψ samples of one shard, laid out as its `labels`
    (1 prehensile, 0 not, -1 absent slot): the shard's `oracle` field where it has one. For older shards, each
    cloud's scene is rebuilt from its scenario, scene seed and object count, as `scene_for_index` drew it (about
    0.4 s a scene), and the approaches are from the paper's viewpoints, as the rollouts were."""
    if "oracle" in arrays:
        return arrays["oracle"]
    angles = sensing.PAPER_VIEWPOINTS.angles
    tables = [oracle.pair_table(scenes.sample(int(sc), int(seed), num_objects=int(n)), angles)
              for sc, seed, n in zip(arrays["cloud_scenario"], arrays["cloud_scene_seed"],
                                     arrays["cloud_num_objects"])]
    num_slots = arrays["labels"].shape[1]
    return np.stack([padded(tables[c][j, :, k], np.arange(tables[c].shape[1]), num_slots, -1, np.int8)
                     for c, j, k in zip(arrays["cloud"].astype(int), arrays["target"].astype(int),
                                        arrays["viewpoint"].astype(int))])


def prehensile_scene(scene: SceneSpec, cfg: SceneConfig, seed: int,
                     rollouts: Sequence[RolloutResult] | None = None,
                     neighbourhood: Neighbourhood | None = None) -> tuple[SceneCloud, dict[str, np.ndarray]]:
    """The cloud of a scene and its ψ samples (CPU rollouts unless `rollouts` are given, e.g. from MJX; each
    approach in its neighbourhood world, `rollout.NeighbourhoodRollouts`, with a `neighbourhood`)."""
    rng = np.random.default_rng([int(seed), 11])
    cloud = observe_cloud(scene, np.ones(scene.num_objects, bool), cfg, seed)
    if rollouts is None:
        angles = sensing.PAPER_VIEWPOINTS.angles
        pairs = choose_pairs(scene, len(angles), cfg.pairs_per_scene, rng)
        sim = (CpuRollouts(scene, angles, hand=cfg.gripper) if neighbourhood is None
               else NeighbourhoodRollouts(scene, neighbourhood, angles, hand=cfg.gripper))
        rollouts = sim.run_all(pairs)
    return cloud, prehensile_records(scene, rollouts, cfg.num_slots, gripper=cfg.gripper)


def clean(result: RolloutResult) -> bool:
    """Object j came out held and nothing else was disturbed."""
    return bool(result.labels.min() == 1)


def attempt_order(scene: SceneSpec, present: np.ndarray, j: int, angles: Sequence[float],
                  gripper: str = "box") -> list[int]:
    """Viewpoints to try object j from, best first: oracle-free ones (for `gripper`'s footprint), then by the
    number of clear pairs."""
    table = oracle.pair_table(scene, angles, gripper_2f85.gripper_spec(gripper))
    others = present & (np.arange(scene.num_objects) != j)
    clear = table[j][others].sum(0) + 100 * table[j, j]
    return [int(k) for k in np.argsort(-clear, kind="stable")]


def try_object(scene: SceneSpec, present: np.ndarray, j: int, angles: Sequence[float],
               max_views: int, gripper: str = "box") -> RolloutResult:
    """Roll out object j of a node (the present objects) from its most promising viewpoints until one is clean;
    the result (of the last one tried) has slots of the sub-scene."""
    sub, slots = subscene(scene, present)
    local = int(np.flatnonzero(slots == j)[0])
    sim = CpuRollouts(sub, angles, hand=gripper)
    result = None
    for k in attempt_order(scene, present, j, angles, gripper)[:max_views]:
        result = sim.run(local, k)
        if clean(result):
            break
    assert result is not None
    return result


def priority_episode(scene: SceneSpec, cfg: SceneConfig, seed: int) -> tuple[list[SceneCloud], dict[str, np.ndarray]]:
    """One random-policy episode (paper IV-C) on a scene, as transitions of eq. (3).

    From node X (the objects still on the shelf) a random non-target object i is attempted from its best
    viewpoint; if it comes out cleanly it is taken away and X_{i} is observed again. reward = 1 when i came out
    cleanly and the target t is then prehensile (a clean rollout of t from some viewpoint), -p otherwise;
    done = 1 when i failed. The episode ends at done, at a prehensile target or after MAX_EPISODE_STEPS.

    Returns the node clouds and transition arrays (T transitions): cloud [T] and next_cloud [T] (indices into
    the clouds), removed [T, S] and next_removed [T, S] bool (slots absent from the node; absent slots of the
    scene included), target [T], chosen [T] int8, reward [T] float32, done [T] bool, viewpoint [T] int8."""
    rng = np.random.default_rng([int(seed), 13])
    angles = sensing.PAPER_VIEWPOINTS.angles
    n, s = scene.num_objects, cfg.num_slots
    t = scene.target
    present = np.ones(n, bool)
    clouds = [observe_cloud(scene, present, cfg, seed)]
    rows: list[dict] = []
    for step in range(MAX_EPISODE_STEPS):
        candidates = np.flatnonzero(present & (np.arange(n) != t))
        if len(candidates) == 0:
            break
        i = int(rng.choice(candidates))
        res = try_object(scene, present, i, angles, max_views=1, gripper=cfg.gripper)
        removed = ~padded(present, np.arange(n), s, False, bool)
        ok = clean(res)
        nxt_present = present.copy()
        if ok:
            nxt_present[i] = False
            clouds.append(observe_cloud(scene, nxt_present, cfg, seed + 1000 * (step + 1)))
            target_free = clean(try_object(scene, nxt_present, t, angles, max_views=len(angles),
                                           gripper=cfg.gripper))
        else:
            target_free = False
        rows.append(dict(cloud=len(clouds) - 2 if ok else len(clouds) - 1, next_cloud=len(clouds) - 1,
                         removed=removed, next_removed=~padded(nxt_present, np.arange(n), s, False, bool),
                         target=t, chosen=i, reward=1.0 if ok and target_free else -cfg.penalty, done=not ok,
                         viewpoint=res.viewpoint))
        present = nxt_present
        if not ok or target_free:
            break
    arrays = {
        "cloud": np.array([r["cloud"] for r in rows], np.int32),
        "next_cloud": np.array([r["next_cloud"] for r in rows], np.int32),
        "removed": np.array([r["removed"] for r in rows], bool).reshape(-1, s),
        "next_removed": np.array([r["next_removed"] for r in rows], bool).reshape(-1, s),
        "target": np.array([r["target"] for r in rows], np.int8),
        "chosen": np.array([r["chosen"] for r in rows], np.int8),
        "reward": np.array([r["reward"] for r in rows], np.float32),
        "done": np.array([r["done"] for r in rows], bool),
        "viewpoint": np.array([r["viewpoint"] for r in rows], np.int8),
    }
    return clouds, arrays
