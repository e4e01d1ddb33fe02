"""The prehensile decision of eq. (2), from ψ outputs or oracle answers. Pure JAX.

`scores[j, i, k]` is ψ(P_{j,i}^{X_{q_k}}): the belief that approaching object j from viewpoint k leaves object i
untouched (i != j), or that j can be grasped at that angle at all (i == j). Object j is prehensile in node X when

  physical (default):  there is one viewpoint k from which every object i still in X passes  (∃k ∀i);
  literal:             every object i passes from some viewpoint, not necessarily the same   (∀i ∃k),
  joint:               there is one viewpoint k whose product of scores over every object i passes (∃k Π_i),

the second being eq. (2) as printed. A gripper follows one straight line, so only the first and third are physically
sound; the literal reading is kept as an option. "joint" reads calibrated scores as independent probabilities that
each pair stays untouched, so the product is the probability that the whole move is collision-free: two neighbours
at 0.6 each pass "physical" but not "joint" (0.36). Where scores are 0 or 1 (the oracle) it equals "physical", and it
never passes a move that "physical" rejects. The self term i == j always takes part.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gp3jax.planning.config import DECISION_MODES as MODES


def decide(scores: jax.Array, present: jax.Array, j: jax.Array, mode: str = "physical",
           threshold: float = 0.5) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Decision for one object j.

    scores: [S, K] scores[i, k] for this j; present: [S] bool slots in the node; j: int slot.
    Returns (prehensile: bool, views: [K] bool viewpoints free of every present object, best: int viewpoint with
    the largest worst-case margin ("joint": the largest product), preferring free viewpoints).
    """
    if mode not in MODES:
        raise ValueError(f"unknown decision mode {mode!r}: expected one of {MODES}")
    slots = jnp.arange(scores.shape[0])
    relevant = (present | (slots == j))[:, None]
    if mode == "joint":
        margin = jnp.where(relevant, scores, 1.0).prod(axis=0)  # [K]
        views = margin > threshold
        ok = views.any()
    else:
        passed = (scores > threshold) | ~relevant  # [S, K]
        views = passed.all(axis=0)
        ok = views.any() if mode == "physical" else passed.any(axis=1).all()
        margin = jnp.where(relevant, scores, jnp.inf).min(axis=0)  # [K]
    best = jnp.argmax(jnp.where(views, margin + 2.0, margin))
    return ok & present[j], views & present[j], best.astype(jnp.int32)


def decide_all(scores: jax.Array, present: jax.Array, mode: str = "physical",
               threshold: float = 0.5) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Decisions for every object: scores [S, S, K] -> prehensile [S], views [S, K], best [S].

    Absent slots are never prehensile."""
    s = scores.shape[0]
    return jax.vmap(lambda sc, j: decide(sc, present, j, mode, threshold))(scores, jnp.arange(s))


def target_after_removal(scores_t: jax.Array, present: jax.Array, t: jax.Array, mode: str = "physical",
                         threshold: float = 0.5) -> jax.Array:
    """For each slot i: is the target t prehensile once i is removed as well? scores_t: [S, K]. Returns [S]."""
    s = scores_t.shape[0]
    removed_one = present[None, :] & ~jnp.eye(s, dtype=bool)
    return jax.vmap(lambda p: decide(scores_t, p, t, mode, threshold)[0])(removed_one)
