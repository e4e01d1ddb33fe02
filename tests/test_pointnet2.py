"""PointNet++ blocks against plain-numpy references; masking and ordering properties."""

import contextlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gp3jax.nets import pointnet2 as pn
from gp3jax.nets.layers import masked_max_pool

SA = pn.SAConfig(npoint=16, radius=0.25, nsample=8, mlp=(8, 16))
M = 64


# ---------------------------------------------------------------------------------------------------------------
# numpy references


def np_fps(xyz, valid, npoint):
    vid = np.flatnonzero(valid)
    if len(vid) == 0:
        return np.zeros(npoint, np.int32), np.zeros(npoint, bool)
    chosen = [int(vid[0])]
    dist = np.full(len(xyz), np.inf, np.float32)
    while len(chosen) < min(npoint, len(vid)):
        dist = np.minimum(dist, ((xyz - xyz[chosen[-1]]) ** 2).sum(-1))
        cand = np.where(valid, dist, -1.0)
        cand[chosen] = -1.0
        chosen.append(int(np.argmax(cand)))
    idx = chosen + [chosen[0]] * (npoint - len(chosen))
    return np.array(idx, np.int32), np.arange(npoint) < len(vid)


def np_ball_query(xyz, valid, centroids, cvalid, radius, nsample):
    idx = np.zeros((len(centroids), nsample), np.int32)
    ok = np.zeros((len(centroids), nsample), bool)
    for p, c in enumerate(centroids):
        hits = np.flatnonzero(valid & (((xyz - c) ** 2).sum(-1) < radius * radius))
        if not cvalid[p] or len(hits) == 0:
            continue
        sel = list(hits[:nsample]) + [hits[0]] * max(0, nsample - len(hits))
        idx[p], ok[p] = sel, True
    return idx, ok


def np_mlp(layers, x):
    for n in range(len(layers)):
        x = np.maximum(x @ np.asarray(layers[f"mlp{n}"]["w"]) + np.asarray(layers[f"mlp{n}"]["b"]), 0.0)
    return x


def np_set_abstraction(layers, xyz, feat, valid, sa):
    cidx, cvalid = np_fps(xyz, valid, sa.npoint)
    cxyz = xyz[cidx]
    idx, ok = np_ball_query(xyz, valid, cxyz, cvalid, sa.radius, sa.nsample)
    grouped = np.concatenate([(xyz[idx] - cxyz[:, None]) / sa.radius, feat[idx]], -1)
    h = np_mlp(layers, grouped)
    out = np.zeros((sa.npoint, h.shape[-1]), np.float32)
    for p in range(sa.npoint):
        if ok[p].any():
            out[p] = h[p][ok[p]].max(0)
    return cxyz, out, cvalid


def random_cloud(seed, m=M, frac_valid=0.7, c=2):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-0.5, 0.5, (m, 3)).astype(np.float32)
    feat = rng.normal(size=(m, c)).astype(np.float32)
    valid = rng.random(m) < frac_valid
    valid[0] = False  # the first valid point is not index 0
    return xyz, feat, valid


@pytest.fixture(scope="module")
def jitted():
    return {
        "fps": jax.jit(pn.farthest_point_sample, static_argnums=2),
        "bq": jax.jit(pn.ball_query, static_argnums=(4, 5)),
        "sa": jax.jit(pn.set_abstraction, static_argnums=(4, 5)),
        "sa_all": jax.jit(pn.set_abstraction_all),
    }


@pytest.fixture(scope="module")
def sa_params():
    return pn.init_mlp(jax.random.key(0), 3 + 2, SA.mlp, "mlp")


# ---------------------------------------------------------------------------------------------------------------
# FPS and ball query


@pytest.mark.parametrize("seed,frac,npoint", [(0, 0.7, 16), (1, 1.0, 16), (2, 0.2, 24), (3, 0.05, 8)])
def test_fps_matches_numpy(jitted, seed, frac, npoint):
    xyz, _, valid = random_cloud(seed, frac_valid=frac)
    idx, cvalid = jitted["fps"](xyz, valid, npoint)
    ref_idx, ref_valid = np_fps(xyz, valid, npoint)
    np.testing.assert_array_equal(np.asarray(idx), ref_idx)
    np.testing.assert_array_equal(np.asarray(cvalid), ref_valid)
    assert valid[np.asarray(idx)].all(), "a padded point was chosen"


