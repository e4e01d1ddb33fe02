"""Pass sizes of the pruned ψ and pooled φ scorings, and the pass loop they share (`score_live`).

A pruned scoring runs the live units of a list (pair-viewpoints, piece-rows or node slots) in passes of a fixed
number of units, as many passes as the live units fill; the constants below set those sizes as fractions of the
units, and `pair_call_states` gives the largest call one ψ scoring makes (`PrehensileScorer.root_states`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.planning.config import PieceConfig


PRUNED_LOGIT = 30.0
"""The ψ logit of a pruned pair: sigmoid 1.0 in float32."""

PRUNE_CAPACITY = 0.125
"""(pair, viewpoint) units (2 states each) scored per pass when pruning, as a fraction of all of them; only
the relevant states of the live units are scored (`pruned_pair_logits`). This is one scene's pass; scenes scored
together pool their states (`pair_pass_units`)."""

PIECE_CAPACITY = 0.25
"""(piece, row) units of a split object scored per pass when pruning, as a fraction of all of them: a few
passes cover the rows that the corridors make relevant to the widest object."""

PIECE_SHARE = 1 / 9
"""(piece, row) units that each scene of a pooled group adds to a pass of its pieces (`pooled_split_logits`), as
a fraction of its units, chosen so that a group's piece pass holds no more states than its pair pass."""

POOL_SHARE = 1 / 32
"""(pair, viewpoint) units that each scene of a pooled group adds to a pass, as a fraction of its units: G scenes
scored together (`pruned_pair_logits`) run passes of G x `pass_units(POOL_SHARE, units)` units, so that a group
wastes less than one pass in all, however its live units fall among its scenes."""

PRIORITY_SHARE = 0.25
"""φ states a node adds to a pass of `network_priority_group`, as a fraction of its slots: a node's movable
slots are few, so a call's nodes mostly fit one pass; a busier call runs more."""


def pass_units(capacity: float, units: int) -> int:
    """Units scored per pass of a pruned scoring over `units` candidates: ceil(capacity * units), at least 1."""
    return max(1, int(np.ceil(capacity * units)))


def pair_pass_units(group: int, units: int) -> int:
    """(pair, viewpoint) units per pass when `group` scenes of `units` each are pruned together: their pooled share,
    and at least one scene's pass (`PRUNE_CAPACITY`), so that a single scene is not scored in tiny calls."""
    return max(group * pass_units(POOL_SHARE, units), pass_units(PRUNE_CAPACITY, units))


def piece_pass_units(group: int, units: int) -> int:
    """(piece, row) units per pass when `group` scenes of `units` each are pooled: their shares, and at least one
    scene's pass (`PIECE_CAPACITY`)."""
    return max(group * pass_units(PIECE_SHARE, units), pass_units(PIECE_CAPACITY, units))


def pass_scenes(group: int, s: int, k: int, scene_states: int) -> int:
    """Scenes of a pruned group of `group` (S slots, K viewpoints) per call of a side scoring that takes
    `scene_states` ψ states a scene: as many as fit in one pair pass's states (`pair_pass_units`, 2 states a
    unit), at least 1 and at most the group."""
    return max(1, min(group, 2 * pair_pass_units(group, s * (s - 1) // 2 * k) // scene_states))


def priority_share(num_slots: int) -> int:
    """φ states a node adds to a pooled pass (`PriorityScorer.states` of the group scorer)."""
    return pass_units(PRIORITY_SHARE, num_slots)


def score_live(unit: Any, live: jax.Array, per_pass: int, width: int) -> jax.Array:
    """unit(u) -> [width] for the live units u of `live` [U] bool only, in passes of `per_pass` units (a while
    loop: as many passes as there are live units); the other rows hold PRUNED_LOGIT. -> [U, width]"""
    units = live.shape[0]
    cap = max(1, min(per_pass, units))
    passes = -(-units // cap)
    n = live.sum()
    # Live units first; the tail is padded with a spare row (index `units`) that is dropped at the end.
    order = jnp.concatenate([jnp.argsort(~live, stable=True), jnp.full(passes * cap - units, units)])

    def one_pass(carry: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        c, out = carry
        idx = jax.lax.dynamic_slice(order, (c * cap,), (cap,))
        ok = (c * cap + jnp.arange(cap)) < n
        got = jax.vmap(lambda u: unit(jnp.minimum(u, units - 1)))(idx)
        return c + 1, out.at[idx].set(jnp.where(ok[:, None], got, PRUNED_LOGIT))

    init = jnp.full((units + 1, width), PRUNED_LOGIT, jnp.float32)
    _, out = jax.lax.while_loop(lambda carry: carry[0] * cap < n, one_pass, (jnp.int32(0), init))
    return out[:units]


def pair_call_states(num_slots: int, num_views: int, *, chunk: int | None, pruned: bool,
                     split: PieceConfig | None, pooled: bool = False) -> int:
    """The network states of the largest batched call of one pair-context ψ scoring (`PrehensileScorer.root_states`):
    the ordered pairs from every viewpoint (in chunks, or in passes of PRUNE_CAPACITY units when pruned), the
    objects alone, and the (piece, row) units of a split object (in passes of PIECE_CAPACITY when pruned).
    pooled: what one scene adds to the calls of a group pruned together (`network_prehensile_group`): its
    POOL_SHARE of a pair pass or its PIECE_SHARE of a piece pass, the larger, since the group scores its objects
    alone in calls no larger than a pair pass."""
    s, k = num_slots, num_views
    units = s * (s - 1) // 2 * k
    if pruned and pooled:
        share = 2 * pass_units(POOL_SHARE, units)
        return share if split is None else max(share, pass_units(PIECE_SHARE, split.num * s) * k)
    if pruned:
        calls = [2 * pass_units(PRUNE_CAPACITY, units), s * k]
        if split is not None:
            calls.append(pass_units(PIECE_CAPACITY, split.num * s) * k)
        return max(calls)
    per_call = None if chunk is None else max(1, chunk // (2 * k))
    calls = [2 * units if per_call is None else 2 * k * per_call, s * k if per_call is None else k * per_call]
    if split is not None:
        calls.append(split.num * s * k if chunk is None else k * max(1, chunk // k))
    return max(calls)
