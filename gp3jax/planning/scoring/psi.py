"""ψ(P_{j,i}^{X_{q_k}}) of every (object, other object, viewpoint) of a node, in one batched call: the scene
context, the pair context (each unordered pair's FPS and ball query once for both orders and all viewpoints),
pruned to the pairs that lie in some approach corridor (one scene or a pooled group), and the samplings of one
observation combined (`aggregate_samples`). Objects scored as pieces: `gp3jax.planning.scoring.psi_pieces`.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.nets import prehensile as prehensile_net
from gp3jax.nets.pointnet2 import (NetConfig, apply_batched, regressor_frames, regressor_levels, regressor_shared,
                                   sample_backbone, transform_levels)
from gp3jax.perception import pointcloud, states
from gp3jax.planning import pruning
from gp3jax.planning.config import PieceConfig
from gp3jax.planning.scoring.inputs import CloudData, pessimism_of
from gp3jax.planning.scoring.passes import pair_pass_units, pass_scenes, score_live
from gp3jax.planning.scoring.psi_pieces import pooled_split_logits, split_logits
from gp3jax.types import Cloud


def aggregate_samples(scores: jax.Array, pessimism: jax.Array | float) -> jax.Array:
    """ψ scores of several samplings of one observation [N, ...] -> [...]: (1 - w) mean + w min, w = pessimism.
    The mean averages ψ over inputs that differ only in which points were drawn; the minimum passes a move only
    where every sampling does."""
    return (1.0 - pessimism) * scores.mean(axis=0) + pessimism * scores.min(axis=0)


def network_prehensile(params: Any, data: CloudData, removed: jax.Array, *, cfg: NetConfig, context: str,
                       chunk: int | None, rows: jax.Array | None = None, prune: float | None = None,
                       split: PieceConfig | None = None) -> jax.Array:
    """ψ(P_{j,i}^{X_{q_k}}) [S, S, K] for every (j, i, k) of a node in one batched call; with rows ([R] int
    slots j), only those: [R, S, K].

    context "scene": the paper's states, every other object of the node at feature -1; "pair": only j, i and the
    background, so the answer does not depend on the node and is exactly reusable across the tree.
    A cloud with a leading samples axis ([N, M, ...]: several samplings of one observation) is scored per sampling
    and the scores combined by `aggregate_samples` with data.pessimism (0 when None).
    prune (context "pair", all rows): a corridor margin in metres; pairs whose other object lies outside every
    corridor of theirs widened by it score 1 without the network (`pruning`; reads data.front, data.views).
    split (context "pair", all rows): score the widest objects as pieces where they are the other object
    (`pieces`; reads data.front)."""
    cloud = data.cloud
    if cloud.xyz.ndim == 3:
        one = lambda c: network_prehensile(params, replace(data, cloud=c), removed, cfg=cfg, context=context,
                                           chunk=chunk, rows=rows, prune=prune, split=split)
        return aggregate_samples(jax.vmap(one)(cloud), pessimism_of(data))
    vq = data.vq
    s = removed.shape[0]
    slots = jnp.arange(s)

    def pair_states(j, i):
        keep = (slots == j) | (slots == i)
        return jax.vmap(lambda q: states.prehensile_state(cloud, ~keep, j, i, q))(vq)

    targets = slots if rows is None else rows
    if context == "scene":  # one geometry per viewpoint: FPS and ball query once for all (j, i) of a k
        xyz, valid, feats = states.shared_prehensile_states(cloud, removed, targets, vq)
        flat = feats.reshape((-1,) + feats.shape[2:])
        per_view = None if chunk is None else max(1, chunk // vq.shape[0])
        out = jax.vmap(lambda x: regressor_shared(params["psi"], x, valid, flat, cfg, per_view))(xyz)  # [K, R*S]
        return jax.nn.sigmoid(out.T.reshape(feats.shape[:2] + (vq.shape[0],)))
    if rows is not None:
        points, valid = jax.vmap(lambda j: jax.vmap(lambda i: pair_states(j, i))(slots))(targets)  # [R, S, K, M, 4]
        return jax.nn.sigmoid(apply_batched(functools.partial(prehensile_net.logit_one, cfg=cfg), params["psi"],
                                            points, valid, chunk))
    if prune is not None:  # a group of one
        one = lambda x: x[None]
        return network_prehensile_group(params, jax.tree.map(one, data), removed[None], cfg=cfg, context=context,
                                        chunk=chunk, prune=prune, split=split)[0]
    logits = pair_logits(params["psi"], cloud, vq, s=s, cfg=cfg, chunk=chunk)
    if split is not None:
        logits = split_logits(params["psi"], cloud, vq, data.front, s=s, cfg=cfg, chunk=chunk, split=split,
                              logits=logits)
    return jax.nn.sigmoid(logits)


def network_prehensile_group(params: Any, data: CloudData, removed: jax.Array, *, cfg: NetConfig, context: str,
                             chunk: int | None, prune: float | None = None,
                             split: PieceConfig | None = None) -> jax.Array:
    """`network_prehensile` of a group of G scenes (data fields [G, ...], removed [G, S]) -> [G, S, S, K]. With
    pruning, the live (pair, viewpoint) units of all G scenes are scored as one list (`pruned_pair_logits`), and
    so are their pieces' units (`pooled_split_logits`); otherwise, and for clouds with a samples axis, each scene
    is scored as by itself."""
    cloud = data.cloud
    if prune is None or cloud.xyz.ndim == 4:
        return jax.vmap(lambda d, r: network_prehensile(params, d, r, cfg=cfg, context=context, chunk=chunk,
                                                        prune=prune, split=split))(data, removed)
    s = removed.shape[-1]
    half_width, overshoot = pruning.corridor_reach(margin=prune)
    relevant = jax.vmap(lambda d: pruning.relevant_pairs(d.cloud, d.front, d.views, s, half_width,
                                                         overshoot))(data)
    logits = pruned_pair_logits(params["psi"], cloud, data.vq, s=s, cfg=cfg, relevant=relevant)
    if split is not None:
        logits = pooled_split_logits(params["psi"], cloud, data.vq, data.front, s=s, cfg=cfg, split=split,
                                     logits=logits, relevant=relevant)
    return jax.nn.sigmoid(logits)


def pair_logits(psi: Any, cloud: Cloud, vq: jax.Array, *, s: int, cfg: NetConfig, chunk: int | None) -> jax.Array:
    """ψ logits [S, S, K] of every pair-context state. P_{j,i} and P_{i,j} show the same points (j, i and the
    background) with swapped features, in K frames that differ by rigid transforms, so each unordered pair's FPS
    and ball query run once for both orders and all viewpoints (`pointnet2.regressor_frames`).
    With ψ pair pruning, `pruned_pair_logits` scores only the relevant ordered states; the others get
    PRUNED_LOGIT."""
    slots = jnp.arange(s)

    def pair(j: jax.Array, i: jax.Array) -> jax.Array:  # logits [K, 2] of (j, i) and (i, j)
        keep = (slots == j) | (slots == i)
        xyz, valid, feats = states.shared_prehensile_geometry(cloud, ~keep, jnp.stack([j, i]))
        return regressor_frames(psi, xyz, valid, jnp.stack([feats[0, i], feats[1, j]]), vq, cfg)

    alone = lambda j: alone_logits(psi, cloud, vq, s=s, cfg=cfg, j=j)
    a, b = (jnp.asarray(v) for v in np.triu_indices(s, 1))
    per_call = None if chunk is None else max(1, chunk // (2 * vq.shape[0]))
    if per_call is None:
        off, diag = jax.vmap(pair)(a, b), jax.vmap(alone)(slots)
    else:
        off = jax.lax.map(lambda ab: pair(*ab), (a, b), batch_size=per_call)
        diag = jax.lax.map(alone, slots, batch_size=per_call)
    out = jnp.zeros((s, s, vq.shape[0]), off.dtype).at[a, b].set(off[..., 0]).at[b, a].set(off[..., 1])
    return out.at[slots, slots].set(diag)


def alone_logits(psi: Any, cloud: Cloud, vq: jax.Array, *, s: int, cfg: NetConfig, j: jax.Array) -> jax.Array:
    """ψ logits [K] of P_{j,j}: object j alone with the background, from every viewpoint (one FPS and ball query
    for all of them, `pointnet2.regressor_frames`)."""
    xyz, valid, feats = states.shared_prehensile_geometry(cloud, jnp.arange(s) != j, j[None])
    return regressor_frames(psi, xyz, valid, feats[0, j][None], vq, cfg)[:, 0]


def live_pair_states(relevant: jax.Array) -> jax.Array:
    """[..., P, K, 2] bool: the ordered pair states that ψ pair pruning scores, of `relevant` [..., S, S, K]
    (`pruning.relevant_pairs`): (j, i) from viewpoint k where i reaches j's corridor, and (i, j) where j reaches
    i's; pairs (j < i) in `np.triu_indices(S, 1)` order."""
    a, b = np.triu_indices(relevant.shape[-2], 1)
    return jnp.stack([relevant[..., a, b, :], relevant[..., b, a, :]], axis=-1)


