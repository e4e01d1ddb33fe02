"""A sampled set-abstraction level's shared MLP and max pool as one GPU kernel (Pallas, Triton backend).

XLA runs that work as a gather, then one GEMM per layer and a reduction, each writing its [P, nsample, C]
activations to GPU memory and reading them back: for the paper network about 30 MB a state, which bounds a
node's evaluation by memory bandwidth, not by the tensor cores. Here one program takes `G` centroids' groups
(`G * nsample` member rows), gathers their first-layer rows, runs every further layer and the pool in on-chip
memory, and writes only the pooled [G, C] features.

Same result as `layers.grouped_mlp_pool`, the XLA form (up to float rounding: the dots run on tensor cores, TF32
for float32). Gradients come from the XLA form (`jax.custom_vjp`), so training can use the kernel.
"""

from __future__ import annotations

import functools
import os
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plt

from gp3jax.nets import layers


def _is_pow2(n: int) -> bool:
    return n > 0 and n & (n - 1) == 0


class Tiling(NamedTuple):
    """How the kernel splits a level into programs (read when a function is traced, like `pointnet2.set_impl`).

    rows: most member rows per program (whole groups; never fewer than one group). max_tile: most elements of one
    activation tile (rows x width; 16384 is 64 KiB in float32), so that the tile stays in registers. split_last:
    bound the rows by the layers before the last only, and run the last layer in column blocks of max_tile / rows,
    each pooled on its own (the paper's sa2, 128 -> 128 -> 256 with 64 members a group, then runs 128 rows a
    program in two 128-wide blocks instead of 64 rows, halving the weight reads per member row).
    num_warps, num_stages: Triton's. $GP3JAX_SA_TILING (`parse`'s text) sets the one used from import on."""

    rows: int = 128
    max_tile: int = 16384
    num_warps: int = 4
    num_stages: int = 1
    split_last: bool = False

    @classmethod
    def parse(cls, text: str) -> "Tiling":
        """"rows,max_tile,num_warps,num_stages,split_last" (split_last 0 or 1; trailing fields may be left out)."""
        fields = [f for f in text.split(",") if f.strip()]
        if not 1 <= len(fields) <= 5 or not all(f.strip().isdigit() for f in fields):
            raise ValueError(f"tiling {text!r}: expected up to 5 non-negative integers "
                             "rows,max_tile,num_warps,num_stages,split_last")
        values = [int(f) for f in fields]
        if values[4:] not in ([], [0], [1]):
            raise ValueError(f"tiling {text!r}: split_last must be 0 or 1")
        return cls(*values[:4], *[bool(v) for v in values[4:]]).checked()

    def checked(self) -> "Tiling":
        for name in ("rows", "max_tile", "num_warps"):
            if not _is_pow2(getattr(self, name)):
                raise ValueError(f"tiling {name}={getattr(self, name)} must be a power of two")
        if self.num_stages < 1 or self.max_tile < 256:
            raise ValueError(f"tiling needs num_stages >= 1 and max_tile >= 256, got {self}")
        return self

    def label(self) -> str:
        return ",".join(str(int(v)) for v in self)


_tiling = Tiling.parse(os.environ["GP3JAX_SA_TILING"]) if os.environ.get("GP3JAX_SA_TILING") else Tiling()


def set_tiling(tiling: Tiling) -> None:
    """Use `tiling` in kernels traced from now on (functions compiled before keep theirs)."""
    global _tiling
    _tiling = tiling.checked()


def tiling() -> Tiling:
    return _tiling