def test_fps_exhausted_repeats_first_and_marks_invalid(jitted):
    xyz, _, _ = random_cloud(4)
    valid = np.zeros(M, bool)
    valid[[5, 9, 30]] = True
    idx, cvalid = map(np.asarray, jitted["fps"](xyz, valid, 8))
    assert sorted(idx[:3]) == [5, 9, 30] and idx[0] == 5
    assert (idx[3:] == 5).all()
    np.testing.assert_array_equal(cvalid, np.arange(8) < 3)
    idx, cvalid = map(np.asarray, jitted["fps"](xyz, np.zeros(M, bool), 8))
    assert not cvalid.any()


def test_fps_duplicate_points_are_distinct_indices(jitted):
    xyz = np.zeros((M, 3), np.float32)
    xyz[:4] = [[0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0]]
    valid = np.arange(M) < 4
    idx, cvalid = map(np.asarray, jitted["fps"](xyz, valid, 4))
    assert sorted(idx) == [0, 1, 2, 3] and cvalid.all()


@contextlib.contextmanager
def pallas_kernels():
    saved = dict(pn._impl)
    try:
        pn.set_impl("fps", "pallas")
        pn.set_impl("sa", "pallas")
        yield
    finally:
        pn._impl.update(saved)


@pytest.fixture(scope="module")
def kernel_fps():
    from gp3jax.nets import fps_kernel

    return {g: jax.jit(lambda x, v, n, g=g: fps_kernel.farthest_point_sample(x, v, n, interpret=True, gather=g),
                       static_argnums=2) for g in fps_kernel.GATHERS}


@pytest.mark.parametrize("m,seed,frac,npoint", [(64, 0, 0.7, 16), (64, 3, 0.05, 8), (50, 5, 0.9, 24), (5, 6, 1.0, 12)])
@pytest.mark.parametrize("gather", ["load", "sum"])
def test_fps_kernel_matches_numpy(kernel_fps, m, seed, frac, npoint, gather):
    """The GPU kernel (through the Pallas interpreter) follows the same rule, on sizes that are not powers of two,
    with more centroids than valid points."""
    xyz, _, valid = random_cloud(seed, m=m, frac_valid=frac)
    idx, cvalid = kernel_fps[gather](xyz, valid, npoint)
    ref_idx, ref_valid = np_fps(xyz, valid, npoint)
    np.testing.assert_array_equal(np.asarray(idx), ref_idx)
    np.testing.assert_array_equal(np.asarray(cvalid), ref_valid)


def test_fps_kernel_vmaps_and_handles_empty_clouds(kernel_fps):
    xyz = np.stack([random_cloud(s)[0] for s in range(3)])
    valid = np.stack([random_cloud(s)[2] for s in range(3)])
    valid[1] = False
    idx, cvalid = map(np.asarray, jax.vmap(kernel_fps["load"], in_axes=(0, 0, None))(xyz, valid, 16))
    for b in range(3):
        ref_idx, ref_valid = np_fps(xyz[b], valid[b], 16)
        np.testing.assert_array_equal(idx[b], ref_idx)
        np.testing.assert_array_equal(cvalid[b], ref_valid)


def test_kernels_lower_for_a_gpu(monkeypatch):
    """Lowered for CUDA on this machine (no GPU needed), a vmapped, chunked ψ with both kernels becomes Triton
    custom calls: a primitive the Triton backend lacks fails here, not on the first GPU run."""
    from gp3jax.nets import get_config, prehensile

    cfg = get_config("small")
    params = jax.eval_shape(lambda: prehensile.init(jax.random.key(0), cfg))
    pts, valid = jax.ShapeDtypeStruct((6, 100, 4), jnp.float32), jax.ShapeDtypeStruct((6, 100), jnp.bool_)
    monkeypatch.setattr(pn, "_interpret", lambda: False)  # compiled kernels, not the interpreter of a CPU host
    with pallas_kernels():
        fn = jax.jit(lambda p, x, v: prehensile.apply(p, x, v, cfg, 2))
        text = fn.trace(params, pts, valid).lower(lowering_platforms=("cuda",)).as_text()
    assert "__gpu$xla.gpu.triton" in text
    assert text.count("farthest_point_sample") >= 2 and text.count("grouped_mlp_pool") >= 2


