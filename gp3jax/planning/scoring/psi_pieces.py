"""ψ on pieces (`gp3jax.planning.pieces`): the column of each split object replaced by the smallest logit over its
pieces, for one scene (`split_logits`) or for a pruned group whose (piece, row) units form one list
(`pooled_split_logits`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from gp3jax.nets.pointnet2 import NetConfig, regressor_frames
from gp3jax.perception import states
from gp3jax.planning import pieces, pruning
from gp3jax.planning.config import PieceConfig
from gp3jax.planning.scoring.passes import piece_pass_units, score_live
from gp3jax.types import Cloud


def split_logits(psi: Any, cloud: Cloud, vq: jax.Array, front: jax.Array, *, s: int, cfg: NetConfig,
                 chunk: int | None, split: PieceConfig, logits: jax.Array) -> jax.Array:
    """`logits` [S, S, K] with the column of each object that `pieces.split_slots` picks, rows j != that object,
    replaced by the smallest logit over its pieces: ψ(P_{j,i_p}) for the state that shows j, piece p of i and
    the background (one FPS and ball query per (j, piece) for all viewpoints). Pruned scenes, one or many, take
    `pooled_split_logits` instead."""
    xy = pruning.top_view(cloud, front)
    split_at, live = pieces.split_slots(cloud, xy, s, split)
    units = jnp.arange(split.num * s)  # unit u: piece u // S, row u % S
    per_call = None if chunk is None else max(1, chunk // vq.shape[0])
    for z in range(split_at.shape[0]):  # a few objects, each its own column
        big = split_at[z]
        piece = pieces.piece_index(cloud, xy, big, split.num)
        unit = lambda u: piece_logits(psi, cloud, piece, p=u // s, j=u % s, big=big, vq=vq, s=s, cfg=cfg)
        out = jax.vmap(unit)(units) if per_call is None else jax.lax.map(unit, units, batch_size=per_call)
        col = out.reshape(split.num, s, -1).min(0)  # [S(j), K]: min over pieces of (j, piece of big)
        logits = logits.at[:, big].set(jnp.where(piece_units(None, big, live[z], s), col, logits[:, big]))
    return logits


def piece_logits(psi: Any, cloud: Cloud, piece: jax.Array, *, p: jax.Array, j: jax.Array, big: jax.Array,
                 vq: jax.Array, s: int, cfg: NetConfig) -> jax.Array:
    """ψ logits [K] of P_{j,big_p}: object j, piece p of object `big` (`piece` [M], `pieces.piece_index`) and the
    background, from every viewpoint (one FPS and ball query for all of them)."""
    slots = jnp.arange(s)
    xyz, valid, feats = states.shared_prehensile_geometry(
        pieces.piece_cloud(cloud, piece, p), (slots != j) & (slots != big), j[None])
    return regressor_frames(psi, xyz, valid, feats[0, big][None], vq, cfg)[:, 0]


def pooled_split_logits(psi: Any, cloud: Cloud, vq: jax.Array, front: jax.Array, *, s: int, cfg: NetConfig,
                        split: PieceConfig, logits: jax.Array, relevant: jax.Array) -> jax.Array:
    """`split_logits` of a pruned group of G scenes (cloud fields [G, M, ...], vq [G, K, 7], front [G, 7], logits
    and `relevant` [G, S, S, K], `pruning.relevant_pairs`) -> [G, S, S, K]. The units that pruning left unscored
    keep their logits, since no piece of i lies in a corridor that the whole of i does not reach, and only the
    rows j with some scored viewpoint are run: for each split object, the (piece, row) units of all G scenes form
    one list scored in passes of `piece_pass_units(G, units)`, so the group runs as many passes as its units
    fill, not as many as its busiest scene needs."""
    g, k, num = relevant.shape[0], vq.shape[1], split.num
    xy = jax.vmap(pruning.top_view)(cloud, front)
    split_at, live = jax.vmap(lambda c, p: pieces.split_slots(c, p, s, split))(cloud, xy)  # [G, Z] each
    for z in range(split_at.shape[1]):  # a few objects, each its own column
        big = split_at[:, z]
        use = jax.vmap(lambda r, b, lv: piece_units(r, b, lv, s))(relevant, big, live[:, z])  # [G, S, K]
        piece = jax.vmap(lambda c, p, b: pieces.piece_index(c, p, b, num))(cloud, xy, big)  # [G, M]

        def unit(u: jax.Array) -> jax.Array:  # [K]: ψ of row j against piece p of scene n's split object
            n = u // (num * s)
            return piece_logits(psi, jax.tree.map(lambda x: x[n], cloud), piece[n], p=(u // s) % num, j=u % s,
                                big=big[n], vq=vq[n], s=s, cfg=cfg)

        rows = jnp.repeat(use.any(-1)[:, None], num, axis=1).reshape(-1)  # unit u: scene, piece, row
        out = score_live(unit, rows, piece_pass_units(g, num * s), k).reshape(g, num, s, k).min(1)
        at = jnp.arange(g)
        logits = logits.at[at, :, big].set(jnp.where(use, out, logits[at, :, big]))
    return logits


def piece_units(relevant: jax.Array | None, big: jax.Array, live: jax.Array, s: int) -> jax.Array:
    """The units of split object `big`'s column whose logits its pieces replace: every row j != big when the split
    is `live`, and with ψ pair pruning (`relevant` [S, S, K], `pruning.relevant_pairs`) only the (j, viewpoint)
    units that pruning scores: where big reaches j's corridor. -> [S, 1] bool, or [S, K] with `relevant`."""
    use = (live & (jnp.arange(s) != big))[:, None]
    if relevant is None:
        return use
    return use & relevant[:, big]
