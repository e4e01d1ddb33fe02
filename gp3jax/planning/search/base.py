"""The search's types: how a node is scored (`Evaluator` of a `PrehensileScorer` and a `PriorityScorer`), one
scene's input (`SearchInput`), a node's evaluation (`NodeEval`) and a plan (`Plan`). Their settings,
`SearchConfig`, live in `gp3jax.planning.config` (no JAX there).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import jax
import jax.numpy as jnp


@dataclass(frozen=True)
class PrehensileScorer:
    """ψ of a node, pure JAX on one scene (the search vmaps it).

    score(params, data, removed [S]) -> scores [S, S, K]: ψ(P_{j,i}^{X_{q_k}}) for every j, i, k.
    reuse: score pairs once at the root and reuse them in every node. Exact when a pair's state does not depend
        on the other objects (the oracle, or ψ on pair-only states); an approximation otherwise.
    states: how many network states one `score` call evaluates (for statistics).
    root_states: the network states of the largest batched call that one `score` call makes, when less than
        states (a scorer that runs its states in several calls, such as passes over the pairs that matter):
        memory bounds how many of those are in flight at once, so `root_group` sets how many scenes' roots are
        scored together by it. 0: states.
    root_cost(data) -> int32 scalar, or None: how many of those calls one scene's scoring runs, or any measure
        that orders scenes by it. Scenes scored together run as many calls as the costliest of them needs, so
        `map_roots` groups scenes of similar cost.
    group(params, data [G, ...], removed [G, S]) -> scores [G, S, S, K], or None: the roots of a group of scenes
        scored together by a scorer that does better than a vmap of `score` (one list of the group's units
        instead of each scene's passes); it must equal `score` on each scene, and root_states is then what one
        scene adds to the group's largest call. None: the vmap.
    """

    score: Callable[..., jax.Array]
    states: int = 0
    reuse: bool = True
    root_states: int = 0
    root_cost: Callable[..., jax.Array] | None = None
    group: Callable[..., jax.Array] | None = None


@dataclass(frozen=True)
class PriorityScorer:
    """φ of a node, pure JAX on one scene (the search vmaps it).

    score(params, data, *, removed [S], scores [S, S, K], present [S], target) -> values [S]: φ(Q_{t,i}^X).
    states: how many network states one call evaluates (for statistics): one node's share of a `group` call
        where there is one.
    group(params, data [W, ...], *, removed [W, S], scores [W, S, S, K], present [W, S], target [W],
        live [W, S]) -> values [W, S], or None: `score` of W nodes scored together, on their live slots only (the
        others are read as 0). A node's φ is read only on its movable slots (present, prehensile, not the target)
        and not at all at a success node, so the search asks for those alone (`evaluate_group`). None: `score` on
        every slot of each node.
    """

    score: Callable[..., jax.Array]
    states: int = 0
    group: Callable[..., jax.Array] | None = None


@dataclass(frozen=True)
class Evaluator:
    """How a node is scored: ψ (`PrehensileScorer`) and φ (`PriorityScorer`). Both see the scene's
    `SearchInput.data`, whose type is the evaluator's own."""

    prehensile: PrehensileScorer
    priority: PriorityScorer


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class SearchInput:
    """One scene's input to the search. valid: [S] bool object slots in use; target: int slot;
    removed: [S] bool slots already gone at the root; data: what the evaluator reads, a pytree of the evaluator's
    own type (the planner's: `gp3jax.planning.scoring.inputs`), which the search only passes on;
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
