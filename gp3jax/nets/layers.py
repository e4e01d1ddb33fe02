"""The shared layers and masked max pool of a sampled set-abstraction level in their XLA form, the formula that
`pointnet2` runs and that the SA kernel (`sa_kernel`, one GPU kernel) computes too and takes its gradient from."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


def masked_max_pool(h: jax.Array, gvalid: jax.Array) -> jax.Array:
    """Max over the group axis of h [P, nsample, C] among valid members [P, nsample]; empty groups give 0."""
    pooled = jnp.max(jnp.where(gvalid[..., None], h, -jnp.inf), axis=-2)
    return jnp.where(jnp.any(gvalid, axis=-1)[..., None], pooled, 0.0)


def grouped_mlp_pool(per_point: jax.Array, per_centroid: jax.Array, idx: jax.Array, gvalid: jax.Array,
                     weights: tuple[tuple[jax.Array, jax.Array], ...], dtype: Any = jnp.float32) -> jax.Array:
    """Max-pooled features [P, C] float32 of P groups: member rows relu(per_point[idx] - per_centroid) through
    the layers `weights` ((w [Cin, Cout], b [Cout]) each, ReLU after every one, dots in `dtype` accumulating and
    adding the bias in float32), max over the valid members (gvalid [P, nsample]); 0 for a group without one.

    per_point [M, C0] and per_centroid [P, C0] from `first_layer_terms`; idx [P, nsample] rows of per_point.
    `sa_kernel.grouped_mlp_pool` computes the same in one GPU kernel (and takes its gradient from this one)."""
    return masked_max_pool(jax.nn.relu(member_layers(per_point[idx] - per_centroid[:, None, :], weights, dtype)),
                           gvalid)


def member_layers(h: jax.Array, weights: tuple[tuple[jax.Array, jax.Array], ...], dtype: Any = jnp.float32
                  ) -> jax.Array:
    """The layers after the first on member pre-activations h [..., C0]: ReLU, then each (w, b) with the dot in
    `dtype` accumulating and adding the bias in float32 -> the last layer's pre-activation [..., C] float32.
    Shared by `grouped_mlp_pool` and the SA kernel, so the two compute one formula."""
    for w, b in weights:
        h = jnp.dot(jax.nn.relu(h).astype(dtype), w.astype(dtype), preferred_element_type=jnp.float32) + b
    return h
