"""The search inputs the timing benchmarks share (plan_latency.py, leaf_eval.py, scaling.py): scenario-2 scenes
of S = 12 slots seen from K = 7 viewpoints, their merged clouds and the oracle's pair table, as the planner builds
them for a network evaluator."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.perception import pointcloud, sensing
from gp3jax.planning import pruning
from gp3jax.planning.scoring.inputs import CloudData
from gp3jax.planning.search.base import SearchInput
from gp3jax.world import oracle, scenes

S, K = 12, 7


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class BenchData:
    """A benchmark scene's evaluator input: its `CloudData`, as the planner builds it for a network evaluator
    (no pessimism: ψ of one sampling), and the oracle's pair table [S, S, K] (`plan_latency` takes its decisions
    from it)."""

    scene: CloudData
    table: jax.Array


def make_inputs(num_scenes: int, num_points: int) -> list[SearchInput]:
    out = []
    for seed in range(num_scenes):
        spec = scenes.sample(2, seed)
        obs = sensing.observe(spec)
        cloud = pointcloud.cloud_from_observation(obs, spec.shelf, num_points=num_points, num_slots=S, seed=seed)
        pos, quat = sensing.PAPER_VIEWPOINTS.poses(spec.shelf)
        vq = pointcloud.viewpoint_transforms(jnp.asarray(np.c_[pos, quat], jnp.float32), 3)
        table = np.ones((S, S, K), np.float32)
        t = oracle.pair_table(spec)
        table[: t.shape[0], : t.shape[1]] = t
        front, views = (jnp.asarray(x) for x in pruning.front_pose_and_views(sensing.PAPER_VIEWPOINTS, spec.shelf))
        out.append(SearchInput(valid=jnp.arange(S) < spec.num_objects, target=jnp.int32(spec.target),
                               removed=jnp.zeros(S, bool),
                               data=BenchData(scene=CloudData(cloud=cloud, vq=vq, front=front, views=views),
                                              table=jnp.asarray(table))))
    return out
