"""Prehensile decision network ψ (paper IV-B): three SA levels (the last one group-all) and three FC layers.

ψ maps an object-prehensile state P [M, 4] (xyz metres in a viewpoint's camera frame, then the 1 / 0 / -1 object
feature) to the probability in [0, 1] that the target can be grasped approaching straight from that viewpoint.
`logits` gives the pre-sigmoid value for a numerically stable binary cross-entropy.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from gp3jax.nets.pointnet2 import NetConfig, Params, apply_batched, backbone, check_inputs, init_backbone, init_mlp, mlp

NET_NAME = "prehensile"


def init(key: jax.Array, cfg: NetConfig) -> Params:
    """Params {"sa1", "sa2", "sa3", "head": {"fc0", ...}} with FC widths `cfg.prehensile_fc`."""
    kb, kh = jax.random.split(key)
    params = init_backbone(kb, cfg)
    params["head"] = init_mlp(kh, cfg.global_mlp[-1], cfg.prehensile_fc, "fc", last_gain=1.0)
    return params


def logit_one(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig) -> jax.Array:
    """Logit (scalar) of one cloud: points [M, 4], valid [M]. No shape checks; use inside jit / vmap."""
    return mlp(params["head"], backbone(params, points, valid, cfg), "fc", relu_last=False)[0]


@functools.partial(jax.jit, static_argnames=("cfg", "chunk"))
def _logits(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None) -> jax.Array:
    return apply_batched(functools.partial(logit_one, cfg=cfg), params, points, valid, chunk)


def logits(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None = None) -> jax.Array:
    """Logits [...] of states points [..., M, 4] with validity [..., M] (any leading dims, none included).

    chunk: clouds evaluated at once (bounds memory for very large batches); None evaluates all together.
    """
    check_inputs(points, valid, cfg)
    return _logits(params, points, valid, cfg, chunk)


def apply(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None = None) -> jax.Array:
    """ψ(P) in [0, 1], shape [...], for points [..., M, 4] and valid [..., M]."""
    return jax.nn.sigmoid(logits(params, points, valid, cfg, chunk))


def apply_batch(params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig, chunk: int | None = None) -> jax.Array:
    """ψ over a batch: points [B, M, 4], valid [B, M] -> [B]."""
    if len(jnp.shape(points)) != 3:
        raise ValueError(f"apply_batch expects points [B, M, 4], got shape {jnp.shape(points)}")
    return apply(params, points, valid, cfg, chunk)
