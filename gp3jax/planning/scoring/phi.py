"""φ(Q_{t,i}^X) of a node's slots: every slot of one node in one call (`network_priority`), or the live slots of
several nodes pooled into passes (`network_priority_group`).
"""

from __future__ import annotations

from typing import Any

import jax

from gp3jax.nets.pointnet2 import NetConfig, regressor_levels, regressor_shared, sample_backbone
from gp3jax.perception import pointcloud, states
from gp3jax.planning.scoring.inputs import CloudData
from gp3jax.planning.scoring.passes import PRIORITY_SHARE, pass_units, score_live


def network_priority(params: Any, data: CloudData, *, removed: jax.Array, scores: jax.Array, present: jax.Array,
                     target: jax.Array, cfg: NetConfig, chunk: int | None) -> jax.Array:
    """φ(Q_{t,i}^X) [S] for every slot i of a node in one batched call; the S states share their points, so FPS
    and ball query run once. Of several samplings ([N, M, ...]) φ reads the first."""
    xyz, valid, feats = states.shared_priority_states(pointcloud.first_sampling(data.cloud), removed, target)
    return regressor_shared(params["phi"], xyz, valid, feats, cfg, chunk)


def network_priority_group(params: Any, data: CloudData, *, removed: jax.Array, scores: jax.Array,
                           present: jax.Array, target: jax.Array, live: jax.Array, cfg: NetConfig) -> jax.Array:
    """φ(Q_{t,i}^X) [W, S] of the live slots (live [W, S]) of W nodes (data fields [W, ...], removed [W, S],
    target [W]; scores and present unread); the other slots hold PRUNED_LOGIT. Each node's FPS and ball query run
    once; the live (node, slot) states of all W nodes form one list scored in passes of PRIORITY_SHARE of the
    W x S states, so the work grows with the slots the search reads, not with all of them."""
    w, s = live.shape
    xyz, valid, feats = jax.vmap(lambda d, r, t: states.shared_priority_states(
        pointcloud.first_sampling(d.cloud), r, t))(data, removed, target)
    levels = jax.vmap(lambda x, v: sample_backbone(x, v, cfg))(xyz, valid)

    def unit(u: jax.Array) -> jax.Array:  # [1]: φ of slot u % S of node u // S
        n, i = u // s, u % s
        return regressor_levels(params["phi"], xyz[n], valid[n], feats[n, i][None],
                                jax.tree.map(lambda x: x[n], levels), cfg)

    return score_live(unit, live.reshape(-1), pass_units(PRIORITY_SHARE, w * s), 1).reshape(w, s)
