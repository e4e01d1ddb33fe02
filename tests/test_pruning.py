"""ψ pair pruning: the corridors keep what the oracle says blocks, the pruned network call equals the full one on
the pairs it scores, and a pruning planner plans."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from gp3jax.nets import prehensile, priority
from gp3jax.perception import pointcloud, sensing
from gp3jax.planning import planner, pruning
from gp3jax.planning.config import PlannerConfig
from gp3jax.planning.scoring import evaluators, passes as passes_mod, psi as psi_mod
from gp3jax.planning.scoring.passes import POOL_SHARE, PRUNED_LOGIT, PRUNE_CAPACITY
from gp3jax.types import Cloud
from gp3jax.world import oracle, scenes
from tiny_nets import TINY

VIEWS = sensing.PAPER_VIEWPOINTS


@functools.lru_cache(maxsize=1)
def _scene_clouds() -> tuple:
    """One scene of each scenario, its 1,024-point cloud and the oracle's pair table ([N, N, K] bool, True where
    free), built once for the tests that compare a cloud's corridors with the oracle."""
    out = []
    for scenario, seed in ((1, 11), (2, 12), (3, 13)):
        scene = scenes.sample(scenario, seed)
        cloud = pointcloud.cloud_from_observation(sensing.observe(scene), scene.shelf, num_points=1024,
                                                  num_slots=12)
        out.append((scene, cloud, oracle.pair_table(scene, VIEWS.angles)))
    return tuple(out)


def _relevant(scene, cloud, margin=pruning.DEFAULT_MARGIN):
    front, views = pruning.front_pose_and_views(VIEWS, scene.shelf)
    hw, ov = pruning.corridor_reach(margin=margin)
    return np.asarray(pruning.relevant_pairs(cloud, jnp.asarray(front), jnp.asarray(views), 12, hw, ov))


def test_corridors_keep_what_the_oracle_says_blocks_and_drop_most_pairs():
    blocked = missed = kept = total = 0
    for scene, cloud, table in _scene_clouds():
        rel = _relevant(scene, cloud)
        n = scene.num_objects
        off = ~np.eye(n, dtype=bool)[:, :, None]
        block = (table < 0.5) & off
        blocked += block.sum()
        missed += (block & ~rel[:n, :n]).sum()
        kept += (rel[:n, :n] & off).sum()
        total += np.broadcast_to(off, table.shape).sum()
        assert rel[np.arange(12), np.arange(12)].all()  # (j, j) is always scored
        off12 = ~np.eye(12, dtype=bool)[:, :, None]
        assert not (rel[n:] & off12[n:]).any() and not (rel[:, n:] & off12[:, n:]).any()  # empty slots
    assert blocked > 100 and missed <= 0.01 * blocked
    assert 0.1 < kept / total < 0.5
    wider = _relevant(scene, cloud, margin=0.1)
    assert (wider >= rel).all() and wider.sum() > rel.sum()  # a wider margin only adds pairs
    with pytest.raises(ValueError, match="margin"):
        pruning.corridor_reach(margin=-0.01)


@pytest.fixture(scope="module")
def nets():
    cfg = TINY
    return (prehensile.init(jax.random.key(2), cfg), cfg), (priority.init(jax.random.key(1), cfg), cfg)


@pytest.mark.slow
def test_pruned_scores_equal_the_full_ones_on_the_pairs_they_score(nets, scene2, obs2):
    (psi, cfg), _ = nets
    cloud = pointcloud.cloud_from_observation(obs2, scene2.shelf, num_points=128, num_slots=12)
    data = planner.Planner(*nets)._data(cloud, None)
    one = pointcloud.first_sampling(data.cloud)
    logits = jax.jit(psi_mod.pair_logits, static_argnames=("s", "cfg", "chunk"))
    full = np.asarray(logits(psi, one, data.vq, s=12, cfg=cfg, chunk=None))
    rel = _relevant(scene2, one)
    assert 0.1 < rel.mean() < 0.7
    assert (rel != rel.transpose(1, 0, 2)).any()  # units with one relevant order: the other is not scored
    every = np.ones_like(rel)  # all units relevant: eight passes of PRUNE_CAPACITY
    pruned = jax.jit(psi_mod.pruned_pair_logits, static_argnames=("s", "cfg"))
    group = lambda *x: jax.tree.map(lambda *y: jnp.stack(y), *x)
    alone = []
    for mask in (rel, every):
        got = np.asarray(pruned(psi, group(one), group(data.vq), s=12, cfg=cfg, relevant=jnp.asarray(mask)[None]))
        alone.append(got[0])
        scored = mask  # each relevant order by itself, and every object alone (relevant[j, j] always)
        np.testing.assert_allclose(got[0][scored], full[scored], atol=1e-4)
        assert (got[0][~scored] == PRUNED_LOGIT).all()
    assert full.std() > 1e-2
    # Two scenes pooled: the first one's live states end part-way through a pass that the second's fill.
    live = int(np.asarray(psi_mod.live_pair_states(jnp.asarray(rel))).sum())
    assert live % (2 * passes_mod.pair_pass_units(2, 66 * 7)) != 0
    both = np.asarray(pruned(psi, group(one, one), group(data.vq, data.vq), s=12, cfg=cfg,
                             relevant=jnp.asarray(np.stack([rel, every]))))
    np.testing.assert_allclose(both, np.stack(alone), atol=1e-4)


