"""ψ on object pieces: pieces of equal counts in order along an object's axis, robust visible lengths, the widest
objects picked, and split scores equal to the smallest pair score over the piece clouds."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gp3jax.nets import get_config, prehensile, priority
from gp3jax.perception import pointcloud, sensing
from gp3jax.planning import pieces, planner, pruning
from gp3jax.planning.config import DEFAULT_PIECES, PieceConfig, PlannerConfig
from gp3jax.planning.scoring import evaluators, psi as psi_mod, psi_pieces
from gp3jax.types import Cloud
from gp3jax.world import scenes

IDENTITY = jnp.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # front camera = world


def _rod(n: int, length: float, angle: float, centre=(0.0, 0.0), slot: int = 0, seed: int = 0) -> tuple:
    """n points along a rod of `length` metres at `angle` in the top view, with 2 mm of noise across it."""
    rng = np.random.default_rng(seed)
    t = rng.permutation(np.linspace(-length / 2, length / 2, n))
    across = rng.normal(0, 0.002, n)
    d, p = np.array([np.cos(angle), np.sin(angle)]), np.array([-np.sin(angle), np.cos(angle)])
    xy = np.asarray(centre) + t[:, None] * d + across[:, None] * p
    return np.c_[xy, rng.uniform(0, 0.1, n)].astype(np.float32), np.full(n, slot, np.int32), t


def test_pieces_are_equal_counts_in_order_along_the_axis():
    xyz, obj, t = _rod(90, 0.15, 0.7)
    other, oobj, _ = _rod(30, 0.05, 0.0, centre=(0.3, 0.0), slot=1)
    cloud = Cloud(xyz=jnp.asarray(np.r_[xyz, other]), obj=jnp.asarray(np.r_[obj, oobj]),
                  valid=jnp.ones(120, bool))
    xy = pruning.top_view(cloud, IDENTITY)
    piece = np.asarray(pieces.piece_index(cloud, xy, jnp.int32(0), 3))
    assert (piece[90:] == -1).all()
    assert np.bincount(piece[:90]).tolist() == [30, 30, 30]
    # Pieces are contiguous along the rod: every point of one piece lies before (or after) every point of the next.
    spans = [(t[piece[:90] == p].min(), t[piece[:90] == p].max()) for p in range(3)]
    spans.sort()
    assert all(a[1] < b[0] for a, b in zip(spans, spans[1:]))
    # A removed point is in no piece; the removed object's slot has none.
    valid = np.ones(120, bool)
    valid[:5] = False
    masked = Cloud(xyz=cloud.xyz, obj=cloud.obj, valid=jnp.asarray(valid))
    assert (np.asarray(pieces.piece_index(masked, xy, jnp.int32(0), 3))[:5] == -1).all()
    one = np.asarray(pieces.piece_cloud(cloud, jnp.asarray(piece), jnp.int32(1)).valid)
    assert one[90:].all() and one[:90].sum() == 30 and (piece[:90][one[:90]] == 1).all()


def test_extents_are_robust_lengths_and_the_widest_objects_are_split():
    rods = [_rod(100, 0.15, 0.3, slot=0), _rod(100, 0.06, 1.2, centre=(0.2, 0.1), slot=1),
            _rod(100, 0.10, -0.4, centre=(-0.2, 0.1), slot=2)]
    xyz = np.concatenate([r[0] for r in rods])
    obj = np.concatenate([r[1] for r in rods])
    xyz[0, :2] += 0.3  # one stray point far along nothing: the percentiles ignore it
    cloud = Cloud(xyz=jnp.asarray(xyz), obj=jnp.asarray(obj), valid=jnp.ones(300, bool))
    xy = pruning.top_view(cloud, IDENTITY)
    ext = np.asarray(pieces.extents(cloud, xy, 4))
    np.testing.assert_allclose(ext[:3], [0.135, 0.054, 0.09], atol=0.006)  # 90 % of each rod's length
    assert ext[3] == 0.0  # an empty slot
    slots, live = pieces.split_slots(cloud, xy, 4, PieceConfig(num=3, objects=2, min_extent=0.1))
    assert np.asarray(slots).tolist() == [0, 2] and np.asarray(live).tolist() == [True, False]
    for bad in (dict(num=1), dict(objects=0), dict(min_extent=-0.1)):
        with pytest.raises(ValueError):
            PieceConfig(**bad)


@pytest.fixture(scope="module")
def nets():
    cfg = get_config("small")
    return (prehensile.init(jax.random.key(2), cfg), cfg), (priority.init(jax.random.key(1), cfg), cfg)


@pytest.mark.slow
def test_split_scores_are_the_smallest_over_the_piece_clouds(nets):
    (psi, cfg), _ = nets
    scene = scenes.sample(3, 13)
    cloud = pointcloud.first_sampling(pointcloud.cloud_from_observation(
        sensing.observe(scene), scene.shelf, num_points=128, num_slots=12, samples=1))
    split = PieceConfig(num=3, objects=1)
    gp3 = planner.Planner(*nets, config=PlannerConfig(cloud_samples=1, psi_pieces=split))
    data = gp3._data(cloud, None)
    one = pointcloud.first_sampling(data.cloud)
    logits = jax.jit(psi_mod.pair_logits, static_argnames=("s", "cfg", "chunk"))
    whole = np.asarray(logits(psi, one, data.vq, s=12, cfg=cfg, chunk=None))
    front = jnp.asarray(pruning.front_pose_and_views(sensing.PAPER_VIEWPOINTS, scene.shelf)[0])
    split_logits = jax.jit(psi_pieces.split_logits, static_argnames=("s", "cfg", "chunk", "split"))
    got = np.asarray(split_logits(psi, one, data.vq, front, s=12, cfg=cfg, chunk=None, split=split,
                                  logits=jnp.asarray(whole)))
    xy = pruning.top_view(one, front)
    big = int(pieces.split_slots(one, xy, 12, split)[0][0])
    assert big == int(np.argmax(np.asarray(pieces.extents(one, xy, 12))))
    piece = pieces.piece_index(one, xy, jnp.int32(big), 3)
    per_piece = [np.asarray(logits(psi, pieces.piece_cloud(one, piece, jnp.int32(p)), data.vq, s=12, cfg=cfg,
                                   chunk=None))[:, big] for p in range(3)]
    want = np.min(per_piece, axis=0)  # [S(j), K]
    others = np.arange(12) != big
    np.testing.assert_allclose(got[others, big], want[others], atol=1e-4)
    assert np.abs(got[others, big] - whole[others, big]).max() > 1e-3  # the pieces changed the column
    rest = np.ones((12, 12), bool)
    rest[others, big] = False
    np.testing.assert_array_equal(got[rest], whole[rest])  # every other score is the whole object's
    # With ψ pair pruning (a pooled group of one), only the rows that some scored viewpoint needs are run, and they
    # score as above.
    views = jnp.asarray(pruning.front_pose_and_views(sensing.PAPER_VIEWPOINTS, scene.shelf)[1])
    rel = pruning.relevant_pairs(one, front, views, 12, *pruning.corridor_reach())
    pooled = jax.jit(psi_pieces.pooled_split_logits, static_argnames=("s", "cfg", "split"))
    group = lambda x: jnp.asarray(x)[None]
    pruned = np.asarray(pooled(psi, jax.tree.map(group, one), group(data.vq), group(front), s=12, cfg=cfg,
                               split=split, logits=group(whole), relevant=group(rel)))[0]
    use = np.asarray(rel)[:, big] & others[:, None]  # [S(j), K]: where big reaches j's corridor
    assert use.any() and not use.any(1)[others].all()  # some rows are run, some skipped
    np.testing.assert_allclose(pruned[:, big][use], got[:, big][use], atol=1e-4)
    np.testing.assert_array_equal(pruned[:, big][~use], whole[:, big][~use])
    np.testing.assert_array_equal(pruned[rest], whole[rest])
    # The planner's own table carries the split column.
    table = evaluators.psi_table(gp3.evaluator, gp3.config.search.eval_states)
    scores = np.asarray(table(gp3.params, jax.tree.map(lambda x: x[None], data), jnp.zeros((1, 12), bool)))[0, 0]
    np.testing.assert_allclose(scores[others, big], jax.nn.sigmoid(want[others]), atol=1e-4)
    with pytest.raises(ValueError, match="pair"):
        PlannerConfig(psi_pieces=split, prehensile_context="scene")
    with pytest.raises(ValueError, match="PieceConfig"):
        PlannerConfig(psi_pieces=3)
    with pytest.raises(ValueError, match="PieceConfig"):
        PlannerConfig(psi_pieces="whole")
    # "auto", the default, splits in the pair context and scores the scene context's states (no pairs) whole.
    auto = PlannerConfig()
    assert auto.psi_pieces == "auto" and auto.piece_config == DEFAULT_PIECES == PieceConfig(3)
    assert dataclasses.replace(auto, prehensile_context="scene").piece_config is None
    assert PlannerConfig(psi_pieces=None).piece_config is None
    assert PlannerConfig(psi_pieces=split).piece_config is split