def pruned_pair_logits(psi: Any, cloud: Cloud, vq: jax.Array, *, s: int, cfg: NetConfig,
                       relevant: jax.Array) -> jax.Array:
    """`pair_logits` on the relevant ordered pair states only (see there), for a group of G scenes at once (cloud
    fields [G, M, ...], vq [G, K, 7], relevant [G, S, S, K]) -> [G, S, S, K]; the others get PRUNED_LOGIT. A
    pair's FPS and ball query run once for both orders and every viewpoint; its states are scored one by one,
    since most live (pair, viewpoint) units have one relevant order only. The live states of all G scenes form one
    list scored in passes of `pair_pass_units(G, units)` units (2 states each), so a group runs as many passes as
    its live states fill, not G times those of its busiest scene; the objects alone are scored in calls of no more
    states than a pass."""
    slots, g, k_n = jnp.arange(s), relevant.shape[0], vq.shape[1]
    a, b = (jnp.asarray(v) for v in np.triu_indices(s, 1))
    per_scene = a.shape[0] * k_n
    per_pass = 2 * pair_pass_units(g, per_scene)
    live_state = live_pair_states(relevant).reshape(-1)  # state u: scene, pair, viewpoint, order

    # Each pair's FPS and ball query once, in the cloud's frame, for whichever of its states are scored.
    def pair_geometry(c: Cloud, j: jax.Array, i: jax.Array) -> tuple:
        xyz, valid, feats = states.shared_prehensile_geometry(c, ~((slots == j) | (slots == i)), jnp.stack([j, i]))
        return valid, jnp.stack([feats[0, i], feats[1, j]]), sample_backbone(xyz, valid, cfg)

    valid_p, feats_p, levels_p = jax.vmap(lambda c: jax.vmap(lambda j, i: pair_geometry(c, j, i))(a, b))(cloud)
    xyz = cloud.xyz.astype(jnp.float32)  # removing objects only clears validity: every pair shares the xyz

    def state(u: jax.Array) -> jax.Array:  # logit [1] of (j, i) (order 0) or (i, j) (order 1) from viewpoint k
        n, p, k, o = u // (2 * per_scene), (u % (2 * per_scene)) // (2 * k_n), (u // 2) % k_n, u % 2
        levels = transform_levels(jax.tree.map(lambda x: x[n, p], levels_p), vq[n, k])
        return regressor_levels(psi, pointcloud.transform(xyz[n], vq[n, k]), valid_p[n, p], feats_p[n, p, o][None],
                                levels, cfg)

    off = score_live(state, live_state, per_pass, 1).reshape(g, a.shape[0], k_n, 2)

    def scene(x: tuple) -> jax.Array:
        c, q, o = x
        diag = jax.vmap(lambda j: alone_logits(psi, c, q, s=s, cfg=cfg, j=j))(slots)
        full = jnp.zeros((s, s, k_n), jnp.float32).at[a, b].set(o[..., 0]).at[b, a].set(o[..., 1])
        return full.at[slots, slots].set(diag)

    return jax.lax.map(scene, (cloud, vq, off), batch_size=pass_scenes(g, s, k_n, s * k_n))


def pruned_root_cost(data: CloudData, num_slots: int, margin: float) -> jax.Array:
    """The ordered pair states that ψ pair pruning scores for one scene's cloud (summed over its samplings,
    if it has a leading samples axis): what its number of passes grows with (`PrehensileScorer.root_cost`)."""
    cloud = data.cloud
    if cloud.xyz.ndim == 3:
        return jax.vmap(lambda c: pruned_root_cost(replace(data, cloud=c), num_slots, margin))(cloud).sum()
    rel = pruning.relevant_pairs(cloud, data.front, data.views, num_slots, *pruning.corridor_reach(margin=margin))
    return live_pair_states(rel).sum().astype(jnp.int32)
