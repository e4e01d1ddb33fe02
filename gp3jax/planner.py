"""The planner API: GP3 search on ψ/φ networks or on the geometric oracle, for one scene or a batch, and the
closed loop that relocates the first planned object, re-observes and re-plans.

    planner = Planner.with_oracle()                     # perfect ψ, heuristic φ, from ground truth
    plan = planner.plan(cloud, target, scene=spec)      # -> PlanResult
    plans = planner.plan_batch(clouds, targets, scenes=specs)

Objects are identified by their slot (the index in `SceneSpec.objects`, which is also `Cloud.obj`).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax import mcts, oracle, pieces, pointcloud, pruning, sensing, states
from gp3jax.decision import decide_all
from gp3jax.geometry import PAPER_ANGLES
from gp3jax.nets import prehensile as prehensile_net
from gp3jax.nets.pointnet2 import (NetConfig, apply_batched, regressor_frames, regressor_levels, regressor_shared,
                                   sample_backbone, transform_levels)
from gp3jax.types import Cloud, Observation, SceneSpec, ShelfSpec


def oracle_priority(params: Any, data: Any, removed: jax.Array, scores: jax.Array, present: jax.Array,
                    target: jax.Array, step: float = 0.1, penalty: float = 0.1) -> jax.Array:
    """A φ stand-in computed from exact pair answers: -p for a non-prehensile object; otherwise
    1 - step * (fewest blockers the target would still have at any of its graspable viewpoints once the object
    is relocated). It is 1 exactly when relocating the object makes the target prehensile, as φ would be."""
    s = present.shape[0]
    slots = jnp.arange(s)
    ok, _, _ = decide_all(scores, present)
    blocks = scores[target] <= 0.5  # [S, K]: i blocks the target at k (row t: t cannot be grasped at k)
    others = (present & (slots != target))[:, None] & blocks
    left = others.sum(0)[None, :] - others  # [S(i), K]: blockers left at k once i is gone
    graspable = ~blocks[target]
    fewest = jnp.where(graspable[None, :], left, s + 1).min(axis=1)
    value = jnp.maximum(1.0 - step * fewest, 0.0)
    return jnp.where(ok, value, -penalty)


def _oracle_table(params: Any, data: Any, removed: jax.Array) -> jax.Array:
    return data["table"]


ORACLE_EVALUATOR = mcts.Evaluator(prehensile=_oracle_table, priority=oracle_priority, reuse_prehensile=True)

PREHENSILE_CONTEXTS = ("scene", "pair")


def aggregate_samples(scores: jax.Array, pessimism: jax.Array | float) -> jax.Array:
    """ψ scores of several samplings of one observation [N, ...] -> [...]: (1 - w) mean + w min, w = pessimism.
    The mean averages ψ over inputs that differ only in which points were drawn; the minimum passes a move only
    where every sampling does."""
    return (1.0 - pessimism) * scores.mean(axis=0) + pessimism * scores.min(axis=0)


def _network_prehensile(params: Any, data: Any, removed: jax.Array, cfg: NetConfig, context: str,
                        chunk: int | None, rows: jax.Array | None = None, prune: float | None = None,
                        split: pieces.PieceConfig | None = None) -> jax.Array:
    """ψ(P_{j,i}^{X_{q_k}}) [S, S, K] for every (j, i, k) of a node in one batched call; with rows ([R] int
    slots j), only those: [R, S, K].

    context "scene": the paper's states, every other object of the node at feature -1; "pair": only j, i and the
    background, so the answer does not depend on the node and is exactly reusable across the tree.
    A cloud with a leading samples axis ([N, M, ...]: several samplings of one observation) is scored per sampling
    and the scores combined by `aggregate_samples` with data["pessimism"] (0 when absent).
    prune (context "pair", all rows): a corridor margin in metres; pairs whose other object lies outside every
    corridor of theirs widened by it score 1 without the network (`pruning`; needs data["front"], data["views"]).
    split (context "pair", all rows): score the widest objects as pieces where they are the other object
    (`pieces`; needs data["front"])."""
    cloud = data["cloud"]
    if cloud.xyz.ndim == 3:
        one = lambda c: _network_prehensile(params, dict(data, cloud=c), removed, cfg, context, chunk, rows, prune,
                                            split)
        return aggregate_samples(jax.vmap(one)(cloud), data.get("pessimism", 0.0))
    vq = data["vq"]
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
        return _network_prehensile_group(params, jax.tree.map(one, data), removed[None], cfg, context, chunk,
                                         prune, split)[0]
    logits = _pair_logits(params["psi"], cloud, vq, s, cfg, chunk)
    if split is not None:
        logits = _split_logits(params["psi"], cloud, vq, data["front"], s, cfg, chunk, split, logits)
    return jax.nn.sigmoid(logits)


def _network_prehensile_group(params: Any, data: Any, removed: jax.Array, cfg: NetConfig, context: str,
                              chunk: int | None, prune: float | None = None,
                              split: pieces.PieceConfig | None = None) -> jax.Array:
    """`_network_prehensile` of a group of G scenes (data fields [G, ...], removed [G, S]) -> [G, S, S, K]. With
    pruning, the live (pair, viewpoint) units of all G scenes are scored as one list (`_pruned_pair_logits`), and
    so are their pieces' units (`_pooled_split_logits`); otherwise, and for clouds with a samples axis, each scene
    is scored as by itself."""
    cloud = data["cloud"]
    if prune is None or cloud.xyz.ndim == 4:
        return jax.vmap(lambda d, r: _network_prehensile(params, d, r, cfg, context, chunk, prune=prune,
                                                         split=split))(data, removed)
    s = removed.shape[-1]
    half_width, overshoot = pruning.corridor_reach(margin=prune)
    relevant = jax.vmap(lambda d: pruning.relevant_pairs(d["cloud"], d["front"], d["views"], s, half_width,
                                                         overshoot))(data)
    logits = _pruned_pair_logits(params["psi"], cloud, data["vq"], s, cfg, relevant)
    if split is not None:
        logits = _pooled_split_logits(params["psi"], cloud, data["vq"], data["front"], s, cfg, split, logits,
                                      relevant)
    return jax.nn.sigmoid(logits)


PRUNED_LOGIT = 30.0
"""The ψ logit of a pruned pair: sigmoid 1.0 in float32."""
PRUNE_CAPACITY = 0.125
"""(pair, viewpoint) units (2 states each) scored per pass when pruning, as a fraction of all of them. 34-52 % of
the units of scenario 1-3 scenes have a relevant order (seeds 5000-5011), and only the relevant states of those
are scored (`_pruned_pair_logits`). This is one scene's pass; scenes scored together pool their states
(`pair_pass_units`)."""


def _pair_logits(psi: Any, cloud: Cloud, vq: jax.Array, s: int, cfg: NetConfig, chunk: int | None) -> jax.Array:
    """ψ logits [S, S, K] of every pair-context state. P_{j,i} and P_{i,j} show the same points (j, i and the
    background) with swapped features, in K frames that differ by rigid transforms, so each unordered pair's FPS
    and ball query run once for both orders and all viewpoints (`pointnet2.regressor_frames`).
    With ψ pair pruning, `_pruned_pair_logits` scores only the relevant ordered states; the others get
    PRUNED_LOGIT."""
    slots = jnp.arange(s)

    def pair(j: jax.Array, i: jax.Array) -> jax.Array:  # logits [K, 2] of (j, i) and (i, j)
        keep = (slots == j) | (slots == i)
        xyz, valid, feats = states.shared_prehensile_geometry(cloud, ~keep, jnp.stack([j, i]))
        return regressor_frames(psi, xyz, valid, jnp.stack([feats[0, i], feats[1, j]]), vq, cfg)

    alone = functools.partial(_alone_logits, psi, cloud, vq, s, cfg)
    a, b = (jnp.asarray(v) for v in np.triu_indices(s, 1))
    per_call = None if chunk is None else max(1, chunk // (2 * vq.shape[0]))
    if per_call is None:
        off, diag = jax.vmap(pair)(a, b), jax.vmap(alone)(slots)
    else:
        off = jax.lax.map(lambda ab: pair(*ab), (a, b), batch_size=per_call)
        diag = jax.lax.map(alone, slots, batch_size=per_call)
    out = jnp.zeros((s, s, vq.shape[0]), off.dtype).at[a, b].set(off[..., 0]).at[b, a].set(off[..., 1])
    return out.at[slots, slots].set(diag)


def _split_logits(psi: Any, cloud: Cloud, vq: jax.Array, front: jax.Array, s: int, cfg: NetConfig,
                  chunk: int | None, split: pieces.PieceConfig, logits: jax.Array) -> jax.Array:
    """`logits` [S, S, K] with the column of each object that `pieces.split_slots` picks, rows j != that object,
    replaced by the smallest logit over its pieces: ψ(P_{j,i_p}) for the state that shows j, piece p of i and
    the background (one FPS and ball query per (j, piece) for all viewpoints). Pruned scenes, one or many, take
    `_pooled_split_logits` instead."""
    xy = pruning.top_view(cloud, front)
    split_at, live = pieces.split_slots(cloud, xy, s, split)
    units = jnp.arange(split.num * s)  # unit u: piece u // S, row u % S
    per_call = None if chunk is None else max(1, chunk // vq.shape[0])
    for z in range(split_at.shape[0]):  # a few objects, each its own column
        big = split_at[z]
        piece = pieces.piece_index(cloud, xy, big, split.num)
        unit = lambda u: _piece_logits(psi, cloud, piece, u // s, u % s, big, vq, s, cfg)
        out = jax.vmap(unit)(units) if per_call is None else jax.lax.map(unit, units, batch_size=per_call)
        col = out.reshape(split.num, s, -1).min(0)  # [S(j), K]: min over pieces of (j, piece of big)
        logits = logits.at[:, big].set(jnp.where(piece_units(None, big, live[z], s), col, logits[:, big]))
    return logits


def _piece_logits(psi: Any, cloud: Cloud, piece: jax.Array, p: jax.Array, j: jax.Array, big: jax.Array,
                  vq: jax.Array, s: int, cfg: NetConfig) -> jax.Array:
    """ψ logits [K] of P_{j,big_p}: object j, piece p of object `big` (`piece` [M], `pieces.piece_index`) and the
    background, from every viewpoint (one FPS and ball query for all of them)."""
    slots = jnp.arange(s)
    xyz, valid, feats = states.shared_prehensile_geometry(
        pieces.piece_cloud(cloud, piece, p), (slots != j) & (slots != big), j[None])
    return regressor_frames(psi, xyz, valid, feats[0, big][None], vq, cfg)[:, 0]


PIECE_SHARE = 1 / 9
"""(piece, row) units that each scene of a pooled group adds to a pass of its pieces (`_pooled_split_logits`), as
a fraction of its units: 4 of 36 (three pieces, 12 rows), so that 34 scenes' passes (136 units, 952 states) stay
within a pair pass (1,020 states)."""


def piece_pass_units(group: int, units: int) -> int:
    """(piece, row) units per pass when `group` scenes of `units` each are pooled: their shares, and at least one
    scene's pass (`PIECE_CAPACITY`)."""
    return max(group * pass_units(PIECE_SHARE, units), pass_units(PIECE_CAPACITY, units))


