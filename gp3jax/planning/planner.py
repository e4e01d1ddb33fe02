"""The planner API: GP3 search on ψ/φ networks or on the geometric oracle, for one scene or a batch.

    planner = Planner.with_oracle()                     # perfect ψ, heuristic φ, from ground truth
    plan = planner.plan(cloud, target, scene=spec)      # -> PlanResult
    plans = planner.plan_batch(clouds, targets, scenes=specs)

Objects are identified by their slot (the index in `SceneSpec.objects`, which is also `Cloud.obj`). The stages it
sequences: `gp3jax.planning.config` (settings), `gp3jax.planning.scoring` (ψ/φ and the evaluators),
`gp3jax.planning.search` (the tree search), `gp3jax.runtime.devices` (sharding); the closed loop is
`gp3jax.evaluation.episode`.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.nets.io import load_params
from gp3jax.nets.pointnet2 import NetConfig
from gp3jax.perception import pointcloud, sensing
from gp3jax.planning import pruning
from gp3jax.planning.config import WEIGHTS_DIR, PlannerConfig, SearchConfig
from gp3jax.planning.scoring import psi_readings
from gp3jax.planning.scoring.inputs import CloudData, OracleData, TabledData
from gp3jax.planning.scoring.evaluators import (ORACLE_EVALUATOR, network_evaluator, psi_table, tabled_evaluator,
                                                veto_table, vetoed_evaluator)
from gp3jax.planning.search.base import Evaluator, Plan, SearchInput
from gp3jax.planning.search.search import search, search_batch
from gp3jax.runtime.devices import local_devices, shard_scenes
from gp3jax.types import Cloud, SceneSpec, ShelfSpec
from gp3jax.world import oracle
from gp3jax.world.geometry import PAPER_ANGLES, ROBOTIQ_2F85, GripperSpec


@dataclass(frozen=True)
class PlanResult:
    """A plan in plain Python. objects: relocation order (slots); views: the viewpoint index of each relocation;
    target_view: viewpoint to grasp the target from at the end; found: False when the search found no valid
    sequence (the scene is reported unsolved); value: F(root); stats: search statistics."""

    objects: list[int]
    views: list[int]
    target_view: int
    found: bool
    value: float
    stats: dict[str, int]
    threshold: float = 0.5
    pessimism: float = 0.0

    @property
    def length(self) -> int:
        return len(self.objects)

    def to_dict(self, angles: Sequence[float] | None = None) -> dict[str, Any]:
        d = {"objects": self.objects, "views": self.views, "target_view": self.target_view, "found": self.found,
             "value": round(self.value, 4), "stats": self.stats, "threshold": self.threshold,
             "pessimism": self.pessimism}
        if angles is not None:
            d["view_angles"] = [float(angles[v]) for v in self.views]
            d["target_angle"] = float(angles[self.target_view]) if self.target_view >= 0 else None
        return d


def _to_results(plan: Plan, ev: Evaluator, threshold: float, pessimism: float = 0.0
                ) -> list[PlanResult]:
    """Plain-Python plans; `states` counts ψ/φ network states: ψ once at the root (reused) or at every
    evaluated node, and the φ states the search scored (`search.base.Plan.num_priority_states`)."""
    p = jax.tree.map(np.asarray, plan)
    out = []
    for b in range(p.found.shape[0]):
        n = int(p.length[b])
        evals = int(p.num_evaluations[b])
        out.append(PlanResult(
            objects=[int(x) for x in p.objects[b, :n]], views=[int(x) for x in p.views[b, :n]],
            target_view=int(p.target_view[b]), found=bool(p.found[b]), value=float(p.value[b]),
            stats={"nodes": int(p.num_nodes[b]), "evaluations": evals,
                   "priority_states": int(p.num_priority_states[b]),
                   "states": ev.prehensile.states * (1 if ev.prehensile.reuse else evals)
                   + int(p.num_priority_states[b])},
            threshold=threshold, pessimism=pessimism,
        ))
    return out


def _traced_threshold(cfg: SearchConfig) -> SearchConfig:
    """The config a planner compiles its search for: the planner passes the ψ threshold in each SearchInput, so
    configs that differ only in threshold share one compiled search."""
    return dataclasses.replace(cfg, threshold=SearchConfig.threshold)


@functools.lru_cache(maxsize=32)
def _sharded_search(evaluator: Evaluator, cfg: SearchConfig, devices: tuple) -> Callable:
    """The batched search split over `devices` (`devices.shard_scenes`: each device plans its own slice of the
    scene batch, the parameters replicated). Cached per (evaluator, config, devices). The batch must divide
    evenly."""
    return shard_scenes(functools.partial(search_batch, evaluator, cfg), devices)


@functools.lru_cache(maxsize=32)
def _compiled_search(evaluator: Evaluator, cfg: SearchConfig) -> tuple[Callable, Callable]:
    """The jit-compiled batched and single-scene searches per (evaluator, config), shared by every Planner.

    A single scene runs unvmapped: under vmap every `lax.cond` evaluates both branches, so a batch of one would
    pay for expansions and rollouts that a finished search skips."""
    single = jax.jit(lambda params, inp, key: jax.tree.map(
        lambda x: x[None], search(evaluator, cfg, params, inp, key)[0]))
    return jax.jit(functools.partial(search_batch, evaluator, cfg)), single


Network = tuple[Any, NetConfig]
"""Trained network weights: (params pytree, NetConfig), as `nets.io.load_params` returns them."""


def _pad_pairs(table: np.ndarray, slots: int, dtype: Any) -> np.ndarray:
    """A pair table [N, N, K] (`oracle.pair_table`'s layout) as [slots, slots, K] of `dtype`, the slots past N
    filled with 1 (free, allowed)."""
    full = np.ones((slots, slots, table.shape[2]), dtype)
    full[: table.shape[0], : table.shape[1]] = table
    return full


LARGEST_BUCKET = 1024
"""Batch buckets (`batch_bucket`) are powers of two up to this many scenes a device, multiples of it beyond."""


def batch_bucket(size: int, devices: int = 1) -> int:
    """The batch a `plan_batch` of `size` scenes runs as, over `devices` devices: each device's share rounded up to
    a power of two (1, 2, 4, ..., `LARGEST_BUCKET`), beyond that to a multiple of `LARGEST_BUCKET`, times `devices`.

    A compiled search serves one batch shape, so every size of a bucket reuses one program: a caller with 17 or 30
    scenes runs the program of 32, and the fallback ladder's shrinking subsets land on a few programs too. Powers of
    two leave the sizes people choose (16, 64, 256, 1024) unpadded, make one program per doubling (11 up to 1024)
    and keep a padded call's work under twice its scenes' (28 % of a bucket is padding on average over sizes spread
    evenly on a log scale). Coarser buckets (1, 8, 64, 512, ...) would compile fewer programs, once per process (the
    compile cache keeps them for the next), but could cost up to 8 times the work on every call."""
    if size < 1 or devices < 1:
        raise ValueError(f"a batch needs at least one scene and one device, got {size} and {devices}")
    share = -(-size // devices)
    if share > LARGEST_BUCKET:
        return devices * LARGEST_BUCKET * -(-share // LARGEST_BUCKET)
    return devices * (1 << (share - 1).bit_length())


def _padded(inputs: list[SearchInput], size: int) -> list[SearchInput]:
    """`inputs` with copies of its last scene appended up to `size`: a copy of a real scene plans as that scene
    does, so a padded batch runs no longer than the real one, and the copies' plans are dropped."""
    return inputs + [inputs[-1]] * (size - len(inputs))


def load_weights(folder: str | None = None) -> tuple[Network, Network]:
    """ψ and φ from `folder`/prehensile.npz and `folder`/priority.npz (default WEIGHTS_DIR).

    Raises FileNotFoundError naming what is missing, ValueError (from `nets.io`) for a file that is corrupt or of
    another config or format version."""
    folder = folder or WEIGHTS_DIR
    paths = [os.path.join(folder, f"{net}.npz") for net in ("prehensile", "priority")]
    missing = [p for p in paths if not os.path.exists(p)]
    if missing:
        raise FileNotFoundError(f"no trained weights at {', '.join(missing)}: train them with `gp3 train` "
                                "(or plan with the geometric oracle, Planner.with_oracle())")
    return load_params(paths[0], "prehensile"), load_params(paths[1], "priority")


class Planner:
    """GP3 planning on ψ and φ networks, or on the geometric oracle (`Planner.with_oracle()`).

    prehensile / priority: (params, NetConfig) of ψ and φ. viewpoints: where the camera observes and the gripper
    approaches from; shelf: the shelf the viewpoints are placed about."""

    def __init__(self, prehensile: Network | Sequence[Network], priority: Network,
                 config: PlannerConfig = PlannerConfig(), viewpoints: sensing.Viewpoints = sensing.PAPER_VIEWPOINTS,
                 shelf: ShelfSpec = ShelfSpec()) -> None:
        if prehensile is None or priority is None:
            raise ValueError("a GP3 planner needs both ψ and φ weights; Planner.with_oracle() needs neither")
        members = psi_readings.members(prehensile)
        (psi, psi_cfg), (phi, phi_cfg) = members[0], priority
        ev = network_evaluator(psi_cfg, phi_cfg, config.num_slots, len(viewpoints.angles),
                               context=config.prehensile_context, reuse=config.reuse_prehensile, chunk=config.chunk,
                               prune=config.psi_prune, split=config.piece_config)
        if config.psi_veto is not None and not ev.prehensile.reuse:  # else `psi_tables` vetoes the root table
            ev = vetoed_evaluator(ev, float(config.psi_veto), config.num_slots, config.psi_veto_points)
        pos, quat = viewpoints.poses(shelf)
        poses = jnp.asarray(np.concatenate([pos, quat], -1), jnp.float32)
        vq = pointcloud.viewpoint_transforms(poses, viewpoints.front_index)
        self._setup(ev, {"psi": psi, "phi": phi}, config, viewpoints.angles, needs_scene=False)
        psi_readings.check(config, len(members), self._tabled, viewpoints)
        self.psi_members = [m[0] for m in members]
        self._vq = vq
        self._front, self._views = (jnp.asarray(x) for x in pruning.front_pose_and_views(viewpoints, shelf))

    def _setup(self, evaluator: Evaluator, params: Any, config: PlannerConfig, angles: Sequence[float],
               needs_scene: bool, gripper: GripperSpec = ROBOTIQ_2F85) -> None:
        self.evaluator = evaluator
        self.gripper = gripper  # the oracle's footprint (network planners learned theirs)
        self.params = params
        self.config = config
        self.angles = tuple(float(a) for a in angles)
        self.needs_scene = needs_scene
        self.psi_members = [params["psi"]] if params is not None else []
        # Root ψ scores that the search reuses are computed once per scene, before the search: a fallback ladder
        # then re-runs only the search.
        self._tabled = evaluator is not ORACLE_EVALUATOR and evaluator.prehensile.reuse
        self._search_evaluator = tabled_evaluator(evaluator) if self._tabled else evaluator
        self._search = _compiled_search(self._search_evaluator, _traced_threshold(config.search))

    @classmethod
    def pretrained(cls, config: PlannerConfig = PlannerConfig(), weights: str | None = None,
                   viewpoints: sensing.Viewpoints = sensing.PAPER_VIEWPOINTS, shelf: ShelfSpec = ShelfSpec(),
                   compute_dtype: str = "float32", extra_psi: Sequence[str] = ()) -> "Planner":
        """GP3 on the ψ/φ weights in `weights` (default: the package's `gp3jax/weights/`), their grouped layers
        run in `compute_dtype` (NetConfig.compute_dtype: "bfloat16" halves their activation memory on a GPU).

        extra_psi: more ψ weight files of the same config, an experimental ensemble (`scoring.psi_readings`)
        whose members' scores combine as the samplings' do (`aggregate_samples`, over members x samplings)."""
        psi, phi = load_weights(weights)
        extra = psi_readings.load_members(extra_psi)
        run = lambda net: (net[0], dataclasses.replace(net[1], compute_dtype=compute_dtype))
        members = [run(psi)] + [run(m) for m in extra]
        return cls(members, run(phi), config, viewpoints, shelf)

    @classmethod
    def with_oracle(cls, config: PlannerConfig = PlannerConfig(), angles: Sequence[float] = PAPER_ANGLES,
                    gripper: GripperSpec = ROBOTIQ_2F85) -> "Planner":
        """The same search on exact geometric answers (a perfect ψ) for `gripper`'s footprint (default the
        thin-finger one; `gripper_2f85.planning_spec()` for robosuite's 2F-85) and `oracle_priority` (a φ
        stand-in)."""
        planner = cls.__new__(cls)
        # Oracle answers are 0 or 1: a lower threshold cannot change a plan, so a fallback would only repeat it.
        config = dataclasses.replace(config, fallback_thresholds=())
        planner._setup(ORACLE_EVALUATOR, None, config, angles, needs_scene=True, gripper=gripper)
        return planner

    # -- input checks -------------------------------------------------------------------------------------------

    def _check(self, cloud: Cloud | None, target: int, scene: SceneSpec | None, removed: np.ndarray | None
               ) -> tuple[np.ndarray, np.ndarray]:
        s = self.config.num_slots
        if target is None:
            raise ValueError("a target object slot is needed")
        if self.needs_scene and scene is None:
            raise ValueError("the oracle planner needs the scene's ground truth: pass scene=SceneSpec")
        n = scene.num_objects if scene is not None else s
        if scene is not None and n > s:
            raise ValueError(f"the scene has {n} objects but the planner has {s} object slots "
                             f"(PlannerConfig(num_slots=...))")
        if not 0 <= int(target) < n:
            raise ValueError(f"target {target} is not an object slot (0..{n - 1})")
        rem = np.zeros(s, bool)
        if removed is not None:
            removed = np.asarray(removed, bool)
            if removed.shape[0] > s:
                raise ValueError(f"removed mask has {removed.shape[0]} slots, more than the planner's {s}")
            rem[: removed.shape[0]] = removed
        if rem[int(target)]:
            raise ValueError(f"the target {target} is marked as removed")
        if scene is not None:
            valid = np.arange(s) < n
        else:
            if cloud is None:
                raise ValueError("a network planner needs the merged cloud")
            if np.ndim(cloud.obj) not in (1, 2):
                raise ValueError(f"a cloud holds [M] points or [samples, M]; got obj of shape "
                                 f"{np.shape(cloud.obj)}")
            first = pointcloud.first_sampling(cloud)
            obj = np.asarray(first.obj)[np.asarray(first.valid)]
            if obj.size == 0:
                raise ValueError("the cloud is empty: no valid points")
            if obj.max(initial=-1) >= s:
                raise ValueError(f"the cloud has object slot {int(obj.max())} but the planner has {s} slots")
            counts = np.bincount(obj[obj >= 0], minlength=s)[:s]
            if counts[int(target)] == 0:
                raise ValueError(f"the target {target} has no points in the cloud")
            valid = counts >= self.config.min_points
        valid = (valid & ~rem) | (np.arange(s) == int(target))
        return valid, rem

    def _data(self, cloud: Cloud | None, scene: SceneSpec | None) -> OracleData | CloudData:
        s = self.config.num_slots
        if self.evaluator is ORACLE_EVALUATOR:
            return OracleData(table=jnp.asarray(_pad_pairs(oracle.pair_table(scene, self.angles, self.gripper), s,
                                                           np.float32)))
        # Always [samples, M, ...], so that a batch of clouds stacks and one compiled search serves any scene.
        lead = (lambda x: x) if np.ndim(cloud.obj) == 2 else (lambda x: x[None])
        return CloudData(cloud=Cloud(xyz=lead(jnp.asarray(cloud.xyz, jnp.float32)),
                                     obj=lead(jnp.asarray(cloud.obj, jnp.int32)),
                                     valid=lead(jnp.asarray(cloud.valid, bool))),
                         vq=self._vq, front=self._front, views=self._views, pessimism=jnp.float32(0.0))

    # -- planning -----------------------------------------------------------------------------------------------

    takes_allowed = True
    """`plan` takes `allowed`, a robot's own limits on the moves (`episode.run_episode` passes an executor's)."""

    def plan(self, cloud: Cloud | None, target: int, scene: SceneSpec | None = None,
             removed: np.ndarray | None = None, seed: int = 0, allowed: np.ndarray | None = None) -> PlanResult:
        """Plan one scene. cloud: merged Cloud (may be None for the oracle); target: slot; removed: [N] bool
        slots already relocated; allowed: [N, N, K] bool, what the robot allows beside ψ (`plan_batch`)."""
        return self.plan_batch([cloud], [target], None if scene is None else [scene],
                               None if removed is None else [removed], seed=seed,
                               allowed=None if allowed is None else [allowed])[0]

    def plan_batch(self, clouds: Sequence[Cloud | None], targets: Sequence[int],
                   scenes: Sequence[SceneSpec] | None = None, removed: Sequence[np.ndarray] | None = None,
                   seed: int = 0, devices: str | int | Sequence[Any] | None = None,
                   allowed: Sequence[np.ndarray | None] | None = None) -> list[PlanResult]:
        """Plan many scenes in one jit-compiled, vmapped search. Same inputs and seed -> same plans.

        The batch runs padded to its bucket (`batch_bucket`) with copies of its last scene, and each fallback search
        its scenes' bucket, so that every batch size of a bucket, and every scene's plan, is that of one compiled
        program: a scene plans as it does alone.

        devices: "all", a count or a list of local devices to shard the scene batch over (`local_devices`);
        the plans are the same as on one device.
        allowed: per scene None or [N, N, K] bool in the layout of ψ's pair table (`oracle.pair_table`): False at
        [j, i, k] forbids moving object j from viewpoint k while object i is on the shelf, and at [j, j, k] the
        move altogether, e.g. where the robot's arm would touch i or a shelf board (`ArmExecutor.allowed_moves`).
        Those pair scores are 0 at every node of the search."""
        b = len(targets)
        if b == 0:
            raise ValueError("plan_batch needs at least one scene")
        if len(clouds) != b or (scenes is not None and len(scenes) != b):
            raise ValueError("clouds, targets and scenes must have the same length")
        if allowed is not None and len(allowed) != b:
            raise ValueError("allowed must hold one table (or None) per scene")
        inputs = [self.search_input(clouds[k], targets[k], None if scenes is None else scenes[k],
                                    None if removed is None else removed[k]) for k in range(b)]
        masks = None if allowed is None or all(a is None for a in allowed) else jnp.asarray(
            np.stack([self._allowed_table(a) for a in _padded(list(allowed), batch_bucket(b))]))  # as psi_tables
        oracle_data = isinstance(inputs[0].data, OracleData)
        if masks is not None and oracle_data:  # the oracle: its pair table at every node
            inputs = [dataclasses.replace(x, data=OracleData(table=jnp.where(masks[k], x.data.table, 0.0)))
                      for k, x in enumerate(inputs)]
        samples = {int(x.data.cloud.obj.shape[0]) for x in inputs if isinstance(x.data, CloudData)}
        if len(samples) > 1:
            raise ValueError(f"the clouds of one batch must hold the same number of samplings, got {sorted(samples)}")
        readings = samples.pop() if samples else 1
        if masks is not None and not oracle_data and not self._tabled:
            raise ValueError("allowed needs ψ scored once at the root (PlannerConfig.reuse_prehensile=True)")
        if self._tabled:
            tables = self.psi_tables(_padded(inputs, batch_bucket(b)))  # the scenes past b are dropped below
            if masks is not None:
                tables = jnp.where(masks[:, None], tables, 0.0)
            readings = tables.shape[1]  # samplings x ψ members x (plain, mirrored)
            inputs = [dataclasses.replace(x, data=TabledData(scene=x.data, psi=tables[k]))
                      for k, x in enumerate(inputs)]
        keys = jax.random.split(jax.random.key(seed), b)
        shard_over = local_devices(devices)
        ladder = self.config.ladder(readings)
        results = self._search_all(*ladder[0], inputs, keys, shard_over)
        for threshold, pessimism in ladder[1:]:
            again = [k for k, r in enumerate(results) if not r.found]
            if not again:
                break
            for k, r in zip(again, self._search_all(threshold, pessimism, [inputs[k] for k in again],
                                                    keys[np.array(again)], shard_over)):
                results[k] = r
        return results

    def _allowed_table(self, allowed: np.ndarray | None) -> np.ndarray:
        """[S, S, K] bool of an `allowed` table [N, N, K] (None: all allowed), padded with True."""
        s, k = self.config.num_slots, len(self.angles)
        if allowed is None:
            return np.ones((s, s, k), bool)
        a = np.asarray(allowed)
        if a.ndim != 3 or a.shape[0] != a.shape[1] or a.shape[2] != k or a.shape[0] > s:
            raise ValueError(f"allowed must be [N, N, {k}] with N at most the planner's {s} slots, got shape "
                             f"{a.shape}")
        if a.dtype != bool:
            raise ValueError(f"allowed must be a bool table, got {a.dtype}")
        return _pad_pairs(a, s, bool)

    def search_input(self, cloud: Cloud | None, target: int, scene: SceneSpec | None = None,
                     removed: np.ndarray | None = None) -> SearchInput:
        """One scene's checked search input, as `plan_batch` builds it (ValueError for bad input)."""
        valid, rem = self._check(cloud, target, scene, removed)
        return SearchInput(valid=jnp.asarray(valid), target=jnp.int32(target), removed=jnp.asarray(rem),
                           data=self._data(cloud, scene))

    def psi_tables(self, inputs: Sequence[SearchInput]) -> jax.Array:
        """Root ψ scores [B, E * N, S, S, K] of a batch of scenes whose clouds hold N samplings, for each of the E
        ψ members in turn: a member's samplings join the samplings axis, so that `aggregate_samples` combines
        members and samplings alike."""
        stacked = jax.tree.map(lambda *x: jnp.stack(x), *inputs)
        score = psi_table(self.evaluator, self.config.search.eval_states)
        if psi_readings.in_use(self.config, len(self.psi_members)):  # ensembles, mirror, view support
            tables = psi_readings.tables(score, self.params, self.psi_members, stacked.data, stacked.removed,
                                         config=self.config)
        else:
            tables = score(self.params, stacked.data, stacked.removed)
        if self.config.psi_veto is not None:
            blocked = veto_table(stacked.data, float(self.config.psi_veto), self.config.num_slots,
                                 self.config.psi_veto_points)
            tables = jnp.where(blocked[:, None], 0.0, tables)
        return tables

    def _search_all(self, threshold: float, pessimism: float, inputs: list[SearchInput], keys: jax.Array,
                    shard_over: tuple) -> list[PlanResult]:
        b = len(inputs)
        inputs = [dataclasses.replace(x, threshold=jnp.float32(threshold),
                                      data=x.data.with_pessimism(jnp.float32(pessimism))) for x in inputs]
        batched, single = self._search
        if b == 1 and not shard_over:
            return _to_results(single(self.params, inputs[0], keys[0]), self.evaluator, threshold, pessimism)
        # Padded to its bucket (a multiple of the device count) with copies of the last scene, whose plans are
        # dropped: every batch size of a bucket runs one compiled search.
        size = batch_bucket(b, len(shard_over) or 1)
        stacked = jax.tree.map(lambda *x: jnp.stack(x), *_padded(inputs, size))
        all_keys = jnp.concatenate([keys, jnp.repeat(keys[-1:], size - b, axis=0)]) if size > b else keys
        search = (_sharded_search(self._search_evaluator, _traced_threshold(self.config.search), shard_over)
                  if shard_over else batched)
        plan = jax.tree.map(lambda x: np.asarray(x)[:b], search(self.params, stacked, all_keys))
        return _to_results(plan, self.evaluator, threshold, pessimism)

    def compiled_programs(self, devices: str | int | Sequence[Any] | None = None) -> int:
        """How many programs this planner's compiled searches over `devices` (as `plan_batch` takes them) and its
        root ψ scoring hold, shared with every planner of the same evaluator and search settings: a batch whose
        bucket (`batch_bucket`) ran before adds none."""
        batched, single = self._search
        shard_over = local_devices(devices)
        jitted = [_sharded_search(self._search_evaluator, _traced_threshold(self.config.search), shard_over)
                  if shard_over else batched, single, veto_table]
        if self._tabled:
            jitted.append(psi_table(self.evaluator, self.config.search.eval_states))
        return sum(f._cache_size() for f in jitted)

