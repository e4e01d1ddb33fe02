"""Farthest point sampling as one GPU kernel (Pallas, Triton backend): the whole sequential loop of one cloud runs
inside one program, so a step costs a few vector instructions instead of the kernel launches (and the host round
trip of the loop condition) that XLA's while loop pays per step. FPS is sequential in `npoint`, so at small
batches that launch overhead, not arithmetic, was what a PointNet++ forward pass waited on.

Same rule and result as `pointnet2.farthest_point_sample` (which dispatches here as `pointnet2.set_impl` says):
start from the first valid point, take the valid not yet chosen point farthest from the chosen set (ties: lowest
index), repeat the first index once every valid point is chosen. `vmap` adds grid axes (one program per cloud).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plt

NUM_WARPS = 4
"""Warps per cloud's program: more share a step's elementwise work, fewer make its reductions cheaper."""


def _next_pow2(n: int) -> int:
    return 1 << max(0, (n - 1).bit_length())


GATHERS = ("load", "sum")
"""How the kernel reads the chosen point's xyz: a one-element load at its index, or a masked sum over the cloud
(three block reductions, no dynamic addressing)."""


def _fps_kernel(x_ref, y_ref, z_ref, valid_ref, idx_ref, *, npoint: int, gather: str) -> None:
    """One cloud: x, y, z [M] metres and valid [M] int32 (M a power of two) -> idx [npoint_pow2] int32."""
    x, y, z = x_ref[...], y_ref[...], z_ref[...]
    valid = valid_ref[...] != 0
    m = x.shape[0]
    ar = jax.lax.broadcasted_iota(jnp.int32, (m,), 0)
    out_ar = jax.lax.broadcasted_iota(jnp.int32, idx_ref.shape, 0)
    num_valid = jnp.sum(valid.astype(jnp.int32))
    first = jnp.min(jnp.where(valid, ar, m))
    first = jnp.where(num_valid > 0, first, 0)  # argmax of an all-False mask: index 0

    def pick(i):
        sel = ar == i
        if gather == "load":
            at = pl.ds(i, 1)  # a one-element block, reduced to a scalar (Triton has no slicing of values)
            return sel, jnp.sum(x_ref[at]), jnp.sum(y_ref[at]), jnp.sum(z_ref[at])
        return sel, jnp.sum(jnp.where(sel, x, 0.0)), jnp.sum(jnp.where(sel, y, 0.0)), jnp.sum(jnp.where(sel, z, 0.0))

    sel, lx, ly, lz = pick(first)
    # Chosen and invalid points hold -1: min(-1, d >= 0) keeps them below every candidate.
    dist = jnp.where(valid & ~sel, jnp.inf, -1.0).astype(jnp.float32)
    idx = jnp.full(idx_ref.shape, first, jnp.int32)

    def body(k, carry):
        idx, dist, lx, ly, lz = carry
        d = (x - lx) ** 2 + (y - ly) ** 2 + (z - lz) ** 2
        dist = jnp.minimum(dist, d)
        nxt = jnp.where(k < num_valid, jnp.argmax(dist).astype(jnp.int32), first)  # ties: the lowest index
        sel, lx, ly, lz = pick(nxt)
        return jnp.where(out_ar == k, nxt, idx), jnp.where(sel, -1.0, dist), lx, ly, lz

    idx, *_ = jax.lax.fori_loop(1, npoint, body, (idx, dist, lx, ly, lz))
    idx_ref[...] = idx


@functools.partial(jax.jit, static_argnames=("npoint", "interpret", "gather", "num_warps"))
def farthest_point_sample(xyz: jax.Array, valid: jax.Array, npoint: int, interpret: bool = False,
                          gather: str = "load", num_warps: int = NUM_WARPS) -> tuple[jax.Array, jax.Array]:
    """FPS of one cloud: xyz [M, 3] metres, valid [M] bool -> idx [npoint] int32, centroid validity [npoint] bool.

    M and npoint are padded to powers of two (the kernel's block shapes); padded points are invalid, so they are
    never chosen. interpret: run the kernel through the Pallas interpreter (CPU, tests). gather: see `GATHERS`.
    num_warps: see `NUM_WARPS`."""
    if gather not in GATHERS:
        raise ValueError(f"unknown gather {gather!r}; choose one of {GATHERS}")
    m = xyz.shape[0]
    mp, npp = _next_pow2(m), _next_pow2(npoint)
    planes = jnp.pad(jnp.asarray(xyz, jnp.float32).T, ((0, 0), (0, mp - m)))
    valid_i = jnp.pad(jnp.asarray(valid).astype(jnp.int32), (0, mp - m))
    idx = pl.pallas_call(
        functools.partial(_fps_kernel, npoint=npoint, gather=gather),
        out_shape=jax.ShapeDtypeStruct((npp,), jnp.int32),
        interpret=interpret,
        # Named Triton params pick the Triton backend (Mosaic GPU cannot take a vmapped grid).
        compiler_params=plt.CompilerParams(num_warps=num_warps, num_stages=1),
        name="farthest_point_sample",
    )(planes[0], planes[1], planes[2], valid_i)
    num_valid = jnp.sum(valid_i)
    return idx[:npoint], jnp.arange(npoint) < num_valid
