"""The search tree of one scene (`Tree`, fixed-size arrays as in mctx) and what is read off it: the transposition
chains (every evaluated removal mask with the rest of its greedy rollout), a node's kind, G(X, a) of eq. (4) and
the plan (`extract_plan`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from gp3jax.planning.config import SearchConfig
from gp3jax.planning.search.base import NodeEval, Plan, empty_evals


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Tree:
    """The search tree of one scene; Nn = num_simulations + 1 nodes, S slots, D = max_depth.

    Node kinds: 0 inner, 1 success (target prehensile), 2 dead end (no action left, or depth bound).
    Chain c holds the masks evaluated when node c was made (the node, then its rollout's states, up to where the
    rollout ended or joined a known mask) and the whole rollout from the node; empty when node c's mask was known."""

    removed: jax.Array  # [Nn, S] bool
    parent: jax.Array  # [Nn] int32, -1 for the root
    action: jax.Array  # [Nn] int32, action from the parent
    depth: jax.Array  # [Nn] int32
    kind: jax.Array  # [Nn] int32
    visits: jax.Array  # [Nn] int32, N(X)
    value: jax.Array  # [Nn] float32, F(X)
    rollout_value: jax.Array  # [Nn] float32
    rollout_actions: jax.Array  # [Nn, D] int32, -1 padded
    rollout_views: jax.Array  # [Nn, D] int32
    target_view: jax.Array  # [Nn] int32: the target's viewpoint at success (own or rollout's final node)
    children: jax.Array  # [Nn, S] int32, -1 where not expanded
    child_value: jax.Array  # [Nn, S] float32, G(X, a)
    evals: NodeEval  # fields [Nn, ...]
    num_nodes: jax.Array  # int32
    num_evaluations: jax.Array  # int32: node evaluations made, rollouts included
    num_priority_states: jax.Array  # int32: φ states those evaluations scored
    chain_removed: jax.Array  # [Nn, D + 1, S] bool
    chain_evals: NodeEval  # fields [Nn, D + 1, ...]
    chain_size: jax.Array  # [Nn] int32: states of chain c that were evaluated
    chain_actions: jax.Array  # [Nn, D] int32: the rollout's relocations from the chain's first state
    chain_views: jax.Array  # [Nn, D] int32
    chain_length: jax.Array  # [Nn] int32: relocations of that rollout
    chain_success: jax.Array  # [Nn] bool: it ends with the target prehensile
    chain_target_view: jax.Array  # [Nn] int32


def empty_trees(b: int, s: int, cfg: SearchConfig) -> Tree:
    nn, d = cfg.num_simulations + 1, cfg.max_depth
    return Tree(
        removed=jnp.zeros((b, nn, s), bool), parent=jnp.full((b, nn), -1, jnp.int32),
        action=jnp.full((b, nn), -1, jnp.int32), depth=jnp.zeros((b, nn), jnp.int32),
        kind=jnp.zeros((b, nn), jnp.int32), visits=jnp.zeros((b, nn), jnp.int32),
        value=jnp.zeros((b, nn), jnp.float32), rollout_value=jnp.zeros((b, nn), jnp.float32),
        rollout_actions=jnp.full((b, nn, d), -1, jnp.int32), rollout_views=jnp.full((b, nn, d), -1, jnp.int32),
        target_view=jnp.full((b, nn), -1, jnp.int32), children=jnp.full((b, nn, s), -1, jnp.int32),
        child_value=jnp.zeros((b, nn, s), jnp.float32), evals=empty_evals((b, nn), s),
        num_nodes=jnp.zeros(b, jnp.int32), num_evaluations=jnp.zeros(b, jnp.int32),
        num_priority_states=jnp.zeros(b, jnp.int32),
        chain_removed=jnp.zeros((b, nn, d + 1, s), bool), chain_evals=empty_evals((b, nn, d + 1), s),
        chain_size=jnp.zeros((b, nn), jnp.int32), chain_actions=jnp.full((b, nn, d), -1, jnp.int32),
        chain_views=jnp.full((b, nn, d), -1, jnp.int32), chain_length=jnp.zeros((b, nn), jnp.int32),
        chain_success=jnp.zeros((b, nn), bool), chain_target_view=jnp.full((b, nn), -1, jnp.int32),
    )


class MaskLookup(NamedTuple):
    """Where a removal mask was evaluated before in a tree (`find_mask`): state `state` of chain `chain`, when
    `found` (bool); chain and state are 0 otherwise."""

    found: jax.Array
    chain: jax.Array  # int32
    state: jax.Array  # int32


class ChainTail(NamedTuple):
    """The greedy rollout from a chain's state (`chain_tail`)."""

    success: jax.Array  # bool: it ends with the target prehensile
    length: jax.Array  # int32: its relocations
    actions: jax.Array  # [D] int32, -1 padded
    views: jax.Array  # [D] int32, -1 padded
    target_view: jax.Array  # int32


