"""GP3 Monte Carlo tree search (paper IV-D) as one jit-compiled JAX program, vmapped over scenes.

A node is the root point cloud with some objects erased, so it is fully described by a removal mask over object
slots; an action relocates one object. The tree is one dataclass of fixed-size arrays (as in mctx), and the search
is `num_simulations` rounds of select -> expand (with a greedy φ rollout) -> backward, each a pure function.

Values follow eq. (4): a success node (target prehensile) is worth 1; G(X, a) = 1 when relocating a makes the
target prehensile, 0 when a is not prehensile, and otherwise max(F(X_a) - step, 0); F(X) = max_a G(X, a). A node
that a rollout solved in r more relocations is worth at least 1 - step (r - 1). Values are exact for the model
(ψ/φ or the oracle) the search runs on, so backups take maxima, not means. Selection uses eq. (5) over the actions
that ψ judges prehensile and φ does not prune (φ >= δ); unvisited children go first, in φ order.

Node evaluation is delegated to an `Evaluator`: two pure functions that score every (object, other object,
viewpoint) state and every object-conditioned state of a node in one batched call.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

import jax
import jax.numpy as jnp

from gp3jax.decision import MODES, decide_all


@dataclass(frozen=True)
class SearchConfig:
    """Search parameters.

    num_simulations: select/expand/backward rounds per plan.
    max_depth:       most relocations in a plan (tree depth and rollout length together).
    exploration:     c of eq. (5).
    prune_below:     δ: actions whose φ value is below it are pruned (unless all of a node's would be).
    step:            the value a parent loses to its best child (0.1 in eq. (4)).
    decision:        "physical" (∃k ∀i), "literal" (∀i ∃k) or "joint" (∃k Π_i) reading of eq. (2).
    threshold:       ψ score above which a pair passes. Eq. (2) uses 0.5; the default is stricter because a false
                     "prehensile" costs a collision while a false "blocked" costs at most a relocation (or, with a
                     planner's fallback thresholds, a second search): in Table I it cut GP3's collisions
                     from 0.44 / 0.39 / 0.40 to 0.25 / 0.20 / 0.27 per episode, success 0.99 / 0.98 / 0.97
                     against 0.99 / 0.97 / 0.99 (benchmarks/results/table1.json). The oracle's 0/1 scores give
                     the same plans at any threshold.
    """

    num_simulations: int = 32
    max_depth: int = 10
    exploration: float = 0.3
    prune_below: float = 0.0
    step: float = 0.1
    decision: str = "physical"
    threshold: float = 0.7

    def __post_init__(self) -> None:
        if self.num_simulations < 0:
            raise ValueError(f"num_simulations must be >= 0, got {self.num_simulations}")
        if self.max_depth < 1:
            raise ValueError(f"max_depth must be >= 1, got {self.max_depth}")
        if self.decision not in MODES:
            raise ValueError(f"unknown decision mode {self.decision!r}: expected one of {MODES}")


@dataclass(frozen=True)
class Evaluator:
    """How a node is scored. Both functions are pure JAX and see one scene (the search vmaps them).

    prehensile(params, data, removed [S]) -> scores [S, S, K]: ψ(P_{j,i}^{X_{q_k}}) for every j, i, k.
    priority(params, data, removed [S], scores [S, S, K], present [S], target) -> values [S]: φ(Q_{t,i}^X).
    reuse_prehensile: score pairs once at the root and reuse them in every node. Exact when a pair's state does
        not depend on the other objects (the oracle, or ψ on pair-only states); an approximation otherwise.
    prehensile_states / priority_states: how many network states one call evaluates (for statistics).
    """

    prehensile: Callable[..., jax.Array]
    priority: Callable[..., jax.Array]
    reuse_prehensile: bool = True
    prehensile_states: int = 0
    priority_states: int = 0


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


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Tree:
    """The search tree of one scene; Nn = num_simulations + 1 nodes, S slots, D = max_depth.

    Node kinds: 0 inner, 1 success (target prehensile), 2 dead end (no action left, or depth bound)."""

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
    num_evaluations: jax.Array  # int32: node evaluations, rollouts included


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


def evaluate(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, removed: jax.Array,
             root_scores: jax.Array, is_root: bool = False) -> NodeEval:
    """Score one node (removal mask [S]) with the evaluator; the root's pair scores serve the root itself and,
    when the evaluator reuses them, every other node."""
    scores = root_scores if (ev.reuse_prehensile or is_root) else ev.prehensile(params, inp.data, removed)
    present = inp.valid & ~removed
    threshold = cfg.threshold if inp.threshold is None else inp.threshold
    ok, _, best = decide_all(scores, present, cfg.decision, threshold)
    prio = ev.priority(params, inp.data, removed, scores, present, inp.target)
    slots = jnp.arange(present.shape[0])
    movable = present & (slots != inp.target) & ok
    kept = movable & (prio >= cfg.prune_below)
    # Pruning narrows the search; it never empties a node that has prehensile moves (an untrained or pessimistic
    # φ would otherwise turn solvable scenes into "no plan").
    actions = jnp.where(kept.any(), kept, movable)
    return NodeEval(prehensile=ok, best_view=best, priority=prio.astype(jnp.float32), actions=actions,
                    target_ok=ok[inp.target])


def _rollout(ev, cfg, params, inp, removed, node_eval, depth, root_scores):
    """Greedy φ rollout from a non-terminal node: relocate the highest-φ action until the target is prehensile
    or nothing is left. Returns (value, actions [D], views [D], target_view, evaluations)."""
    d = cfg.max_depth

    def cond(c):
        return c["status"] == 0

    def body(c):
        e = c["eval"]
        stuck = ~e.actions.any() | (depth + c["r"] >= d)
        a = jnp.argmax(jnp.where(e.actions, e.priority, -jnp.inf)).astype(jnp.int32)
        new_removed = c["removed"].at[a].set(True)
        new_eval = evaluate(ev, cfg, params, inp, new_removed, root_scores)
        r = c["r"]
        nxt = dict(
            removed=new_removed, eval=new_eval, r=r + 1,
            actions=c["actions"].at[r].set(a), views=c["views"].at[r].set(e.best_view[a]),
            status=jnp.where(new_eval.target_ok, 1, 0), target_view=new_eval.best_view[inp.target],
            n_eval=c["n_eval"] + 1,
        )
        failed = dict(c, status=jnp.int32(2))
        return jax.tree.map(lambda f, n: jnp.where(stuck, f, n), failed, nxt)

    init = dict(removed=removed, eval=node_eval, r=jnp.int32(0), actions=jnp.full(d, -1, jnp.int32),
                views=jnp.full(d, -1, jnp.int32), status=jnp.int32(0), target_view=jnp.int32(-1),
                n_eval=jnp.int32(0))
    out = jax.lax.while_loop(cond, body, init)
    success = out["status"] == 1
    value = jnp.where(success, 1.0 - cfg.step * (out["r"] - 1), 0.0)
    keep = success
    return (value, jnp.where(keep, out["actions"], -1), jnp.where(keep, out["views"], -1),
            jnp.where(keep, out["target_view"], -1), out["n_eval"])


def _child_g(tree: Tree, child: jax.Array, step: float) -> jax.Array:
    """G(X, a) from the child node X_a: 1 for a success node, else max(F - step, 0)."""
    return jnp.where(tree.kind[child] == 1, 1.0, jnp.maximum(tree.value[child] - step, 0.0))


def _set_node(tree: Tree, n, removed, parent, action, depth, node_eval, kind, value, ro) -> Tree:
    ro_value, ro_actions, ro_views, tview = ro
    return Tree(
        removed=tree.removed.at[n].set(removed), parent=tree.parent.at[n].set(parent),
        action=tree.action.at[n].set(action), depth=tree.depth.at[n].set(depth), kind=tree.kind.at[n].set(kind),
        visits=tree.visits, value=tree.value.at[n].set(value), rollout_value=tree.rollout_value.at[n].set(ro_value),
        rollout_actions=tree.rollout_actions.at[n].set(ro_actions), rollout_views=tree.rollout_views.at[n].set(ro_views),
        target_view=tree.target_view.at[n].set(tview), children=tree.children, child_value=tree.child_value,
        evals=jax.tree.map(lambda a, b: a.at[n].set(b), tree.evals, node_eval),
        num_nodes=tree.num_nodes, num_evaluations=tree.num_evaluations,
    )


def _make_node(ev, cfg, params, inp, tree, n, removed, parent, action, depth, root_scores, is_root=False):
    """Evaluate a new node, classify it, roll out from it if it is inner, and store it at index n."""
    e = evaluate(ev, cfg, params, inp, removed, root_scores, is_root)
    dead = ~e.target_ok & (~e.actions.any() | (depth >= cfg.max_depth))
    kind = jnp.where(e.target_ok, 1, jnp.where(dead, 2, 0)).astype(jnp.int32)

    def do_rollout(_):
        return _rollout(ev, cfg, params, inp, removed, e, depth, root_scores)

    def no_rollout(_):
        d = cfg.max_depth
        return (jnp.float32(0.0), jnp.full(d, -1, jnp.int32), jnp.full(d, -1, jnp.int32), jnp.int32(-1),
                jnp.int32(0))

    ro_value, ro_actions, ro_views, ro_tview, ro_evals = jax.lax.cond(kind == 0, do_rollout, no_rollout, None)
    value = jnp.where(kind == 1, 1.0, ro_value).astype(jnp.float32)
    tview = jnp.where(kind == 1, e.best_view[inp.target], ro_tview)
    tree = _set_node(tree, n, removed, parent, action, depth, e, kind, value,
                     (ro_value.astype(jnp.float32), ro_actions, ro_views, tview))
    return tree, ro_evals + 1


def init_tree(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput) -> tuple[Tree, jax.Array]:
    """A tree holding only the evaluated root; returns it and the root's pair scores."""
    s, d = inp.valid.shape[0], cfg.max_depth
    nn = cfg.num_simulations + 1
    root_scores = ev.prehensile(params, inp.data, inp.removed)
    empty_eval = NodeEval(prehensile=jnp.zeros((nn, s), bool), best_view=jnp.zeros((nn, s), jnp.int32),
                          priority=jnp.zeros((nn, s), jnp.float32), actions=jnp.zeros((nn, s), bool),
                          target_ok=jnp.zeros(nn, bool))
    tree = Tree(
        removed=jnp.zeros((nn, s), bool), parent=jnp.full(nn, -1, jnp.int32), action=jnp.full(nn, -1, jnp.int32),
        depth=jnp.zeros(nn, jnp.int32), kind=jnp.zeros(nn, jnp.int32), visits=jnp.zeros(nn, jnp.int32),
        value=jnp.zeros(nn, jnp.float32), rollout_value=jnp.zeros(nn, jnp.float32),
        rollout_actions=jnp.full((nn, d), -1, jnp.int32), rollout_views=jnp.full((nn, d), -1, jnp.int32),
        target_view=jnp.full(nn, -1, jnp.int32), children=jnp.full((nn, s), -1, jnp.int32),
        child_value=jnp.zeros((nn, s), jnp.float32), evals=empty_eval, num_nodes=jnp.int32(1),
        num_evaluations=jnp.int32(0),
    )
    tree, n_eval = _make_node(ev, cfg, params, inp, tree, 0, inp.removed, -1, -1, 0, root_scores, is_root=True)
    return replace(tree, visits=tree.visits.at[0].set(1), num_evaluations=n_eval), root_scores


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
        g = _child_g(t, child, cfg.step)
        child_value = jnp.where(p >= 0, t.child_value.at[pp, t.action[child]].set(g), t.child_value)
        expanded = t.children[pp] >= 0
        best = jnp.max(jnp.where(expanded, child_value[pp], 0.0))
        new_value = jnp.maximum(t.rollout_value[pp], best)
        value = jnp.where((p >= 0) & (t.kind[pp] == 0), t.value.at[pp].set(new_value), t.value)
        t = replace(t, visits=visits, child_value=child_value, value=value)
        return t, p

    tree, _ = jax.lax.while_loop(cond, body, (tree, leaf))
    return tree


def simulate(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, tree: Tree,
             root_scores: jax.Array, noise: jax.Array) -> Tree:
    """One round: select, expand the chosen action (evaluating and rolling out the new node), backward."""
    node, action = select(cfg, tree, noise)

    def expand(t):
        n = t.num_nodes
        removed = t.removed[node].at[action].set(True)
        t, n_eval = _make_node(ev, cfg, params, inp, t, n, removed, node, action, t.depth[node] + 1, root_scores)
        t = replace(t, children=t.children.at[node, action].set(n), num_nodes=n + 1,
                    num_evaluations=t.num_evaluations + n_eval)
        return t, n

    def stay(t):
        return t, node

    tree, leaf = jax.lax.cond((action >= 0) & (tree.num_nodes < tree.parent.shape[0]), expand, stay, tree)
    return backward(cfg, tree, leaf)


def extract_plan(cfg: SearchConfig, tree: Tree) -> Plan:
    """Follow the best values from the root: tree children while they beat a node's own rollout, then the
    rollout's relocations. The last move makes the target prehensile."""
    d = cfg.max_depth

    def cond(c):
        return c["done"] == 0

    def body(c):
        node = c["node"]
        kids = tree.children[node]
        g = jnp.where(kids >= 0, tree.child_value[node], -1.0)
        a = jnp.argmax(g + 1e-3 * jnp.where(kids >= 0, tree.visits[jnp.maximum(kids, 0)], 0) / (
            1.0 + tree.visits[node])).astype(jnp.int32)
        use_rollout = (tree.rollout_value[node] >= g[a]) | (g[a] <= 0.0)
        n = c["n"]
        # rollout: copy the whole sequence and stop
        ro_len = jnp.sum(tree.rollout_actions[node] >= 0)
        idx = jnp.arange(d)
        shifted_a = jnp.where((idx >= n) & (idx < n + ro_len),
                              tree.rollout_actions[node][jnp.clip(idx - n, 0, d - 1)], c["objects"])
        shifted_v = jnp.where((idx >= n) & (idx < n + ro_len),
                              tree.rollout_views[node][jnp.clip(idx - n, 0, d - 1)], c["views"])
        ro = dict(node=node, n=n + ro_len, objects=shifted_a, views=shifted_v,
                  target_view=tree.target_view[node], done=jnp.int32(1))
        child = kids[a]
        step = dict(node=child, n=n + 1, objects=c["objects"].at[n].set(a),
                    views=c["views"].at[n].set(tree.evals.best_view[node, a]),
                    target_view=tree.target_view[jnp.maximum(child, 0)],
                    done=(tree.kind[jnp.maximum(child, 0)] == 1).astype(jnp.int32) | (n + 1 >= d))
        return jax.tree.map(lambda r, s: jnp.where(use_rollout, r, s), ro, step)

    root_success = tree.kind[0] == 1
    init = dict(node=jnp.int32(0), n=jnp.int32(0), objects=jnp.full(d, -1, jnp.int32),
                views=jnp.full(d, -1, jnp.int32), target_view=tree.target_view[0],
                done=(root_success | (tree.value[0] <= 0.0)).astype(jnp.int32))
    out = jax.lax.while_loop(cond, body, init)
    found = root_success | (tree.value[0] > 0.0)
    return Plan(objects=jnp.where(found, out["objects"], -1), views=jnp.where(found, out["views"], -1),
                length=jnp.where(found, out["n"], 0), target_view=jnp.where(found, out["target_view"], -1),
                found=found, value=tree.value[0], num_nodes=tree.num_nodes, num_evaluations=tree.num_evaluations)


def search(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, key: jax.Array) -> tuple[Plan, Tree]:
    """Plan one scene. Pure; jit and vmap it (see `search_batch`). `key` only breaks ties between equal scores."""
    tree, root_scores = init_tree(ev, cfg, params, inp)
    noise = 1e-6 * jax.random.uniform(key, inp.valid.shape)
    tree = jax.lax.fori_loop(0, cfg.num_simulations,
                             lambda _, t: simulate(ev, cfg, params, inp, t, root_scores, noise), tree)
    return extract_plan(cfg, tree), tree


def search_batch(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, keys: jax.Array) -> Plan:
    """Plan a batch of scenes: every field of `inp` and `keys` has a leading batch axis; params are shared."""
    return jax.vmap(lambda i, k: search(ev, cfg, params, i, k)[0])(inp, keys)
