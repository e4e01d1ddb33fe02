"""Priority decision network φ (paper IV-C): three SA levels (the last one group-all) and four FC layers.

φ maps an object-conditioned state Q [M, 4] (xyz metres in the front-view frame, then the 1 / 0 / -1 object
feature) to a real value: the expected return of grasping the conditioned object next (eq. (3)).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from gp3jax.nets.pointnet2 import NetConfig, Params, apply_batched, backbone, check_inputs, init_backbone, init_mlp, mlp

NET_NAME = "priority"


def init(key: jax.Array, cfg: NetConfig) -> Params:
    """Params {"sa1", "sa2", "sa3", "head": {"fc0", ...}} with FC widths `cfg.priority_fc`."""
    kb, kh = jax.random.split(key)
    params = init_backbone(kb, cfg)
    params["head"] = init_mlp(kh, cfg.global_mlp[-1], cfg.priority_fc, "fc", last_gain=1.0)
    return params


def value_one(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig) -> jax.Array:
    """φ (scalar) of one cloud: points [M, 4], valid [M]. No shape checks; use inside jit / vmap."""
    return mlp(params["head"], backbone(params, points, valid, cfg), "fc", relu_last=False)[0]


@functools.partial(jax.jit, static_argnames=("cfg", "chunk"))
def _values(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None) -> jax.Array:
    return apply_batched(functools.partial(value_one, cfg=cfg), params, points, valid, chunk)


def apply(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None = None) -> jax.Array:
    """φ(Q), shape [...], for points [..., M, 4] and valid [..., M] (any leading dims, none included).

    chunk: clouds evaluated at once (bounds memory for very large batches); None evaluates all together.
    """
    check_inputs(points, valid, cfg)
    return _values(params, points, valid, cfg, chunk)


def apply_batch(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None = None) -> jax.Array:
    """φ over a batch: points [B, M, 4], valid [B, M] -> [B]."""
    if len(jnp.shape(points)) != 3:
        raise ValueError(f"apply_batch expects points [B, M, 4], got shape {jnp.shape(points)}")
    return apply(params, points, valid, cfg, chunk)
