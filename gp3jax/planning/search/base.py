"""The search's types: how a node is scored (`Evaluator`), one scene's input (`SearchInput`), a node's evaluation
(`NodeEval`) and a plan (`Plan`). Their settings, `SearchConfig`, live in `gp3jax.planning.config` (no JAX there).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class Evaluator:
    """How a node is scored. Both functions are pure JAX and see one scene (the search vmaps them).

    prehensile(params, data, removed [S]) -> scores [S, S, K]: ψ(P_{j,i}^{X_{q_k}}) for every j, i, k.
    priority(params, data, removed [S], scores [S, S, K], present [S], target) -> values [S]: φ(Q_{t,i}^X).
    reuse_prehensile: score pairs once at the root and reuse them in every node. Exact when a pair's state does
        not depend on the other objects (the oracle, or ψ on pair-only states); an approximation otherwise.
    prehensile_states / priority_states: how many network states one call evaluates (for statistics).
    root_states: the network states of the largest batched call that one `prehensile` call makes, when less than
        prehensile_states (a scorer that runs its states in several calls, such as passes over the pairs that
        matter): memory bounds how many of those are in flight at once, so `root_group` sets how many scenes'
        roots are scored together by it. 0: prehensile_states.
    root_cost(data) -> int32 scalar, or None: how many of those calls one scene's scoring runs, or any measure
        that orders scenes by it. Scenes scored together run as many calls as the costliest of them needs, so
        `map_roots` groups scenes of similar cost.
    prehensile_group(params, data [G, ...], removed [G, S]) -> scores [G, S, S, K], or None: the roots of a group
        of scenes scored together by a scorer that does better than a vmap of `prehensile` (one list of the
        group's units instead of each scene's passes); it must equal `prehensile` on each scene, and root_states
        is then what one scene adds to the group's largest call. None: the vmap.
    priority_group(params, data [W, ...], removed [W, S], scores [W, S, S, K], present [W, S], target [W],
        live [W, S]) -> values [W, S], or None: `priority` of W nodes scored together, on their live slots only
        (the others are read as 0). A node's φ is read only on its movable slots (present, prehensile, not the
        target) and not at all at a success node, so the search asks for those alone (`evaluate_group`);
        priority_states is then one node's share of the call. None: `priority` on every slot of each node.
    """

    prehensile: Callable[..., jax.Array]
    priority: Callable[..., jax.Array]
    reuse_prehensile: bool = True
    prehensile_states: int = 0
    priority_states: int = 0
    root_states: int = 0
    root_cost: Callable[..., jax.Array] | None = None
    prehensile_group: Callable[..., jax.Array] | None = None
    priority_group: Callable[..., jax.Array] | None = None


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class SearchInput:
    """One scene's input to the search. valid: [S] bool object slots in use; target: int slot;
    removed: [S] bool slots already gone at the root; data: whatever the evaluator reads (cloud, tables);
    threshold: this scene's ψ pass mark (float32 scalar), or None for `SearchConfig.threshold`. As an input it is
    traced, so one compiled search serves every threshold (a fallback ladder costs no recompilation)."""

    valid: jax.Array
    target: jax.Array
    removed: jax.Array
    data: Any
    threshold: jax.Array | None = None


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class NodeEval:
    prehensile: jax.Array  # [S] bool: o_i in O_p^X
    best_view: jax.Array  # [S] int32: viewpoint to approach each object from
    priority: jax.Array  # [S] float32: φ(Q_{t,i}^X)
    actions: jax.Array  # [S] bool: actions selection may take
    target_ok: jax.Array  # bool: X is a success node
    priority_states: jax.Array  # int32: φ states scored for X (its live slots, with a group φ scorer)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Plan:
    """A relocation sequence. objects / views: [D] int32 (-1 padded); length: relocations before the target;
    target_view: viewpoint to grasp the target from; found: a valid sequence exists under the search's model
    (False means the scene is reported unsolved, not given an invalid plan); value: F(root)."""

    objects: jax.Array
    views: jax.Array
    length: jax.Array
    target_view: jax.Array
    found: jax.Array
    value: jax.Array
    num_nodes: jax.Array
    num_evaluations: jax.Array
    num_priority_states: jax.Array


def empty_evals(shape: tuple[int, ...], s: int) -> NodeEval:
    return NodeEval(prehensile=jnp.zeros(shape + (s,), bool), best_view=jnp.zeros(shape + (s,), jnp.int32),
                    priority=jnp.zeros(shape + (s,), jnp.float32), actions=jnp.zeros(shape + (s,), bool),
                    target_ok=jnp.zeros(shape, bool), priority_states=jnp.zeros(shape, jnp.int32))


def tree_where(pred: jax.Array, a: Any, b: Any) -> Any:
    """a where pred else b, leaf by leaf; pred is [B] and broadcasts over each leaf's trailing axes."""
    return jax.tree.map(lambda x, y: jnp.where(pred.reshape(pred.shape + (1,) * (x.ndim - pred.ndim)), x, y), a, b)
