"""Node evaluations across a batch of scenes: one node scored by the evaluator (`evaluate`, or `evaluate_group`
with a group φ scorer), the roots scored in groups of bounded size (`map_roots`), and the nodes of the scenes
that need one packed into calls that score no padding scene (`evaluate_many`).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from gp3jax.planning.config import SearchConfig
from gp3jax.planning.decision import decide_all
from gp3jax.planning.search.base import Evaluator, NodeEval, SearchInput, empty_evals


def _decide(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, *, removed: jax.Array,
            root_scores: jax.Array, is_root: bool) -> tuple:
    """A node's pair scores [S, S, K], present [S], eq. (2)'s prehensile objects [S] with their viewpoints [S],
    and its movable slots [S]: present, prehensile and not the target, the only ones whose φ the search reads."""
    scores = root_scores if (ev.prehensile.reuse or is_root) else ev.prehensile.score(params, inp.data, removed)
    present = inp.valid & ~removed
    threshold = cfg.threshold if inp.threshold is None else inp.threshold
    ok, _, best = decide_all(scores, present, cfg.decision, threshold)
    movable = present & (jnp.arange(present.shape[0]) != inp.target) & ok
    return scores, present, ok, best, movable


def _node_eval(cfg: SearchConfig, *, ok: jax.Array, best: jax.Array, movable: jax.Array, prio: jax.Array,
               target: jax.Array, scored: jax.Array) -> NodeEval:
    kept = movable & (prio >= cfg.prune_below)
    # Pruning narrows the search; it never empties a node that has prehensile moves (an untrained or pessimistic
    # φ would otherwise turn solvable scenes into "no plan").
    actions = jnp.where(kept.any(), kept, movable)
    return NodeEval(prehensile=ok, best_view=best, priority=prio.astype(jnp.float32), actions=actions,
                    target_ok=ok[target], priority_states=jnp.asarray(scored, jnp.int32))


def evaluate(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, *, removed: jax.Array,
             root_scores: jax.Array, is_root: bool = False) -> NodeEval:
    """Score one node (removal mask [S]) with the evaluator; the root's pair scores serve the root itself and,
    when the evaluator reuses them, every other node."""
    scores, present, ok, best, movable = _decide(ev, cfg, params, inp, removed=removed, root_scores=root_scores,
                                                 is_root=is_root)
    prio = ev.priority.score(params, inp.data, removed=removed, scores=scores, present=present, target=inp.target)
    # `score` scores every slot, whatever share of a group call priority.states gives; 0 means no network.
    return _node_eval(cfg, ok=ok, best=best, movable=movable, prio=prio, target=inp.target,
                      scored=removed.shape[0] if ev.priority.states else 0)


def evaluate_group(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, *, removed: jax.Array,
                   root_scores: jax.Array, real: jax.Array, is_root: bool = False) -> NodeEval:
    """`evaluate` of W nodes (inp fields, removed and root_scores with a leading axis W) with the evaluator's
    group φ scorer (`PriorityScorer.group`): φ is scored only on the live slots (movable, at a node that is not a
    success node) of the nodes where real [W], in one call. Slots that are not live get φ 0; the search never
    reads them."""
    scores, present, ok, best, movable = jax.vmap(
        lambda i, r, sc: _decide(ev, cfg, params, i, removed=r, root_scores=sc, is_root=is_root))(
        inp, removed, root_scores)
    target_ok = jnp.take_along_axis(ok, inp.target[:, None], axis=1)
    live = movable & ~target_ok & real[:, None]
    prio = jnp.where(live, ev.priority.group(params, inp.data, removed=removed, scores=scores, present=present,
                                             target=inp.target, live=live), 0.0)
    return jax.vmap(functools.partial(_node_eval, cfg))(ok=ok, best=best, movable=movable, prio=prio,
                                                        target=inp.target, scored=live.sum(-1))


def group_size(budget: int, per_item: int, items: int) -> int:
    """Items per call: as many as fill `budget` network states at `per_item` states each, at least one, at most
    `items`; all of them when either is 0 (no bound, or no network states: the oracle)."""
    if budget <= 0 or per_item <= 0:
        return items
    return max(1, min(items, budget // per_item))


def root_group(ev: Evaluator, budget: int, items: int) -> int:
    """Scenes whose roots one `ev.prehensile.score` call scores together (vmapped) at `budget` states in flight:
    `group_size` at the scorer's largest call (root_states), all of them for a scorer without network states."""
    psi = ev.prehensile
    per_call = (psi.root_states or psi.states) if psi.states else 0
    return group_size(budget, per_call, items)


