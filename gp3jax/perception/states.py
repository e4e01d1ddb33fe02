"""Network input states of GP3 (paper IV-B, IV-C, Fig. 3) built from a merged cloud.

A state is a pair (points [M, 4] float32, valid [M] bool): xyz in metres, then one feature per point that is
1 for the target o_t, 0 for the other (prehensile) or conditioned (priority) object o_i, and -1 for every other
object and the background. With i == t no point has feature 0. Points of removed objects are invalid, as are
the cloud's padding points; their xyz and feature are kept as they are and must be ignored by the consumer.

* object-prehensile state P_{t,i}^{X_{q_k}}: xyz transformed by eq. (1) into viewpoint k's camera frame (input
  of ψ);
* object-conditioned state Q_{t,i}^X: xyz in the front-view frame (input of φ).

All functions are pure JAX, jit-able and vmap-able; `t` and `i` may be traced int32 scalars.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from gp3jax.perception.pointcloud import remove, transform
from gp3jax.types import Cloud


def point_features(obj: jax.Array, t: jax.Array | int, i: jax.Array | int) -> jax.Array:
    """Per-point feature [M] float32 from object slots obj [M]: 1 for t, 0 for i (when i != t), -1 otherwise."""
    other = (obj == i) & (i != t)
    return jnp.where(obj == t, 1.0, jnp.where(other, 0.0, -1.0)).astype(jnp.float32)


def conditioned_state(
    cloud: Cloud, removed: jax.Array, t: jax.Array | int, i: jax.Array | int
) -> tuple[jax.Array, jax.Array]:
    """Q_{t,i}^X: points [M, 4] (xyz metres, front-view frame; feature) and valid [M].

    cloud: one Cloud ([M] fields); removed: [S] bool, slots already taken out of X; t, i: object slots.
    """
    x = remove(cloud, removed)
    feat = point_features(x.obj, t, i)
    return jnp.concatenate([x.xyz.astype(jnp.float32), feat[:, None]], axis=-1), x.valid


def prehensile_state(
    cloud: Cloud, removed: jax.Array, t: jax.Array | int, i: jax.Array | int, q_k: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """P_{t,i}^{X_{q_k}}: points [M, 4] (xyz metres in viewpoint k's camera frame; feature) and valid [M].

    q_k: [7] transform (translation, quaternion w x y z) from the front-view frame to viewpoint k's frame,
    e.g. a row of `pointcloud.viewpoint_transforms`.
    """
    points, valid = conditioned_state(cloud, removed, t, i)
    xyz = transform(points[:, :3], q_k.astype(jnp.float32))
    return jnp.concatenate([xyz, points[:, 3:]], axis=-1), valid


def prehensile_states(
    cloud: Cloud, removed: jax.Array, t: jax.Array | int, vq: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """P_{t,i}^{X_{q_k}} for every slot i (i == t included) and every viewpoint k.

    removed: [S] bool; vq: [K, 7]. Returns points [S, K, M, 4] and valid [S, K, M]. Absent or removed slots i are
    produced too (fixed shapes); the caller masks them.
    """
    slots = jnp.arange(removed.shape[-1], dtype=jnp.int32)
    over_k = jax.vmap(prehensile_state, in_axes=(None, None, None, None, 0))
    points, valid = jax.vmap(over_k, in_axes=(None, None, None, 0, None))(cloud, removed, t, slots, vq)
    return points, jnp.broadcast_to(valid, points.shape[:-1])


def priority_states(cloud: Cloud, removed: jax.Array, t: jax.Array | int) -> tuple[jax.Array, jax.Array]:
    """Q_{t,i}^X for every slot i: points [S, M, 4] and valid [S, M] (removed: [S] bool).

    The row i == t (no point with feature 0) and rows of absent / removed slots are produced too; the caller
    masks them.
    """
    slots = jnp.arange(removed.shape[-1], dtype=jnp.int32)
    points, valid = jax.vmap(conditioned_state, in_axes=(None, None, None, 0))(cloud, removed, t, slots)
    return points, jnp.broadcast_to(valid, points.shape[:-1])


def shared_priority_states(cloud: Cloud, removed: jax.Array, t: jax.Array | int
                           ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`priority_states` as one geometry and S feature columns: xyz [M, 3] (metres, front-view frame), valid [M]
    and features [S, M, 1]; row i with xyz and valid is Q_{t,i}^X."""
    x = remove(cloud, removed)
    slots = jnp.arange(removed.shape[-1], dtype=jnp.int32)
    feats = jax.vmap(lambda i: point_features(x.obj, t, i))(slots)
    return x.xyz.astype(jnp.float32), x.valid, feats[..., None]


def shared_prehensile_states(cloud: Cloud, removed: jax.Array, targets: jax.Array, vq: jax.Array
                             ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`prehensile_states` of the targets [R] as one geometry per viewpoint and R * S feature columns: xyz
    [K, M, 3] (metres, viewpoint k's frame), valid [M] and features [R, S, M, 1]; (xyz[k], valid, features[r, i])
    is P_{targets[r],i}^{X_{q_k}}."""
    xyz, valid, feats = shared_prehensile_geometry(cloud, removed, targets)
    return jax.vmap(lambda q: transform(xyz, q.astype(jnp.float32)))(vq), valid, feats


def shared_prehensile_geometry(cloud: Cloud, removed: jax.Array, targets: jax.Array
                               ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`shared_prehensile_states` before eq. (1): xyz [M, 3] (metres, front-view frame), valid [M] and features
    [R, S, M, 1]; (transform(xyz, vq[k]), valid, features[r, i]) is P_{targets[r],i}^{X_{q_k}}. For
    `pointnet2.regressor_frames`, which samples the geometry once for every viewpoint."""
    x = remove(cloud, removed)
    slots = jnp.arange(removed.shape[-1], dtype=jnp.int32)
    feats = jax.vmap(lambda t: jax.vmap(lambda i: point_features(x.obj, t, i))(slots))(targets)
    return x.xyz.astype(jnp.float32), x.valid, feats[..., None]
