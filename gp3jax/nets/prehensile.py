"""Prehensile decision network ψ (paper IV-B): three SA levels (the last one group-all) and three FC layers.

ψ maps an object-prehensile state P [M, 4] (xyz metres in a viewpoint's camera frame, then the 1 / 0 / -1 object
feature) to the probability in [0, 1] that the target can be grasped approaching straight from that viewpoint.
`logits` gives the pre-sigmoid value for a numerically stable binary cross-entropy.
"""

from __future__ import annotations

import jax

from gp3jax.nets.pointnet2 import NetConfig, Params, check_batch, init_regressor, regressor, regressor_one

NET_NAME = "prehensile"


def init(key: jax.Array, cfg: NetConfig) -> Params:
    """Params {"sa1", "sa2", "sa3", "head": {"fc0", ...}} with FC widths `cfg.prehensile_fc`."""
    return init_regressor(key, cfg, cfg.prehensile_fc)


logit_one = regressor_one
"""Logit (scalar) of one cloud: points [M, 4], valid [M]. No shape checks; use inside jit / vmap."""


def logits(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None = None) -> jax.Array:
    """Logits [...] of states points [..., M, 4] with validity [..., M] (any leading dims, none included).

    chunk: clouds evaluated at once (bounds memory for very large batches); None evaluates all together.
    """
    return regressor(params, points, valid, cfg, chunk)


def apply(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None = None) -> jax.Array:
    """ψ(P) in [0, 1], shape [...], for points [..., M, 4] and valid [..., M]."""
    return jax.nn.sigmoid(logits(params, points, valid, cfg, chunk))


def apply_batch(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig,
                chunk: int | None = None) -> jax.Array:
    """ψ over a batch: points [B, M, 4], valid [B, M] -> [B]."""
    check_batch(points)
    return apply(params, points, valid, cfg, chunk)
