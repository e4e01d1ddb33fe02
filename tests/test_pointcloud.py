import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dataclasses import replace

from gp3jax.perception import pointcloud as pc, sensing
from gp3jax.world import geometry


def rand_pose(key):
    k1, k2 = jax.random.split(key)
    return jnp.concatenate([jax.random.normal(k1, (3,)), jax.random.normal(k2, (4,))])


def np_rot(q):
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def test_eq1_matches_reference_and_round_trips():
    keys = jax.random.split(jax.random.key(0), 4)
    a, b, c = rand_pose(keys[0]), rand_pose(keys[1]), rand_pose(keys[2])
    x_world = np.asarray(jax.random.normal(keys[3], (50, 3)))
    x_a = (x_world - np.asarray(a[:3])) @ np_rot(a[3:])
    x_b = (x_world - np.asarray(b[:3])) @ np_rot(b[3:])
    q_ab = pc.relative_transform(a, b)
    np.testing.assert_allclose(pc.transform(jnp.asarray(x_a), q_ab), x_b, atol=2e-5)
    # S_q^T = R S^T - T, literally
    np.testing.assert_allclose(pc.transform(jnp.asarray(x_a), q_ab), x_a @ np_rot(q_ab[3:]).T - np.asarray(q_ab[:3]), atol=2e-5)
    np.testing.assert_allclose(pc.transform(pc.transform(jnp.asarray(x_a), q_ab), pc.invert_transform(q_ab)), x_a, atol=2e-5)
    # composition a -> b -> c equals a -> c
    y = pc.transform(pc.transform(jnp.asarray(x_a), q_ab), pc.relative_transform(b, c))
    np.testing.assert_allclose(y, pc.transform(jnp.asarray(x_a), pc.relative_transform(a, c)), atol=5e-5)
    # quaternion <-> matrix, including 180-degree turns where the trace branch fails
    for q in [c[3:], jnp.array([0.0, 1, 0, 0]), jnp.array([0.0, 0, 0, 1]), jnp.array([0.0, 0.6, 0.8, 0])]:
        np.testing.assert_allclose(pc.quat_to_mat(pc.mat_to_quat(pc.quat_to_mat(q))), np_rot(q), atol=1e-5)


def surface_distance(p_world, obj):
    """Distance-like value of world points to an upright prism's surface: 0 on the surface."""
    c, s = np.cos(obj.yaw), np.sin(obj.yaw)
    local = (p_world[:, :2] - [obj.x, obj.y]) @ np.array([[c, -s], [s, c]])
    if obj.round:
        ang = 2 * np.pi * (np.arange(20) + 0.5) / 20
        normals = np.stack([np.cos(ang), np.sin(ang)], -1)
        apothem = obj.size[0] * np.cos(np.pi / 20)
        side = (local @ normals.T).max(-1) - apothem
    else:
        side = np.maximum(np.abs(local[:, 0]) - obj.size[0] / 2, np.abs(local[:, 1]) - obj.size[1] / 2)
    return np.maximum(side, np.abs(p_world[:, 2] - obj.height / 2) - obj.height / 2)


def test_merged_views_lie_on_object_surfaces(scene2, obs2):
    cloud = pc.cloud_from_observation(obs2, scene2.shelf, num_points=4096)
    poses = pc.poses_from_observation(obs2)
    front = poses[sensing.PAPER_VIEWPOINTS.front_index]
    to_world = pc.relative_transform(jnp.asarray(front), jnp.array([0.0, 0, 0, 1, 0, 0, 0]))
    xyz = np.asarray(pc.transform(cloud.xyz, to_world))
    obj, valid = np.asarray(cloud.obj), np.asarray(cloud.valid)
    assert valid.sum() == 4096
    for k, o in enumerate(scene2.objects):
        sel = valid & (obj == k)
        if sel.sum() == 0:
            continue
        assert np.abs(surface_distance(xyz[sel], o)).max() < 0.005, k
    # every view contributes points of the target
    views = set()
    for k in range(obs2.depth.shape[0]):
        if (obs2.ids[k] == scene2.target).any():
            views.add(k)
    assert len(views) == 7
    # background points stay inside the crop box
    bounds = pc.shelf_bounds(scene2.shelf)
    bg = xyz[valid & (obj < 0)]
    assert (bg >= bounds[0] - 1e-4).all() and (bg <= bounds[1] + 1e-4).all()


def test_balanced_sampling_keeps_rare_objects():
    obj = jnp.concatenate([jnp.full(1000, -1), jnp.full(1000, 0), jnp.full(10, 1)]).astype(jnp.int32)
    ok = jnp.ones(obj.shape, bool)
    for seed in range(5):
        idx = pc.sample_balanced(jax.random.key(seed), obj, ok, 300, 4)
        picked = np.asarray(obj[idx])
        assert (picked == 1).sum() == 10
        assert abs((picked == 0).sum() - (picked == -1).sum()) < 60
        assert len(set(np.asarray(idx).tolist())) == 300


