"""Training: ψ learns a separable synthetic task; φ's Bellman updates shrink the TD error on a synthetic chain;
loss, target and target-network semantics."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from gp3jax.nets import SMALL, prehensile, priority
from gp3jax.training import steps
from tiny_nets import TINY



def front_back_clouds(rng, n, m=128, nc=32):
    """Background (-1) plus a 1-feature and a 0-feature cluster; label 1 iff the 1-cluster has the smaller z
    (is in front). Up to 15 background points per cloud are padding, scattered through the index range."""
    pts = np.zeros((n, m, 4), np.float32)
    valid = np.ones((n, m), bool)
    label = np.zeros(n, np.float32)
    for s in range(n):
        za, zb = rng.uniform(0.5, 0.9, 2)
        while abs(za - zb) < 0.08:
            za, zb = rng.uniform(0.5, 0.9, 2)
        ca, cb = np.r_[rng.uniform(-0.25, 0.25, 2), za], np.r_[rng.uniform(-0.25, 0.25, 2), zb]
        xyz = np.concatenate([ca + rng.normal(0, 0.015, (nc, 3)), cb + rng.normal(0, 0.015, (nc, 3)),
                              rng.uniform([-0.3, -0.2, 0.45], [0.3, 0.2, 0.95], (m - 2 * nc, 3))])
        feat = np.r_[np.ones(nc), np.zeros(nc), -np.ones(m - 2 * nc)]
        perm = rng.permutation(m)
        pts[s] = np.c_[xyz, feat][perm]
        valid[s, perm >= m - rng.integers(0, 16)] = False
        label[s] = float(za < zb)
    return {"points": pts, "valid": valid, "label": label}


@pytest.mark.slow
def test_prehensile_learns_front_back():
    rng = np.random.default_rng(1)
    data, held_out = front_back_clouds(rng, 1024), front_back_clouds(rng, 256)
    state = steps.create_train_state(jax.random.key(1), "prehensile", SMALL, steps.TrainConfig(learning_rate=3e-3))
    acc = 0.0
    for rnd in range(10):  # at most 400 steps: the bound on the work is in steps, not in seconds of this host
        state, _ = steps.fit(state, data, 40, 16, seed=rnd, log_every=40, progress=False)
        pred = np.asarray(prehensile.apply(state.params, held_out["points"], held_out["valid"], SMALL))
        acc = np.mean((pred > 0.5) == (held_out["label"] > 0.5))
        if acc >= 0.95:
            break
    assert acc >= 0.95, f"held-out accuracy {acc:.3f} after {int(state.step)} steps"


def chain_clouds(rng, n_per, m=64):
    """A 4-state chain: in state k the 0-feature cluster stands at height 0.1 k; grasping it (k > 0) gives -p
    and leads to state k - 1, at k = 0 it gives 1 and ends. Next slot 1 is junk, masked out."""
    def cloud(k):
        xyz = np.concatenate([rng.normal([0.0, 0.0, 0.6], 0.01, (16, 3)),
                              rng.normal([0.15, -0.15 + 0.1 * k, 0.6], 0.01, (16, 3)),
                              rng.uniform(-0.3, 0.3, (m - 32, 3)) + [0, 0, 0.6]])
        feat = np.r_[np.ones(16), np.zeros(16), -np.ones(m - 32)]
        return np.c_[xyz, feat].astype(np.float32)

    rows = []
    for k in np.repeat(np.arange(4), n_per):
        junk = rng.uniform(-1, 1, (m, 4)).astype(np.float32)
        nxt = cloud(k - 1) if k > 0 else junk
        rows.append((cloud(k), 1.0 if k == 0 else -0.1, float(k == 0), np.stack([nxt, junk]), [k > 0, False]))
    pts, reward, done, next_pts, next_mask = map(np.array, zip(*rows))
    m_ones = np.ones(pts.shape[:2], bool)
    return {"points": pts, "valid": m_ones, "reward": reward.astype(np.float32), "done": done.astype(np.float32),
            "next_points": next_pts, "next_valid": np.ones(next_pts.shape[:3], bool), "next_mask": next_mask}


CHAIN_TC = steps.TrainConfig(learning_rate=3e-3, gamma=0.9, target_update="copy", target_period=2, tau=0.25)
"""Shared by the tests below so that the priority train step compiles once per update rule."""
target_fn = jax.jit(steps.bellman_target, static_argnums=(2, 3))


@pytest.fixture(scope="module")
def chain():
    return chain_clouds(np.random.default_rng(0), 16)


@pytest.mark.slow
def test_priority_bellman_reduces_td_error(chain):
    tc = CHAIN_TC
    state = steps.create_train_state(jax.random.key(2), "priority", TINY, tc)
    batch = {k: jnp.asarray(v) for k, v in chain.items()}
    residual = jax.jit(lambda p: jnp.mean(jnp.abs(steps.td_error(p, p, batch, TINY, tc.gamma))))
    before = float(residual(state.params))
    state, history = steps.fit(state, chain, 150, 16, log_every=50, progress=False)
    after = float(residual(state.params))
    assert after < 0.5 * before, (before, after, history)


def test_bellman_target_masks_next_states(chain):
    params = priority.init(jax.random.key(3), TINY)
    batch = {k: jnp.asarray(v[[0, 20, 40]]) for k, v in chain.items()}
    nxt = np.asarray(priority.apply(params, batch["next_points"], batch["next_valid"], TINY))  # [3, 2]
    mask = np.array([[True, True], [False, True], [False, False]])
    batch["next_mask"] = jnp.asarray(mask)
    batch["done"] = jnp.zeros(3)
    got = np.asarray(target_fn(params, batch, TINY, 0.5))
    want = np.asarray(batch["reward"]) + 0.5 * np.array([nxt[0].max(), nxt[1, 1], 0.0])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    batch["done"] = jnp.ones(3)
    np.testing.assert_allclose(np.asarray(target_fn(params, batch, TINY, 0.5)), batch["reward"])


@pytest.mark.slow
@pytest.mark.parametrize("update", ["copy", "polyak"])
def test_target_network_update(chain, update):
    tc = dataclasses.replace(CHAIN_TC, target_update=update)
    state = steps.create_train_state(jax.random.key(4), "priority", TINY, tc)
    batch = {k: jnp.asarray(v[:16]) for k, v in chain.items()}
    leaf = lambda p: np.asarray(p["head"]["fc0"]["w"])
    old_target = leaf(state.target_params)
    s1, metrics = steps.priority_train_step(state, batch)
    assert set(metrics) == {"loss", "td_abs", "value"} and int(s1.step) == 1
    assert np.abs(leaf(s1.params) - leaf(state.params)).max() > 0
    if update == "copy":
        np.testing.assert_array_equal(leaf(s1.target_params), old_target)
        s2, _ = steps.priority_train_step(s1, batch)
        np.testing.assert_array_equal(leaf(s2.target_params), leaf(s2.params))
    else:
        np.testing.assert_allclose(leaf(s1.target_params), 0.75 * old_target + 0.25 * leaf(s1.params), rtol=1e-6)


def test_prehensile_step_loss_is_bce():
    data = front_back_clouds(np.random.default_rng(5), 16)
    state = steps.create_train_state(jax.random.key(5), "prehensile", SMALL, steps.TrainConfig(learning_rate=3e-3))
    logit = prehensile.logits(state.params, data["points"], data["valid"], SMALL)
    want = float(optax.sigmoid_binary_cross_entropy(logit, data["label"]).mean())
    new, metrics = steps.prehensile_train_step(state, {k: jnp.asarray(v) for k, v in data.items()})
    np.testing.assert_allclose(float(metrics["loss"]), want, rtol=1e-5)
    assert int(new.step) == 1 and new.target_params is None
    assert new.cfg is SMALL


def test_fit_rejects_bad_data():
    state = steps.create_train_state(jax.random.key(6), "prehensile", TINY)
    data = front_back_clouds(np.random.default_rng(6), 4, m=64, nc=16)
    with pytest.raises(ValueError, match=r"lacks \['label'\]"):
        steps.fit(state, {k: v for k, v in data.items() if k != "label"}, 1, 2, progress=False)
    with pytest.raises(ValueError, match="batch_size 8 exceeds"):
        steps.fit(state, data, 1, 8, progress=False)
    with pytest.raises(ValueError, match="do not share the leading size"):
        steps.fit(state, dict(data, label=data["label"][:3]), 1, 2, progress=False)
    with pytest.raises(ValueError, match="unknown net"):
        steps.create_train_state(jax.random.key(0), "value", TINY)
    with pytest.raises(ValueError, match="loss must be"):
        steps.TrainConfig(loss="l1")