def map_roots(ev: Evaluator, budget: int, params: Any, data: Any, removed: jax.Array) -> jax.Array:
    """The evaluator's pair scores [N, S, S, K] of N roots (data: a pytree with leading axis N; removed [N, S]),
    `root_group` roots at a time at `budget` states. Where its ψ scorer gives a root_cost, the roots are grouped
    in order of cost, so that a group's roots need about as many calls each; the scores come back in the roots'
    order. Where it gives a group scorer, each group is scored by it in one call, and the roots left over after
    whole groups form one smaller group; otherwise a group is a vmap of `score`."""
    psi = ev.prehensile
    items = removed.shape[0]
    group = root_group(ev, budget, items)
    order = None
    if 1 < group < items and psi.root_cost is not None:
        order = jnp.argsort(jax.vmap(psi.root_cost)(data), stable=True)
        data, removed = jax.tree.map(lambda x: x[order], (data, removed))
    if psi.group is None or group == 1:
        out = jax.lax.map(lambda x: psi.score(params, *x), (data, removed), batch_size=group)
    else:
        score = lambda x: psi.group(params, *x)
        whole = items // group * group
        head = jax.tree.map(lambda x: x[:whole].reshape((whole // group, group) + x.shape[1:]), (data, removed))
        out = jax.lax.map(score, head)
        out = out.reshape((whole,) + out.shape[2:])
        if whole < items:
            out = jnp.concatenate([out, score(jax.tree.map(lambda x: x[whole:], (data, removed)))])
    return out if order is None else jnp.zeros_like(out).at[order].set(out)


def packing_width(ev: Evaluator, cfg: SearchConfig, batch: int) -> int:
    """Scenes per node-evaluation call, at most: `group_size` at `SearchConfig.eval_states` states."""
    return group_size(cfg.eval_states, ev.priority.states + (0 if ev.prehensile.reuse else ev.prehensile.states),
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


def evaluate_many(ev: Evaluator, cfg: SearchConfig, params: Any, inp: SearchInput, *, removed: jax.Array,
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
    one = jax.vmap(lambda i, r, sc: evaluate(ev, cfg, params, i, removed=r, root_scores=sc, is_root=is_root))

    def call(width: int, start: jax.Array, out: NodeEval) -> NodeEval:
        idx = jax.lax.dynamic_slice(order, (start,), (width,))
        take = lambda x: x[jnp.minimum(idx, b - 1)]
        if ev.priority.group is None:
            e = one(jax.tree.map(take, inp), take(removed), take(root_scores))
        else:
            e = evaluate_group(ev, cfg, params, jax.tree.map(take, inp), removed=take(removed),
                               root_scores=take(root_scores), real=idx < b, is_root=is_root)
        return jax.tree.map(lambda o, v: o.at[idx].set(v, mode="drop"), out, e)

    def body(carry):
        start, out = carry
        pick = next_call(widths, count - start)
        out = jax.lax.switch(pick, [functools.partial(call, w) for w in widths], start, out)
        return start + jnp.asarray(widths)[pick], out

    _, out = jax.lax.while_loop(lambda c: c[0] < count, body, (jnp.int32(0), empty_evals((b,), s)))
    return out
