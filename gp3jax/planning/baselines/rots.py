"""ROTS [6], reconstructed from GP3's description of it (paper II-A: "[6] extends [5] by using the cost function of
the A* search algorithm with polar histograms to select the next object to be relocated"; VI-B). The original's
exact cost terms are not available here; this is the reading used:

A* over removal sets. A node is the set of objects relocated so far; its successors relocate one more object that
is reachable in the node (a free direction in its `vfh.histogram` among the remaining objects); the goal is a node
where the target is reachable. g = relocations so far; h = the fewest remaining obstacles covering any of the
target's approach directions that the walls leave open (each must go, so h never overestimates), ties broken by
that direction's histogram cost. Every relocation uses the object's best free direction in its node. Works on
`estimate.Cylinders`, never on ground truth.
"""

from __future__ import annotations

import heapq
import itertools

import numpy as np

from gp3jax.planning.baselines import vfh
from gp3jax.planning.baselines.estimate import Cylinders
from gp3jax.types import ShelfSpec

MAX_EXPANSIONS = 4000


def heuristic(h: vfh.Histogram) -> tuple[float, float]:
    """(fewest obstacles covering an open direction of the target, that direction's histogram cost)."""
    open_dirs = np.isfinite(h.cost)
    if not open_dirs.any():
        return np.inf, np.inf
    counts = np.where(open_dirs, h.covers.sum(1), np.inf)
    k = int(np.argmin(counts + 1e-3 * np.where(open_dirs, h.cost, 0.0)))
    return float(counts[k]), float(h.cost[k])


def search(cyl: Cylinders, target: int, present: np.ndarray, views_xy: np.ndarray, shelf: ShelfSpec,
           max_expansions: int = MAX_EXPANSIONS) -> tuple[list[tuple[int, int]] | None, int, int]:
    """A* from `present` [S] bool. Returns (moves [(object, direction), ...] ending with the target's grasp, or
    None when no removal set frees the target within the budget; expansions; nodes generated)."""
    present = np.asarray(present, bool).copy()
    start = frozenset()
    tie = itertools.count()
    h0 = vfh.histogram(cyl, target, present, views_xy, shelf)
    hv, hc = heuristic(h0)
    frontier = [(hv, hc, next(tie), start, ())]
    best_g = {start: 0}
    expansions = 0
    while frontier and expansions < max_expansions:
        _, _, _, removed, path = heapq.heappop(frontier)
        now = present.copy()
        now[list(removed)] = False
        ht = vfh.histogram(cyl, target, now, views_xy, shelf)
        if ht.free.any():
            return list(path) + [(target, vfh.best_direction(ht))], expansions, len(best_g)
        expansions += 1
        g = len(removed) + 1
        for i in np.flatnonzero(now):
            if i == target:
                continue
            hi = vfh.histogram(cyl, int(i), now, views_xy, shelf)
            if not hi.free.any():
                continue
            child = removed | {int(i)}
            if best_g.get(child, np.inf) <= g:
                continue
            best_g[child] = g
            after = now.copy()
            after[i] = False
            hv, hc = heuristic(vfh.histogram(cyl, target, after, views_xy, shelf))
            if np.isfinite(hv):
                heapq.heappush(frontier, (g + hv, hc, next(tie), child, path + ((int(i), vfh.best_direction(hi)),)))
    return None, expansions, len(best_g)
