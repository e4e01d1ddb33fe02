"""GP3 Monte Carlo tree search (paper IV-D) as one jit-compiled JAX program over a batch of scenes.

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

Two exact savings shape the batch-wide program (as in mctx, tree steps are vmapped per scene while evaluations
are made for the whole batch):

- Transpositions: a node's evaluation, and the greedy rollout from it, depend on its removal mask alone. Every
  evaluated mask is kept with the rest of its rollout ("chains"), so a node or rollout state met again (the first
  child of a node is the first step of its rollout; {a, b} is reached from {a} and from {b}) costs no evaluation,
  and a rollout that reaches a known mask ends there with that mask's rollout. The plans are those of the search
  without the table (`SearchConfig(transpositions=False)`), with about a third of its node evaluations.
- Packing: under a plain vmap, every rollout step would score every scene of the batch, also those whose rollout
  has ended. `evaluate_many` gathers the scenes that need an evaluation into calls of at most
  `SearchConfig.eval_states` network states, each the widest of a few widths that they fill, so that no call
  scores a padding scene.
"""

from __future__ import annotations

import functools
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
    transpositions:  reuse the evaluation and rollout of every removal mask met before in the tree (exact).
    eval_states:     network states per evaluation call across the batch: the scenes that need a node evaluated
                     are packed into calls of eval_states // (states per node) scenes (at least one; 0: the
                     whole batch in one call, as a plain vmap would); the roots' ψ scores are made in groups
                     whose largest call holds as many states (`score_roots`, `root_group`).
    packing_step:    ratio of successive call widths when packing (`packing_widths`): the calls are each the
                     widest that the scenes still needing an evaluation fill, so none scores a padding scene;
                     0: calls of one width, padded (fewer programs to compile).
    """

    num_simulations: int = 32
    max_depth: int = 10
    exploration: float = 0.3
    prune_below: float = 0.0
    step: float = 0.1
    decision: str = "physical"
    threshold: float = 0.7
    transpositions: bool = True
    eval_states: int = 1024
    packing_step: int = 4

    def __post_init__(self) -> None:
        if self.num_simulations < 0:
            raise ValueError(f"num_simulations must be >= 0, got {self.num_simulations}")
        if self.max_depth < 1:
            raise ValueError(f"max_depth must be >= 1, got {self.max_depth}")
        if self.eval_states < 0:
            raise ValueError(f"eval_states must be >= 0, got {self.eval_states}")
        if self.packing_step == 1 or self.packing_step < 0:
            raise ValueError(f"packing_step must be 0 (one call width) or >= 2, got {self.packing_step}")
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


def _decide(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, removed: jax.Array,
            root_scores: jax.Array, is_root: bool) -> tuple:
    """A node's pair scores [S, S, K], present [S], eq. (2)'s prehensile objects [S] with their viewpoints [S],
    and its movable slots [S]: present, prehensile and not the target, the only ones whose φ the search reads."""
    scores = root_scores if (ev.reuse_prehensile or is_root) else ev.prehensile(params, inp.data, removed)
    present = inp.valid & ~removed
    threshold = cfg.threshold if inp.threshold is None else inp.threshold
    ok, _, best = decide_all(scores, present, cfg.decision, threshold)
    movable = present & (jnp.arange(present.shape[0]) != inp.target) & ok
    return scores, present, ok, best, movable


def _node_eval(cfg: SearchConfig, ok: jax.Array, best: jax.Array, movable: jax.Array, prio: jax.Array,
               target: jax.Array, scored: jax.Array) -> NodeEval:
    kept = movable & (prio >= cfg.prune_below)
    # Pruning narrows the search; it never empties a node that has prehensile moves (an untrained or pessimistic
    # φ would otherwise turn solvable scenes into "no plan").
    actions = jnp.where(kept.any(), kept, movable)
    return NodeEval(prehensile=ok, best_view=best, priority=prio.astype(jnp.float32), actions=actions,
                    target_ok=ok[target], priority_states=jnp.asarray(scored, jnp.int32))


def evaluate(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, removed: jax.Array,
             root_scores: jax.Array, is_root: bool = False) -> NodeEval:
    """Score one node (removal mask [S]) with the evaluator; the root's pair scores serve the root itself and,
    when the evaluator reuses them, every other node."""
    scores, present, ok, best, movable = _decide(ev, cfg, params, inp, removed, root_scores, is_root)
    prio = ev.priority(params, inp.data, removed, scores, present, inp.target)
    # `priority` scores every slot, whatever share of a group call priority_states gives; 0 means no network.
    return _node_eval(cfg, ok, best, movable, prio, inp.target, removed.shape[0] if ev.priority_states else 0)


def evaluate_group(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, removed: jax.Array,
                   root_scores: jax.Array, real: jax.Array, is_root: bool = False) -> NodeEval:
    """`evaluate` of W nodes (inp fields, removed and root_scores with a leading axis W) with the evaluator's
    priority_group: φ is scored only on the live slots (movable, at a node that is not a success node) of the
    nodes where real [W], in one call. Slots that are not live get φ 0; the search never reads them."""
    scores, present, ok, best, movable = jax.vmap(
        lambda i, r, sc: _decide(ev, cfg, params, i, r, sc, is_root))(inp, removed, root_scores)
    target_ok = jnp.take_along_axis(ok, inp.target[:, None], axis=1)
    live = movable & ~target_ok & real[:, None]
    prio = jnp.where(live, ev.priority_group(params, inp.data, removed, scores, present, inp.target, live), 0.0)
    return jax.vmap(functools.partial(_node_eval, cfg))(ok, best, movable, prio, inp.target, live.sum(-1))


def _tree_where(pred: jax.Array, a: Any, b: Any) -> Any:
    """a where pred else b, leaf by leaf; pred is [B] and broadcasts over each leaf's trailing axes."""
    return jax.tree.map(lambda x, y: jnp.where(pred.reshape(pred.shape + (1,) * (x.ndim - pred.ndim)), x, y), a, b)