def test_fewer_points_than_m_are_padded(scene2, obs2):
    cloud = pc.cloud_from_observation(obs2, scene2.shelf, num_points=1 << 17)
    n = int(np.asarray(cloud.valid).sum())
    assert 1000 < n < (1 << 17)
    assert np.asarray(cloud.valid)[:n].all() and not np.asarray(cloud.valid)[n:].any()
    assert (np.asarray(cloud.obj)[n:] == -1).all()


def test_remove_erases_objects_only(scene2, obs2):
    cloud = pc.cloud_from_observation(obs2, scene2.shelf, num_points=1024)
    removed = jnp.zeros(pc.DEFAULT_NUM_SLOTS, bool).at[jnp.array([0, 3])].set(True)
    out = pc.remove(cloud, removed)
    obj, v0, v1 = np.asarray(cloud.obj), np.asarray(cloud.valid), np.asarray(out.valid)
    assert not v1[np.isin(obj, [0, 3])].any()
    np.testing.assert_array_equal(v1[~np.isin(obj, [0, 3])], v0[~np.isin(obj, [0, 3])])
    batched = jax.vmap(pc.remove, in_axes=(None, 0))(cloud, jnp.stack([removed, jnp.zeros_like(removed)]))
    np.testing.assert_array_equal(np.asarray(batched.valid[0]), v1)
    np.testing.assert_array_equal(np.asarray(batched.valid[1]), v0)


def test_merge_is_jittable_and_vmappable(scene2, obs2):
    poses = jnp.asarray(pc.poses_from_observation(obs2))
    rays = jnp.asarray(geometry.pixel_rays(obs2.intrinsics))
    bounds = jnp.asarray(pc.shelf_bounds(scene2.shelf))
    depth = jnp.stack([jnp.asarray(obs2.depth)] * 2)
    ids = jnp.stack([jnp.asarray(obs2.ids)] * 2)
    keys = jax.random.split(jax.random.key(0), 2)
    clouds = jax.vmap(lambda d, i, k: pc.merge_views(d, i, poses, rays, bounds, k, num_points=512, front_index=3))(
        depth, ids, keys)
    assert clouds.xyz.shape == (2, 512, 3)
    single = pc.merge_views(depth[1], ids[1], poses, rays, bounds, keys[1], num_points=512, front_index=3)
    np.testing.assert_allclose(np.asarray(clouds.xyz[1]), np.asarray(single.xyz), atol=1e-6)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda o: replace(o, depth=o.depth[0]), r"depth must be \[K, H, W\]"),
        (lambda o: replace(o, ids=o.ids[:, :64]), "does not match"),
        (lambda o: replace(o, depth=np.where(o.ids >= 0, np.nan, o.depth)), "NaN at"),
        (lambda o: replace(o, depth=np.where(o.ids == 0, np.inf, o.depth)), "infinite"),
        (lambda o: replace(o, depth=-o.depth), "non-positive"),
        (lambda o: replace(o, depth=np.nan_to_num(o.depth).astype(np.int32)), "floating point"),
        (lambda o: replace(o, depth=o.depth[:, :64, :64], ids=o.ids[:, :64, :64]), "intrinsics"),
        (lambda o: replace(o, depth=np.full_like(o.depth, np.nan), ids=np.full_like(o.ids, -1)), "no valid depth"),
    ],
)
def test_bad_depth_is_a_clear_error(scene2, obs2, mutate, match):
    with pytest.raises(ValueError, match=match):
        pc.cloud_from_observation(mutate(obs2), scene2.shelf)


def test_too_many_objects_for_slots(scene2, obs2):
    with pytest.raises(ValueError, match="num_slots"):
        pc.cloud_from_observation(obs2, scene2.shelf, num_slots=4)


def test_several_samplings_of_one_observation(scene2, obs2):
    one = pc.cloud_from_observation(obs2, scene2.shelf, num_points=128, seed=3)
    three = pc.cloud_from_observation(obs2, scene2.shelf, num_points=128, seed=3, samples=3)
    assert three.xyz.shape == (3, 128, 3) and three.obj.shape == (3, 128) and three.valid.shape == (3, 128)
    for field in ("xyz", "obj", "valid"):  # sampling 0 is the single cloud of the same seed
        np.testing.assert_array_equal(getattr(three, field)[0], getattr(one, field))
    assert not np.array_equal(three.xyz[1], three.xyz[0]) and not np.array_equal(three.xyz[2], three.xyz[1])
    # Every sampling sees the same objects.
    seen = [set(np.asarray(three.obj[r])[np.asarray(three.valid[r])].tolist()) for r in range(3)]
    assert seen[0] == seen[1] == seen[2]
    with pytest.raises(ValueError, match="samples"):
        pc.cloud_from_observation(obs2, scene2.shelf, num_points=128, samples=0)
