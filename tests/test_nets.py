"""ψ and φ: configs, parameter shapes, output shapes and ranges, masking, input validation."""

import dataclasses

import jax
import numpy as np
import pytest

from gp3jax.nets import PAPER, SMALL, NetConfig, SAConfig, get_config, prehensile, priority
from tiny_nets import TINY

M = 64


@pytest.fixture(scope="module")
def params():
    return {"prehensile": prehensile.init(jax.random.key(0), TINY), "priority": priority.init(jax.random.key(1), TINY)}


def states(seed, b=3, m=M):
    rng = np.random.default_rng(seed)
    pts = np.concatenate([rng.uniform(-0.3, 0.3, (b, m, 3)), rng.choice([-1.0, 0.0, 1.0], (b, m, 1))], -1)
    valid = rng.random((b, m)) < 0.8
    return pts.astype(np.float32), valid


def test_get_config():
    assert get_config("paper") is PAPER and get_config("small") is SMALL
    with pytest.raises(ValueError, match="unknown network config 'huge'"):
        get_config("huge")
    assert hash(PAPER) != hash(SMALL)
    assert NetConfig.from_json(PAPER.to_json()) == PAPER and NetConfig.from_json(SMALL.to_json()) == SMALL
    with pytest.raises(ValueError, match="radius"):
        dataclasses.replace(TINY, sa1=SAConfig(16, 0.0, 8, (8,)))


@pytest.mark.parametrize("module,fc", [(prehensile, PAPER.prehensile_fc), (priority, PAPER.priority_fc)])
def test_paper_param_shapes(module, fc):
    shapes = jax.tree.map(lambda x: x.shape, jax.eval_shape(lambda k: module.init(k, PAPER), jax.random.key(0)))
    assert [shapes["sa1"][f"mlp{i}"]["w"] for i in range(3)] == [(4, 64), (64, 64), (64, 128)]
    assert [shapes["sa2"][f"mlp{i}"]["w"] for i in range(3)] == [(131, 128), (128, 128), (128, 256)]
    assert [shapes["sa3"][f"mlp{i}"]["w"] for i in range(3)] == [(259, 256), (256, 512), (512, 1024)]
    widths = [shapes["head"][f"fc{i}"]["w"][1] for i in range(len(shapes["head"]))]
    assert tuple(widths) == fc and shapes["head"]["fc0"]["w"][0] == 1024


def test_outputs_shapes_and_ranges(params):
    pts, valid = states(0)
    p = np.asarray(prehensile.apply(params["prehensile"], pts, valid, TINY))
    lg = np.asarray(prehensile.logits(params["prehensile"], pts, valid, TINY))
    v = np.asarray(priority.apply(params["priority"], pts, valid, TINY))
    assert p.shape == lg.shape == v.shape == (3,)
    assert ((p >= 0) & (p <= 1)).all() and np.isfinite(v).all()
    np.testing.assert_allclose(p, 1 / (1 + np.exp(-lg)), rtol=1e-5)
    assert len(set(np.round(v, 6))) == 3, "different clouds should give different values"


@pytest.mark.slow
def test_bfloat16_compute_is_close_to_float32(params):
    """bfloat16 grouped layers move ψ's probabilities and φ's values by a little, and only by that: the same
    clouds, features and padding give the same ranking of states."""
    bf16 = dataclasses.replace(TINY, compute_dtype="bfloat16")
    pts, valid = states(7, b=8)
    for module, tol in ((prehensile, 0.02), (priority, 0.05)):
        a = np.asarray(module.apply(params[module.NET_NAME], pts, valid, TINY))
        b = np.asarray(module.apply(params[module.NET_NAME], pts, valid, bf16))
        assert b.dtype == np.float32
        assert np.abs(a - b).max() < tol * max(1.0, np.abs(a).max())
        assert not np.array_equal(a, b), "bfloat16 was not used"
    with pytest.raises(ValueError, match="compute_dtype"):
        dataclasses.replace(TINY, compute_dtype="float16")
    assert '"compute_dtype"' not in bf16.to_json() and NetConfig.from_json(bf16.to_json()) == TINY


@pytest.mark.slow
def test_leading_dims_and_chunking(params):
    """ψ: one unbatched cloud equals its row of the batch; φ: a [2, 3] grid and lax.map chunks equal the batch."""
    pts, valid = states(1, b=6)
    prm = params["prehensile"]
    flat = np.asarray(prehensile.apply_batch(prm, pts, valid, TINY))
    single = np.array([prehensile.apply(prm, pts[i], valid[i], TINY) for i in (0, 5)])
    np.testing.assert_allclose(single, flat[[0, 5]], rtol=1e-5, atol=1e-6)
    prm = params["priority"]
    flat = np.asarray(priority.apply_batch(prm, pts, valid, TINY))
    grid = np.asarray(priority.apply(prm, pts.reshape(2, 3, M, 4), valid.reshape(2, 3, M), TINY))
    chunked = np.asarray(priority.apply(prm, pts, valid, TINY, chunk=4))
    np.testing.assert_allclose(grid.reshape(6), flat, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(chunked, flat, rtol=1e-5, atol=1e-6)


def test_padding_does_not_change_outputs(params):
    """Junk in invalid points (any xyz, any feature) must not move either network's output."""
    pts, valid = states(2)
    junk = pts.copy()
    junk[~valid] = np.array([7.0, -7.0, 3.0, 1.0], np.float32)
    for module in (prehensile, priority):
        prm = params[module.NET_NAME]
        np.testing.assert_array_equal(np.asarray(module.apply(prm, pts, valid, TINY)),
                                      np.asarray(module.apply(prm, junk, valid, TINY)))


def test_features_matter(params):
    pts, valid = states(3)
    flipped = pts.copy()
    flipped[..., 3] = -flipped[..., 3]
    for module in (prehensile, priority):
        prm = params[module.NET_NAME]
        a = np.asarray(module.apply(prm, pts, valid, TINY))
        b = np.asarray(module.apply(prm, flipped, valid, TINY))
        assert np.abs(a - b).max() > 1e-4


def test_all_invalid_cloud_is_finite(params):
    pts, _ = states(4, b=2)
    for module in (prehensile, priority):
        out = np.asarray(module.apply(params[module.NET_NAME], pts, np.zeros((2, M), bool), TINY))
        assert np.isfinite(out).all() and out[0] == out[1]


@pytest.mark.parametrize("module", [prehensile, priority])
def test_bad_inputs(params, module):
    prm = params[module.NET_NAME]
    pts, valid = states(5)
    with pytest.raises(ValueError, match=r"points must be \[\.\.\., M, 4\]"):
        module.apply(prm, pts[..., :3], valid, TINY)
    with pytest.raises(ValueError, match=r"points must be"):
        module.apply(prm, pts[0, 0], valid[0, 0], TINY)
    with pytest.raises(ValueError, match=r"valid must be \[\.\.\., M\]"):
        module.apply(prm, pts, valid[:, :-1], TINY)
    with pytest.raises(ValueError, match=r"valid must be"):
        module.apply(prm, pts, valid[0], TINY)
    with pytest.raises(ValueError, match=r"apply_batch expects points \[B, M, 4\]"):
        module.apply_batch(prm, pts[0], valid[0], TINY)