def _empty_evals(shape: tuple[int, ...], s: int) -> NodeEval:
    return NodeEval(prehensile=jnp.zeros(shape + (s,), bool), best_view=jnp.zeros(shape + (s,), jnp.int32),
                    priority=jnp.zeros(shape + (s,), jnp.float32), actions=jnp.zeros(shape + (s,), bool),
                    target_ok=jnp.zeros(shape, bool), priority_states=jnp.zeros(shape, jnp.int32))


def group_size(budget: int, per_item: int, items: int) -> int:
    """Items per call: as many as fill `budget` network states at `per_item` states each, at least one, at most
    `items`; all of them when either is 0 (no bound, or no network states: the oracle)."""
    if budget <= 0 or per_item <= 0:
        return items
    return max(1, min(items, budget // per_item))


def root_group(ev: Evaluator, budget: int, items: int) -> int:
    """Scenes whose roots one `ev.prehensile` call scores together (vmapped) at `budget` states in flight:
    `group_size` at the evaluator's largest call (root_states), all of them for an evaluator without network
    states."""
    per_call = (ev.root_states or ev.prehensile_states) if ev.prehensile_states else 0
    return group_size(budget, per_call, items)


def map_roots(ev: Evaluator, budget: int, params: Any, data: Any, removed: jax.Array) -> jax.Array:
    """The evaluator's pair scores [N, S, S, K] of N roots (data: a pytree with leading axis N; removed [N, S]),
    `root_group` roots at a time at `budget` states. Where the evaluator gives a root_cost, the roots are grouped
    in order of cost, so that a group's roots need about as many calls each; the scores come back in the roots'
    order. Where it gives a prehensile_group, each group is scored by it in one call, and the roots left over
    after whole groups form one smaller group; otherwise a group is a vmap of `prehensile`."""
    items = removed.shape[0]
    group = root_group(ev, budget, items)
    order = None
    if 1 < group < items and ev.root_cost is not None:
        order = jnp.argsort(jax.vmap(ev.root_cost)(data), stable=True)
        data, removed = jax.tree.map(lambda x: x[order], (data, removed))
    if ev.prehensile_group is None or group == 1:
        out = jax.lax.map(lambda x: ev.prehensile(params, *x), (data, removed), batch_size=group)
    else:
        score = lambda x: ev.prehensile_group(params, *x)
        whole = items // group * group
        head = jax.tree.map(lambda x: x[:whole].reshape((whole // group, group) + x.shape[1:]), (data, removed))
        out = jax.lax.map(score, head)
        out = out.reshape((whole,) + out.shape[2:])
        if whole < items:
            out = jnp.concatenate([out, score(jax.tree.map(lambda x: x[whole:], (data, removed)))])
    return out if order is None else jnp.zeros_like(out).at[order].set(out)


def packing_width(ev: Evaluator, cfg: SearchConfig, batch: int) -> int:
    """Scenes per node-evaluation call, at most: `group_size` at `SearchConfig.eval_states` states."""
    return group_size(cfg.eval_states, ev.priority_states + (0 if ev.reuse_prehensile else ev.prehensile_states),
                      batch)


def packing_widths(width: int, step: int) -> tuple[int, ...]:
    """The call widths of `evaluate_many`, widest first: `width`, then width // step^n down to 1; `width` alone
    with step 0."""
    out = [width]
    while step and out[-1] > 1:
        out.append(max(1, out[-1] // step))
    return tuple(out)


def next_call(widths: tuple[int, ...], left: jax.Array) -> jax.Array:
    """Index into `widths` (`packing_widths`) of the next call when `left` >= 1 scenes still need an evaluation:
    the widest call that they fill, or the narrowest width when none is filled (one width, padded)."""
    return jnp.minimum(jnp.sum(jnp.asarray(widths) > left), len(widths) - 1)


def evaluate_many(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, removed: jax.Array,
                  root_scores: jax.Array, need: jax.Array, is_root: bool = False) -> NodeEval:
    """Evaluate the nodes (removal masks [B, S]) of the scenes where need [B]; the others get zeros.

    The scenes that need one are packed into calls, each the widest of `packing_widths` that they still fill, so
    that no call scores a padding scene: under a plain vmap every call would score every scene, including those
    whose rollout has ended or whose node came from the transposition table, and a rollout's last steps often
    need only a few scenes of the batch. With `SearchConfig.packing_step` 0 the calls have one width, the last
    one padded."""
    b, s = removed.shape
    widths = packing_widths(packing_width(ev, cfg, b), cfg.packing_step)
    order = jnp.nonzero(need, size=b, fill_value=b)[0]
    order = jnp.concatenate([order, jnp.full(widths[0] - 1, b, order.dtype)])  # the padding of a one-width call
    count = need.sum()
    one = jax.vmap(lambda i, r, sc: evaluate(ev, cfg, params, i, r, sc, is_root))

    def call(width: int, start: jax.Array, out: NodeEval) -> NodeEval:
        idx = jax.lax.dynamic_slice(order, (start,), (width,))
        take = lambda x: x[jnp.minimum(idx, b - 1)]
        if ev.priority_group is None:
            e = one(jax.tree.map(take, inp), take(removed), take(root_scores))
        else:
            e = evaluate_group(ev, cfg, params, jax.tree.map(take, inp), take(removed), take(root_scores), idx < b,
                               is_root)
        return jax.tree.map(lambda o, v: o.at[idx].set(v, mode="drop"), out, e)

    def body(carry):
        start, out = carry
        pick = next_call(widths, count - start)
        out = jax.lax.switch(pick, [functools.partial(call, w) for w in widths], start, out)
        return start + jnp.asarray(widths)[pick], out

    _, out = jax.lax.while_loop(lambda c: c[0] < count, body, (jnp.int32(0), _empty_evals((b,), s)))
    return out


def _lookup(tree: Tree, removed: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Where a removal mask [S] was evaluated before in this tree: (found, chain, state)."""
    length = tree.chain_removed.shape[1]
    match = jnp.all(tree.chain_removed == removed, axis=-1) & (jnp.arange(length) < tree.chain_size[:, None])
    flat = jnp.argmax(match.reshape(-1)).astype(jnp.int32)
    return match.any(), flat // length, flat % length


def _find(cfg: SearchConfig, tree: Tree, removed: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`_lookup`, or a miss when the search keeps no transposition table."""
    if cfg.transpositions:
        return _lookup(tree, removed)
    return jnp.bool_(False), jnp.int32(0), jnp.int32(0)


def _tail(cfg: SearchConfig, tree: Tree, chain: jax.Array, state: jax.Array) -> tuple:
    """The greedy rollout from state `state` of chain `chain`: (success, relocations, actions [D], views [D],
    target_view). The rollout from a node depends on its mask alone, so it is the rest of any chain through it."""
    d = cfg.max_depth
    n = tree.chain_length[chain] - state
    idx = jnp.arange(d)
    src = jnp.clip(idx + state, 0, d - 1)
    keep = idx < n
    return (tree.chain_success[chain], n, jnp.where(keep, tree.chain_actions[chain, src], -1),
            jnp.where(keep, tree.chain_views[chain, src], -1), tree.chain_target_view[chain])


def _kind(cfg: SearchConfig, e: NodeEval, depth: jax.Array) -> jax.Array:
    """0 inner, 1 success, 2 dead end (no action left, or the depth bound)."""
    dead = ~e.target_ok & (~e.actions.any() | (depth >= cfg.max_depth))
    return jnp.where(e.target_ok, 1, jnp.where(dead, 2, 0)).astype(jnp.int32)


def _rollout_step(cfg: SearchConfig, tree: Tree, c: dict, depth: jax.Array) -> tuple:
    """The next greedy relocation of a rollout: (stuck, action, its removal mask, and where that mask was
    evaluated before)."""
    e = c["eval"]
    stuck = ~e.actions.any() | (depth + c["r"] >= cfg.max_depth)
    a = jnp.argmax(jnp.where(e.actions, e.priority, -jnp.inf)).astype(jnp.int32)
    nxt = c["removed"].at[a].set(True)
    return (stuck, a, nxt, *_find(cfg, tree, nxt))


def _rollout_advance(cfg: SearchConfig, tree: Tree, target: jax.Array, c: dict, step: tuple,
                     e_new: NodeEval) -> dict:
    """One relocation of a running rollout: stop (stuck), join a known chain (its mask was evaluated), or store
    the newly evaluated state and go on."""
    stuck, a, nxt, hit, hc, hs = step
    r, d = c["r"], cfg.max_depth
    actions = c["actions"].at[r].set(a)
    views = c["views"].at[r].set(c["eval"].best_view[a])
    ok, n, t_actions, t_views, t_view = _tail(cfg, tree, hc, hs)
    src = jnp.arange(d) - (r + 1)
    inside = (src >= 0) & (src < n)
    joined = dict(c, actions=jnp.where(inside, t_actions[jnp.clip(src, 0, d - 1)], actions),
                  views=jnp.where(inside, t_views[jnp.clip(src, 0, d - 1)], views), r=r + 1 + n,
                  status=jnp.where(ok, 1, 2).astype(jnp.int32), target_view=t_view)
    fresh = dict(c, removed=nxt, eval=e_new, actions=actions, views=views, r=r + 1,
                 status=e_new.target_ok.astype(jnp.int32), target_view=e_new.best_view[target],
                 chain_removed=c["chain_removed"].at[r + 1].set(nxt),
                 chain_evals=jax.tree.map(lambda x, v: x.at[r + 1].set(v), c["chain_evals"], e_new),
                 size=r + 2, n_eval=c["n_eval"] + 1, n_phi=c["n_phi"] + e_new.priority_states)
    out = jax.tree.map(lambda j, f: jnp.where(hit, j, f), joined, fresh)
    out = jax.tree.map(lambda f, o: jnp.where(stuck, f, o), dict(c, status=jnp.int32(2)), out)
    return jax.tree.map(lambda o, old: jnp.where(c["status"] == 0, o, old), out, c)


def _rollouts(ev, cfg, params, inp, trees, removed, e, depth, root_scores, run) -> dict:
    """Greedy φ rollouts, batch-wide, from the new nodes (masks [B, S], evaluations e, depths [B]) of the scenes
    where `run`: relocate the highest-φ action until the target is prehensile, nothing is left, or the rollout
    reaches a mask the tree has evaluated (whose rollout it then is). Returns each scene's chain."""
    b, s = removed.shape
    d = cfg.max_depth
    chain_removed = jnp.zeros((b, d + 1, s), bool).at[:, 0].set(removed)
    chain_evals = jax.tree.map(lambda x, v: x.at[:, 0].set(v), _empty_evals((b, d + 1), s), e)
    init = dict(removed=removed, eval=e, r=jnp.zeros(b, jnp.int32), actions=jnp.full((b, d), -1, jnp.int32),
                views=jnp.full((b, d), -1, jnp.int32), status=jnp.where(run, 0, 3).astype(jnp.int32),
                target_view=jnp.full(b, -1, jnp.int32), chain_removed=chain_removed, chain_evals=chain_evals,
                size=jnp.ones(b, jnp.int32), n_eval=jnp.zeros(b, jnp.int32), n_phi=jnp.zeros(b, jnp.int32))

    def body(c):
        step = jax.vmap(functools.partial(_rollout_step, cfg))(trees, c, depth)
        e_new = evaluate_many(ev, cfg, params, inp, step[2], root_scores, (c["status"] == 0) & ~step[0] & ~step[3])
        return jax.vmap(functools.partial(_rollout_advance, cfg))(trees, inp.target, c, step, e_new)

    return jax.lax.while_loop(lambda c: (c["status"] == 0).any(), body, init)


def _store(cfg: SearchConfig, tree: Tree, grow: jax.Array, n: jax.Array, removed, parent, action, depth,
           e: NodeEval, hit, hc, hs, ro: dict, target: jax.Array) -> Tree:
    """Write the new node n (when grow) and, unless it came from the table, its chain."""
    kind = _kind(cfg, e, depth)
    ok, length, actions, views, tview = _tail(cfg, tree, hc, hs)
    success = jnp.where(hit, ok, ro["status"] == 1)
    length = jnp.where(hit, length, ro["r"])
    actions = jnp.where(hit, actions, ro["actions"])
    views = jnp.where(hit, views, ro["views"])
    tview = jnp.where(hit, tview, ro["target_view"])
    inner = kind == 0
    ro_value = jnp.where(inner & success, 1.0 - cfg.step * (length - 1), 0.0).astype(jnp.float32)
    keep = inner & success
    value = jnp.where(kind == 1, 1.0, ro_value).astype(jnp.float32)
    tview = jnp.where(kind == 1, e.best_view[target], jnp.where(keep, tview, -1))
    # A terminal node's chain is its own state, the end of any rollout that reaches it.
    size = jnp.where(hit, 0, jnp.where(inner, ro["size"], 1))
    c_success = jnp.where(inner, ro["status"] == 1, kind == 1)
    c_length = jnp.where(inner, ro["r"], 0)
    c_view = jnp.where(inner, ro["target_view"], e.best_view[target])
    # Where not grow, n points past the last node, and every write is dropped: only node n's rows are touched.
    m = jnp.where(grow, n, tree.removed.shape[0])

    def put(a, v):
        return a.at[m].set(v, mode="drop")

    return replace(
        tree,
        removed=put(tree.removed, removed), parent=put(tree.parent, parent), action=put(tree.action, action),
        depth=put(tree.depth, depth), kind=put(tree.kind, kind), value=put(tree.value, value),
        rollout_value=put(tree.rollout_value, ro_value),
        rollout_actions=put(tree.rollout_actions, jnp.where(keep, actions, -1)),
        rollout_views=put(tree.rollout_views, jnp.where(keep, views, -1)),
        target_view=put(tree.target_view, tview), evals=jax.tree.map(put, tree.evals, e),
        chain_removed=put(tree.chain_removed, ro["chain_removed"]),
        chain_evals=jax.tree.map(put, tree.chain_evals, ro["chain_evals"]),
        chain_size=put(tree.chain_size, size), chain_actions=put(tree.chain_actions, ro["actions"]),
        chain_views=put(tree.chain_views, ro["views"]), chain_length=put(tree.chain_length, c_length),
        chain_success=put(tree.chain_success, c_success), chain_target_view=put(tree.chain_target_view, c_view),
        num_evaluations=tree.num_evaluations + jnp.where(grow, jnp.where(hit, 0, 1) + ro["n_eval"], 0),
        num_priority_states=tree.num_priority_states
        + jnp.where(grow, jnp.where(hit, 0, e.priority_states) + ro["n_phi"], 0),
    )


def _make_nodes(ev, cfg, params, inp, trees, n, removed, parent, action, depth, root_scores, grow,
                is_root=False) -> Tree:
    """Add node n (mask [B, S], parent, action, depth [B]) to the trees where grow: look its mask up in the
    transposition table, evaluate it otherwise, classify it, and roll out from it if it is inner."""
    hit, hc, hs = jax.vmap(functools.partial(_find, cfg))(trees, removed)
    hit = hit & grow
    cached = jax.vmap(lambda t, c, s: jax.tree.map(lambda x: x[c, s], t.chain_evals))(trees, hc, hs)
    e = _tree_where(hit, cached, evaluate_many(ev, cfg, params, inp, removed, root_scores, grow & ~hit, is_root))
    run = grow & ~hit & (jax.vmap(functools.partial(_kind, cfg))(e, depth) == 0)
    ro = _rollouts(ev, cfg, params, inp, trees, removed, e, depth, root_scores, run)
    return jax.vmap(functools.partial(_store, cfg))(trees, grow, n, removed, parent, action, depth, e, hit, hc, hs,
                                                     ro, inp.target)


def _empty_trees(b: int, s: int, cfg: SearchConfig) -> Tree:
    nn, d = cfg.num_simulations + 1, cfg.max_depth
    return Tree(
        removed=jnp.zeros((b, nn, s), bool), parent=jnp.full((b, nn), -1, jnp.int32),
        action=jnp.full((b, nn), -1, jnp.int32), depth=jnp.zeros((b, nn), jnp.int32),
        kind=jnp.zeros((b, nn), jnp.int32), visits=jnp.zeros((b, nn), jnp.int32),
        value=jnp.zeros((b, nn), jnp.float32), rollout_value=jnp.zeros((b, nn), jnp.float32),
        rollout_actions=jnp.full((b, nn, d), -1, jnp.int32), rollout_views=jnp.full((b, nn, d), -1, jnp.int32),
        target_view=jnp.full((b, nn), -1, jnp.int32), children=jnp.full((b, nn, s), -1, jnp.int32),
        child_value=jnp.zeros((b, nn, s), jnp.float32), evals=_empty_evals((b, nn), s),
        num_nodes=jnp.zeros(b, jnp.int32), num_evaluations=jnp.zeros(b, jnp.int32),
        num_priority_states=jnp.zeros(b, jnp.int32),
        chain_removed=jnp.zeros((b, nn, d + 1, s), bool), chain_evals=_empty_evals((b, nn, d + 1), s),
        chain_size=jnp.zeros((b, nn), jnp.int32), chain_actions=jnp.full((b, nn, d), -1, jnp.int32),
        chain_views=jnp.full((b, nn, d), -1, jnp.int32), chain_length=jnp.zeros((b, nn), jnp.int32),
        chain_success=jnp.zeros((b, nn), bool), chain_target_view=jnp.full((b, nn), -1, jnp.int32),
    )


def score_roots(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput) -> jax.Array:
    """The roots' pair scores [B, S, S, K], `root_group` scenes at a time at eval_states states, so that memory
    stays bounded however many scenes a batch holds."""
    return map_roots(ev, cfg.eval_states, params, inp.data, inp.removed)


def init_trees(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput) -> tuple[Tree, jax.Array]:
    """Trees [B] holding only their evaluated roots; returns them and the roots' pair scores [B, S, S, K]."""
    b, s = inp.valid.shape
    root_scores = score_roots(ev, cfg, params, inp)
    zeros, ones = jnp.zeros(b, jnp.int32), jnp.ones(b, jnp.int32)
    trees = _make_nodes(ev, cfg, params, inp, _empty_trees(b, s, cfg), zeros, inp.removed, -ones, -ones, zeros,
                        root_scores, jnp.ones(b, bool), is_root=True)
    return replace(trees, visits=trees.visits.at[:, 0].set(1), num_nodes=ones), root_scores


def _child_g(tree: Tree, child: jax.Array, step: float) -> jax.Array:
    """G(X, a) from the child node X_a: 1 for a success node, else max(F - step, 0)."""
    return jnp.where(tree.kind[child] == 1, 1.0, jnp.maximum(tree.value[child] - step, 0.0))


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


def simulate(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, trees: Tree,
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
    trees = _make_nodes(ev, cfg, params, inp, trees, n, removed, node, action, depth, root_scores, grow)

    def link(t: Tree, g, x, y, m) -> Tree:
        return replace(t, children=jnp.where(g, t.children.at[x, y].set(m), t.children),
                       num_nodes=t.num_nodes + g.astype(jnp.int32))

    trees = jax.vmap(link)(trees, grow, node, a, n)
    return jax.vmap(functools.partial(backward, cfg))(trees, jnp.where(grow, n, node))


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
                found=found, value=tree.value[0], num_nodes=tree.num_nodes, num_evaluations=tree.num_evaluations,
                num_priority_states=tree.num_priority_states)


def search_trees(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, keys: jax.Array) -> Tree:
    """The search trees of a batch of scenes: every field of `inp` and `keys` has a leading batch axis; params
    are shared. `keys` only break ties between equal scores."""
    trees, root_scores = init_trees(ev, cfg, params, inp)
    noise = 1e-6 * jax.vmap(lambda k: jax.random.uniform(k, inp.valid.shape[1:]))(keys)
    return jax.lax.fori_loop(0, cfg.num_simulations,
                             lambda _, t: simulate(ev, cfg, params, inp, t, root_scores, noise), trees)


def search_batch(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, keys: jax.Array) -> Plan:
    """Plan a batch of scenes (see `search_trees`)."""
    return jax.vmap(functools.partial(extract_plan, cfg))(search_trees(ev, cfg, params, inp, keys))


def search(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, key: jax.Array) -> tuple[Plan, Tree]:
    """Plan one scene (a batch of one). Pure; jit it. `key` only breaks ties between equal scores."""
    tree = jax.tree.map(lambda x: x[0], search_trees(ev, cfg, params, jax.tree.map(lambda x: x[None], inp),
                                                     key[None]))
    return extract_plan(cfg, tree), tree
