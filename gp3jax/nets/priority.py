"""Priority decision network φ (paper IV-C): three SA levels (the last one group-all) and four FC layers.

φ maps an object-conditioned state Q [M, 4] (xyz metres in the front-view frame, then the 1 / 0 / -1 object
feature) to a real value: the expected return of grasping the conditioned object next (eq. (3)).
"""

from __future__ import annotations

import jax

from gp3jax.nets.pointnet2 import NetConfig, Params, check_batch, init_regressor, regressor, regressor_one

NET_NAME = "priority"


def init(key: jax.Array, cfg: NetConfig) -> Params:
    """Params {"sa1", "sa2", "sa3", "head": {"fc0", ...}} with FC widths `cfg.priority_fc`."""
    return init_regressor(key, cfg, cfg.priority_fc)


value_one = regressor_one
"""φ (scalar) of one cloud: points [M, 4], valid [M]. No shape checks; use inside jit / vmap."""


def apply(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None = None) -> jax.Array:
    """φ(Q), shape [...], for points [..., M, 4] and valid [..., M] (any leading dims, none included).

    chunk: clouds evaluated at once (bounds memory for very large batches); None evaluates all together.
    """
    return regressor(params, points, valid, cfg, chunk)


def apply_batch(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig,
                chunk: int | None = None) -> jax.Array:
    """φ over a batch: points [B, M, 4], valid [B, M] -> [B]."""
    check_batch(points)
    return apply(params, points, valid, cfg, chunk)
