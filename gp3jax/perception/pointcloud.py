"""Point clouds from multi-view depth: deprojection, the rigid transform of eq. (1), merging, sampling, removal.

Everything here except `cloud_from_observation` (which validates its numpy input first) is pure JAX: functions of
arrays, jit-able and vmap-able over a leading batch axis.

Sampling rule (`sample_balanced`): the merged points are split into groups, one per object slot plus one for the
background. M points are drawn without replacement with probability proportional to 1 / (size of the point's
group), via the Gumbel top-k trick. Each group so gets about an equal share of M where it has enough points, and
all of its points where it has fewer; a barely visible target keeps every point it has. Fewer than M candidate
points are all kept and the rest is padding with `valid = False`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from gp3jax.types import Cloud, Intrinsics, Observation, ShelfSpec
from gp3jax.world.geometry import pixel_rays

DEFAULT_NUM_POINTS = 2048
DEFAULT_NUM_SLOTS = 16
"""Object-slot capacity of the JAX stages: scenes with more objects need a larger value."""


# ---------------------------------------------------------------------------------------------------------------
# Rotations and eq. (1)


def quat_to_mat(quat: jax.Array) -> jax.Array:
    """Unit quaternion(s) (w, x, y, z) [..., 4] -> rotation matrices [..., 3, 3]."""
    quat = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = jnp.moveaxis(quat, -1, 0)
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def mat_to_quat(mat: jax.Array) -> jax.Array:
    """Rotation matrices [..., 3, 3] -> unit quaternions (w, x, y, z) [..., 4] with w >= 0.

    Uses the branch on the largest of (trace, diagonal) entries, so it is accurate for every rotation.
    """
    m = mat
    t = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = jnp.stack(
        [
            jnp.stack([1 + t, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
            jnp.stack(
                [m[..., 2, 1] - m[..., 1, 2], 1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2], m[..., 0, 1] + m[..., 1, 0],
                 m[..., 0, 2] + m[..., 2, 0]], -1),
            jnp.stack(
                [m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
                 m[..., 1, 2] + m[..., 2, 1]], -1),
            jnp.stack(
                [m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                 1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2]], -1),
        ],
        -2,
    )
    diag = jnp.stack([t, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def transform(xyz: jax.Array, q: jax.Array) -> jax.Array:
    """Eq. (1): S_q^T = R(q) S^T - T(q).

    xyz: [..., M, 3] points; q: [..., 7] translation then quaternion (w, x, y, z). Returns [..., M, 3].
    """
    rot = quat_to_mat(q[..., 3:])
    return jnp.einsum("...ij,...mj->...mi", rot, xyz) - q[..., None, :3]


def relative_transform(pose_src: jax.Array, pose_dst: jax.Array) -> jax.Array:
    """The q of eq. (1) that maps points from camera frame `src` to camera frame `dst`.

    pose_*: [..., 7] camera-to-world poses (position, quaternion w x y z). Returns q [..., 7].
    """
    r_src = quat_to_mat(pose_src[..., 3:])
    r_dst = quat_to_mat(pose_dst[..., 3:])
    rot = jnp.swapaxes(r_dst, -1, -2) @ r_src
    trans = jnp.einsum("...ji,...j->...i", r_dst, pose_dst[..., :3] - pose_src[..., :3])
    return jnp.concatenate([trans, mat_to_quat(rot)], axis=-1)


def invert_transform(q: jax.Array) -> jax.Array:
    """The q' with transform(transform(x, q), q') == x."""
    rot = quat_to_mat(q[..., 3:])
    rot_t = jnp.swapaxes(rot, -1, -2)
    return jnp.concatenate([-jnp.einsum("...ij,...j->...i", rot_t, q[..., :3]), mat_to_quat(rot_t)], axis=-1)


def poses_from_observation(obs: Observation) -> np.ndarray:
    """Camera-to-world poses [K, 7] of an observation."""
    return np.concatenate([obs.cam_pos, obs.cam_quat], axis=-1).astype(np.float32)


def viewpoint_transforms(poses: jax.Array, front_index: int) -> jax.Array:
    """V_q of eq. (2): transforms [K, 7] from the front-view frame to each viewpoint's camera frame."""
    return relative_transform(jnp.broadcast_to(poses[front_index], poses.shape), poses)


# ---------------------------------------------------------------------------------------------------------------
# Deprojection and merging


