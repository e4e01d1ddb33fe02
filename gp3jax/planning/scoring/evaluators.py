"""The search's `Evaluator`s: the geometric oracle's (`ORACLE_EVALUATOR`), the ψ/φ networks'
(`network_evaluator`), one that reads ψ from a table scored once before the search (`tabled_evaluator`,
`psi_table`), and the ψ veto from the cloud (`veto_table`, `vetoed_evaluator`). Each is cached, so that equal
settings share one compiled search. What each reads of a scene is its type of `gp3jax.planning.scoring.inputs`:
`OracleData`, `CloudData`, `TabledData`.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp

from gp3jax.nets.pointnet2 import NetConfig
from gp3jax.planning import pruning
from gp3jax.planning.config import PREHENSILE_CONTEXTS, PieceConfig
from gp3jax.planning.decision import decide_all
from gp3jax.planning.scoring.inputs import CloudData, OracleData, TabledData, pessimism_of
from gp3jax.planning.scoring.passes import pair_call_states, priority_share
from gp3jax.planning.scoring.phi import network_priority, network_priority_group
from gp3jax.planning.scoring.psi import (aggregate_samples, network_prehensile, network_prehensile_group,
                                         pruned_root_cost)
from gp3jax.planning.search.base import Evaluator, PrehensileScorer, PriorityScorer
from gp3jax.planning.search.batching import map_roots
from gp3jax.types import Cloud


def oracle_priority(params: Any, data: Any, *, removed: jax.Array, scores: jax.Array, present: jax.Array,
                    target: jax.Array, step: float = 0.1, penalty: float = 0.1) -> jax.Array:
    """A φ stand-in computed from exact pair answers: -p for a non-prehensile object; otherwise
    1 - step * (fewest blockers the target would still have at any of its graspable viewpoints once the object
    is relocated). It is 1 exactly when relocating the object makes the target prehensile, as φ would be."""
    s = present.shape[0]
    slots = jnp.arange(s)
    ok, _, _ = decide_all(scores, present)
    blocks = scores[target] <= 0.5  # [S, K]: i blocks the target at k (row t: t cannot be grasped at k)
    others = (present & (slots != target))[:, None] & blocks
    left = others.sum(0)[None, :] - others  # [S(i), K]: blockers left at k once i is gone
    graspable = ~blocks[target]
    fewest = jnp.where(graspable[None, :], left, s + 1).min(axis=1)
    value = jnp.maximum(1.0 - step * fewest, 0.0)
    return jnp.where(ok, value, -penalty)


def _oracle_table(params: Any, data: OracleData, removed: jax.Array) -> jax.Array:
    return data.table


ORACLE_EVALUATOR = Evaluator(prehensile=PrehensileScorer(score=_oracle_table, reuse=True),
                             priority=PriorityScorer(score=oracle_priority))


@functools.lru_cache(maxsize=32)
def network_evaluator(psi_cfg: NetConfig, phi_cfg: NetConfig, num_slots: int, num_views: int, *,
                      context: str = "scene", reuse: bool = False, chunk: int | None = None,
                      prune: float | None = None, split: PieceConfig | None = None) -> Evaluator:
    """The Evaluator of ψ and φ networks (cached, so equal settings share one compiled search).

    reuse: score pairs once at the root. Exact with context "pair"; an approximation with "scene" (the other
    objects a state shows change as the tree removes them). prune: skip pairs outside the approach corridors
    widened by this margin (metres; context "pair" only; `pruning`), None to score every pair. split: score the
    widest objects as pieces where they are in the way (`pieces`; context "pair" only), None for whole objects."""
    if context not in PREHENSILE_CONTEXTS:
        raise ValueError(f"unknown prehensile context {context!r}: expected one of {PREHENSILE_CONTEXTS}")
    if prune is not None and context != "pair":
        raise ValueError("ψ pruning (prune=...) needs the 'pair' context, whose states show only j, i and the "
                         "background")
    if split is not None and context != "pair":
        raise ValueError("ψ on object pieces (split=...) needs the 'pair' context, whose states show only j, i and "
                         "the background")
    extra = 0 if split is None else min(split.objects, num_slots) * split.num * num_slots * num_views
    root = 0 if context == "scene" else pair_call_states(num_slots, num_views, chunk=chunk, pruned=prune is not None,
                                                         split=split, pooled=prune is not None)
    prehensile = PrehensileScorer(
        score=functools.partial(network_prehensile, cfg=psi_cfg, context=context, chunk=chunk, prune=prune,
                                split=split),
        states=num_slots * num_slots * num_views + extra,
        reuse=reuse,
        root_states=root,
        root_cost=None if prune is None else functools.partial(pruned_root_cost, num_slots=num_slots, margin=prune),
        group=None if prune is None else functools.partial(
            network_prehensile_group, cfg=psi_cfg, context=context, chunk=chunk, prune=prune, split=split),
    )
    priority = PriorityScorer(score=functools.partial(network_priority, cfg=phi_cfg, chunk=chunk),
                              states=priority_share(num_slots),
                              group=functools.partial(network_priority_group, cfg=phi_cfg))
    return Evaluator(prehensile=prehensile, priority=priority)


def _tabled_prehensile(params: Any, data: TabledData, removed: jax.Array) -> jax.Array:
    return aggregate_samples(data.psi, pessimism_of(data.scene))


def _scene_priority(params: Any, data: TabledData, *, priority: Callable, **node: jax.Array) -> jax.Array:
    return priority(params, data.scene, **node)


def _scene_priority_group(params: Any, data: TabledData, *, priority_group: Callable, **nodes: jax.Array
                          ) -> jax.Array:
    return priority_group(params, data.scene, **nodes)


@functools.lru_cache(maxsize=32)
def tabled_evaluator(ev: Evaluator) -> Evaluator:
    """`ev` on `TabledData`: its ψ scores read from the table (data.psi, [N, S, S, K]: per sampling, scored once
    before the search by `psi_table`) instead of computed in the search, its φ on the scene (data.scene). Exact for
    an evaluator that reuses its root scores: the planner then scores ψ once per scene, however many searches its
    fallback ladder runs. A table read scores no network states, so the search reads every root's at once
    (`search.score_roots`)."""
    phi = ev.priority
    group = None if phi.group is None else functools.partial(_scene_priority_group, priority_group=phi.group)
    return Evaluator(prehensile=PrehensileScorer(score=_tabled_prehensile, reuse=True),
                     priority=PriorityScorer(score=functools.partial(_scene_priority, priority=phi.score),
                                             states=phi.states, group=group))


@functools.lru_cache(maxsize=32)
def psi_table(ev: Evaluator, max_states: int = 0) -> Callable:
    """jit-compiled (params, data, removed) -> [B, N, S, S, K]: `ev`'s root ψ scores of a batch of scenes, per
    sampling of each scene's cloud (data: `CloudData`, or another dataclass pytree with a cloud, whose cloud
    fields are [B, N, M, ...] and other fields [B, ...]).

    max_states: ψ states scored at once (`SearchConfig.eval_states`). The B x N tables are scored
    `batching.group_size` at a time, so that memory stays bounded however many scenes a batch holds; 0 scores every
    table at once."""
    def all_tables(params, data, removed):
        b, n = jax.tree.leaves(data.cloud)[0].shape[:2]
        per_sampling = lambda x: jnp.repeat(x, n, axis=0)  # [B, ...] -> [B * N, ...], scene-major like the clouds
        rows = jax.tree.map(per_sampling, dataclasses.replace(data, cloud=None))
        clouds = jax.tree.map(lambda x: x.reshape((b * n,) + x.shape[2:]), data.cloud)
        tables = map_roots(ev, max_states, params, dataclasses.replace(rows, cloud=clouds), per_sampling(removed))
        return tables.reshape((b, n) + tables.shape[1:])

    return jax.jit(all_tables)


def vetoed_pairs(data: CloudData, margin: float, num_slots: int, min_points: int) -> jax.Array:
    """[S, S, K] bool: the pairs `pruning.blocked_pairs` finds blocked in some sampling of one scene's cloud
    (data.cloud fields [N, M, ...])."""
    def one(cloud: Cloud) -> jax.Array:
        return pruning.blocked_pairs(cloud, data.front, data.views, num_slots, margin, min_points)

    return jax.vmap(one)(data.cloud).any(0)


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def veto_table(data: CloudData, margin: float, num_slots: int, min_points: int) -> jax.Array:
    """[B, S, S, K] bool: `vetoed_pairs` of a batch of scenes (data fields [B, ...])."""
    return jax.vmap(lambda d: vetoed_pairs(d, margin, num_slots, min_points))(data)


def _vetoed_prehensile(params: Any, data: CloudData, removed: jax.Array, *, prehensile: Callable, margin: float,
                       num_slots: int, min_points: int) -> jax.Array:
    """`prehensile`'s node scores [S, S, K], 0 where `vetoed_pairs` finds the pair blocked: a node's objects keep
    their points, so the root's veto holds at every node."""
    return jnp.where(vetoed_pairs(data, margin, num_slots, min_points), 0.0, prehensile(params, data, removed))


@functools.lru_cache(maxsize=32)
def vetoed_evaluator(ev: Evaluator, margin: float, num_slots: int, min_points: int) -> Evaluator:
    """`ev` with the ψ veto applied to the scores it computes at every node: the veto of a planner whose ψ is
    not scored once at the root (`PlannerConfig.reuse_prehensile=False`)."""
    return dataclasses.replace(ev, prehensile=dataclasses.replace(ev.prehensile, score=functools.partial(
        _vetoed_prehensile, prehensile=ev.prehensile.score, margin=margin, num_slots=num_slots,
        min_points=min_points), group=None))
