"""More readings of ψ, scored once per scene into the root table beside the samplings and combined with them by
`scoring.psi.aggregate_samples` (so the planner must reuse its root scores):

- ensembles: several ψ weight files of one config (`Planner.pretrained(extra_psi=...)`, `plan_check.py
  --extra-psi`); measured on scenario 3 and stopped early, no result file kept;
- `PlannerConfig.psi_mirror`: ψ also read on the scene mirrored across the shelf's centre plane from the mirrored
  viewpoints (`plan_check.py --mirror`); retired by run "samples2-mirror-sc3" of benchmarks/results/plan_check.json;
- `PlannerConfig.psi_view_support`: a score counts only as far as a neighbouring viewpoint backs it
  (`view_support`, `plan_check.py --view-support`); retired by run "view_support-sc3" of
  benchmarks/results/plan_check.json.
"""

from __future__ import annotations

import os
from dataclasses import replace
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.nets.io import load_params
from gp3jax.nets.pointnet2 import NetConfig
from gp3jax.perception import pointcloud, sensing
from gp3jax.planning.config import PlannerConfig
from gp3jax.planning.scoring.inputs import CloudData

Network = tuple[Any, NetConfig]


def members(prehensile: Network | Sequence[Network]) -> list[Network]:
    """One ψ, or the members of a ψ ensemble: (params, NetConfig) pairs of one config, so that one compiled
    scoring serves them all."""
    out = [prehensile] if isinstance(prehensile, tuple) and isinstance(prehensile[1], NetConfig) \
        else list(prehensile)
    if not out:
        raise ValueError("a ψ ensemble needs at least one member")
    for k, m in enumerate(out):
        if not (isinstance(m, tuple) and len(m) == 2 and isinstance(m[1], NetConfig)):
            raise ValueError(f"ψ member {k} is not a (params, NetConfig) pair")
        if m[1] != out[0][1]:
            raise ValueError(f"ψ member {k} has another config than member 0: {m[1]} against {out[0][1]}")
    return out


def load_members(paths: Sequence[str]) -> list[Network]:
    """The ψ weight files `paths` as ensemble members; FileNotFoundError naming the first that is missing."""
    for path in paths:
        if not os.path.exists(path):
            raise FileNotFoundError(f"no ψ weights at {path}")
    return [load_params(path, "prehensile") for path in paths]


def in_use(config: PlannerConfig, num_members: int) -> bool:
    """Whether a planner of `config` with `num_members` ψ members reads ψ in any of these ways."""
    return num_members > 1 or config.psi_mirror or config.psi_view_support


def check(config: PlannerConfig, num_members: int, tabled: bool, viewpoints: sensing.Viewpoints) -> None:
    """ValueError where these readings cannot run: they need root scores scored once before the search (`tabled`)
    and, for the mirror and view support, viewpoints in increasing order (the mirror: also symmetric ones)."""
    asks = [name for name, on in (("a ψ ensemble", num_members > 1), ("psi_mirror", config.psi_mirror),
                                  ("psi_view_support", config.psi_view_support)) if on]
    if asks and not tabled:
        raise ValueError(f"{' and '.join(asks)} {'need' if len(asks) > 1 else 'needs'} ψ scores reused from the "
                         f"root (reuse_prehensile=True), which are scored once before the search")
    if (config.psi_mirror or config.psi_view_support) and not np.all(np.diff(viewpoints.angles) > 0):
        raise ValueError(f"psi_mirror and psi_view_support need viewpoint angles in increasing order, got "
                         f"{tuple(viewpoints.angles)}")
    if config.psi_mirror:
        sensing.check_mirror_symmetric(viewpoints)


def view_support(scores: jax.Array) -> jax.Array:
    """ψ scores [..., K] (viewpoints in order of angle) -> min(ψ_k, max(ψ_{k-1}, ψ_{k+1})): a score counts only as
    far as a neighbouring viewpoint supports it (the end viewpoints have one neighbour)."""
    low = jnp.full_like(scores[..., :1], -jnp.inf)
    left = jnp.concatenate([low, scores[..., :-1]], axis=-1)
    right = jnp.concatenate([scores[..., 1:], low], axis=-1)
    return jnp.minimum(scores, jnp.maximum(left, right))


def tables(score: Callable, params: Any, psi_members: Sequence[Any], data: CloudData, removed: jax.Array, *,
           config: PlannerConfig) -> jax.Array:
    """Root ψ tables [B, E * N (x 2 mirrored), S, S, K] of a batch (`score` = `scoring.evaluators.psi_table`):
    for each of the E members in turn its N samplings, then, with psi_mirror, the mirrored scene's from the
    mirrored viewpoints (viewpoint axis reversed); with psi_view_support, each through `view_support`."""
    out = []
    for p in psi_members:
        member = dict(params, psi=p)
        out.append(score(member, data, removed))
        if config.psi_mirror:  # the mirrored scene from the mirrored viewpoints: viewpoint axis reversed
            mirrored = replace(data, cloud=pointcloud.mirrored(data.cloud))
            out.append(score(member, mirrored, removed)[..., ::-1])
    out = jnp.concatenate(out, axis=1)
    return view_support(out) if config.psi_view_support else out