def rows_per_program(nsample: int, widths: tuple[int, ...], t: Tiling | None = None) -> int:
    """Member rows of one program: whole groups, at most t.rows and max_tile / the widest layer that is not
    column-blocked (never below a group)."""
    t = _tiling if t is None else t
    bound = widths[:-1] if t.split_last and len(widths) > 1 else widths
    return max(nsample, min(t.rows, t.max_tile // max(bound)))


def last_block(rows: int, c_out: int, t: Tiling | None = None) -> int:
    """Columns of the last layer computed (and pooled) at a time: all of them unless split_last."""
    t = _tiling if t is None else t
    return min(c_out, max(16, t.max_tile // rows)) if t.split_last else c_out


def supported(num_centroids: int, nsample: int, widths: tuple[int, ...]) -> bool:
    """Whether the kernel takes this level (widths: every layer's, the first included): Triton blocks need
    power-of-two sizes, a dot at least 16 per side, a layer after the first, and the centroids must split into
    whole programs."""
    if len(widths) < 2 or not (_is_pow2(nsample) and all(_is_pow2(w) and w >= 16 for w in widths)):
        return False
    return num_centroids % (rows_per_program(nsample, widths) // nsample) == 0


def _kernel(pp_ref, pc_ref, idx_ref, gv_ref, *refs, nsample: int, block: int, dtype: Any) -> None:
    *wb, out_ref = refs
    rows = idx_ref.shape[0]
    g = rows // nsample
    ids = idx_ref[...]
    ok = gv_ref[...] != 0
    cid = pl.program_id(0) * g + jax.lax.broadcasted_iota(jnp.int32, (rows,), 0) // nsample
    h = pp_ref[ids, :] - pc_ref[cid, :]  # the first layer's pre-activation on every member row
    weights = tuple((wb[2 * n][...], wb[2 * n + 1][...]) for n in range(len(wb) // 2 - 1))
    a = jax.nn.relu(layers.member_layers(h, weights, dtype)).astype(dtype)
    w_ref, b_ref = wb[-2], wb[-1]
    any_ok = jnp.max(ok.astype(jnp.int32).reshape(g, nsample), axis=1) > 0
    for c0 in range(0, out_ref.shape[1], block):  # the last layer, `block` columns at a time
        cols = slice(c0, c0 + block)
        z = jnp.dot(a, w_ref[:, cols], preferred_element_type=jnp.float32) + b_ref[cols]
        z = jnp.where(ok[:, None], jnp.maximum(z, 0.0), -jnp.inf)
        pooled = jnp.max(z.reshape(g, nsample, block), axis=1)
        out_ref[:, cols] = jnp.where(any_ok[:, None], pooled, 0.0)


def _call(per_point, per_centroid, idx, gvalid, weights, dtype, interpret):
    p, nsample = idx.shape
    t = _tiling
    c_out = weights[-1][0].shape[1]
    rows = rows_per_program(nsample, (per_point.shape[1],) + tuple(w.shape[1] for w, _ in weights), t)
    g = rows // nsample
    whole = lambda a: pl.BlockSpec(a.shape, lambda i: (0,) * a.ndim)
    flat = pl.BlockSpec((rows,), lambda i: (i,))
    args = [per_point, per_centroid, idx.reshape(-1), gvalid.reshape(-1).astype(jnp.int32)]
    # Weights in the compute dtype before the call: every program reads all of them, so float32 would double
    # that traffic for the same dots (member_layers casts to `dtype` anyway).
    args += [a for w, b in weights for a in (w.astype(dtype), b.astype(jnp.float32))]
    return pl.pallas_call(
        functools.partial(_kernel, nsample=nsample, block=last_block(rows, c_out, t), dtype=dtype),
        out_shape=jax.ShapeDtypeStruct((p, c_out), jnp.float32),
        grid=(p // g,),
        in_specs=[whole(per_point), whole(per_centroid), flat, flat] + [whole(a) for a in args[4:]],
        out_specs=pl.BlockSpec((g, c_out), lambda i: (i, 0)),
        interpret=interpret,
        compiler_params=plt.CompilerParams(num_warps=t.num_warps, num_stages=t.num_stages),
        name="grouped_mlp_pool",
    )(*args)


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6))
def grouped_mlp_pool(per_point: jax.Array, per_centroid: jax.Array, idx: jax.Array, gvalid: jax.Array,
                     weights: tuple[tuple[jax.Array, jax.Array], ...], dtype: Any = jnp.float32,
                     interpret: bool = False) -> jax.Array:
    """`layers.grouped_mlp_pool` in one GPU kernel: max-pooled features [P, C] float32 of P groups. Check
    `supported` first. interpret: run through the Pallas interpreter (CPU, tests)."""
    return _call(per_point, per_centroid, idx, gvalid, weights, dtype, interpret)


def _fwd(per_point, per_centroid, idx, gvalid, weights, dtype, interpret):
    out = _call(per_point, per_centroid, idx, gvalid, weights, dtype, interpret)
    return out, (per_point, per_centroid, idx, gvalid, weights)


def _bwd(dtype, interpret, res, g):
    per_point, per_centroid, idx, gvalid, weights = res
    xla = lambda a, c, w: layers.grouped_mlp_pool(a, c, idx, gvalid, w, dtype)
    _, vjp = jax.vjp(xla, per_point, per_centroid, weights)
    d_pp, d_pc, d_w = vjp(g)
    return d_pp, d_pc, None, None, d_w


grouped_mlp_pool.defvjp(_fwd, _bwd)
