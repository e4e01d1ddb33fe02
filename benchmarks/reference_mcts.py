"""A sequential reference GP3 search: plain-Python MCTS that calls one jit-compiled node evaluation per expanded
(or rolled-out) node and plans scenes one after another, as a straightforward implementation would.

It follows the same rules as `gp3jax.planning.search` (eq. (5) selection over prehensile, unpruned actions with
unvisited children first in φ order, greedy φ rollouts, eq. (4) max backups), so the two can be timed on equal terms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import jax
import numpy as np

from gp3jax.planning.config import SearchConfig
from gp3jax.planning.search import batching
from gp3jax.planning.search.base import Evaluator, NodeEval, SearchInput


@dataclass
class Node:
    removed: np.ndarray
    depth: int
    prehensile: np.ndarray
    best_view: np.ndarray
    priority: np.ndarray
    actions: np.ndarray
    target_ok: bool
    kind: int = 0
    visits: int = 0
    value: float = 0.0
    rollout_value: float = 0.0
    rollout: list[int] = field(default_factory=list)
    children: dict[int, "Node"] = field(default_factory=dict)
    g: dict[int, float] = field(default_factory=dict)
    parent: "Node | None" = None
    action: int = -1


def make_node_eval(ev: Evaluator, cfg: SearchConfig) -> Callable:
    """jit(params, inp, removed) -> NodeEval, scoring pairs at this node (no reuse: one network call per node)."""

    def one(params: Any, inp: SearchInput, removed: jax.Array) -> NodeEval:
        scores = ev.prehensile.score(params, inp.data, removed)
        return batching.evaluate(ev, cfg, params, inp, removed=removed, root_scores=scores, is_root=True)

    return jax.jit(one)


def plan(node_eval: Callable, cfg: SearchConfig, params: Any, inp: SearchInput) -> tuple[list[int], int]:
    """Plan one scene; returns (relocations, node evaluations)."""
    evals = 0

    def new_node(removed: np.ndarray, depth: int) -> Node:
        nonlocal evals
        e = jax.device_get(node_eval(params, inp, removed))
        evals += 1
        n = Node(removed, depth, e.prehensile, e.best_view, e.priority, e.actions, bool(e.target_ok))
        if n.target_ok:
            n.kind, n.value = 1, 1.0
        elif not n.actions.any() or depth >= cfg.max_depth:
            n.kind = 2
        else:
            n.rollout_value, n.rollout = rollout(n)
            n.value = n.rollout_value
        return n

    def rollout(n: Node) -> tuple[float, list[int]]:
        nonlocal evals
        removed, actions, prio, seq = n.removed.copy(), n.actions, n.priority, []
        while True:
            if not actions.any() or n.depth + len(seq) >= cfg.max_depth:
                return 0.0, []
            a = int(np.argmax(np.where(actions, prio, -np.inf)))
            seq.append(a)
            removed[a] = True
            e = jax.device_get(node_eval(params, inp, removed))
            evals += 1
            if bool(e.target_ok):
                return 1.0 - cfg.step * (len(seq) - 1), seq
            actions, prio = e.actions, e.priority

    root = new_node(np.asarray(inp.removed), 0)
    root.visits = 1
    for _ in range(cfg.num_simulations):
        node, action = root, -1
        while node.kind == 0:
            best, best_u = -1, -math.inf
            for a in np.flatnonzero(node.actions):
                child = node.children.get(int(a))
                if child is None:
                    u = 1e6 + node.priority[a]
                else:
                    explore = math.sqrt(2 * math.log(max(node.visits, 1)) / max(child.visits, 1))
                    u = node.g[int(a)] + cfg.exploration * explore
                if u > best_u:
                    best, best_u = int(a), u
            if best not in node.children:
                action = best
                break
            node = node.children[best]
        if action >= 0:
            removed = node.removed.copy()
            removed[action] = True
            child = new_node(removed, node.depth + 1)
            child.parent, child.action = node, action
            node.children[action] = child
            node = child
        while node is not None:
            node.visits += 1
            p = node.parent
            if p is not None:
                p.g[node.action] = 1.0 if node.kind == 1 else max(node.value - cfg.step, 0.0)
                if p.kind == 0:
                    p.value = max(p.rollout_value, max(p.g.values()))
            node = p
    seq: list[int] = []
    node = root
    while node is not None and node.kind == 0 and node.value > 0:
        best = max(node.g, key=node.g.get) if node.g else None
        if best is None or node.rollout_value >= node.g[best] or node.g[best] <= 0:
            seq += node.rollout
            break
        seq.append(best)
        node = node.children[best]
    return seq, evals