@pytest.mark.slow
def test_pruning_planner_plans_and_bad_settings_are_refused(nets, scene2, obs2):
    from gp3jax.planning.config import SearchConfig

    cloud = pointcloud.cloud_from_observation(obs2, scene2.shelf, num_points=128, num_slots=12)
    # The search settings of the pooled test below: its single-scene plans reuse this test's compiled programs.
    cfg = PlannerConfig(psi_prune=pruning.DEFAULT_MARGIN, cloud_samples=1,
                        search=SearchConfig(num_simulations=4, eval_states=64))
    gp3 = planner.Planner(*nets, config=cfg)
    result = gp3.plan(cloud, scene2.target)
    data = gp3._data(cloud, None)
    table = evaluators.psi_table(gp3.evaluator, cfg.search.eval_states)  # the one the plan used: compiled once
    scores = np.asarray(table(gp3.params, jax.tree.map(lambda x: x[None], data), jnp.zeros((1, 12), bool)))[0, 0]
    rel = _relevant(scene2, pointcloud.first_sampling(data.cloud))
    pruned = ~(rel | rel.transpose(1, 0, 2))
    assert cfg.piece_config is not None  # ψ on pieces, the default, keeps the pruned pairs prehensile too
    assert pruned.any() and (scores[pruned] == 1.0).all()
    assert all(0 <= o < scene2.num_objects and o != scene2.target for o in result.objects)
    with pytest.raises(ValueError, match="psi_prune"):
        PlannerConfig(psi_prune=-1.0)
    with pytest.raises(ValueError, match="pair"):
        PlannerConfig(psi_prune=0.03, prehensile_context="scene")


@pytest.mark.slow
def test_pooled_pruning_plans_a_batch_as_it_plans_each_scene(nets, three_scenes):
    """Three scenes of two samplings each are six ψ tables, pooled two at a time at 64 states (three groups): the
    batch's plans are those of each scene planned alone (a group of two samplings)."""
    from gp3jax.planning.config import SearchConfig
    from gp3jax.planning.search import batching

    clouds, targets = three_scenes
    cfg = PlannerConfig(psi_prune=pruning.DEFAULT_MARGIN, cloud_samples=2,
                        search=SearchConfig(num_simulations=4, eval_states=64))
    gp3 = planner.Planner(*nets, config=cfg)
    assert batching.root_group(gp3.evaluator, 64, 6) == 2
    batch = gp3.plan_batch(clouds, targets)
    alone = [gp3.plan(c, t) for c, t in zip(clouds, targets)]
    assert [p.objects for p in batch] == [p.objects for p in alone]
    assert [p.views for p in batch] == [p.views for p in alone]
    assert any(p.objects for p in batch)


def _blocked(scene, cloud, margin=0.005, points=2):
    front, views = pruning.front_pose_and_views(VIEWS, scene.shelf)
    return np.asarray(pruning.blocked_pairs(cloud, jnp.asarray(front), jnp.asarray(views), 12, margin, points))


def test_veto_blocks_what_the_oracle_blocks_and_little_else():
    vetoed = wrong = blocked = 0
    for scene, cloud, free in _scene_clouds():
        veto = _blocked(scene, cloud)
        n = scene.num_objects
        off = ~np.eye(n, dtype=bool)[:, :, None]
        vetoed += veto[:n, :n].sum()
        wrong += (veto[:n, :n] & free).sum()
        blocked += (~free & off).sum()
        assert not veto[np.arange(12), np.arange(12)].any()  # the self term is ψ's alone
        assert not veto[n:].any() and not veto[:, n:].any()  # empty slots
        narrower = _blocked(scene, cloud, margin=0.02)
        assert (narrower <= veto).all() and narrower.sum() < veto.sum()
        assert (_blocked(scene, cloud, points=6) <= veto).all()
    assert vetoed > 0.4 * blocked and wrong <= 0.03 * vetoed


