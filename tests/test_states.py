"""State builders: per-point features, removal, the eq. (1) transform, vmapped shapes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gp3jax.perception.pointcloud import quat_to_mat
from gp3jax.perception.states import (conditioned_state, point_features, prehensile_state, prehensile_states,
                                      priority_states, shared_prehensile_states, shared_priority_states)
from gp3jax.types import Cloud

M, S, K = 96, 5, 3


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    obj = rng.integers(-1, 4, M).astype(np.int32)  # slot 4 is absent
    valid = rng.random(M) < 0.9
    cloud = Cloud(xyz=jnp.asarray(rng.uniform(-0.3, 0.3, (M, 3)), jnp.float32), obj=jnp.asarray(obj),
                  valid=jnp.asarray(valid))
    removed = np.zeros(S, bool)
    removed[2] = True
    quat = rng.normal(size=(K, 4))
    vq = np.concatenate([rng.uniform(-0.2, 0.2, (K, 3)), quat / np.linalg.norm(quat, axis=1, keepdims=True)], 1)
    return cloud, jnp.asarray(removed), jnp.asarray(vq, jnp.float32)


@pytest.fixture(scope="module")
def built(scene):
    cloud, removed, vq = scene
    return {
        "pre": jax.jit(prehensile_states)(cloud, removed, 1, vq),
        "pri": jax.jit(priority_states)(cloud, removed, 1),
    }


def expected_feature(obj, t, i):
    return np.where(obj == t, 1.0, np.where((obj == i) & (i != t), 0.0, -1.0))


def test_point_features_exact():
    obj = jnp.array([-1, 0, 1, 2, 1, -1, 3])
    np.testing.assert_array_equal(np.asarray(point_features(obj, 1, 2)), [-1, -1, 1, 0, 1, -1, -1])
    np.testing.assert_array_equal(np.asarray(point_features(obj, 1, 1)), [-1, -1, 1, -1, 1, -1, -1])
    assert point_features(obj, 1, 2).dtype == jnp.float32


def test_shapes(built):
    pts, valid = built["pre"]
    assert pts.shape == (S, K, M, 4) and valid.shape == (S, K, M) and pts.dtype == jnp.float32
    pts, valid = built["pri"]
    assert pts.shape == (S, M, 4) and valid.shape == (S, M) and valid.dtype == jnp.bool_


def test_features_and_validity(scene, built):
    cloud, removed, _ = scene
    obj, cvalid = np.asarray(cloud.obj), np.asarray(cloud.valid)
    gone = (obj >= 0) & np.asarray(removed)[np.clip(obj, 0, S - 1)]
    want_valid = cvalid & ~gone
    assert gone.any() and (want_valid != cvalid).any()
    pre_pts, pre_valid = map(np.asarray, built["pre"])
    pri_pts, pri_valid = map(np.asarray, built["pri"])
    for i in range(S):
        feat = expected_feature(obj, 1, i)
        np.testing.assert_array_equal(pri_pts[i, :, 3], feat)
        np.testing.assert_array_equal(pri_valid[i], want_valid)
        for k in range(K):
            np.testing.assert_array_equal(pre_pts[i, k, :, 3], feat)
            np.testing.assert_array_equal(pre_valid[i, k], want_valid)
        assert set(np.unique(feat)) <= {-1.0, 0.0, 1.0}
        assert (0.0 in feat) == (i != 1 and (obj == i).any())
    assert not pri_valid[:, obj == 2].any(), "points of the removed object must be invalid"
    assert pri_valid[:, (obj == -1) & cvalid].all(), "background points are never removed"


def test_transform_by_hand(scene, built):
    cloud, _, vq = scene
    xyz = np.asarray(cloud.xyz, np.float64)
    pre_pts = np.asarray(built["pre"][0])
    for k in range(K):
        t, (w, x, y, z) = np.asarray(vq[k, :3], np.float64), np.asarray(vq[k, 3:], np.float64)
        rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        np.testing.assert_allclose(rot, np.asarray(quat_to_mat(vq[k, 3:])), atol=1e-6)
        want = xyz @ rot.T - t
        for i in (0, 1, 3):
            np.testing.assert_allclose(pre_pts[i, k, :, :3], want, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(built["pri"][0])[:, :, :3], np.broadcast_to(xyz, (S, M, 3)).astype(np.float32))


def test_single_builders_match_vmapped(scene, built):
    cloud, removed, vq = scene
    p, v = prehensile_state(cloud, removed, 1, 3, vq[2])
    np.testing.assert_allclose(np.asarray(p), np.asarray(built["pre"][0][3, 2]), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(v), np.asarray(built["pre"][1][3, 2]))
    q, w = conditioned_state(cloud, removed, 1, 0)
    np.testing.assert_array_equal(np.asarray(q), np.asarray(built["pri"][0][0]))
    np.testing.assert_array_equal(np.asarray(w), np.asarray(built["pri"][1][0]))


def test_traced_target(scene):
    cloud, removed, _ = scene
    pts, _ = jax.jit(priority_states)(cloud, removed, jnp.int32(3))
    np.testing.assert_array_equal(np.asarray(pts[0, :, 3]), expected_feature(np.asarray(cloud.obj), 3, 0))


def test_shared_states_are_the_states_with_one_geometry(scene, built):
    cloud, removed, vq = scene
    xyz, valid, feats = jax.jit(shared_prehensile_states)(cloud, removed, jnp.array([1, 3]), vq)
    points, pvalid = built["pre"]  # target 1: [S, K, M, 4]
    for k in range(K):
        np.testing.assert_array_equal(np.asarray(xyz[k]), np.asarray(points[0, k, :, :3]))
        for i in range(S):
            np.testing.assert_array_equal(np.asarray(feats[0, i, :, 0]), np.asarray(points[i, k, :, 3]))
            np.testing.assert_array_equal(np.asarray(valid), np.asarray(pvalid[i, k]))
    np.testing.assert_array_equal(np.asarray(feats[1, :, :, 0]),
                                  np.asarray(jax.vmap(lambda i: point_features(cloud.obj, 3, i))(jnp.arange(S))))
    xyz, valid, feats = jax.jit(shared_priority_states)(cloud, removed, 1)
    qpoints, qvalid = built["pri"]
    np.testing.assert_array_equal(np.asarray(xyz), np.asarray(qpoints[0, :, :3]))
    np.testing.assert_array_equal(np.asarray(feats[..., 0]), np.asarray(qpoints[..., 3]))
    np.testing.assert_array_equal(np.broadcast_to(np.asarray(valid), qvalid.shape), np.asarray(qvalid))
