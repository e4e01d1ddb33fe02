"""What the evaluators read of a scene (`SearchInput.data`), one type for each kind of evaluator: the geometric
oracle's pair table (`OracleData`), the ψ/φ networks' cloud and viewpoints (`CloudData`), and the latter with its
root ψ scores computed before the search (`TabledData`). Each is a registered dataclass, so a batch of them
stacks and crosses jit and vmap as a pytree.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax

from gp3jax.types import Cloud


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class OracleData:
    """The oracle evaluator's input. table: [S, S, K] float32 pair answers (`oracle.pair_table`, padded with 1):
    1 where object j can be taken from viewpoint k while object i stays on the shelf, 0 where it cannot."""

    table: jax.Array

    def with_pessimism(self, pessimism: jax.Array) -> OracleData:
        """The oracle's answers are exact: no samplings to combine."""
        return self


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class CloudData:
    """The ψ/φ network evaluators' input (`evaluators.network_evaluator`).

    cloud: the merged cloud, fields [N, M, ...] (N samplings of one observation) or [M, ...];
    vq: [K, ...] the viewpoints' transforms (`pointcloud.viewpoint_transforms`);
    front, views: the front viewpoint's pose and the viewpoints' (`pruning.front_pose_and_views`), read by ψ pair
        pruning, pieces and the veto only (None for a ψ without them);
    pessimism: float32 scalar w with which the samplings' ψ scores combine (`psi.aggregate_samples`), or None
        for 0."""

    cloud: Cloud
    vq: jax.Array
    front: jax.Array | None = None
    views: jax.Array | None = None
    pessimism: jax.Array | None = None

    def with_pessimism(self, pessimism: jax.Array) -> CloudData:
        return replace(self, pessimism=pessimism)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class TabledData:
    """The input of an evaluator that reads ψ from a table (`evaluators.tabled_evaluator`): the scene's
    `CloudData` (for φ, and the pessimism the samplings combine with) and psi, [N, S, S, K] root ψ scores per
    sampling, scored before the search (`evaluators.psi_table`)."""

    scene: CloudData
    psi: jax.Array

    def with_pessimism(self, pessimism: jax.Array) -> TabledData:
        return replace(self, scene=self.scene.with_pessimism(pessimism))


def pessimism_of(data: CloudData) -> jax.Array | float:
    """The weight with which `data`'s samplings' ψ scores combine: 0 when it gives none."""
    return 0.0 if data.pessimism is None else data.pessimism
