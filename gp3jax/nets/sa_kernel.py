"""A sampled set-abstraction level's shared MLP and max pool as one GPU kernel (Pallas, Triton backend).

XLA runs that work as a gather, then one GEMM per layer and a reduction, each writing its [P, nsample, C]
activations to GPU memory and reading them back: for the paper network about 30 MB a state, which bounds a
node's evaluation by memory bandwidth, not by the tensor cores. Here one program takes `G` centroids' groups
(`G * nsample` member rows), gathers their first-layer rows, runs every further layer and the pool in on-chip
memory, and writes only the pooled [G, C] features.

Same result as `pointnet2.grouped_mlp_pool`, the XLA form (up to float rounding: the dots run on tensor cores, TF32
for float32). Gradients come from the XLA form (`jax.custom_vjp`), so training can use the kernel.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plt

from gp3jax.nets import pointnet2

ROWS = 128
"""Most member rows per program (G = rows / nsample centroids): a tile of the dots."""

MAX_TILE = 16384
"""Most elements of one program's widest activation tile (rows x width, 64 KiB in float32), so that the tile
stays in registers: a level with 256-wide layers runs 64 rows a program."""

NUM_WARPS = 4


def _is_pow2(n: int) -> bool:
    return n > 0 and n & (n - 1) == 0


def rows_per_program(nsample: int, widths: tuple[int, ...]) -> int:
    """Member rows of one program: whole groups, at most ROWS and MAX_TILE / widest layer (never below a group)."""
    return max(nsample, min(ROWS, MAX_TILE // max(widths)))


def supported(num_centroids: int, nsample: int, widths: tuple[int, ...]) -> bool:
    """Whether the kernel takes this level (widths: every layer's, the first included): Triton blocks need
    power-of-two sizes, a dot at least 16 per side, and the centroids must split into whole programs."""
    if not (_is_pow2(nsample) and all(_is_pow2(w) and w >= 16 for w in widths)):
        return False
    return num_centroids % (rows_per_program(nsample, widths) // nsample) == 0


def _kernel(pp_ref, pc_ref, idx_ref, gv_ref, *refs, nsample: int, dtype: Any) -> None:
    *wb, out_ref = refs
    rows = idx_ref.shape[0]
    g = rows // nsample
    ids = idx_ref[...]
    ok = gv_ref[...] != 0
    cid = pl.program_id(0) * g + jax.lax.broadcasted_iota(jnp.int32, (rows,), 0) // nsample
    h = pp_ref[ids, :] - pc_ref[cid, :]  # the first layer's pre-activation on every member row
    weights = tuple((wb[2 * n][...], wb[2 * n + 1][...]) for n in range(len(wb) // 2))
    h = pointnet2.member_layers(h, weights, dtype)
    h = jnp.where(ok[:, None], jnp.maximum(h, 0.0), -jnp.inf)
    pooled = jnp.max(h.reshape(g, nsample, h.shape[-1]), axis=1)
    any_ok = jnp.max(ok.astype(jnp.int32).reshape(g, nsample), axis=1) > 0
    out_ref[...] = jnp.where(any_ok[:, None], pooled, 0.0)


def _call(per_point, per_centroid, idx, gvalid, weights, dtype, interpret):
    p, nsample = idx.shape
    rows = rows_per_program(nsample, (per_point.shape[1],) + tuple(w.shape[1] for w, _ in weights))
    g = rows // nsample
    whole = lambda a: pl.BlockSpec(a.shape, lambda i: (0,) * a.ndim)
    flat = pl.BlockSpec((rows,), lambda i: (i,))
    c_out = weights[-1][0].shape[1]
    args = [per_point, per_centroid, idx.reshape(-1), gvalid.reshape(-1).astype(jnp.int32)]
    args += [a for wb in weights for a in wb]
    return pl.pallas_call(
        functools.partial(_kernel, nsample=nsample, dtype=dtype),
        out_shape=jax.ShapeDtypeStruct((p, c_out), jnp.float32),
        grid=(p // g,),
        in_specs=[whole(per_point), whole(per_centroid), flat, flat] + [whole(a) for a in args[4:]],
        out_specs=pl.BlockSpec((g, c_out), lambda i: (i, 0)),
        interpret=interpret,
        compiler_params=plt.CompilerParams(num_warps=NUM_WARPS, num_stages=1),
        name="grouped_mlp_pool",
    )(*args)


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6))
def grouped_mlp_pool(per_point: jax.Array, per_centroid: jax.Array, idx: jax.Array, gvalid: jax.Array,
                     weights: tuple[tuple[jax.Array, jax.Array], ...], dtype: Any = jnp.float32,
                     interpret: bool = False) -> jax.Array:
    """`pointnet2.grouped_mlp_pool` in one GPU kernel: max-pooled features [P, C] float32 of P groups. Check
    `supported` first. interpret: run through the Pallas interpreter (CPU, tests)."""
    return _call(per_point, per_centroid, idx, gvalid, weights, dtype, interpret)


def _fwd(per_point, per_centroid, idx, gvalid, weights, dtype, interpret):
    out = _call(per_point, per_centroid, idx, gvalid, weights, dtype, interpret)
    return out, (per_point, per_centroid, idx, gvalid, weights)


def _bwd(dtype, interpret, res, g):
    per_point, per_centroid, idx, gvalid, weights = res
    xla = lambda a, c, w: pointnet2.grouped_mlp_pool(a, c, idx, gvalid, w, dtype)
    _, vjp = jax.vjp(xla, per_point, per_centroid, weights)
    d_pp, d_pc, d_w = vjp(g)
    return d_pp, d_pc, None, None, d_w


grouped_mlp_pool.defvjp(_fwd, _bwd)