def _pooled_split_logits(psi: Any, cloud: Cloud, vq: jax.Array, front: jax.Array, s: int, cfg: NetConfig,
                         split: pieces.PieceConfig, logits: jax.Array, relevant: jax.Array) -> jax.Array:
    """`_split_logits` of a pruned group of G scenes (cloud fields [G, M, ...], vq [G, K, 7], front [G, 7], logits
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
        use = jax.vmap(lambda r, b, l: piece_units(r, b, l, s))(relevant, big, live[:, z])  # [G, S, K]
        piece = jax.vmap(lambda c, p, b: pieces.piece_index(c, p, b, num))(cloud, xy, big)  # [G, M]

        def unit(u: jax.Array) -> jax.Array:  # [K]: ψ of row j against piece p of scene n's split object
            n = u // (num * s)
            return _piece_logits(psi, jax.tree.map(lambda x: x[n], cloud), piece[n], (u // s) % num, u % s,
                                 big[n], vq[n], s, cfg)

        rows = jnp.repeat(use.any(-1)[:, None], num, axis=1).reshape(-1)  # unit u: scene, piece, row
        out = _score_live(unit, rows, piece_pass_units(g, num * s), k).reshape(g, num, s, k).min(1)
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


def _alone_logits(psi: Any, cloud: Cloud, vq: jax.Array, s: int, cfg: NetConfig, j: jax.Array) -> jax.Array:
    """ψ logits [K] of P_{j,j}: object j alone with the background, from every viewpoint (one FPS and ball query
    for all of them, `pointnet2.regressor_frames`)."""
    xyz, valid, feats = states.shared_prehensile_geometry(cloud, jnp.arange(s) != j, j[None])
    return regressor_frames(psi, xyz, valid, feats[0, j][None], vq, cfg)[:, 0]


PIECE_CAPACITY = 0.25
"""(piece, row) units of a split object scored per pass when pruning: 6-9 of a 12-object scene's 11 rows are
relevant to its widest object (scenarios 1-3, seeds 5000-5007): two or three passes of 9 units (3 rows) of 36."""


def pass_units(capacity: float, units: int) -> int:
    """Units scored per pass of a pruned scoring over `units` candidates: ceil(capacity * units), at least 1."""
    return max(1, int(np.ceil(capacity * units)))


def _score_live(unit: Any, live: jax.Array, per_pass: int, width: int) -> jax.Array:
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


POOL_SHARE = 1 / 32
"""(pair, viewpoint) units that each scene of a pooled group adds to a pass, as a fraction of its units: G scenes
scored together (`_pruned_pair_logits`) run passes of G x `pass_units(POOL_SHARE, units)` units, so that a group
wastes less than one pass in all, however its live units fall among its scenes."""


def pair_pass_units(group: int, units: int) -> int:
    """(pair, viewpoint) units per pass when `group` scenes of `units` each are pruned together: their pooled share,
    and at least one scene's pass (`PRUNE_CAPACITY`), so that a single scene is not scored in tiny calls."""
    return max(group * pass_units(POOL_SHARE, units), pass_units(PRUNE_CAPACITY, units))