def test_veto_on_a_hand_built_cloud_sees_an_object_in_the_corridor_and_not_beside_it():
    shelf = scenes.sample(1, 0).shelf
    front, views = (jnp.asarray(x) for x in pruning.front_pose_and_views(VIEWS, shelf))
    rot = pointcloud.quat_to_mat(front[3:])
    straight = VIEWS.front_index

    def cloud(offset):  # j: a 3 cm strip 20 cm deep on the centre line; i: 10 points 8 cm before it
        j = np.stack([np.linspace(-0.015, 0.015, 10), np.full(10, 0.20)], -1)
        i = np.stack([np.linspace(-0.01, 0.01, 10) + offset, np.full(10, 0.12)], -1)
        world = np.concatenate([np.r_[j, i], np.full((20, 1), 0.05)], -1)
        xyz = (jnp.asarray(world, jnp.float32) - front[:3]) @ rot
        return Cloud(xyz=xyz, obj=jnp.asarray([0] * 10 + [1] * 10, jnp.int32), valid=jnp.ones(20, bool))

    in_way = np.asarray(pruning.blocked_pairs(cloud(0.0), front, views, 2, 0.005, 2))
    beside = np.asarray(pruning.blocked_pairs(cloud(0.09), front, views, 2, 0.005, 2))
    assert in_way[0, 1, straight] and not beside[0, 1, straight]
    assert not in_way[1, 0, straight]  # j lies behind i: approaching i never reaches it


@pytest.mark.slow
def test_pruned_roots_scored_together_equal_those_scored_one_by_one(nets, obs2, scene2):
    """The pruned scorer pools the live units of a group of roots (`base.PrehensileScorer.group`), each
    scene adding POOL_SHARE of its units to a pass, so roots are grouped by that share (`batching.root_group` at
    `PrehensileScorer.root_states`), not by all of a root's states: 34 scenes' shares make a pass of 1,020 states at the
    default 1,024. Each scene keeps its own scores, scored together or apart."""
    from gp3jax.planning.search import batching

    gp3 = planner.Planner(*nets, config=PlannerConfig(psi_prune=pruning.DEFAULT_MARGIN, cloud_samples=1))
    ev = gp3.evaluator
    units = 12 * 11 // 2 * 7
    assert ev.prehensile.group is not None
    assert ev.prehensile.root_states == 2 * int(np.ceil(POOL_SHARE * units)) < ev.prehensile.states
    assert batching.root_group(ev, 1024, 256) == 1024 // ev.prehensile.root_states == 34
    assert 2 * passes_mod.pair_pass_units(34, units) == 1020
    assert passes_mod.pair_pass_units(1, units) == int(np.ceil(PRUNE_CAPACITY * units))  # one scene alone
    # The objects alone (S K = 84 states a scene) go in calls of no more states than a pass: 12 scenes of 34, and
    # one scene at a time with a single scene's pass (116 states). The pieces' (piece, row) units of 34 scenes are
    # pooled too, 4 of 36 a scene: passes of 136 units (952 states); a scene alone keeps its 9.
    assert passes_mod.pass_scenes(34, 12, 7, 12 * 7) == 12 and passes_mod.pass_scenes(1, 12, 7, 12 * 7) == 1
    assert passes_mod.piece_pass_units(34, 3 * 12) == 136 and passes_mod.piece_pass_units(1, 3 * 12) == 9
    assert batching.root_group(evaluators.tabled_evaluator(ev), 1024, 256) == 256  # a table read: every root at once
    whole = planner.Planner(*nets, config=PlannerConfig(cloud_samples=1)).evaluator
    assert whole.prehensile.root_states == 2 * units  # every ordered pair from every viewpoint in one call
    assert batching.root_group(whole, 1024, 256) == 1

    cloud = pointcloud.cloud_from_observation(obs2, scene2.shelf, num_points=128, num_slots=12)
    fewer = Cloud(xyz=cloud.xyz, obj=cloud.obj, valid=cloud.valid & (cloud.obj < 5))  # 5 objects left
    rel = [_relevant(scene2, c) for c in (cloud, fewer)]
    passes = [-(-int((r | r.transpose(1, 0, 2))[np.triu_indices(12, 1)].sum()) // passes_mod.pair_pass_units(1, units))
              for r in rel]
    assert passes[0] > passes[1]
    one = [gp3._data(c, None) for c in (cloud, fewer)]
    cost = [int(psi_mod.pruned_root_cost(d, 12, pruning.DEFAULT_MARGIN)) for d in one]
    assert cost[0] > cost[1]
    # In pairs: in order of cost, the two `fewer` scenes go together, and so do the two whole ones.
    data = jax.tree.map(lambda *x: jnp.stack(x), *[one[i] for i in (0, 1, 0, 1)])
    removed = jnp.zeros((4, 12), bool)
    together = np.asarray(evaluators.psi_table(ev, 2 * ev.prehensile.root_states)(gp3.params, data, removed))
    apart = np.asarray(evaluators.psi_table(ev, ev.prehensile.root_states)(gp3.params, data, removed))
    np.testing.assert_allclose(together, apart, atol=1e-5)
    np.testing.assert_allclose(apart[:2], apart[2:], atol=1e-5)
    assert not np.allclose(apart[0], apart[1])