SA_K = pn.SAConfig(npoint=16, radius=0.25, nsample=8, mlp=(16, 16, 32))  # sizes the SA kernel takes


@pytest.mark.parametrize("dtype,tiling", [("float32", ""), ("bfloat16", ""), ("float32", "16,256,4,1,1")])
def test_sa_kernel_matches_xla_values_and_gradients(dtype, tiling):
    """A sampled level through the SA kernel (Pallas interpreter) equals the XLA level, forward and backward,
    with an all-invalid group and padded points in the cloud; also with the last layer in column blocks
    (tiling "16,256,...,1": two groups a program, the 32-wide layer as two 16-wide blocks)."""
    from gp3jax.nets import sa_kernel

    saved_tiling = sa_kernel.tiling()
    if tiling:
        sa_kernel.set_tiling(sa_kernel.Tiling.parse(tiling))
        rows = sa_kernel.rows_per_program(SA_K.nsample, SA_K.mlp)
        assert (rows, sa_kernel.last_block(rows, SA_K.mlp[-1])) == (16, 16)
    try:
        _check_sa_kernel(dtype)
    finally:
        sa_kernel.set_tiling(saved_tiling)


def _check_sa_kernel(dtype):
    from gp3jax.nets import sa_kernel

    xyz, feat, valid = random_cloud(9)
    valid[40:] = False
    layers = pn.init_mlp(jax.random.key(2), 3 + 2, SA_K.mlp, "mlp")
    level = pn.sample_level(jnp.asarray(xyz), jnp.asarray(valid), SA_K)
    level["gvalid"] = level["gvalid"].at[3].set(False)
    dt = jnp.dtype(dtype)

    def run(stage_impl, layers):
        saved = dict(pn._impl)
        try:
            pn.set_impl("sa", stage_impl)
            return pn.abstract_level(layers, jnp.asarray(xyz), jnp.asarray(feat), level, SA_K, True, dt)
        finally:
            pn._impl.update(saved)

    assert sa_kernel.supported(SA_K.npoint, SA_K.nsample, SA_K.mlp)
    a, b = run("pallas", layers), run("xla", layers)
    assert a.dtype == b.dtype == jnp.float32 and a.shape == (SA_K.npoint, 32)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-2 if dtype == "bfloat16" else 1e-5,
                               atol=2e-2 if dtype == "bfloat16" else 1e-5)
    assert not np.asarray(a)[3].any(), "a group without a valid member pools to 0"
    ga = jax.grad(lambda p: jnp.sum(run("pallas", p) ** 2))(layers)
    gb = jax.grad(lambda p: jnp.sum(run("xla", p) ** 2))(layers)
    for x, y in zip(jax.tree.leaves(ga), jax.tree.leaves(gb)):  # bfloat16 rounding may move a pool's argmax
        rel = np.linalg.norm(np.asarray(x) - np.asarray(y)) / max(np.linalg.norm(np.asarray(y)), 1e-6)
        assert rel < (0.05 if dtype == "bfloat16" else 1e-4), rel
    assert not sa_kernel.supported(16, 8, (8, 16)), "dots narrower than 16 are left to XLA"


