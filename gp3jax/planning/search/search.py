"""GP3 Monte Carlo tree search (paper IV-D) as one jit-compiled JAX program over a batch of scenes.

A node is the root point cloud with some objects erased, so it is fully described by a removal mask over object
slots; an action relocates one object. The search is `num_simulations` rounds of select -> expand (with a greedy
φ rollout) -> backward, each a pure function over the trees of the batch (`gp3jax.planning.search.tree`).

Values follow eq. (4): a success node (target prehensile) is worth 1; G(X, a) = 1 when relocating a makes the
target prehensile, 0 when a is not prehensile, and otherwise max(F(X_a) - step, 0); F(X) = max_a G(X, a). A node
that a rollout solved in r more relocations is worth at least 1 - step (r - 1). Values are exact for the model
(ψ/φ or the oracle) the search runs on, so backups take maxima, not means. Selection uses eq. (5) over the actions
that ψ judges prehensile and φ does not prune (φ >= δ); unvisited children go first, in φ order.

Two exact savings shape the batch-wide program (as in mctx, tree steps are vmapped per scene while evaluations
are made for the whole batch):

- Transpositions: a node's evaluation, and the greedy rollout from it, depend on its removal mask alone. Every
  evaluated mask is kept with the rest of its rollout ("chains"), so a node or rollout state met again costs no
  evaluation, and a rollout that reaches a known mask ends there with that mask's rollout. The plans are those
  of the search without the table (`SearchConfig(transpositions=False)`).
- Packing: the scenes that need an evaluation are gathered into calls of at most `SearchConfig.eval_states`
  network states (`batching.evaluate_many`), so that no call scores a padding scene.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from gp3jax.planning.config import SearchConfig
from gp3jax.planning.search.base import Evaluator, NodeEval, Plan, SearchInput, empty_evals, tree_where
from gp3jax.planning.search.batching import evaluate_many, map_roots
from gp3jax.planning.search.tree import (MaskLookup, Tree, chain_tail, child_g, empty_trees, extract_plan, find_mask,
                                         node_kind)


RUNNING, SOLVED, ENDED, IDLE = 0, 1, 2, 3
"""`Rollout.status`: still relocating; ended with the target prehensile; ended otherwise (stuck, at the depth
bound, or joined a chain that fails); no rollout in this scene."""


class Rollout(NamedTuple):
    """The loop state of a greedy rollout (`_rollouts`; batch-wide there, one scene's in its steps). The chain it
    writes is the rollout's first state, then each state it evaluated."""

    removed: jax.Array  # [S] bool: the current state's removal mask
    node_eval: NodeEval  # that state's evaluation
    r: jax.Array  # int32: relocations so far (those of a joined chain included)
    actions: jax.Array  # [D] int32: the relocations, -1 padded
    views: jax.Array  # [D] int32: their viewpoints, -1 padded
    status: jax.Array  # int32: RUNNING, SOLVED, ENDED or IDLE
    target_view: jax.Array  # int32: the target's viewpoint at the end, -1 until then
    chain_removed: jax.Array  # [D + 1, S] bool
    chain_evals: NodeEval  # fields [D + 1, ...]
    size: jax.Array  # int32: states of the chain written
    n_eval: jax.Array  # int32: evaluations made
    n_phi: jax.Array  # int32: φ states they scored


class RolloutStep(NamedTuple):
    """A running rollout's next greedy relocation (`_rollout_step`)."""

    stuck: jax.Array  # bool: no action left, or the depth bound
    action: jax.Array  # int32
    removed: jax.Array  # [S] bool: the mask it leads to
    known: MaskLookup  # where that mask was evaluated before


class NewNodes(NamedTuple):
    """The nodes a round adds, one per scene ([B] fields): slot `n` of the tree, its removal mask [B, S], parent,
    the parent's action that leads to it, and depth."""

    n: jax.Array
    removed: jax.Array
    parent: jax.Array
    action: jax.Array
    depth: jax.Array


def _rollout_step(cfg: SearchConfig, tree: Tree, c: Rollout, depth: jax.Array) -> RolloutStep:
    """The next greedy relocation of a rollout, and where its removal mask was evaluated before."""
    e = c.node_eval
    stuck = ~e.actions.any() | (depth + c.r >= cfg.max_depth)
    a = jnp.argmax(jnp.where(e.actions, e.priority, -jnp.inf)).astype(jnp.int32)
    nxt = c.removed.at[a].set(True)
    return RolloutStep(stuck=stuck, action=a, removed=nxt, known=find_mask(cfg, tree, nxt))


def _rollout_advance(cfg: SearchConfig, tree: Tree, c: Rollout, *, step: RolloutStep, e_new: NodeEval,
                     target: jax.Array) -> Rollout:
    """One relocation of a running rollout: stop (stuck), join a known chain (its mask was evaluated), or store
    the newly evaluated state and go on."""
    a, nxt, hit = step.action, step.removed, step.known.found
    r, d = c.r, cfg.max_depth
    actions = c.actions.at[r].set(a)
    views = c.views.at[r].set(c.node_eval.best_view[a])
    tail = chain_tail(cfg, tree, step.known)
    src = jnp.arange(d) - (r + 1)
    inside = (src >= 0) & (src < tail.length)
    joined = c._replace(actions=jnp.where(inside, tail.actions[jnp.clip(src, 0, d - 1)], actions),
                        views=jnp.where(inside, tail.views[jnp.clip(src, 0, d - 1)], views), r=r + 1 + tail.length,
                        status=jnp.where(tail.success, SOLVED, ENDED).astype(jnp.int32),
                        target_view=tail.target_view)
    fresh = c._replace(removed=nxt, node_eval=e_new, actions=actions, views=views, r=r + 1,
                       status=e_new.target_ok.astype(jnp.int32), target_view=e_new.best_view[target],
                       chain_removed=c.chain_removed.at[r + 1].set(nxt),
                       chain_evals=jax.tree.map(lambda x, v: x.at[r + 1].set(v), c.chain_evals, e_new),
                       size=r + 2, n_eval=c.n_eval + 1, n_phi=c.n_phi + e_new.priority_states)
    out = jax.tree.map(lambda j, f: jnp.where(hit, j, f), joined, fresh)
    out = jax.tree.map(lambda f, o: jnp.where(step.stuck, f, o), c._replace(status=jnp.int32(ENDED)), out)
    return jax.tree.map(lambda o, old: jnp.where(c.status == RUNNING, o, old), out, c)


def _rollouts(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, trees: Tree, *, removed: jax.Array,
              e: NodeEval, depth: jax.Array, root_scores: jax.Array, run: jax.Array) -> Rollout:
    """Greedy φ rollouts, batch-wide, from the new nodes (masks [B, S], evaluations e, depths [B]) of the scenes
    where `run`: relocate the highest-φ action until the target is prehensile, nothing is left, or the rollout
    reaches a mask the tree has evaluated (whose rollout it then is). Returns each scene's chain."""
    b, s = removed.shape
    d = cfg.max_depth
    chain_removed = jnp.zeros((b, d + 1, s), bool).at[:, 0].set(removed)
    chain_evals = jax.tree.map(lambda x, v: x.at[:, 0].set(v), empty_evals((b, d + 1), s), e)
    init = Rollout(removed=removed, node_eval=e, r=jnp.zeros(b, jnp.int32), actions=jnp.full((b, d), -1, jnp.int32),
                   views=jnp.full((b, d), -1, jnp.int32), status=jnp.where(run, RUNNING, IDLE).astype(jnp.int32),
                   target_view=jnp.full(b, -1, jnp.int32), chain_removed=chain_removed, chain_evals=chain_evals,
                   size=jnp.ones(b, jnp.int32), n_eval=jnp.zeros(b, jnp.int32), n_phi=jnp.zeros(b, jnp.int32))

    def body(c: Rollout) -> Rollout:
        step = jax.vmap(functools.partial(_rollout_step, cfg))(trees, c, depth)
        need = (c.status == RUNNING) & ~step.stuck & ~step.known.found
        e_new = evaluate_many(ev, cfg, params, inp, removed=step.removed, root_scores=root_scores, need=need)
        return jax.vmap(functools.partial(_rollout_advance, cfg))(trees, c, step=step, e_new=e_new,
                                                                  target=inp.target)

    return jax.lax.while_loop(lambda c: (c.status == RUNNING).any(), body, init)


def _store(cfg: SearchConfig, tree: Tree, *, grow: jax.Array, node: NewNodes, e: NodeEval, known: MaskLookup,
           ro: Rollout, target: jax.Array) -> Tree:
    """Write the new node (when grow) and, unless it came from the table (`known`), its chain."""
    kind = node_kind(cfg, e, node.depth)
    hit = known.found
    tail = chain_tail(cfg, tree, known)
    success = jnp.where(hit, tail.success, ro.status == SOLVED)
    length = jnp.where(hit, tail.length, ro.r)
    actions = jnp.where(hit, tail.actions, ro.actions)
    views = jnp.where(hit, tail.views, ro.views)
    tview = jnp.where(hit, tail.target_view, ro.target_view)
    inner = kind == 0
    ro_value = jnp.where(inner & success, 1.0 - cfg.step * (length - 1), 0.0).astype(jnp.float32)
    keep = inner & success
    value = jnp.where(kind == 1, 1.0, ro_value).astype(jnp.float32)
    tview = jnp.where(kind == 1, e.best_view[target], jnp.where(keep, tview, -1))
    # A terminal node's chain is its own state, the end of any rollout that reaches it.
    size = jnp.where(hit, 0, jnp.where(inner, ro.size, 1))
    c_success = jnp.where(inner, ro.status == SOLVED, kind == 1)
    c_length = jnp.where(inner, ro.r, 0)
    c_view = jnp.where(inner, ro.target_view, e.best_view[target])
    # Where not grow, n points past the last node, and every write is dropped: only node n's rows are touched.
    m = jnp.where(grow, node.n, tree.removed.shape[0])

    def put(a, v):
        return a.at[m].set(v, mode="drop")

    return replace(
        tree,
        removed=put(tree.removed, node.removed), parent=put(tree.parent, node.parent),
        action=put(tree.action, node.action), depth=put(tree.depth, node.depth), kind=put(tree.kind, kind),
        value=put(tree.value, value), rollout_value=put(tree.rollout_value, ro_value),
        rollout_actions=put(tree.rollout_actions, jnp.where(keep, actions, -1)),
        rollout_views=put(tree.rollout_views, jnp.where(keep, views, -1)),
        target_view=put(tree.target_view, tview), evals=jax.tree.map(put, tree.evals, e),
        chain_removed=put(tree.chain_removed, ro.chain_removed),
        chain_evals=jax.tree.map(put, tree.chain_evals, ro.chain_evals),
        chain_size=put(tree.chain_size, size), chain_actions=put(tree.chain_actions, ro.actions),
        chain_views=put(tree.chain_views, ro.views), chain_length=put(tree.chain_length, c_length),
        chain_success=put(tree.chain_success, c_success), chain_target_view=put(tree.chain_target_view, c_view),
        num_evaluations=tree.num_evaluations + jnp.where(grow, jnp.where(hit, 0, 1) + ro.n_eval, 0),
        num_priority_states=tree.num_priority_states
        + jnp.where(grow, jnp.where(hit, 0, e.priority_states) + ro.n_phi, 0),
    )


def _make_nodes(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, trees: Tree, *, node: NewNodes,
                root_scores: jax.Array, grow: jax.Array, is_root: bool = False) -> Tree:
    """Add the new nodes to the trees where grow: look each mask up in the transposition table, evaluate it
    otherwise, classify it, and roll out from it if it is inner."""
    known = jax.vmap(functools.partial(find_mask, cfg))(trees, node.removed)
    known = known._replace(found=known.found & grow)
    cached = jax.vmap(lambda t, c, s: jax.tree.map(lambda x: x[c, s], t.chain_evals))(trees, known.chain, known.state)
    e = tree_where(known.found, cached, evaluate_many(ev, cfg, params, inp, removed=node.removed,
                                                      root_scores=root_scores, need=grow & ~known.found,
                                                      is_root=is_root))
    run = grow & ~known.found & (jax.vmap(functools.partial(node_kind, cfg))(e, node.depth) == 0)
    ro = _rollouts(ev, cfg, params, inp, trees, removed=node.removed, e=e, depth=node.depth,
                   root_scores=root_scores, run=run)
    return jax.vmap(functools.partial(_store, cfg))(trees, grow=grow, node=node, e=e, known=known, ro=ro,
                                                    target=inp.target)


def score_roots(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput) -> jax.Array:
    """The roots' pair scores [B, S, S, K], `root_group` scenes at a time at eval_states states, so that memory
    stays bounded however many scenes a batch holds."""
    return map_roots(ev, cfg.eval_states, params, inp.data, inp.removed)


def init_trees(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput) -> tuple[Tree, jax.Array]:
    """Trees [B] holding only their evaluated roots; returns them and the roots' pair scores [B, S, S, K]."""
    b, s = inp.valid.shape
    root_scores = score_roots(ev, cfg, params, inp)
    zeros, ones = jnp.zeros(b, jnp.int32), jnp.ones(b, jnp.int32)
    root = NewNodes(n=zeros, removed=inp.removed, parent=-ones, action=-ones, depth=zeros)
    trees = _make_nodes(ev, cfg, params, inp, empty_trees(b, s, cfg), node=root, root_scores=root_scores,
                        grow=jnp.ones(b, bool), is_root=True)
    return replace(trees, visits=trees.visits.at[:, 0].set(1), num_nodes=ones), root_scores


def select(cfg: SearchConfig, tree: Tree, noise: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Descend by eq. (5) from the root to the first unexpanded action. Returns (node, action); action is -1
    when the descent ends on a terminal node (nothing to expand)."""

    def scores(node):
        e = jax.tree.map(lambda x: x[node], tree.evals)
        kids = tree.children[node]
        n_child = jnp.where(kids >= 0, tree.visits[jnp.maximum(kids, 0)], 0)
        explore = cfg.exploration * jnp.sqrt(2.0 * jnp.log(jnp.maximum(tree.visits[node], 1)) / jnp.maximum(n_child, 1))
        u = jnp.where(n_child == 0, 1e6 + e.priority + noise, tree.child_value[node] + explore + noise)
        return jnp.where(e.actions, u, -jnp.inf)

    def cond(c):
        return c[2] == 0

    def body(c):
        node, _, _ = c
        terminal = tree.kind[node] != 0
        a = jnp.argmax(scores(node)).astype(jnp.int32)
        child = tree.children[node, a]
        stop = terminal | (child < 0)
        return (jnp.where(stop, node, child), jnp.where(terminal, -1, a), stop.astype(jnp.int32))

    node, action, _ = jax.lax.while_loop(cond, body, (jnp.int32(0), jnp.int32(-1), jnp.int32(0)))
    return node, action


def backward(cfg: SearchConfig, tree: Tree, leaf: jax.Array) -> Tree:
    """Eq. (4) backups from `leaf` to the root along parent pointers, counting one visit on each node."""

    def cond(c):
        return c[1] >= 0

    def body(c):
        t, child = c
        visits = t.visits.at[child].add(1)
        p = t.parent[child]
        pp = jnp.maximum(p, 0)
        g = child_g(t, child, cfg.step)
        child_value = jnp.where(p >= 0, t.child_value.at[pp, t.action[child]].set(g), t.child_value)
        expanded = t.children[pp] >= 0
        best = jnp.max(jnp.where(expanded, child_value[pp], 0.0))
        new_value = jnp.maximum(t.rollout_value[pp], best)
        value = jnp.where((p >= 0) & (t.kind[pp] == 0), t.value.at[pp].set(new_value), t.value)
        t = replace(t, visits=visits, child_value=child_value, value=value)
        return t, p

    tree, _ = jax.lax.while_loop(cond, body, (tree, leaf))
    return tree


def simulate(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, trees: Tree, *,
             root_scores: jax.Array, noise: jax.Array) -> Tree:
    """One round for every scene of the batch: select, expand the chosen action (evaluating and rolling out the
    new node), backward."""
    node, action = jax.vmap(functools.partial(select, cfg))(trees, noise)
    nn = trees.parent.shape[1]
    grow = (action >= 0) & (trees.num_nodes < nn)
    n = jnp.minimum(trees.num_nodes, nn - 1)
    a = jnp.maximum(action, 0)
    removed = jax.vmap(lambda t, x, y: t.removed[x].at[y].set(True))(trees, node, a)
    depth = jax.vmap(lambda t, x: t.depth[x])(trees, node) + 1
    trees = _make_nodes(ev, cfg, params, inp, trees, node=NewNodes(n=n, removed=removed, parent=node, action=action,
                                                                   depth=depth), root_scores=root_scores, grow=grow)

    def link(t: Tree, g, x, y, m) -> Tree:
        return replace(t, children=jnp.where(g, t.children.at[x, y].set(m), t.children),
                       num_nodes=t.num_nodes + g.astype(jnp.int32))

    trees = jax.vmap(link)(trees, grow, node, a, n)
    return jax.vmap(functools.partial(backward, cfg))(trees, jnp.where(grow, n, node))


def search_trees(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, keys: jax.Array) -> Tree:
    """The search trees of a batch of scenes: every field of `inp` and `keys` has a leading batch axis; params
    are shared. `keys` only break ties between equal scores."""
    trees, root_scores = init_trees(ev, cfg, params, inp)
    noise = 1e-6 * jax.vmap(lambda k: jax.random.uniform(k, inp.valid.shape[1:]))(keys)
    return jax.lax.fori_loop(0, cfg.num_simulations,
                             lambda _, t: simulate(ev, cfg, params, inp, t, root_scores=root_scores,
                                                                   noise=noise), trees)


def search_batch(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, keys: jax.Array) -> Plan:
    """Plan a batch of scenes (see `search_trees`)."""
    return jax.vmap(functools.partial(extract_plan, cfg))(search_trees(ev, cfg, params, inp, keys))


def search(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, key: jax.Array) -> tuple[Plan, Tree]:
    """Plan one scene (a batch of one). Pure; jit it. `key` only breaks ties between equal scores."""
    tree = jax.tree.map(lambda x: x[0], search_trees(ev, cfg, params, jax.tree.map(lambda x: x[None], inp),
                                                     key[None]))
    return extract_plan(cfg, tree), tree