def deproject(depth: jax.Array, rays: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Depth [..., H, W] (metres along the optical axis, NaN = no return) -> camera-frame points [..., H*W, 3]
    and a validity mask [..., H*W]. `rays` is `pixel_rays(intrinsics)`."""
    ok = jnp.isfinite(depth) & (depth > 0)
    xyz = jnp.where(ok[..., None], depth[..., None], 0.0) * rays
    return xyz.reshape(*depth.shape[:-2], -1, 3), ok.reshape(*depth.shape[:-2], -1)


def shelf_bounds(shelf: ShelfSpec, margin: float = 0.01, floor_clearance: float = 0.004) -> np.ndarray:
    """World-frame crop box [2, 3] (min, max) that keeps the objects and the inner faces of the side and back
    walls, and drops the floor, the top board and whatever lies outside the shelf."""
    return np.array(
        [
            [-shelf.width / 2 - margin, -margin, floor_clearance],
            [shelf.width / 2 + margin, shelf.depth + margin, shelf.height - floor_clearance],
        ],
        dtype=np.float32,
    )


def sample_balanced(key: jax.Array, obj: jax.Array, ok: jax.Array, num_points: int, num_slots: int) -> jax.Array:
    """Indices [num_points] of the points to keep, by the module's sampling rule.

    obj: [P] int32 object slot per candidate point (-1 background); ok: [P] bool candidate mask.
    Non-candidates come last, so the first `sum(ok)` indices are candidates when there are fewer than M.
    """
    group = jnp.clip(obj + 1, 0, num_slots)
    counts = jax.ops.segment_sum(ok.astype(jnp.float32), group, num_segments=num_slots + 1)
    logw = -jnp.log(jnp.maximum(counts[group], 1.0))
    gumbel = jax.random.gumbel(key, obj.shape)
    score = jnp.where(ok, logw + gumbel, -jnp.inf)
    _, idx = jax.lax.top_k(score, num_points)
    return idx


@functools.partial(jax.jit, static_argnames=("num_points", "num_slots", "front_index"))
def merge_views(
    depth: jax.Array,
    ids: jax.Array,
    poses: jax.Array,
    rays: jax.Array,
    bounds: jax.Array,
    key: jax.Array,
    num_points: int = DEFAULT_NUM_POINTS,
    num_slots: int = DEFAULT_NUM_SLOTS,
    front_index: int = 0,
) -> Cloud:
    """Merge K depth views into one fixed-size Cloud in the front-view frame.

    depth: [K, H, W] metres (NaN = no return); ids: [K, H, W] int32 (-1 background); poses: [K, 7]
    camera-to-world; rays: [H, W, 3] from `pixel_rays`; bounds: [2, 3] world-frame crop box; key: PRNG key.
    front_index: which of the K poses is the front view. Object slots >= num_slots are dropped.
    """
    xyz_cam, ok = deproject(depth, rays)  # [K, HW, 3], [K, HW]
    identity = jnp.broadcast_to(jnp.array([0.0, 0, 0, 1, 0, 0, 0], poses.dtype), poses.shape)
    xyz_world = transform(xyz_cam, relative_transform(poses, identity))
    inside = jnp.all((xyz_world >= bounds[0]) & (xyz_world <= bounds[1]), axis=-1)
    to_front = relative_transform(poses, jnp.broadcast_to(poses[front_index], poses.shape))
    xyz_front = transform(xyz_cam, to_front)
    obj = ids.reshape(ids.shape[0], -1).astype(jnp.int32)
    ok = ok & inside & (obj < num_slots)
    xyz_front, obj, ok = xyz_front.reshape(-1, 3), obj.reshape(-1), ok.reshape(-1)
    short = num_points - ok.shape[0]
    if short > 0:  # more points asked for than pixels: pad with non-candidates
        xyz_front = jnp.concatenate([xyz_front, jnp.zeros((short, 3), xyz_front.dtype)])
        obj, ok = jnp.concatenate([obj, jnp.full(short, -1, obj.dtype)]), jnp.concatenate([ok, jnp.zeros(short, bool)])
    idx = sample_balanced(key, obj, ok, num_points, num_slots)
    valid = ok[idx]
    return Cloud(
        xyz=jnp.where(valid[:, None], xyz_front[idx], 0.0).astype(jnp.float32),
        obj=jnp.where(valid, obj[idx], -1),
        valid=valid,
    )


def remove(cloud: Cloud, removed: jax.Array) -> Cloud:
    """X \\ O_i for every removed slot: removed [S] bool (or [..., S] with a batched cloud).

    Points of removed objects become invalid; background points are never removed.
    """
    slot = jnp.clip(cloud.obj, 0, removed.shape[-1] - 1)
    gone = jnp.take_along_axis(removed, slot, axis=-1) & (cloud.obj >= 0)
    return Cloud(xyz=cloud.xyz, obj=cloud.obj, valid=cloud.valid & ~gone)


def mirrored(cloud: Cloud) -> Cloud:
    """The cloud of the scene reflected across the shelf's centre plane, which is the front-view frame's x = 0
    plane: front-view x negated (any leading axes). Seen from viewpoint K - 1 - k of a mirror-symmetric set
    (`sensing.check_mirror_symmetric`), it shows what the original shows from viewpoint k, camera x negated."""
    return Cloud(xyz=cloud.xyz * jnp.asarray([-1.0, 1.0, 1.0], cloud.xyz.dtype), obj=cloud.obj, valid=cloud.valid)


# ---------------------------------------------------------------------------------------------------------------
# Validated entry point


def first_sampling(cloud: Cloud) -> Cloud:
    """Sampling 0 of a cloud of several samplings (fields [samples, M, ...], `cloud_from_observation(samples=N)`);
    a cloud of one ([M, ...]) as it is. Works on traced clouds too."""
    return jax.tree.map(lambda x: x[0], cloud) if cloud.obj.ndim == 2 else cloud


def validate_depth(depth: np.ndarray, ids: np.ndarray, intr: Intrinsics | None = None) -> None:
    """Raise ValueError when depth/ids cannot be turned into a cloud.

    depth must be [K, H, W] float, finite and positive where something was hit, NaN only where nothing was hit
    (ids == -1); ids must be the same shape and integer.
    """
    depth = np.asarray(depth)
    ids = np.asarray(ids)
    if depth.ndim != 3:
        raise ValueError(f"depth must be [K, H, W], got shape {depth.shape}")
    if ids.shape != depth.shape:
        raise ValueError(f"ids shape {ids.shape} does not match depth shape {depth.shape}")
    if intr is not None and depth.shape[1:] != (intr.height, intr.width):
        raise ValueError(f"depth images are {depth.shape[1:]} but the intrinsics say {(intr.height, intr.width)}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise ValueError(f"depth must be floating point metres, got dtype {depth.dtype}")
    if not np.issubdtype(ids.dtype, np.integer):
        raise ValueError(f"ids must be integer object slots, got dtype {ids.dtype}")
    nan = np.isnan(depth)
    bad_nan = nan & (ids >= 0)
    if bad_nan.any():
        raise ValueError(f"depth is NaN at {int(bad_nan.sum())} pixels labelled as objects (ids >= 0)")
    if np.isinf(depth).any():
        raise ValueError(f"depth has {int(np.isinf(depth).sum())} infinite values")
    if (depth[~nan] <= 0).any():
        raise ValueError(f"depth has {int((depth[~nan] <= 0).sum())} non-positive values")
    empty = nan.reshape(depth.shape[0], -1).all(axis=1)
    if empty.any():
        raise ValueError(f"views {np.flatnonzero(empty).tolist()} have no valid depth at all")


def cloud_from_observation(
    obs: Observation,
    shelf: ShelfSpec,
    num_points: int = DEFAULT_NUM_POINTS,
    num_slots: int = DEFAULT_NUM_SLOTS,
    seed: int = 0,
    front_index: int | None = None,
    samples: int = 1,
) -> Cloud:
    """Validate an Observation and merge its views into a Cloud in the front-view frame.

    front_index defaults to the viewpoint whose angle is closest to 0 degrees. samples > 1 returns that many
    samplings of the same observation, stacked on a leading axis (Cloud fields [samples, M, ...]); sampling 0 is
    the cloud `samples=1` gives, the others draw the M points afresh (a planner averages ψ over them).
    """
    validate_depth(obs.depth, obs.ids, obs.intrinsics)
    if num_points <= 0:
        raise ValueError(f"num_points must be positive, got {num_points}")
    if samples < 1:
        raise ValueError(f"samples must be at least 1, got {samples}")
    if obs.ids.max() >= num_slots:
        raise ValueError(f"the scene has object slot {int(obs.ids.max())} but num_slots is {num_slots}")
    if front_index is None:
        front_index = int(np.argmin(np.abs(obs.angles)))
    views = (jnp.asarray(obs.depth, jnp.float32), jnp.asarray(obs.ids, jnp.int32),
             jnp.asarray(poses_from_observation(obs)), jnp.asarray(pixel_rays(obs.intrinsics)),
             jnp.asarray(shelf_bounds(shelf)))
    key = jax.random.key(seed)
    keys = [key] + [jax.random.fold_in(key, r) for r in range(1, samples)]
    clouds = [merge_views(*views, k, num_points=num_points, num_slots=num_slots, front_index=front_index)
              for k in keys]
    return clouds[0] if samples == 1 else jax.tree.map(lambda *x: jnp.stack(x), *clouds)