def test_sa_tiling_is_parsed_and_checked():
    from gp3jax.nets import sa_kernel

    t = sa_kernel.Tiling.parse("128,32768,8,1,1")
    assert t == sa_kernel.Tiling(128, 32768, 8, 1, True) and sa_kernel.Tiling.parse(t.label()) == t
    assert sa_kernel.Tiling.parse("64") == sa_kernel.Tiling(rows=64), "trailing fields keep their defaults"
    paper_sa2 = (128, 128, 256)
    assert sa_kernel.rows_per_program(64, paper_sa2, sa_kernel.Tiling()) == 64
    assert sa_kernel.rows_per_program(64, paper_sa2, t._replace(max_tile=16384)) == 128
    assert sa_kernel.last_block(128, 256, t._replace(max_tile=16384)) == 128
    for text, message in [("96", "power of two"), ("128,16384,4,1,2", "0 or 1"), ("a,b", "integers"),
                          ("1,2,3,4,5,6", "integers"), ("128,128", "max_tile >= 256"), ("128,16384,4,0", "stages")]:
        with pytest.raises(ValueError, match=message):
            sa_kernel.Tiling.parse(text)


def test_impl_is_checked():
    with pytest.raises(ValueError, match="unknown implementation 'cuda' for fps"):
        pn.set_impl("fps", "cuda")
    with pytest.raises(ValueError, match="unknown stage"):
        pn.set_impl("ball_query", "xla")
    assert pn.impl("fps") in ("xla", "pallas") and pn.impl("sa") in ("xla", "pallas")


@pytest.mark.parametrize("seed,frac,radius,nsample", [(0, 0.7, 0.25, 8), (1, 1.0, 0.4, 16), (2, 0.3, 0.1, 4)])
def test_ball_query_matches_numpy(jitted, seed, frac, radius, nsample):
    xyz, _, valid = random_cloud(seed, frac_valid=frac)
    rng = np.random.default_rng(seed + 100)
    centroids = np.concatenate([xyz[rng.choice(M, 10)], [[5.0, 5.0, 5.0], [0.0, 0.0, 0.0]]]).astype(np.float32)
    cvalid = np.ones(len(centroids), bool)
    cvalid[3] = False
    idx, ok = map(np.asarray, jitted["bq"](xyz, valid, centroids, cvalid, radius, nsample))
    ref_idx, ref_ok = np_ball_query(xyz, valid, centroids, cvalid, radius, nsample)
    np.testing.assert_array_equal(ok, ref_ok)
    np.testing.assert_array_equal(np.where(ok, idx, 0), ref_idx)
    assert not ok[10].any(), "a centroid far from every point must give an empty group"
    assert not ok[3].any(), "an invalid centroid must give an empty group"
    assert valid[idx[ok]].all(), "a padded point entered a group"


@pytest.mark.parametrize("m,n,density", [(1, 3, 1.0), (31, 8, 0.5), (32, 40, 0.9), (33, 5, 0.05), (1024, 32, 0.02),
                                          (70, 16, 0.0)])
def test_first_hits_are_the_first_trues_in_column_order(m, n, density):
    rng = np.random.default_rng(m + n)
    hit = rng.uniform(size=(6, m)) < density
    idx, total = map(np.asarray, jax.jit(pn.first_hits, static_argnums=1)(hit, n))
    for row, cols, count in zip(hit, idx, total):
        want = np.flatnonzero(row)
        assert count == len(want)
        k = min(n, len(want))
        np.testing.assert_array_equal(cols[:k], want[:k])


def test_ball_query_pads_with_first_hit(jitted):
    xyz = np.full((M, 3), 9.0, np.float32)
    xyz[[3, 7, 20]] = [[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0]]
    valid = np.ones(M, bool)
    valid[7] = False
    idx, ok = map(np.asarray, jitted["bq"](xyz, valid, xyz[[20]], np.ones(1, bool), 0.1, 5))
    np.testing.assert_array_equal(idx[0], [3, 20, 3, 3, 3])
    assert ok.all()


def test_valid_centroid_always_hits_itself(jitted):
    xyz, _, valid = random_cloud(5)
    cidx, cvalid = jitted["fps"](xyz, valid, 16)
    _, ok = jitted["bq"](xyz, valid, xyz[np.asarray(cidx)], cvalid, 1e-6, 4)
    np.testing.assert_array_equal(np.asarray(ok).all(-1), np.asarray(cvalid))


# ---------------------------------------------------------------------------------------------------------------
# Set abstraction