def pass_scenes(group: int, s: int, k: int, scene_states: int) -> int:
    """Scenes of a pruned group of `group` (S slots, K viewpoints) per call of a side scoring that takes
    `scene_states` ψ states a scene: as many as fit in one pair pass's states (`pair_pass_units`, 2 states a
    unit), at least 1 and at most the group."""
    return max(1, min(group, 2 * pair_pass_units(group, s * (s - 1) // 2 * k) // scene_states))


def live_pair_states(relevant: jax.Array) -> jax.Array:
    """[..., P, K, 2] bool: the ordered pair states that ψ pair pruning scores, of `relevant` [..., S, S, K]
    (`pruning.relevant_pairs`): (j, i) from viewpoint k where i reaches j's corridor, and (i, j) where j reaches
    i's; pairs (j < i) in `np.triu_indices(S, 1)` order."""
    a, b = np.triu_indices(relevant.shape[-2], 1)
    return jnp.stack([relevant[..., a, b, :], relevant[..., b, a, :]], axis=-1)


def _pruned_pair_logits(psi: Any, cloud: Cloud, vq: jax.Array, s: int, cfg: NetConfig,
                        relevant: jax.Array) -> jax.Array:
    """`_pair_logits` on the relevant ordered pair states only (see there), for a group of G scenes at once (cloud
    fields [G, M, ...], vq [G, K, 7], relevant [G, S, S, K]) -> [G, S, S, K]; the others get PRUNED_LOGIT. A
    pair's FPS and ball query run once for both orders and every viewpoint; its states are scored one by one,
    since most live (pair, viewpoint) units have one relevant order only (111 of 180 a scene, the benchmark's
    eight scenes at M = 256). The live states of all G scenes form one list scored in passes of
    `pair_pass_units(G, units)` units (2 states each), so a group runs as many passes as its live states fill, not
    G times those of its busiest scene; the objects alone are scored in calls of no more states than a pass."""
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

    off = _score_live(state, live_state, per_pass, 1).reshape(g, a.shape[0], k_n, 2)

    def scene(x: tuple) -> jax.Array:
        c, q, o = x
        diag = jax.vmap(lambda j: _alone_logits(psi, c, q, s, cfg, j))(slots)
        full = jnp.zeros((s, s, k_n), jnp.float32).at[a, b].set(o[..., 0]).at[b, a].set(o[..., 1])
        return full.at[slots, slots].set(diag)

    return jax.lax.map(scene, (cloud, vq, off), batch_size=pass_scenes(g, s, k_n, s * k_n))


def _network_priority(params: Any, data: Any, removed: jax.Array, scores: jax.Array, present: jax.Array,
                      target: jax.Array, cfg: NetConfig, chunk: int | None) -> jax.Array:
    """φ(Q_{t,i}^X) [S] for every slot i of a node in one batched call; the S states share their points, so FPS
    and ball query run once. Of several samplings ([N, M, ...]) φ reads the first."""
    xyz, valid, feats = states.shared_priority_states(pointcloud.first_sampling(data["cloud"]), removed, target)
    return regressor_shared(params["phi"], xyz, valid, feats, cfg, chunk)


PRIORITY_SHARE = 0.25
"""φ states a node adds to a pass of `_network_priority_group`, as a fraction of its slots: 3 of 12. The nodes
that the benchmark's eight scenes evaluated had 2.3 movable slots each on average (small random nets, M = 128, 32
simulations), so a call's nodes mostly fit one pass; a busier call runs more."""


def priority_share(num_slots: int) -> int:
    """φ states a node adds to a pooled pass (`mcts.Evaluator.priority_states` of the group scorer)."""
    return pass_units(PRIORITY_SHARE, num_slots)


def _network_priority_group(params: Any, data: Any, removed: jax.Array, scores: jax.Array, present: jax.Array,
                            target: jax.Array, live: jax.Array, cfg: NetConfig) -> jax.Array:
    """φ(Q_{t,i}^X) [W, S] of the live slots (live [W, S]) of W nodes (data fields [W, ...], removed [W, S],
    target [W]; scores and present unread); the other slots hold PRUNED_LOGIT. Each node's FPS and ball query run
    once; the live (node, slot) states of all W nodes form one list scored in passes of PRIORITY_SHARE of the
    W x S states, so the work grows with the slots the search reads, not with all of them."""
    w, s = live.shape
    xyz, valid, feats = jax.vmap(lambda d, r, t: states.shared_priority_states(
        pointcloud.first_sampling(d["cloud"]), r, t))(data, removed, target)
    levels = jax.vmap(lambda x, v: sample_backbone(x, v, cfg))(xyz, valid)

    def unit(u: jax.Array) -> jax.Array:  # [1]: φ of slot u % S of node u // S
        n, i = u // s, u % s
        return regressor_levels(params["phi"], xyz[n], valid[n], feats[n, i][None],
                                jax.tree.map(lambda x: x[n], levels), cfg)

    return _score_live(unit, live.reshape(-1), pass_units(PRIORITY_SHARE, w * s), 1).reshape(w, s)


@functools.lru_cache(maxsize=32)
def network_evaluator(psi_cfg: NetConfig, phi_cfg: NetConfig, num_slots: int, num_views: int,
                      context: str = "scene", reuse: bool = False, chunk: int | None = None,
                      prune: float | None = None, split: pieces.PieceConfig | None = None) -> mcts.Evaluator:
    """The Evaluator of ψ and φ networks (cached, so equal settings share one compiled search).

    reuse: score pairs once at the root. Exact with context "pair"; an approximation with "scene" (the other
    objects a state shows change as the tree removes them). prune: skip pairs outside the approach corridors
    widened by this margin (metres; context "pair" only; `pruning`), None to score every pair. split: score the
    widest objects as pieces where they are in the way (`pieces`; context "pair" only), None for whole objects."""
    if context not in PREHENSILE_CONTEXTS:
        raise ValueError(f"unknown prehensile context {context!r}: expected one of {PREHENSILE_CONTEXTS}")
    if prune is not None and context != "pair":
        raise ValueError("ψ pruning (prune=...) needs the 'pair' context, whose states show only j, i and the "
                         "background")
    if split is not None and context != "pair":
        raise ValueError("ψ on object pieces (split=...) needs the 'pair' context, whose states show only j, i and "
                         "the background")
    extra = 0 if split is None else min(split.objects, num_slots) * split.num * num_slots * num_views
    root = 0 if context == "scene" else pair_call_states(num_slots, num_views, chunk, prune is not None, split,
                                                         pooled=prune is not None)
    return mcts.Evaluator(
        prehensile=functools.partial(_network_prehensile, cfg=psi_cfg, context=context, chunk=chunk, prune=prune,
                                     split=split),
        prehensile_group=None if prune is None else functools.partial(
            _network_prehensile_group, cfg=psi_cfg, context=context, chunk=chunk, prune=prune, split=split),
        priority=functools.partial(_network_priority, cfg=phi_cfg, chunk=chunk),
        priority_group=functools.partial(_network_priority_group, cfg=phi_cfg),
        reuse_prehensile=reuse,
        prehensile_states=num_slots * num_slots * num_views + extra,
        priority_states=priority_share(num_slots),
        root_states=root,
        root_cost=None if prune is None else functools.partial(pruned_root_cost, num_slots=num_slots, margin=prune),
    )


def pruned_root_cost(data: Any, num_slots: int, margin: float) -> jax.Array:
    """The ordered pair states that ψ pair pruning scores for one scene's cloud (summed over its samplings,
    if it has a leading samples axis): what its number of passes grows with (`mcts.Evaluator.root_cost`)."""
    cloud = data["cloud"]
    if cloud.xyz.ndim == 3:
        return jax.vmap(lambda c: pruned_root_cost(dict(data, cloud=c), num_slots, margin))(cloud).sum()
    rel = pruning.relevant_pairs(cloud, data["front"], data["views"], num_slots, *pruning.corridor_reach(margin=margin))
    return live_pair_states(rel).sum().astype(jnp.int32)


def pair_call_states(num_slots: int, num_views: int, chunk: int | None, pruned: bool,
                     split: pieces.PieceConfig | None, pooled: bool = False) -> int:
    """The network states of the largest batched call of one pair-context ψ scoring (`mcts.Evaluator.root_states`):
    the ordered pairs from every viewpoint (in chunks, or in passes of PRUNE_CAPACITY units when pruned), the
    objects alone, and the (piece, row) units of a split object (in passes of PIECE_CAPACITY when pruned).
    pooled: what one scene adds to the calls of a group pruned together (`_network_prehensile_group`): its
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


def view_support(scores: jax.Array) -> jax.Array:
    """ψ scores [..., K] (viewpoints in order of angle) -> min(ψ_k, max(ψ_{k-1}, ψ_{k+1})): a score counts only as
    far as a neighbouring viewpoint supports it (the end viewpoints have one neighbour)."""
    low = jnp.full_like(scores[..., :1], -jnp.inf)
    left = jnp.concatenate([low, scores[..., :-1]], axis=-1)
    right = jnp.concatenate([scores[..., 1:], low], axis=-1)
    return jnp.minimum(scores, jnp.maximum(left, right))


def _tabled_prehensile(params: Any, data: Any, removed: jax.Array) -> jax.Array:
    return aggregate_samples(data["psi"], data["pessimism"])


@functools.lru_cache(maxsize=32)
def tabled_evaluator(ev: mcts.Evaluator) -> mcts.Evaluator:
    """`ev` with its ψ scores read from data["psi"] ([N, S, S, K]: per sampling, scored once before the search
    by `psi_table`) instead of computed in the search. Exact for an evaluator that reuses its root scores: the
    planner then scores ψ once per scene, however many searches its fallback ladder runs. A table read scores no
    network states, so the search reads every root's at once (`mcts.score_roots`)."""
    return dataclasses.replace(ev, prehensile=_tabled_prehensile, reuse_prehensile=True, prehensile_states=0,
                               root_states=0, root_cost=None, prehensile_group=None)


@functools.lru_cache(maxsize=32)
def psi_table(ev: mcts.Evaluator, max_states: int = 0) -> Callable:
    """jit-compiled (params, data, removed) -> [B, N, S, S, K]: `ev`'s root ψ scores of a batch of scenes, per
    sampling of each scene's cloud (data["cloud"] fields [B, N, M, ...]).

    max_states: ψ states scored at once (`SearchConfig.eval_states`). The B x N tables are scored
    `mcts.group_size` at a time, so that memory stays bounded however many scenes a batch holds; 0 scores every
    table at once."""
    def all_tables(params, data, removed):
        b, n = jax.tree.leaves(data["cloud"])[0].shape[:2]
        per_sampling = lambda x: jnp.repeat(x, n, axis=0)  # [B, ...] -> [B * N, ...], scene-major like the clouds
        rows = jax.tree.map(per_sampling, {k: v for k, v in data.items() if k != "cloud"})
        clouds = jax.tree.map(lambda x: x.reshape((b * n,) + x.shape[2:]), data["cloud"])
        tables = mcts.map_roots(ev, max_states, params, dict(rows, cloud=clouds), per_sampling(removed))
        return tables.reshape((b, n) + tables.shape[1:])

    return jax.jit(all_tables)


def _vetoed_pairs(data: dict, margin: float, num_slots: int, min_points: int) -> jax.Array:
    """[S, S, K] bool: the pairs `pruning.blocked_pairs` finds blocked in some sampling of one scene's cloud
    (data["cloud"] fields [N, M, ...])."""
    def one(cloud: Cloud) -> jax.Array:
        return pruning.blocked_pairs(cloud, data["front"], data["views"], num_slots, margin, min_points)

    return jax.vmap(one)(data["cloud"]).any(0)


@functools.partial(jax.jit, static_argnums=(1, 2, 3))
def _veto_table(data: dict, margin: float, num_slots: int, min_points: int) -> jax.Array:
    """[B, S, S, K] bool: `_vetoed_pairs` of a batch of scenes (data fields [B, ...])."""
    return jax.vmap(lambda d: _vetoed_pairs(d, margin, num_slots, min_points))(data)


def _vetoed_prehensile(params: Any, data: Any, removed: jax.Array, prehensile: Callable, margin: float,
                       num_slots: int, min_points: int) -> jax.Array:
    """`prehensile`'s node scores [S, S, K], 0 where `_vetoed_pairs` finds the pair blocked: a node's objects keep
    their points, so the root's veto holds at every node."""
    return jnp.where(_vetoed_pairs(data, margin, num_slots, min_points), 0.0, prehensile(params, data, removed))


@functools.lru_cache(maxsize=32)
def vetoed_evaluator(ev: mcts.Evaluator, margin: float, num_slots: int, min_points: int) -> mcts.Evaluator:
    """`ev` with the ψ veto applied to the scores it computes at every node: the veto of a planner whose ψ is
    not scored once at the root (`PlannerConfig.reuse_prehensile=False`)."""
    return dataclasses.replace(ev, prehensile=functools.partial(
        _vetoed_prehensile, prehensile=ev.prehensile, margin=margin, num_slots=num_slots, min_points=min_points),
        prehensile_group=None)


NETWORK_FALLBACK = (0.65, 0.6, 0.55, 0.5, 0.45, 0.4, 0.35, 0.3, 0.25, 0.2, 0.1, 0.05, 0.02)
"""The ψ thresholds a network planner retries a scene at, in turn, when the search at its threshold finds no plan
(those below the threshold). A ψ that wrongly calls one approach blocked otherwise ends an episode that one
relocation would solve; a plan on a less confident pair may collide, but it is the most confident plan there is.
The rungs are 0.05 apart down to 0.2, so a scene plans at about the highest threshold any plan passes (the ladder
before, `COARSE_FALLBACK`, went from 0.7 straight to 0.4)."""

COARSE_FALLBACK = (0.4, 0.3, 0.2, 0.1, 0.05, 0.02)
"""The fallback ladder before `NETWORK_FALLBACK` (and stored with the runs that used it)."""

DEFAULT_PIECES = pieces.PieceConfig(3)
"""ψ on pieces (`PlannerConfig.psi_pieces="auto"`, the default, in the pair context)."""


def default_fallback(threshold: float) -> tuple[float, ...]:
    """`NETWORK_FALLBACK` below `threshold`."""
    return tuple(t for t in NETWORK_FALLBACK if t < threshold)


AGGREGATES = ("mean", "min", "min-mean")


@dataclass(frozen=True)
class PlannerConfig:
    """search: the MCTS parameters; num_slots: object capacity (scenes with more objects are refused);
    min_points: an object needs this many cloud points to be a candidate for a network planner;
    prehensile_context / reuse_prehensile / chunk: how ψ states are built and evaluated (`network_evaluator`);
    fallback_thresholds: ψ thresholds tried in turn, each lower than the last, for the scenes a search at
    `search.threshold` finds no plan for (the most confident plan there is, instead of none); None (the default)
    for `default_fallback(search.threshold)`, () for none. The oracle planner has none (its answers are 0 or 1).
    cloud_samples: how many samplings of each observation the closed loop and the command line build
    (`pointcloud.cloud_from_observation(samples=...)`); a planner scores ψ on every sampling a cloud holds. With
    4 (the default) and ψ trusted (psi_veto None) `benchmarks/plan_check.py` confirmed 0.90 / 0.90 / 0.82 of
    its open-loop plans, against 0.86 / 0.88 / 0.72 with 1 (`plan_check_samples4.json`, `plan_check.json`), for
    ψ scored 4 times per plan.
    psi_aggregate: how the samplings' ψ scores combine (`aggregate_samples`): "mean", "min", or "min-mean" (the
    default): search on the minimum first, then, where that finds no plan, on the mean at the same threshold,
    then the fallback thresholds on the mean. With one sampling all three are the plain scores.
    psi_prune: None (the default) scores ψ on every pair; a margin in metres (e.g. `pruning.DEFAULT_MARGIN`)
    scores only pairs whose other object has points in some approach corridor of theirs widened by it, and calls
    the rest prehensile (an approximation: `pruning`; `benchmarks/plan_check.py --prune` measures what it
    changes). PlanResult.stats["states"] counts every pair still (`plan_latency.pruned_psi_states` counts the
    scored ones).
    psi_pieces: a `pieces.PieceConfig` scores the widest objects of a scene as pieces where they are the other
    object of a pair (`pieces`: ψ(P_{j,i}) = min over i's pieces, as if each were an object of its own), for
    objects wider than ψ was trained on; None scores every object whole; "auto" (the default) is
    `DEFAULT_PIECES` (the widest object as 3 pieces) in the pair context and None in the scene context, whose
    states hold no pairs (`piece_config` resolves it). With it and `NETWORK_FALLBACK` the plan check confirmed
    0.95 / 0.90 / 0.90 of 100 scenes per scenario (seeds 5000-5099) against 0.93 / 0.90 / 0.86 with whole objects
    and `COARSE_FALLBACK`.
    psi_mirror: also read ψ on the scene mirrored across the shelf's centre plane (`pointcloud.mirrored`), from
    the mirrored viewpoints: the same questions in states ψ sees differently, its scores combined with the
    samplings' (`aggregate_samples`). Twice the ψ states; needs mirror-symmetric viewpoints.
    psi_view_support: a pair passes from a viewpoint only where it would also pass from one beside it
    (`view_support`): an approach corridor turns with the angle, so a pair free from one viewpoint alone is more
    often a ψ error than a narrow gap (0.5-0.6 % of the oracle's free pair-viewpoints of scenarios 1-3 are).
    psi_veto: a margin in metres (0.005, the default) scores 0 every pair whose other object shows at least
    `psi_veto_points` points inside the approach corridor narrowed by that margin in some sampling
    (`pruning.blocked_pairs`): a collision the cloud itself shows, at every threshold of the ladder and at every
    node of a search that scores ψ per node; None trusts ψ. With it (whole objects, `COARSE_FALLBACK`) the plan
    check confirmed 0.92 / 0.90 / 0.88 (`plan_check_veto_sc12.json`, `plan_check_veto.json`) against 0.90 / 0.90 /
    0.82 trusting ψ, and broke no scene that ψ alone had right."""

    search: mcts.SearchConfig = field(default_factory=mcts.SearchConfig)
    num_slots: int = 12
    min_points: int = 8
    prehensile_context: str = "pair"
    reuse_prehensile: bool = True
    chunk: int | None = None
    fallback_thresholds: tuple[float, ...] | None = None
    cloud_samples: int = 4
    psi_aggregate: str = "min-mean"
    psi_prune: float | None = None
    psi_pieces: pieces.PieceConfig | None | str = "auto"
    psi_mirror: bool = False
    psi_view_support: bool = False
    psi_veto: float | None = 0.005
    psi_veto_points: int = 2

    def __post_init__(self) -> None:
        if self.fallback_thresholds is None:
            object.__setattr__(self, "fallback_thresholds", default_fallback(self.search.threshold))
        object.__setattr__(self, "fallback_thresholds", tuple(float(t) for t in self.fallback_thresholds))
        check_thresholds(self.search.threshold, self.fallback_thresholds)
        if self.cloud_samples < 1:
            raise ValueError(f"cloud_samples must be at least 1, got {self.cloud_samples}")
        if self.psi_aggregate not in AGGREGATES:
            raise ValueError(f"unknown psi_aggregate {self.psi_aggregate!r}: expected one of {AGGREGATES}")
        if self.psi_prune is not None and not (isinstance(self.psi_prune, (int, float)) and self.psi_prune >= 0):
            raise ValueError(f"psi_prune must be None or a margin >= 0 metres, got {self.psi_prune!r}")
        if self.psi_prune is not None and self.prehensile_context != "pair":
            raise ValueError("psi_prune needs prehensile_context 'pair'")
        if not (self.psi_pieces is None or isinstance(self.psi_pieces, pieces.PieceConfig)
                or (isinstance(self.psi_pieces, str) and self.psi_pieces == "auto")):
            raise ValueError(f"psi_pieces must be 'auto', None or a pieces.PieceConfig, got {self.psi_pieces!r}")
        if isinstance(self.psi_pieces, pieces.PieceConfig) and self.prehensile_context != "pair":
            raise ValueError("psi_pieces needs prehensile_context 'pair'")
        if self.psi_veto is not None and not (isinstance(self.psi_veto, (int, float)) and self.psi_veto >= 0):
            raise ValueError(f"psi_veto must be None or a margin >= 0 metres, got {self.psi_veto!r}")
        if not (isinstance(self.psi_veto_points, int) and self.psi_veto_points >= 1):
            raise ValueError(f"psi_veto_points must be an integer >= 1, got {self.psi_veto_points!r}")

    @property
    def piece_config(self) -> pieces.PieceConfig | None:
        """The pieces ψ scores the widest objects as (`psi_pieces` with "auto" resolved for the context), or None
        for whole objects."""
        if isinstance(self.psi_pieces, str):
            return DEFAULT_PIECES if self.prehensile_context == "pair" else None
        return self.psi_pieces

    def ladder(self, samples: int) -> list[tuple[float, float]]:
        """The searches a scene may need, in turn: (ψ threshold, pessimism of `aggregate_samples`), for clouds
        of `samples` samplings. Each runs only for the scenes the ones before it found no plan for."""
        th, fallback = self.search.threshold, self.fallback_thresholds
        if samples == 1 or self.psi_aggregate == "mean":
            return [(t, 0.0) for t in (th, *fallback)]
        if self.psi_aggregate == "min":
            return [(t, 1.0) for t in (th, *fallback)]
        return [(th, 1.0), (th, 0.0), *((t, 0.0) for t in fallback)]


def check_thresholds(threshold: float, fallback: Sequence[float] = ()) -> None:
    """ValueError unless the ψ threshold and its fallbacks lie in (0, 1), each below the one before it."""
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must be in (0, 1), got {threshold}")
    ladder = (threshold, *fallback)
    if any(not 0.0 < t < 1.0 for t in fallback) or any(b >= a for a, b in zip(ladder, ladder[1:])):
        raise ValueError(f"fallback thresholds must lie in (0, 1), each below the one before it and below the "
                         f"threshold {threshold}, got {list(fallback)}")


@dataclass(frozen=True)
class PlanResult:
    """A plan in plain Python. objects: relocation order (slots); views: the viewpoint index of each relocation;
    target_view: viewpoint to grasp the target from at the end; found: False when the search found no valid
    sequence (the scene is reported unsolved); value: F(root); stats: search statistics."""

    objects: list[int]
    views: list[int]
    target_view: int
    found: bool
    value: float
    stats: dict[str, int]
    threshold: float = 0.5
    pessimism: float = 0.0

    @property
    def length(self) -> int:
        return len(self.objects)

    def to_dict(self, angles: Sequence[float] | None = None) -> dict[str, Any]:
        d = {"objects": self.objects, "views": self.views, "target_view": self.target_view, "found": self.found,
             "value": round(self.value, 4), "stats": self.stats, "threshold": self.threshold,
             "pessimism": self.pessimism}
        if angles is not None:
            d["view_angles"] = [float(angles[v]) for v in self.views]
            d["target_angle"] = float(angles[self.target_view]) if self.target_view >= 0 else None
        return d


def _to_results(plan: mcts.Plan, ev: mcts.Evaluator, threshold: float, pessimism: float = 0.0
                ) -> list[PlanResult]:
    """Plain-Python plans; `states` counts ψ/φ network states: ψ once at the root (reused) or at every
    evaluated node, and the φ states the search scored (`mcts.Plan.num_priority_states`)."""
    p = jax.tree.map(np.asarray, plan)
    out = []
    for b in range(p.found.shape[0]):
        n = int(p.length[b])
        evals = int(p.num_evaluations[b])
        out.append(PlanResult(
            objects=[int(x) for x in p.objects[b, :n]], views=[int(x) for x in p.views[b, :n]],
            target_view=int(p.target_view[b]), found=bool(p.found[b]), value=float(p.value[b]),
            stats={"nodes": int(p.num_nodes[b]), "evaluations": evals,
                   "priority_states": int(p.num_priority_states[b]),
                   "states": ev.prehensile_states * (1 if ev.reuse_prehensile else evals)
                   + int(p.num_priority_states[b])},
            threshold=threshold, pessimism=pessimism,
        ))
    return out


def _traced_threshold(cfg: mcts.SearchConfig) -> mcts.SearchConfig:
    """The config a planner compiles its search for: the planner passes the ψ threshold in each SearchInput, so
    configs that differ only in threshold share one compiled search."""
    return dataclasses.replace(cfg, threshold=mcts.SearchConfig.threshold)


@functools.lru_cache(maxsize=32)
def _sharded_search(evaluator: mcts.Evaluator, cfg: mcts.SearchConfig, devices: tuple) -> Callable:
    """The batched search split over `devices`: each device plans its own slice of the scene batch (no
    communication: scenes are independent), with the parameters replicated. The batch must divide evenly."""
    from jax.sharding import Mesh, PartitionSpec

    mesh = Mesh(np.array(devices), ("scenes",))
    body = functools.partial(mcts.search_batch, evaluator, cfg)
    spec = PartitionSpec("scenes")
    return jax.jit(jax.shard_map(body, mesh=mesh, in_specs=(PartitionSpec(), spec, spec), out_specs=spec,
                                 check_vma=False))


def local_devices(devices: str | int | Sequence[Any] | None) -> tuple:
    """Devices to shard a batch over: None or 1 -> none (one device); "all" -> every local device;
    an int n -> the first n local devices; or an explicit sequence of devices."""
    if devices is None or devices == 1:
        return ()
    local = jax.local_devices()
    if devices == "all":
        chosen = local
    elif isinstance(devices, int):
        if not 1 <= devices <= len(local):
            raise ValueError(f"asked for {devices} devices, this host has {len(local)}")
        chosen = local[:devices]
    elif isinstance(devices, str):
        raise ValueError(f"devices must be 'all', a count or a list of devices, got {devices!r}")
    else:
        chosen = list(devices)
    return tuple(chosen) if len(chosen) > 1 else ()


@functools.lru_cache(maxsize=32)
def _compiled_search(evaluator: mcts.Evaluator, cfg: mcts.SearchConfig) -> tuple[Callable, Callable]:
    """The jit-compiled batched and single-scene searches per (evaluator, config), shared by every Planner.

    A single scene runs unvmapped: under vmap every `lax.cond` evaluates both branches, so a batch of one would
    pay for expansions and rollouts that a finished search skips."""
    single = jax.jit(lambda params, inp, key: jax.tree.map(
        lambda x: x[None], mcts.search(evaluator, cfg, params, inp, key)[0]))
    return jax.jit(functools.partial(mcts.search_batch, evaluator, cfg)), single


Network = tuple[Any, NetConfig]
"""Trained network weights: (params pytree, NetConfig), as `nets.io.load_params` returns them."""

WEIGHTS_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "weights")


def _psi_members(prehensile: Network | Sequence[Network]) -> list[Network]:
    """One ψ, or the members of a ψ ensemble: (params, NetConfig) pairs of one config, so that one compiled
    scoring serves them all."""
    members = [prehensile] if isinstance(prehensile, tuple) and isinstance(prehensile[1], NetConfig) \
        else list(prehensile)
    if not members:
        raise ValueError("a ψ ensemble needs at least one member")
    for k, m in enumerate(members):
        if not (isinstance(m, tuple) and len(m) == 2 and isinstance(m[1], NetConfig)):
            raise ValueError(f"ψ member {k} is not a (params, NetConfig) pair")
        if m[1] != members[0][1]:
            raise ValueError(f"ψ member {k} has another config than member 0: {m[1]} against {members[0][1]}")
    return members


def load_weights(folder: str | None = None) -> tuple[Network, Network]:
    """ψ and φ from `folder`/prehensile.npz and `folder`/priority.npz (default WEIGHTS_DIR).

    Raises FileNotFoundError naming what is missing, ValueError (from `nets.io`) for a file that is corrupt or of
    another config or format version."""
    from gp3jax.nets.io import load_params

    folder = folder or WEIGHTS_DIR
    paths = [os.path.join(folder, f"{net}.npz") for net in ("prehensile", "priority")]
    missing = [p for p in paths if not os.path.exists(p)]
    if missing:
        raise FileNotFoundError(f"no trained weights at {', '.join(missing)}: train them with `gp3 train` "
                                "(or plan with the geometric oracle, Planner.with_oracle())")
    return load_params(paths[0], "prehensile"), load_params(paths[1], "priority")


class Planner:
    """GP3 planning on ψ and φ networks, or on the geometric oracle (`Planner.with_oracle()`).

    prehensile / priority: (params, NetConfig) of ψ and φ. viewpoints: where the camera observes and the gripper
    approaches from; shelf: the shelf the viewpoints are placed about."""

    def __init__(self, prehensile: Network | Sequence[Network], priority: Network,
                 config: PlannerConfig = PlannerConfig(), viewpoints: sensing.Viewpoints = sensing.PAPER_VIEWPOINTS,
                 shelf: ShelfSpec = ShelfSpec()) -> None:
        if prehensile is None or priority is None:
            raise ValueError("a GP3 planner needs both ψ and φ weights; Planner.with_oracle() needs neither")
        members = _psi_members(prehensile)
        (psi, psi_cfg), (phi, phi_cfg) = members[0], priority
        ev = network_evaluator(psi_cfg, phi_cfg, config.num_slots, len(viewpoints.angles),
                               config.prehensile_context, config.reuse_prehensile, config.chunk, config.psi_prune,
                               config.piece_config)
        if config.psi_veto is not None and not ev.reuse_prehensile:  # else `psi_tables` vetoes the root table
            ev = vetoed_evaluator(ev, float(config.psi_veto), config.num_slots, config.psi_veto_points)
        pos, quat = viewpoints.poses(shelf)
        poses = jnp.asarray(np.concatenate([pos, quat], -1), jnp.float32)
        vq = pointcloud.viewpoint_transforms(poses, viewpoints.front_index)
        self._setup(ev, {"psi": psi, "phi": phi}, config, viewpoints.angles, needs_scene=False)
        asks = [name for name, on in (("a ψ ensemble", len(members) > 1), ("psi_mirror", config.psi_mirror),
                                      ("psi_view_support", config.psi_view_support)) if on]
        if asks and not self._tabled:
            raise ValueError(f"{' and '.join(asks)} {'need' if len(asks) > 1 else 'needs'} ψ scores reused from the "
                             f"root (reuse_prehensile=True), which are scored once before the search")
        if (config.psi_mirror or config.psi_view_support) and not np.all(np.diff(viewpoints.angles) > 0):
            raise ValueError(f"psi_mirror and psi_view_support need viewpoint angles in increasing order, got "
                             f"{tuple(viewpoints.angles)}")
        if config.psi_mirror:
            sensing.check_mirror_symmetric(viewpoints)
        self.psi_members = [m[0] for m in members]
        self._vq = vq
        self._front, self._views = (jnp.asarray(x) for x in pruning.front_pose_and_views(viewpoints, shelf))

    def _setup(self, evaluator: mcts.Evaluator, params: Any, config: PlannerConfig, angles: Sequence[float],
               needs_scene: bool) -> None:
        self.evaluator = evaluator
        self.params = params
        self.config = config
        self.angles = tuple(float(a) for a in angles)
        self.needs_scene = needs_scene
        self.psi_members = [params["psi"]] if params is not None else []
        # Root ψ scores that the search reuses are computed once per scene, before the search: a fallback ladder
        # then re-runs only the search.
        self._tabled = evaluator is not ORACLE_EVALUATOR and evaluator.reuse_prehensile
        self._search_evaluator = tabled_evaluator(evaluator) if self._tabled else evaluator
        self._search = _compiled_search(self._search_evaluator, _traced_threshold(config.search))

    @classmethod
    def pretrained(cls, config: PlannerConfig = PlannerConfig(), weights: str | None = None,
                   viewpoints: sensing.Viewpoints = sensing.PAPER_VIEWPOINTS, shelf: ShelfSpec = ShelfSpec(),
                   compute_dtype: str = "float32", extra_psi: Sequence[str] = ()) -> "Planner":
        """GP3 on the ψ/φ weights in `weights` (default: the package's `gp3jax/weights/`), their grouped layers
        run in `compute_dtype` (NetConfig.compute_dtype: "bfloat16" halves their activation memory on a GPU).

        extra_psi: more ψ weight files of the same config; with them ψ is an ensemble whose members' scores
        combine as the samplings' do (`aggregate_samples`, over members x samplings)."""
        from gp3jax.nets.io import load_params

        psi, phi = load_weights(weights)
        for path in extra_psi:
            if not os.path.exists(path):
                raise FileNotFoundError(f"no ψ weights at {path}")
        run = lambda net: (net[0], dataclasses.replace(net[1], compute_dtype=compute_dtype))
        members = [run(psi)] + [run(load_params(path, "prehensile")) for path in extra_psi]
        return cls(members, run(phi), config, viewpoints, shelf)

    @classmethod
    def with_oracle(cls, config: PlannerConfig = PlannerConfig(), angles: Sequence[float] = PAPER_ANGLES
                    ) -> "Planner":
        """The same search on exact geometric answers (a perfect ψ) and `oracle_priority` (a φ stand-in)."""
        planner = cls.__new__(cls)
        # Oracle answers are 0 or 1: a lower threshold cannot change a plan, so a fallback would only repeat it.
        config = dataclasses.replace(config, fallback_thresholds=())
        planner._setup(ORACLE_EVALUATOR, None, config, angles, needs_scene=True)
        return planner

    # -- input checks -------------------------------------------------------------------------------------------

    def _check(self, cloud: Cloud | None, target: int, scene: SceneSpec | None, removed: np.ndarray | None
               ) -> tuple[np.ndarray, np.ndarray]:
        s = self.config.num_slots
        if target is None:
            raise ValueError("a target object slot is needed")
        if self.needs_scene and scene is None:
            raise ValueError("the oracle planner needs the scene's ground truth: pass scene=SceneSpec")
        n = scene.num_objects if scene is not None else s
        if scene is not None and n > s:
            raise ValueError(f"the scene has {n} objects but the planner has {s} object slots "
                             f"(PlannerConfig(num_slots=...))")
        if not 0 <= int(target) < n:
            raise ValueError(f"target {target} is not an object slot (0..{n - 1})")
        rem = np.zeros(s, bool)
        if removed is not None:
            removed = np.asarray(removed, bool)
            if removed.shape[0] > s:
                raise ValueError(f"removed mask has {removed.shape[0]} slots, more than the planner's {s}")
            rem[: removed.shape[0]] = removed
        if rem[int(target)]:
            raise ValueError(f"the target {target} is marked as removed")
        if scene is not None:
            valid = np.arange(s) < n
        else:
            if cloud is None:
                raise ValueError("a network planner needs the merged cloud")
            if np.ndim(cloud.obj) not in (1, 2):
                raise ValueError(f"a cloud holds [M] points or [samples, M]; got obj of shape "
                                 f"{np.shape(cloud.obj)}")
            first = pointcloud.first_sampling(cloud)
            obj = np.asarray(first.obj)[np.asarray(first.valid)]
            if obj.size == 0:
                raise ValueError("the cloud is empty: no valid points")
            if obj.max(initial=-1) >= s:
                raise ValueError(f"the cloud has object slot {int(obj.max())} but the planner has {s} slots")
            counts = np.bincount(obj[obj >= 0], minlength=s)[:s]
            if counts[int(target)] == 0:
                raise ValueError(f"the target {target} has no points in the cloud")
            valid = counts >= self.config.min_points
        valid = (valid & ~rem) | (np.arange(s) == int(target))
        return valid, rem

    def _data(self, cloud: Cloud | None, scene: SceneSpec | None) -> dict:
        s = self.config.num_slots
        if self.evaluator is ORACLE_EVALUATOR:
            table = oracle.pair_table(scene, self.angles)
            full = np.ones((s, s, len(self.angles)), np.float32)
            full[: table.shape[0], : table.shape[1]] = table
            return {"table": jnp.asarray(full)}
        # Always [samples, M, ...], so that a batch of clouds stacks and one compiled search serves any scene.
        lead = (lambda x: x) if np.ndim(cloud.obj) == 2 else (lambda x: x[None])
        return {"cloud": Cloud(xyz=lead(jnp.asarray(cloud.xyz, jnp.float32)),
                               obj=lead(jnp.asarray(cloud.obj, jnp.int32)), valid=lead(jnp.asarray(cloud.valid, bool))),
                "vq": self._vq, "front": self._front, "views": self._views, "pessimism": jnp.float32(0.0)}

    # -- planning -----------------------------------------------------------------------------------------------

    def plan(self, cloud: Cloud | None, target: int, scene: SceneSpec | None = None,
             removed: np.ndarray | None = None, seed: int = 0) -> PlanResult:
        """Plan one scene. cloud: merged Cloud (may be None for the oracle); target: slot; removed: [N] bool
        slots already relocated."""
        return self.plan_batch([cloud], [target], None if scene is None else [scene],
                               None if removed is None else [removed], seed=seed)[0]

    def plan_batch(self, clouds: Sequence[Cloud | None], targets: Sequence[int],
                   scenes: Sequence[SceneSpec] | None = None, removed: Sequence[np.ndarray] | None = None,
                   seed: int = 0, devices: str | int | Sequence[Any] | None = None) -> list[PlanResult]:
        """Plan many scenes in one jit-compiled, vmapped search. Same inputs and seed -> same plans.

        devices: "all", a count or a list of local devices to shard the scene batch over (`local_devices`);
        the plans are the same as on one device."""
        b = len(targets)
        if b == 0:
            raise ValueError("plan_batch needs at least one scene")
        if len(clouds) != b or (scenes is not None and len(scenes) != b):
            raise ValueError("clouds, targets and scenes must have the same length")
        inputs = [self.search_input(clouds[k], targets[k], None if scenes is None else scenes[k],
                                    None if removed is None else removed[k]) for k in range(b)]
        samples = {int(x.data["cloud"].obj.shape[0]) for x in inputs if "cloud" in x.data}
        if len(samples) > 1:
            raise ValueError(f"the clouds of one batch must hold the same number of samplings, got {sorted(samples)}")
        readings = samples.pop() if samples else 1
        if self._tabled:
            tables = self.psi_tables(inputs)
            readings = tables.shape[1]  # samplings x ψ members x (plain, mirrored)
            inputs = [dataclasses.replace(x, data=dict(x.data, psi=tables[k])) for k, x in enumerate(inputs)]
        keys = jax.random.split(jax.random.key(seed), b)
        shard_over = local_devices(devices)
        ladder = self.config.ladder(readings)
        results = self._search_all(*ladder[0], inputs, keys, shard_over)
        for threshold, pessimism in ladder[1:]:
            again = [k for k, r in enumerate(results) if not r.found]
            if not again:
                break
            for k, r in zip(again, self._search_all(threshold, pessimism, [inputs[k] for k in again],
                                                    keys[np.array(again)], shard_over)):
                results[k] = r
        return results

    def search_input(self, cloud: Cloud | None, target: int, scene: SceneSpec | None = None,
                     removed: np.ndarray | None = None) -> mcts.SearchInput:
        """One scene's checked search input, as `plan_batch` builds it (ValueError for bad input)."""
        valid, rem = self._check(cloud, target, scene, removed)
        return mcts.SearchInput(valid=jnp.asarray(valid), target=jnp.int32(target), removed=jnp.asarray(rem),
                                data=self._data(cloud, scene))

    def psi_tables(self, inputs: Sequence[mcts.SearchInput]) -> jax.Array:
        """Root ψ scores [B, E * N, S, S, K] of a batch of scenes whose clouds hold N samplings, for each of the E
        ψ members in turn: a member's samplings join the samplings axis, so that `aggregate_samples` combines
        members and samplings alike."""
        stacked = jax.tree.map(lambda *x: jnp.stack(x), *inputs)
        score = psi_table(self.evaluator, self.config.search.eval_states)
        tables = []
        for p in self.psi_members:
            params = dict(self.params, psi=p)
            tables.append(score(params, stacked.data, stacked.removed))
            if self.config.psi_mirror:  # the mirrored scene from the mirrored viewpoints: viewpoint axis reversed
                data = dict(stacked.data, cloud=pointcloud.mirrored(stacked.data["cloud"]))
                tables.append(score(params, data, stacked.removed)[..., ::-1])
        tables = jnp.concatenate(tables, axis=1)
        tables = view_support(tables) if self.config.psi_view_support else tables
        if self.config.psi_veto is not None:
            blocked = _veto_table(stacked.data, float(self.config.psi_veto), self.config.num_slots,
                                  self.config.psi_veto_points)
            tables = jnp.where(blocked[:, None], 0.0, tables)
        return tables

    def _search_all(self, threshold: float, pessimism: float, inputs: list[mcts.SearchInput], keys: jax.Array,
                    shard_over: tuple) -> list[PlanResult]:
        b = len(inputs)
        inputs = [dataclasses.replace(x, threshold=jnp.float32(threshold),
                                      data=dict(x.data, pessimism=jnp.float32(pessimism)) if "cloud" in x.data
                                      else x.data) for x in inputs]
        if shard_over:
            # Pad with copies of the last scene so the batch divides evenly, then drop their plans.
            n = len(shard_over)
            pad = (-b) % n
            stacked = jax.tree.map(lambda *x: jnp.stack(x), *(inputs + [inputs[-1]] * pad))
            all_keys = jnp.concatenate([keys, jnp.repeat(keys[-1:], pad, axis=0)]) if pad else keys
            plan = _sharded_search(self._search_evaluator, _traced_threshold(self.config.search), shard_over)(
                self.params, stacked, all_keys)
            plan = jax.tree.map(lambda x: x[:b], plan)
        else:
            batched, single = self._search
            if b == 1:
                plan = single(self.params, inputs[0], keys[0])
            else:
                plan = batched(self.params, jax.tree.map(lambda *x: jnp.stack(x), *inputs), keys)
        return _to_results(plan, self.evaluator, threshold, pessimism)


# ---------------------------------------------------------------------------------------------------------------
# The closed loop


@dataclass(frozen=True)
class MoveOutcome:
    """What executing one pick-and-place did. collided: objects the gripper or the carried object disturbed;
    grasped: the object came out of the shelf."""

    collided: tuple[int, ...]
    grasped: bool


def kinematic_executor(scene: SceneSpec, present: np.ndarray, obj: int, view: int,
                       angles: Sequence[float] = PAPER_ANGLES) -> MoveOutcome:
    """Execute a move by geometry alone: the straight approach from `view` touches every present object whose
    footprint enters its corridor, and lifts `obj` out when it fits the gripper and the corridor misses the walls
    (a failed grasp counts as a collision with the object itself). Nothing else moves."""
    table = oracle.pair_table(scene, angles)
    hit = [int(i) for i in np.flatnonzero(present & ~table[obj, :, view]) if i != obj]
    grasped = bool(table[obj, obj, view])
    return MoveOutcome(collided=tuple(hit) if grasped else tuple(hit) + (obj,), grasped=grasped)


@dataclass
class EpisodeResult:
    """success: the target came out; moves: (object, viewpoint) of every pick-and-place, the target's last;
    collisions: disturbed objects summed over moves; reason: why the episode ended."""

    success: bool
    moves: list[tuple[int, int]]
    collisions: int
    reason: str
    plans: list[PlanResult]
    plan_seconds: list[float]

    @property
    def pick_and_places(self) -> int:
        return len(self.moves)

    def to_dict(self) -> dict[str, Any]:
        return {"success": self.success, "moves": [list(m) for m in self.moves], "collisions": self.collisions,
                "pick_and_places": self.pick_and_places, "reason": self.reason,
                "plan_seconds": [round(t, 4) for t in self.plan_seconds],
                "plans": [p.to_dict() for p in self.plans]}


@dataclass(frozen=True)
class MoveView:
    """What an episode knew when it chose a move: the move's number (0-based), the scene as it stood (`truth`: the
    executor's current poses where it can tell them), the objects still on the shelf `present` [N], the move
    (object, viewpoint index), the plan, and the observation and merged cloud the planner saw (None for planners on
    ground truth)."""

    index: int
    truth: SceneSpec
    present: np.ndarray
    obj: int
    view: int
    plan: PlanResult
    cloud: Cloud | None
    observation: Observation | None = None


def run_episode(scene: SceneSpec, planner: "Planner", executor: Callable[..., MoveOutcome] | None = None,
                max_moves: int = 12, max_collisions: int = 3, num_points: int = 1024, seed: int = 0,
                log: Callable[[str], None] | None = None,
                on_move: Callable[[MoveView], None] | None = None,
                noise: sensing.DepthNoise | None = None) -> EpisodeResult:
    """Plan, relocate the first planned object, re-observe and re-plan until the target is retrieved, more than
    `max_collisions` collisions happened, the planner finds no plan, or `max_moves` pick-and-places were made.

    executor(scene, present [N] bool, obj, view, angles) -> MoveOutcome; default `kinematic_executor`.
    Network planners observe the shelf (relocated objects are gone from it) and plan on the merged cloud, drawn
    `planner.config.cloud_samples` times where the planner's config has that field (GP3's; baselines read one).
    on_move(MoveView) is called before every move is executed (e.g. to draw it). noise: depth noise of every
    observation (`sensing.DepthNoise`, drawn afresh per observation from seed + move number), None for exact depth."""
    import time

    from gp3jax import pointcloud, sensing, world as world_mod

    executor = executor or kinematic_executor
    present = np.ones(scene.num_objects, bool)
    moves: list[tuple[int, int]] = []
    plans: list[PlanResult] = []
    times: list[float] = []
    collisions = 0
    # A physical executor keeps the episode's world (pushed objects stay pushed): observe that one.
    live = getattr(executor, "world", None)
    w = live if live is not None or planner.needs_scene else world_mod.build(scene)
    viewpoints = sensing.Viewpoints(planner.angles)
    say = log or (lambda _: None)
    while True:
        if len(moves) >= max_moves:
            return EpisodeResult(False, moves, collisions, "move budget spent", plans, times)
        cloud = obs = None
        if w is not None and not planner.needs_scene:
            if live is None:
                world_mod.set_relocated(w, ~present)
            obs = sensing.observe(w, viewpoints, noise=noise, seed=seed + len(moves))
            cloud = pointcloud.cloud_from_observation(obs, scene.shelf, num_points=num_points, seed=seed + len(moves),
                                                      num_slots=planner.config.num_slots,
                                                      samples=getattr(planner.config, "cloud_samples", 1))
        t0 = time.perf_counter()
        # The oracle plans on ground truth: a physical executor's pushed poses when it can tell them.
        truth = executor.current_scene() if hasattr(executor, "current_scene") else scene
        plan = planner.plan(cloud, scene.target, scene=truth if planner.needs_scene else None, removed=~present,
                            seed=seed + len(moves))
        times.append(time.perf_counter() - t0)
        plans.append(plan)
        if not plan.found:
            say("no valid plan: the episode ends unsolved")
            return EpisodeResult(False, moves, collisions, "no plan", plans, times)
        obj, view = (plan.objects[0], plan.views[0]) if plan.objects else (scene.target, plan.target_view)
        if on_move is not None:
            shown = None if cloud is None else pointcloud.first_sampling(cloud)
            on_move(MoveView(len(moves), truth, present.copy(), int(obj), int(view), plan, shown, obs))
        outcome = executor(scene, present, obj, view, planner.angles)
        moves.append((obj, view))
        collisions += len(outcome.collided)
        say(f"move {len(moves)}: {'target' if obj == scene.target else 'object'} {obj} from viewpoint "
            f"{planner.angles[view]:+.0f} deg, plan {plan.objects} -> "
            f"{'grasped' if outcome.grasped else 'not grasped'}, collided with {list(outcome.collided)}")
        if outcome.grasped:
            present[obj] = False
        if collisions > max_collisions:
            return EpisodeResult(False, moves, collisions, "too many collisions", plans, times)
        if obj == scene.target and outcome.grasped:
            return EpisodeResult(True, moves, collisions, "target retrieved", plans, times)
