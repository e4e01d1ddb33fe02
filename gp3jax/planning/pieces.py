"""An object seen as pieces: ψ judges a wide object one part at a time (an optional planner setting).

ψ learns from scenes whose objects are at most about 12 cm long (`scenes.SizeRanges`); scenario 3's large object
is wider than any of them, and ψ misjudges it most as the object in the way (P_{j,i} with i the large object).
Whether approaching j disturbs object i depends on whether the gripper's sweep meets i, and a sweep meets an
object exactly when it meets one of its parts. So the points of a wide object are split along their principal
top-view axis into pieces of equal point counts, each scored by ψ as if it were the other object alone, and the
pair passes only where every piece does: ψ(P_{j,i}) becomes min_p ψ(P_{j,i_p}). The rows of the wide object
itself (approaching it, and its self term) are left whole: grasping depends on the whole width.

All in the top view of the world frame (`pruning.top_view`: xy below); pure JAX, vmap-able over clouds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gp3jax.planning.config import PieceConfig
from gp3jax.types import Cloud


def _principal_projection(xy: jax.Array, member: jax.Array) -> jax.Array:
    """Each point's coordinate [M] along the principal axis of the member points' top view (centred on them)."""
    w = member.astype(xy.dtype)
    n = jnp.maximum(w.sum(), 1.0)
    d = xy - (w[:, None] * xy).sum(0) / n
    cxx, cyy, cxy = ((w * d[:, 0] ** 2).sum(), (w * d[:, 1] ** 2).sum(), (w * d[:, 0] * d[:, 1]).sum())
    angle = 0.5 * jnp.arctan2(2.0 * cxy, cxx - cyy)  # the major eigenvector of the 2 x 2 covariance
    return d[:, 0] * jnp.cos(angle) + d[:, 1] * jnp.sin(angle)


def extents(cloud: Cloud, xy: jax.Array, num_slots: int) -> jax.Array:
    """Visible length [S] of every slot, metres: the 5th to 95th percentile of its points along their principal
    top-view axis (robust to the stray edge points of a depth image); 0 for a slot with fewer than 2 points."""
    def one(slot: jax.Array) -> jax.Array:
        member = (cloud.obj == slot) & cloud.valid
        n = member.sum()
        proj = jnp.sort(jnp.where(member, _principal_projection(xy, member), jnp.inf))
        last = jnp.maximum(n - 1, 0)
        lo = proj[jnp.floor(0.05 * last).astype(jnp.int32)]
        hi = proj[jnp.floor(0.95 * last).astype(jnp.int32)]
        return jnp.where(n >= 2, hi - lo, 0.0)

    return jax.vmap(one)(jnp.arange(num_slots))


def piece_index(cloud: Cloud, xy: jax.Array, slot: jax.Array, num: int) -> jax.Array:
    """piece [M] int32: for the valid points of `slot`, which of `num` pieces of equal point counts along the
    principal top-view axis each lies in (0 .. num - 1, in order along the axis); -1 for every other point."""
    member = (cloud.obj == slot) & cloud.valid
    n = member.sum()
    proj = jnp.where(member, _principal_projection(xy, member), jnp.inf)
    rank = jnp.argsort(jnp.argsort(proj))
    piece = jnp.minimum(rank * num // jnp.maximum(n, 1), num - 1).astype(jnp.int32)
    return jnp.where(member, piece, -1)


def split_slots(cloud: Cloud, xy: jax.Array, num_slots: int, config: PieceConfig) -> tuple[jax.Array, jax.Array]:
    """(slots [Z] int32, live [Z] bool): the `config.objects` widest slots and whether each reaches
    `config.min_extent` (and has at least `config.num` points, one a piece)."""
    ext = extents(cloud, xy, num_slots)
    counts = ((cloud.obj[None, :] == jnp.arange(num_slots)[:, None]) & cloud.valid[None, :]).sum(-1)
    z = min(config.objects, num_slots)
    _, slots = jax.lax.top_k(jnp.where(counts >= config.num, ext, -1.0), z)
    return slots.astype(jnp.int32), (ext[slots] >= config.min_extent) & (counts[slots] >= config.num)


def piece_cloud(cloud: Cloud, piece: jax.Array, p: jax.Array) -> Cloud:
    """The cloud with every point of the split object outside piece p made invalid (piece: `piece_index`)."""
    return Cloud(xyz=cloud.xyz, obj=cloud.obj, valid=cloud.valid & ((piece < 0) | (piece == p)))