@pytest.mark.parametrize("seed,frac", [(0, 0.7), (6, 0.15)])
def test_set_abstraction_matches_numpy(jitted, sa_params, seed, frac):
    xyz, feat, valid = random_cloud(seed, frac_valid=frac)
    new_xyz, new_feat, new_valid = map(np.asarray, jitted["sa"](sa_params, xyz, feat, valid, SA, True))
    ref_xyz, ref_feat, ref_valid = np_set_abstraction(sa_params, xyz, feat, valid, SA)
    np.testing.assert_array_equal(new_valid, ref_valid)
    np.testing.assert_allclose(new_xyz, ref_xyz, atol=1e-6)
    np.testing.assert_allclose(new_feat, ref_feat, rtol=1e-5, atol=1e-5)
    assert (new_feat[~new_valid] == 0).all()
    assert np.abs(new_feat[new_valid]).sum() > 0


def test_first_layer_terms_equal_the_layer_on_grouped_inputs(sa_params):
    xyz, feat, valid = random_cloud(3)
    centroids = xyz[:8]
    idx, _ = pn.ball_query(xyz, valid, centroids, np.ones(8, bool), 0.3, 5)
    layer = sa_params["mlp0"]
    want = np.asarray(pn.group_points(xyz, feat, centroids, idx, 2.5)) @ np.asarray(layer["w"]) + np.asarray(layer["b"])
    per_point, per_centroid = pn.first_layer_terms(layer, xyz, feat, centroids, 2.5)
    got = np.asarray(per_point[idx] - per_centroid[:, None, :])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_set_abstraction_equals_the_shared_mlp_on_sampled_groups(sa_params):
    xyz, feat, valid = random_cloud(5, frac_valid=0.4)
    new_xyz, new_valid, grouped, gvalid = pn.sample_and_group(xyz, feat, valid, SA)
    want = masked_max_pool(pn.mlp(sa_params, grouped, "mlp"), gvalid)
    got_xyz, got, got_valid = pn.set_abstraction(sa_params, xyz, feat, valid, SA)
    np.testing.assert_array_equal(np.asarray(got_valid), np.asarray(new_valid))
    np.testing.assert_array_equal(np.asarray(got_xyz), np.asarray(new_xyz))
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-6)


def test_set_abstraction_all_matches_numpy_and_ignores_padding(jitted, sa_params):
    xyz, feat, valid = random_cloud(7)
    out = np.asarray(jitted["sa_all"](sa_params, xyz, feat, valid))
    ref = np_mlp(sa_params, np.concatenate([xyz, feat], -1)[valid]).max(0)
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-6)
    junk_xyz = np.where(valid[:, None], xyz, 1e3).astype(np.float32)
    junk_feat = np.where(valid[:, None], feat, 1e3).astype(np.float32)
    np.testing.assert_allclose(np.asarray(jitted["sa_all"](sa_params, junk_xyz, junk_feat, valid)), out, rtol=1e-6)
    empty = np.asarray(jitted["sa_all"](sa_params, xyz, feat, np.zeros(M, bool)))
    np.testing.assert_array_equal(empty, 0.0)


def test_group_all_is_permutation_invariant(jitted, sa_params):
    xyz, feat, valid = random_cloud(8)
    perm = np.random.default_rng(0).permutation(M)
    a = jitted["sa_all"](sa_params, xyz, feat, valid)
    b = jitted["sa_all"](sa_params, xyz[perm], feat[perm], valid[perm])
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)


def test_set_abstraction_invariant_to_padding_insertion(jitted, sa_params):
    """Interleaving padded points (with junk values) keeps the relative order of the real points, so FPS and
    the first-in-index-order ball query pick the same points: the outputs are identical."""
    rng = np.random.default_rng(9)
    xyz, feat, _ = random_cloud(9, m=40)
    slots = np.sort(rng.choice(M, 40, replace=False))
    big_xyz = rng.uniform(-0.5, 0.5, (M, 3)).astype(np.float32)
    big_feat = rng.normal(size=(M, 2)).astype(np.float32) * 100
    big_valid = np.zeros(M, bool)
    big_xyz[slots], big_feat[slots], big_valid[slots] = xyz, feat, True
    sa40 = jax.jit(pn.set_abstraction, static_argnums=(4, 5))
    a = sa40(sa_params, xyz, feat, np.ones(40, bool), SA, True)
    b = jitted["sa"](sa_params, big_xyz, big_feat, big_valid, SA, True)
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)