def lookup_mask(tree: Tree, removed: jax.Array) -> MaskLookup:
    """Where a removal mask [S] was evaluated before in this tree."""
    length = tree.chain_removed.shape[1]
    match = jnp.all(tree.chain_removed == removed, axis=-1) & (jnp.arange(length) < tree.chain_size[:, None])
    flat = jnp.argmax(match.reshape(-1)).astype(jnp.int32)
    return MaskLookup(found=match.any(), chain=flat // length, state=flat % length)


def find_mask(cfg: SearchConfig, tree: Tree, removed: jax.Array) -> MaskLookup:
    """`lookup_mask`, or a miss when the search keeps no transposition table."""
    if cfg.transpositions:
        return lookup_mask(tree, removed)
    return MaskLookup(found=jnp.bool_(False), chain=jnp.int32(0), state=jnp.int32(0))


def chain_tail(cfg: SearchConfig, tree: Tree, at: MaskLookup) -> ChainTail:
    """The greedy rollout from state `at.state` of chain `at.chain`. The rollout from a node depends on its mask
    alone, so it is the rest of any chain through it."""
    d = cfg.max_depth
    chain, state = at.chain, at.state
    n = tree.chain_length[chain] - state
    idx = jnp.arange(d)
    src = jnp.clip(idx + state, 0, d - 1)
    keep = idx < n
    return ChainTail(success=tree.chain_success[chain], length=n,
                     actions=jnp.where(keep, tree.chain_actions[chain, src], -1),
                     views=jnp.where(keep, tree.chain_views[chain, src], -1),
                     target_view=tree.chain_target_view[chain])


def node_kind(cfg: SearchConfig, e: NodeEval, depth: jax.Array) -> jax.Array:
    """0 inner, 1 success, 2 dead end (no action left, or the depth bound)."""
    dead = ~e.target_ok & (~e.actions.any() | (depth >= cfg.max_depth))
    return jnp.where(e.target_ok, 1, jnp.where(dead, 2, 0)).astype(jnp.int32)


def child_g(tree: Tree, child: jax.Array, step: float) -> jax.Array:
    """G(X, a) from the child node X_a: 1 for a success node, else max(F - step, 0)."""
    return jnp.where(tree.kind[child] == 1, 1.0, jnp.maximum(tree.value[child] - step, 0.0))


class PlanWalk(NamedTuple):
    """The loop state of `extract_plan`: the node reached, the n relocations so far and their viewpoints."""

    node: jax.Array  # int32
    n: jax.Array  # int32
    objects: jax.Array  # [D] int32, -1 padded
    views: jax.Array  # [D] int32, -1 padded
    target_view: jax.Array  # int32
    done: jax.Array  # int32: 1 once the walk has ended


def extract_plan(cfg: SearchConfig, tree: Tree) -> Plan:
    """Follow the best values from the root: tree children while they beat a node's own rollout, then the
    rollout's relocations. The last move makes the target prehensile."""
    d = cfg.max_depth

    def cond(c: PlanWalk):
        return c.done == 0

    def body(c: PlanWalk) -> PlanWalk:
        node = c.node
        kids = tree.children[node]
        g = jnp.where(kids >= 0, tree.child_value[node], -1.0)
        a = jnp.argmax(g + 1e-3 * jnp.where(kids >= 0, tree.visits[jnp.maximum(kids, 0)], 0) / (
            1.0 + tree.visits[node])).astype(jnp.int32)
        use_rollout = (tree.rollout_value[node] >= g[a]) | (g[a] <= 0.0)
        n = c.n
        # rollout: copy the whole sequence and stop
        ro_len = jnp.sum(tree.rollout_actions[node] >= 0)
        idx = jnp.arange(d)
        shifted_a = jnp.where((idx >= n) & (idx < n + ro_len),
                              tree.rollout_actions[node][jnp.clip(idx - n, 0, d - 1)], c.objects)
        shifted_v = jnp.where((idx >= n) & (idx < n + ro_len),
                              tree.rollout_views[node][jnp.clip(idx - n, 0, d - 1)], c.views)
        ro = PlanWalk(node=node, n=n + ro_len, objects=shifted_a, views=shifted_v,
                      target_view=tree.target_view[node], done=jnp.int32(1))
        child = kids[a]
        step = PlanWalk(node=child, n=n + 1, objects=c.objects.at[n].set(a),
                        views=c.views.at[n].set(tree.evals.best_view[node, a]),
                        target_view=tree.target_view[jnp.maximum(child, 0)],
                        done=(tree.kind[jnp.maximum(child, 0)] == 1).astype(jnp.int32) | (n + 1 >= d))
        return jax.tree.map(lambda r, s: jnp.where(use_rollout, r, s), ro, step)

    root_success = tree.kind[0] == 1
    init = PlanWalk(node=jnp.int32(0), n=jnp.int32(0), objects=jnp.full(d, -1, jnp.int32),
                    views=jnp.full(d, -1, jnp.int32), target_view=tree.target_view[0],
                    done=(root_success | (tree.value[0] <= 0.0)).astype(jnp.int32))
    out = jax.lax.while_loop(cond, body, init)
    found = root_success | (tree.value[0] > 0.0)
    return Plan(objects=jnp.where(found, out.objects, -1), views=jnp.where(found, out.views, -1),
                length=jnp.where(found, out.n, 0), target_view=jnp.where(found, out.target_view, -1),
                found=found, value=tree.value[0], num_nodes=tree.num_nodes, num_evaluations=tree.num_evaluations,
                num_priority_states=tree.num_priority_states)