def test_set_abstraction_invariant_to_order_with_fixed_start(jitted, sa_params):
    """With the FPS start point kept first and nsample >= every ball's size, FPS's greedy choices depend only on
    geometry and each group holds its whole ball, so permuting the other points changes nothing."""
    xyz, feat, _ = random_cloud(10)
    valid = np.ones(M, bool)
    sa_full = pn.SAConfig(npoint=SA.npoint, radius=SA.radius, nsample=M, mlp=SA.mlp)
    perm = np.r_[0, 1 + np.random.default_rng(1).permutation(M - 1)]
    a = jitted["sa"](sa_params, xyz, feat, valid, sa_full, True)
    b = jitted["sa"](sa_params, xyz[perm], feat[perm], valid[perm], sa_full, True)
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


def test_masked_max_pool_empty_and_negative():
    h = jnp.array([[[-3.0, -1.0], [-2.0, -5.0]], [[1.0, 2.0], [3.0, 4.0]]])
    ok = jnp.array([[True, True], [False, False]])
    np.testing.assert_array_equal(np.asarray(masked_max_pool(h, ok)), [[-2.0, -1.0], [0.0, 0.0]])


@pytest.mark.parametrize("chunk", [None, 2])
def test_regressor_shared_equals_each_state_alone(chunk):
    cfg = pn.NetConfig(name="t", sa1=pn.SAConfig(16, 0.3, 8, (8, 16)), sa2=pn.SAConfig(8, 0.6, 8, (16, 16)),
                       global_mlp=(16, 32), prehensile_fc=(8, 1), priority_fc=(8, 1))
    params = pn.init_regressor(jax.random.key(0), cfg, cfg.prehensile_fc)
    xyz, _, valid = random_cloud(4)
    feats = np.random.default_rng(4).choice([-1.0, 0.0, 1.0], size=(5, len(xyz), 1)).astype(np.float32)
    got = np.asarray(jax.jit(pn.regressor_shared, static_argnames=("cfg", "chunk"))(
        params, xyz, valid, feats, cfg=cfg, chunk=chunk))
    want = [float(pn.regressor_one(params, np.concatenate([xyz, f], -1), valid, cfg)) for f in feats]
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert np.ptp(want) > 0  # the feature sets give different outputs


def test_regressor_frames_equals_sampling_each_frame_anew():
    """One FPS and ball query in the cloud's frame serve every rigidly moved copy of it."""
    from gp3jax.perception.pointcloud import transform

    cfg = pn.NetConfig(name="t", sa1=pn.SAConfig(16, 0.3, 8, (8, 16)), sa2=pn.SAConfig(8, 0.6, 8, (16, 16)),
                       global_mlp=(16, 32), prehensile_fc=(8, 1), priority_fc=(8, 1))
    params = pn.init_regressor(jax.random.key(0), cfg, cfg.prehensile_fc)
    xyz, _, valid = random_cloud(5)
    feats = np.random.default_rng(5).choice([-1.0, 0.0, 1.0], size=(3, len(xyz), 1)).astype(np.float32)
    angles = np.deg2rad([0.0, 25.0, -40.0])
    frames = np.stack([np.r_[0.1 * k, -0.2, 0.3 * k, np.cos(a / 2), 0.0, np.sin(a / 2), 0.0]
                       for k, a in enumerate(angles)]).astype(np.float32)  # translations and turns about y
    got = np.asarray(jax.jit(pn.regressor_frames, static_argnames=("cfg",))(params, xyz, valid, feats, frames, cfg))
    want = np.stack([np.asarray(pn.regressor_shared(params, transform(jnp.asarray(xyz), jnp.asarray(q)), valid,
                                                    feats, cfg)) for q in frames])
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    assert got.shape == (3, 3) and np.ptp(want, axis=0).min() > 0  # the frames give different outputs
