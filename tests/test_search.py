"""GP3 search on the geometric oracle: hand-built scenes with known answers, optimality against exhaustive search,
validity of every move, batch/single equivalence and determinism."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gp3jax.evaluation import episode
from gp3jax.planning import config, decision, planner
from gp3jax.planning.config import DEFAULT_PIECES, PlannerConfig, SearchConfig
from gp3jax.planning.scoring import evaluators, passes, phi as phi_mod, psi as psi_mod, psi_readings
from gp3jax.planning.scoring.evaluators import ORACLE_EVALUATOR
from gp3jax.planning.scoring.inputs import OracleData
from gp3jax.planning.scoring.passes import PRIORITY_SHARE
from gp3jax.planning.search import batching, search as search_mod
from gp3jax.planning.search.base import Evaluator, PrehensileScorer, PriorityScorer, SearchInput
from gp3jax.types import ObjectSpec, SceneSpec, ShelfSpec
from gp3jax.world import oracle, scenes

PLANNER = planner.Planner.with_oracle()


def cyl(x, y, r=0.03):
    return ObjectSpec("cylinder", x, y, 0.0, (r, r), 0.15, round=True)


def box(x, y, a, b, kind="square", yaw=0.0):
    return ObjectSpec(kind, x, y, yaw, (a, b), 0.15)


def scene(objects, target=0):
    return SceneSpec(shelf=ShelfSpec(), objects=tuple(objects), target=target)


def plan_valid(spec, plan, mode="physical"):
    """Every relocation is prehensile when made, and the target is prehensile at the end (oracle answers)."""
    table = oracle.pair_table(spec)
    present = np.ones(spec.num_objects, bool)
    for a, v in zip(plan.objects, plan.views):
        if a == spec.target or not present[a] or not oracle.prehensile_views(table, present)[a, v]:
            return False
        present[a] = False
    return plan.target_view >= 0 and bool(oracle.prehensile_views(table, present)[spec.target, plan.target_view])


def test_directly_graspable_target_gives_an_empty_plan():
    spec = scene([cyl(0.0, 0.2), cyl(-0.2, 0.25), cyl(0.22, 0.1)])
    plan = PLANNER.plan(None, 0, scene=spec)
    assert plan.found and plan.objects == [] and plan.value == 1.0
    assert plan_valid(spec, plan)


def test_one_blocker_is_chosen():
    spec = scene([cyl(0.0, 0.28), box(0.0, 0.15, 0.05, 0.05), cyl(-0.22, 0.08), cyl(0.22, 0.08)])
    table = oracle.pair_table(spec)
    assert not table[0, 1].any(), "the blocker must block the target from every viewpoint"
    plan = PLANNER.plan(None, 0, scene=spec)
    assert plan.found and plan.objects == [1]
    assert plan_valid(spec, plan)


@pytest.mark.slow
def test_pruning_never_empties_a_node_with_prehensile_moves():
    spec = scene([cyl(0.0, 0.28), box(0.0, 0.15, 0.05, 0.05), cyl(-0.22, 0.08), cyl(0.22, 0.08)])
    cfg = PlannerConfig(search=SearchConfig(num_simulations=8, prune_below=10.0))  # above every φ
    plan = planner.Planner.with_oracle(cfg).plan(None, 0, scene=spec)
    assert plan.found and plan.objects == [1] and plan_valid(spec, plan)


def test_two_deep_chain_in_order():
    spec = scene([cyl(0.0, 0.30), box(0.0, 0.19, 0.05, 0.05), box(0.0, 0.07, 0.05, 0.05), cyl(-0.24, 0.3)])
    assert oracle.min_relocations(oracle.pair_table(spec), 0)[0] == 2
    plan = PLANNER.plan(None, 0, scene=spec)
    assert plan.objects == [2, 1] and plan_valid(spec, plan)
    assert plan.value == pytest.approx(0.9)


def test_large_object_is_never_chosen():
    # The large box shields the target from the left and centre views; a cylinder blocks the right ones.
    spec = scene([cyl(0.05, 0.29), box(-0.08, 0.15, 0.12, 0.12, kind="large"), cyl(0.14, 0.15, 0.035)])
    table = oracle.pair_table(spec)
    assert not table[1, 1].any(), "the large object cannot be grasped"
    assert oracle.min_relocations(table, 0)[0] == 1
    plan = PLANNER.plan(None, 0, scene=spec)
    assert plan.objects == [2] and 1 not in plan.objects and plan_valid(spec, plan)


def test_unsolvable_scene_is_reported_not_planned():
    walled = scene([cyl(0.0, 0.3), box(0.0, 0.15, 0.14, 0.14, kind="large"),
                    box(-0.19, 0.2, 0.12, 0.12, kind="large"), box(0.19, 0.2, 0.12, 0.12, kind="large")])
    assert oracle.min_relocations(oracle.pair_table(walled), 0)[0] is None
    for spec in (walled, scene([box(0.0, 0.2, 0.13, 0.13, kind="large"), cyl(0.2, 0.1)])):
        plan = PLANNER.plan(None, 0, scene=spec)
        assert not plan.found and plan.objects == [] and plan.target_view == -1


@pytest.fixture(scope="module")
def random_scenes():
    return [scenes.sample(sc, s) for sc in scenes.SCENARIOS for s in range(8)]


@pytest.mark.slow
def test_plan_length_is_minimal_on_random_scenes(random_scenes):
    plans = PLANNER.plan_batch([None] * len(random_scenes), [s.target for s in random_scenes], scenes=random_scenes)
    optimal = 0
    for spec, plan in zip(random_scenes, plans):
        assert plan.found and plan_valid(spec, plan)
        optimal += plan.length == oracle.min_relocations(oracle.pair_table(spec), spec.target)[0]
    assert optimal / len(random_scenes) >= 0.95


@pytest.mark.slow
def test_batched_equals_single_and_same_key_same_plan(random_scenes):
    specs = random_scenes[:5]
    batch = PLANNER.plan_batch([None] * 5, [s.target for s in specs], scenes=specs, seed=3)
    again = PLANNER.plan_batch([None] * 5, [s.target for s in specs], scenes=specs, seed=3)
    assert batch == again
    for k, spec in enumerate(specs):
        single = PLANNER.plan_batch([None], [spec.target], scenes=[spec], seed=3)[0]
        assert (single.objects, single.views, single.target_view) == (batch[k].objects, batch[k].views,
                                                                       batch[k].target_view)


@pytest.mark.slow
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=st.sampled_from(scenes.SCENARIOS), seed=st.integers(100, 10_000), sims=st.sampled_from([4, 16]))
def test_every_move_is_prehensile(scenario, seed, sims):
    spec = scenes.sample(scenario, seed)
    cfg = PlannerConfig(search=SearchConfig(num_simulations=sims))
    plan = planner.Planner.with_oracle(cfg).plan(None, spec.target, scene=spec)
    if plan.found:
        assert plan_valid(spec, plan)
    else:
        assert plan.objects == []


def test_decision_readings_differ_as_documented():
    # other object 1 passes only from view 0, other object 2 only from view 1; the target itself from both
    scores = jnp.array([[0.9, 0.9], [0.9, 0.1], [0.1, 0.9]])
    present = jnp.array([True, True, True])
    ok_phys, views, _ = decision.decide(scores, present, 0, "physical")
    ok_lit, _, _ = decision.decide(scores, present, 0, "literal")
    assert not bool(ok_phys) and bool(ok_lit) and not bool(views.any())
    # once object 2 is gone, view 0 is free for the physical reading
    ok, views, best = decision.decide(scores, present.at[2].set(False), 0, "physical")
    assert bool(ok) and views.tolist() == [True, False] and int(best) == 0
    with pytest.raises(ValueError, match="unknown decision mode"):
        decision.decide(scores, present, 0, "sometimes")


def test_joint_reading_multiplies_the_pair_scores():
    # two neighbours at 0.6 from view 0 pass one by one (physical) but not together (0.9 * 0.6 * 0.6 < 0.5);
    # view 1 has one weak neighbour only and passes both readings
    scores = jnp.array([[0.9, 0.9], [0.6, 0.95], [0.6, 0.7]])
    present = jnp.array([True, True, True])
    ok_phys, views_phys, best_phys = decision.decide(scores, present, 0, "physical")
    ok_joint, views_joint, best_joint = decision.decide(scores, present, 0, "joint")
    assert views_phys.tolist() == [True, True] and views_joint.tolist() == [False, True]
    assert bool(ok_joint) and int(best_joint) == 1
    # without view 1 the joint reading rejects the move; with object 2 gone it passes from view 0 as well
    assert not bool(decision.decide(scores[:, :1], present, 0, "joint")[0])
    assert bool(decision.decide(scores[:, :1], present.at[2].set(False), 0, "joint")[0])


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 0.95))
def test_joint_reading_is_physical_on_oracle_scores_and_never_looser(seed, threshold):
    rng = np.random.default_rng(seed)
    s, k = 5, 3
    probs = jnp.asarray(rng.uniform(size=(s, s, k)), jnp.float32)
    binary = (probs > 0.3).astype(jnp.float32)
    present = jnp.asarray(rng.uniform(size=s) > 0.3)
    phys_bin = decision.decide_all(binary, present, "physical", threshold)
    joint_bin = decision.decide_all(binary, present, "joint", threshold)
    assert phys_bin[0].tolist() == joint_bin[0].tolist() and phys_bin[1].tolist() == joint_bin[1].tolist()
    phys, joint = (decision.decide_all(probs, present, m, threshold) for m in ("physical", "joint"))
    assert not bool((joint[1] & ~phys[1]).any())


@pytest.mark.slow
def test_literal_mode_plans_are_literal_valid(random_scenes):
    cfg = PlannerConfig(search=SearchConfig(decision="literal", num_simulations=8))
    spec = random_scenes[3]
    plan = planner.Planner.with_oracle(cfg).plan(None, spec.target, scene=spec)
    table = jnp.asarray(oracle.pair_table(spec), jnp.float32)
    present = jnp.ones(spec.num_objects, bool)
    for a in plan.objects:
        assert bool(decision.decide(table[a], present, a, "literal")[0])
        present = present.at[a].set(False)
    assert plan.found and bool(decision.decide(table[spec.target], present, spec.target, "literal")[0])


def test_bad_input(random_scenes):
    spec = random_scenes[0]
    with pytest.raises(ValueError, match="target object slot is needed"):
        PLANNER.plan(None, None, scene=spec)
    with pytest.raises(ValueError, match="not an object slot"):
        PLANNER.plan(None, 12, scene=spec)
    with pytest.raises(ValueError, match="needs the scene"):
        PLANNER.plan(None, 0)
    small = planner.Planner.with_oracle(PlannerConfig(num_slots=8))
    with pytest.raises(ValueError, match="object slots"):
        small.plan(None, spec.target, scene=spec)
    with pytest.raises(ValueError, match="at least one scene"):
        PLANNER.plan_batch([], [], scenes=[])
    with pytest.raises(ValueError, match="num_simulations"):
        SearchConfig(num_simulations=-1)


def test_closed_loop_episode_retrieves_the_target(random_scenes):
    spec = random_scenes[9]
    result = episode.run_episode(spec, PLANNER)
    assert result.success and result.reason == "target retrieved"
    assert result.collisions == 0
    assert result.moves[-1][0] == spec.target
    assert result.pick_and_places == oracle.min_relocations(oracle.pair_table(spec), spec.target)[0] + 1
    objs = [m[0] for m in result.moves]
    assert len(set(objs)) == len(objs)


def test_episode_counts_collisions_of_a_careless_executor(random_scenes):
    spec = random_scenes[9]

    def front_only(scene, present, obj, view, angles):
        return episode.kinematic_executor(scene, present, obj, 3, angles)

    result = episode.run_episode(spec, PLANNER, executor=front_only, max_collisions=100, max_moves=30)
    table = oracle.pair_table(spec)
    present = np.ones(spec.num_objects, bool)
    expected = 0
    for obj, _ in result.moves:
        grasped = bool(table[obj, obj, 3])
        expected += sum(present[i] and not table[obj, i, 3] for i in range(spec.num_objects) if i != obj)
        expected += 0 if grasped else 1
        if grasped:
            present[obj] = False
    assert result.collisions == expected


@pytest.fixture(scope="module")
def small_nets():
    import jax

    from gp3jax.nets import get_config, prehensile, priority

    cfg = get_config("small")
    psi = prehensile.init(jax.random.key(0), cfg)
    # Random ψ logits sit near 0; scaled up, no decision hangs on float rounding between jit and eager runs.
    last = sorted(psi["head"])[-1]
    psi["head"][last] = jax.tree.map(lambda x: 300.0 * x, psi["head"][last])
    return (psi, cfg), (priority.init(jax.random.key(1), cfg), cfg)


@pytest.fixture(scope="module")
def small_cloud(scene2, obs2):
    from gp3jax.perception import pointcloud

    return pointcloud.cloud_from_observation(obs2, scene2.shelf, num_points=128, num_slots=12)


@pytest.mark.slow
def test_network_planner_moves_follow_its_own_decision(small_nets, small_cloud, scene2):
    """Whatever ψ says, each planned move is prehensile under ψ's decision at the node where it is made."""
    import jax

    cfg = PlannerConfig(search=SearchConfig(num_simulations=3, max_depth=4))
    gp3 = planner.Planner(*small_nets, config=cfg)
    plan = gp3.plan(small_cloud, scene2.target)
    # Every (j, i, k) pair once at the root, the widest object's pieces as the other object of every (j, k), and
    # φ on the slots that the search reads: fewer than 12 a node.
    phi_states = plan.stats["priority_states"]
    assert plan.stats["states"] == 12 * 12 * 7 + 12 * 7 * DEFAULT_PIECES.num + phi_states
    assert 0 < phi_states < 12 * plan.stats["evaluations"]
    data = gp3._data(small_cloud, None)
    # ψ's scores of every pair at the root, from the table program the plan ran (compiled once), before the veto.
    table = evaluators.psi_table(gp3.evaluator, cfg.search.eval_states)
    scores = table(gp3.params, jax.tree.map(lambda x: x[None], data), jnp.zeros((1, 12), bool))[0, 0]
    present = jnp.asarray(np.bincount(np.asarray(small_cloud.obj)[np.asarray(small_cloud.valid)] + 1,
                                      minlength=13)[1:] >= gp3.config.min_points).at[scene2.target].set(True)
    for a in plan.objects:
        assert bool(decision.decide(scores[a], present, a)[0])
        present = present.at[a].set(False)
    if plan.found:
        assert bool(decision.decide(scores[scene2.target], present, scene2.target)[0])
    assert jax.tree.leaves(gp3.params)


@pytest.mark.slow
def test_priority_of_the_live_slots_pooled_equals_that_of_every_slot(small_nets, small_cloud):
    """φ of a call's nodes scored on their live slots only, as one list in passes (`phi.network_priority_group`),
    equals φ of every slot of each node on those slots, across a pass boundary (9 of 36 states a pass)."""
    import jax

    (_, _), (phi, cfg) = small_nets
    data = planner.Planner(*small_nets)._data(small_cloud, None)
    removed = jnp.zeros((3, 12), bool).at[1, 4].set(True).at[2, :6].set(True)
    target = jnp.array([0, 2, 7], jnp.int32)
    live = jnp.asarray(np.random.default_rng(0).random((3, 12)) < 0.5) & ~removed
    assert int(live.sum()) > passes.pass_units(PRIORITY_SHARE, 36)  # more than one pass
    group = jax.tree.map(lambda x: jnp.stack([x] * 3), data)
    got = jax.jit(phi_mod.network_priority_group, static_argnames="cfg")(
        {"phi": phi}, group, removed=removed, scores=None, present=None, target=target, live=live, cfg=cfg)
    each = jnp.stack([phi_mod.network_priority({"phi": phi}, data, removed=removed[n], scores=None, present=None,
                                               target=target[n], cfg=cfg, chunk=None)
                      for n in range(3)])
    np.testing.assert_allclose(np.asarray(got)[np.asarray(live)], np.asarray(each)[np.asarray(live)], atol=1e-5)
    assert float(each.std()) > 1e-4


@pytest.mark.slow
def test_search_plans_alike_with_phi_on_the_live_slots_or_on_every_slot(small_nets, three_scenes):
    """φ read only where the search reads it (`base.PriorityScorer.group`: movable slots of nodes that are not
    success nodes) plans exactly as φ on every slot of every node, and scores far fewer φ states."""
    clouds, targets = three_scenes
    cfg = PlannerConfig(search=SearchConfig(num_simulations=6, max_depth=4, eval_states=64),
                        cloud_samples=1)
    live = planner.Planner(*small_nets, config=cfg)
    assert live.evaluator.priority.group is not None
    every = planner.Planner(*small_nets, config=cfg)
    every._setup(dataclasses.replace(live.evaluator, priority=dataclasses.replace(live.evaluator.priority, group=None,
                                                                             states=12)), live.params, cfg,
                 live.angles, needs_scene=False)
    got, want = live.plan_batch(clouds, targets), every.plan_batch(clouds, targets)
    assert [(p.objects, p.views, p.value) for p in got] == [(p.objects, p.views, p.value) for p in want]
    assert [p.stats["evaluations"] for p in got] == [p.stats["evaluations"] for p in want]
    assert all(p.stats["priority_states"] == 12 * p.stats["evaluations"] for p in want)
    assert sum(p.stats["priority_states"] for p in got) < 0.5 * sum(p.stats["priority_states"] for p in want)
    assert any(p.objects for p in got)


@pytest.mark.slow
@pytest.mark.parametrize("context", ["pair", "scene"])
def test_network_scores_of_a_node_equal_those_of_its_rows_one_by_one(small_nets, small_cloud, context):
    """The node-wide ψ call (shared sampling across states with the same points) gives each target's scores as
    the per-target call does, with and without chunking."""
    import jax

    from gp3jax.nets import prehensile

    (_, cfg), (phi, _) = small_nets
    params = {"psi": prehensile.init(jax.random.key(2), cfg), "phi": phi}  # unscaled: scores away from 0 and 1
    data = planner.Planner(*small_nets)._data(small_cloud, None)
    removed = jnp.zeros(12, bool).at[5].set(True)
    score = jax.jit(psi_mod.network_prehensile, static_argnames=("cfg", "context", "chunk"))
    whole = np.asarray(score(params, data, removed, cfg=cfg, context=context, chunk=None))
    chunked = np.asarray(score(params, data, removed, cfg=cfg, context=context, chunk=30))
    rows = np.stack([np.asarray(score(params, data, removed, cfg=cfg, context=context, chunk=None,
                                      rows=jnp.array([j])))[0] for j in (0, 3, 11)])
    np.testing.assert_allclose(whole[[0, 3, 11]], rows, atol=1e-5)
    np.testing.assert_allclose(chunked, whole, atol=1e-5)
    assert whole.std() > 1e-3


def test_network_planner_bad_input(small_nets, small_cloud, scene2):
    from dataclasses import replace

    gp3 = planner.Planner(*small_nets)
    with pytest.raises(ValueError, match="cloud is empty"):
        gp3.plan(replace(small_cloud, valid=jnp.zeros_like(small_cloud.valid)), scene2.target)
    missing = replace(small_cloud, obj=jnp.where(small_cloud.obj == scene2.target, -1, small_cloud.obj))
    with pytest.raises(ValueError, match="no points in the cloud"):
        gp3.plan(missing, scene2.target)
    with pytest.raises(ValueError, match="needs the merged cloud"):
        gp3.plan(None, scene2.target)
    with pytest.raises(ValueError, match="object slot 20"):
        gp3.plan(replace(small_cloud, obj=small_cloud.obj.at[0].set(20), valid=small_cloud.valid.at[0].set(True)),
                 scene2.target)
    with pytest.raises(ValueError, match="both ψ and φ"):
        planner.Planner(small_nets[0], None)
    with pytest.raises(ValueError, match="unknown prehensile context"):
        evaluators.network_evaluator(small_nets[0][1], small_nets[1][1], 12, 7, context="everything")


@pytest.mark.slow
def test_fallback_thresholds_plan_where_the_first_finds_nothing(small_nets, small_cloud, scene2):
    import dataclasses

    import jax

    (psi, cfg), phi = small_nets
    last = sorted(psi["head"])[-1]
    unsure = {**psi, "head": {**psi["head"], last: jax.tree.map(jnp.zeros_like, psi["head"][last])}}
    bias = [k for k in unsure["head"][last] if k.startswith("b")][0]
    unsure["head"][last][bias] = jnp.full_like(unsure["head"][last][bias], -0.2)  # ψ = sigmoid(-0.2) = 0.45
    search = SearchConfig(num_simulations=3, max_depth=4, threshold=0.5)
    base = PlannerConfig(search=search, psi_veto=None)  # ψ alone decides: 0.45 on every pair
    strict = planner.Planner((unsure, cfg), phi, dataclasses.replace(base, fallback_thresholds=()))
    assert not strict.plan(small_cloud, scene2.target).found
    # By default a network planner falls back down config.NETWORK_FALLBACK, whose first rung below 0.5 is 0.45:
    # ψ = 0.4502 passes it.
    assert base.fallback_thresholds[:2] == (0.45, 0.4)
    assert planner.Planner((unsure, cfg), phi, base).plan(small_cloud, scene2.target).threshold == pytest.approx(0.45)
    batched, single = strict._search
    compiled = single._cache_size(), batched._cache_size()
    ladder = planner.Planner((unsure, cfg), phi, dataclasses.replace(base, fallback_thresholds=(0.47, 0.4)))
    plan = ladder.plan(small_cloud, scene2.target)
    # Every pair passes at 0.4, not at 0.47: the target comes out directly, planned at the second fallback.
    assert plan.found and plan.objects == [] and plan.threshold == pytest.approx(0.4)
    both = ladder.plan_batch([small_cloud, small_cloud], [scene2.target, scene2.target])
    assert [p.threshold for p in both] == [pytest.approx(0.4)] * 2
    at_04 = PlannerConfig(search=dataclasses.replace(search, threshold=0.4), psi_veto=None)
    loose = planner.Planner((unsure, cfg), phi, at_04)
    assert loose.plan(small_cloud, scene2.target).objects == []
    # The threshold is an input of the compiled search: every threshold above ran on the one compiled single-scene
    # search, and the batch of two compiled once.
    assert ladder._search is loose._search is strict._search
    assert single._cache_size() == compiled[0] and batched._cache_size() <= compiled[1] + 1
    for bad in ((0.5,), (0.3, 0.4), (0.0,)):
        with pytest.raises(ValueError, match="fallback thresholds"):
            PlannerConfig(search=search, fallback_thresholds=bad)
    low = PlannerConfig(search=dataclasses.replace(search, threshold=0.25))
    assert low.fallback_thresholds == (0.2, 0.1, 0.05, 0.02)
    assert planner.Planner.with_oracle(low).config.fallback_thresholds == ()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _Tagged:
    """A `psi_table` input of the test's own: a cloud (here any array [N, ...]) and a tag."""

    cloud: jax.Array
    tag: jax.Array


def test_psi_tables_scored_in_groups_equal_those_scored_at_once():
    """`psi_table` bounds its memory by scoring max_states // prehensile_states tables at a time; every grouping,
    a remainder included, gives each scene and sampling its own table."""
    s, k = 3, 2

    def prehensile(params, data, removed):  # a table that names its scene, sampling and removal mask
        return (data.cloud.sum() + data.tag + params * removed.sum())[None, None, None] * jnp.ones((s, s, k))

    ev = Evaluator(prehensile=PrehensileScorer(score=prehensile, states=s * s * k),
                   priority=PriorityScorer(score=lambda *a, **k: jnp.zeros(s)))
    b, n = 3, 2
    data = _Tagged(cloud=jnp.arange(b * n * 4, dtype=jnp.float32).reshape(b, n, 4), tag=100.0 * jnp.arange(b))
    removed = jnp.arange(b)[:, None] > jnp.arange(s)[None]  # scene r has r slots removed
    expect = data.cloud.sum(-1) + data.tag[:, None] + 10.0 * removed.sum(-1)[:, None]
    for per_call in (0, 1, 4, 6, 100):  # all at once, one by one, 4 then a remainder of 2, exactly all, more
        got = evaluators.psi_table(ev, per_call * s * s * k)(10.0, data, removed)
        assert got.shape == (b, n, s, s, k)
        np.testing.assert_allclose(got[..., 0, 0, 0], expect)


def test_roots_scored_in_groups_equal_those_scored_at_once():
    """`search.score_roots` scores eval_states // prehensile_states roots at a time; each scene keeps its own."""
    s, k, b = 3, 2, 5

    def prehensile(params, data, removed):
        return (data["tag"] + removed.sum())[None, None, None] * jnp.ones((s, s, k))

    ev = Evaluator(prehensile=PrehensileScorer(score=prehensile, states=s * s * k),
                   priority=PriorityScorer(score=lambda *a, **k: jnp.zeros(s)))
    inp = SearchInput(valid=jnp.ones((b, s), bool), target=jnp.zeros(b, jnp.int32),
                      removed=jnp.arange(b)[:, None] % 2 > jnp.arange(s)[None], data={"tag": 10.0 * jnp.arange(b)})
    expect = 10.0 * np.arange(b) + np.arange(b) % 2
    for per_call in (0, 1, 2, 5, 9):
        got = search_mod.score_roots(ev, SearchConfig(eval_states=per_call * s * s * k), None, inp)
        assert got.shape == (b, s, s, k)
        np.testing.assert_allclose(got[:, 0, 0, 0], expect)
    # Grouped by the largest call (root_states) and in order of a cost: the scores still come back in order.
    costly = dataclasses.replace(ev, prehensile=dataclasses.replace(ev.prehensile, root_states=s,
                                                                    root_cost=lambda data: -data["tag"]))
    assert batching.root_group(costly, 2 * s, b) == 2 and batching.root_group(ev, 2 * s, b) == 1
    got = search_mod.score_roots(costly, SearchConfig(eval_states=2 * s), None, inp)
    np.testing.assert_allclose(got[:, 0, 0, 0], expect)
    # A group scorer sees whole groups in order of cost (here: tags falling), and the leftover scenes as one
    # smaller group; it marks each score with its group's size.
    sized = lambda params, data, removed: jax.vmap(prehensile, (None, 0, 0))(params, data, removed) + 1000.0 * len(
        removed)
    pooled = dataclasses.replace(costly, prehensile=dataclasses.replace(costly.prehensile, group=sized))
    got = np.asarray(search_mod.score_roots(pooled, SearchConfig(eval_states=2 * s), None, inp))[:, 0, 0, 0]
    np.testing.assert_allclose(got % 1000.0, expect)
    np.testing.assert_allclose(got // 1000.0, [1, 2, 2, 2, 2])  # tags 0..40 sorted falling: 40 30 | 20 10 | 0


@pytest.mark.slow
def test_psi_over_several_samplings(small_nets, obs2, scene2):
    """ψ scored on every sampling of a cloud combines as mean / min by the pessimism; a cloud of identical
    samplings plans as the single cloud does; the ladder runs min first, then the mean, then the fallbacks."""
    import dataclasses

    import jax

    from gp3jax.perception import pointcloud

    from gp3jax.nets import prehensile

    clouds = pointcloud.cloud_from_observation(obs2, scene2.shelf, num_points=128, num_slots=12, samples=2)
    cfg = PlannerConfig(search=SearchConfig(num_simulations=3, max_depth=4))
    (psi, net_cfg), phi = small_nets
    raw = prehensile.init(jax.random.key(0), net_cfg)  # unscaled: scores off 0 and 1, so samplings differ
    gp3 = planner.Planner((raw, net_cfg), phi, config=cfg)
    data = gp3._data(clouds, None)
    removed = jnp.zeros(12, bool)
    score = jax.jit(gp3.evaluator.prehensile.score)  # eager, each call would run its chunked map uncompiled
    each = jnp.stack([score(gp3.params, gp3._data(jax.tree.map(lambda x: x[r], clouds), None), removed)
                      for r in range(2)])
    assert float(jnp.abs(each[0] - each[1]).max()) > 1e-3  # the samplings differ
    for w, expect in ((0.0, each.mean(0)), (1.0, each.min(0)), (0.5, 0.5 * (each.mean(0) + each.min(0)))):
        got = score(gp3.params, data.with_pessimism(jnp.float32(w)), removed)
        np.testing.assert_allclose(got, expect, atol=1e-5)
    table = evaluators.psi_table(gp3.evaluator, cfg.search.eval_states)(gp3.params, jax.tree.map(lambda x: x[None], data),
                                                                        removed[None])
    assert table.shape == (1, 2, 12, 12, 7)
    np.testing.assert_allclose(table[0], each, atol=1e-5)

    single = jax.tree.map(lambda x: x[0], clouds)
    same = jax.tree.map(lambda x: jnp.stack([x, x]), single)  # the shapes of `clouds`: compiled already
    a, b = gp3.plan(single, scene2.target), gp3.plan(same, scene2.target)
    assert (a.objects, a.views, a.target_view, a.found) == (b.objects, b.views, b.target_view, b.found)

    assert cfg.ladder(1) == [(0.7, 0.0)] + [(t, 0.0) for t in config.default_fallback(0.7)]
    assert cfg.ladder(4)[:3] == [(0.7, 1.0), (0.7, 0.0), (0.65, 0.0)]
    assert all(w == 1.0 for _, w in dataclasses.replace(cfg, psi_aggregate="min").ladder(4))
    assert all(w == 0.0 for _, w in dataclasses.replace(cfg, psi_aggregate="mean").ladder(4))

    last = sorted(psi["head"])[-1]
    unsure = {**psi, "head": {**psi["head"], last: jax.tree.map(jnp.zeros_like, psi["head"][last])}}
    bias = [k for k in unsure["head"][last] if k.startswith("b")][0]
    unsure["head"][last][bias] = jnp.full_like(unsure["head"][last][bias], -0.2)  # ψ = 0.45 on every sampling
    search = SearchConfig(num_simulations=3, max_depth=4, threshold=0.5)
    ladder = planner.Planner((unsure, net_cfg), phi, PlannerConfig(search=search, fallback_thresholds=(0.4,),
                                                                   psi_veto=None))  # ψ alone decides
    plan = ladder.plan(clouds, scene2.target)
    assert plan.found and plan.threshold == pytest.approx(0.4) and plan.pessimism == 0.0
    sure = planner.Planner(*small_nets, config=cfg).plan(clouds, scene2.target)
    assert sure.pessimism == (1.0 if sure.threshold == 0.7 else 0.0)

    with pytest.raises(ValueError, match="same number of samplings"):
        gp3.plan_batch([clouds, single], [scene2.target, scene2.target])
    with pytest.raises(ValueError, match="samples, M"):
        gp3.plan(jax.tree.map(lambda x: x[None], clouds), scene2.target)
    with pytest.raises(ValueError, match="cloud_samples"):
        PlannerConfig(cloud_samples=0)
    with pytest.raises(ValueError, match="psi_aggregate"):
        PlannerConfig(psi_aggregate="max")


@pytest.mark.slow
def test_psi_ensemble_members_score_like_samplings(small_nets, small_cloud, scene2, tmp_path):
    """Each ψ member's root table joins the samplings axis; an ensemble plans on the members' combined scores
    (the ladder's min, then mean), not on its first member's alone; members must share one config."""
    import dataclasses

    import jax

    from gp3jax.nets.io import save_params

    (psi, net_cfg), phi = small_nets
    last = sorted(psi["head"])[-1]
    unsure = {**psi, "head": {**psi["head"], last: jax.tree.map(jnp.zeros_like, psi["head"][last])}}
    bias = [k for k in unsure["head"][last] if k.startswith("b")][0]
    unsure["head"][last][bias] = jnp.full_like(unsure["head"][last][bias], -0.2)  # ψ = 0.450 everywhere
    cfg = PlannerConfig(search=SearchConfig(num_simulations=3, max_depth=4),
                        psi_veto=None)  # the members' scores as they give them
    sure_planner = planner.Planner((psi, net_cfg), phi, cfg)
    ens = planner.Planner([(unsure, net_cfg), (psi, net_cfg)], phi, cfg)
    assert len(ens.psi_members) == 2

    tables = ens.psi_tables([ens.search_input(small_cloud, scene2.target)])
    assert tables.shape == (1, 2, 12, 12, 7)
    np.testing.assert_allclose(tables[0, 0], jax.nn.sigmoid(-0.2), atol=1e-6)
    single = sure_planner.psi_tables([sure_planner.search_input(small_cloud, scene2.target)])
    np.testing.assert_allclose(tables[0, 1], single[0, 0], atol=1e-6)

    # ψ = (0.45 + sure) / 2 passes 0.7 exactly where the sure member's 0 / 1 scores pass; the unsure member alone
    # would plan only at a fallback (0.45).
    sure, both = sure_planner.plan(small_cloud, scene2.target), ens.plan(small_cloud, scene2.target)
    assert sure.found and sure.threshold == pytest.approx(0.7)
    assert (both.threshold, both.pessimism) == (pytest.approx(0.7), 0.0)
    assert (both.objects, both.views, both.target_view) == (sure.objects, sure.views, sure.target_view)

    with pytest.raises(ValueError, match="another config"):
        planner.Planner([(psi, net_cfg), (psi, dataclasses.replace(net_cfg, compute_dtype="bfloat16"))], phi)
    with pytest.raises(ValueError, match="a ψ ensemble needs ψ scores reused from the root"):
        planner.Planner([(psi, net_cfg)] * 2, phi, dataclasses.replace(cfg, reuse_prehensile=False))
    with pytest.raises(ValueError, match="at least one member"):
        planner.Planner([], phi)
    folder = tmp_path / "w"
    folder.mkdir()
    save_params(str(folder / "prehensile.npz"), psi, net_cfg, "prehensile")
    save_params(str(folder / "priority.npz"), phi[0], phi[1], "priority")
    with pytest.raises(FileNotFoundError, match="no ψ weights at"):
        planner.Planner.pretrained(cfg, weights=str(folder), extra_psi=[str(tmp_path / "missing.npz")])
    loaded = planner.Planner.pretrained(cfg, weights=str(folder), extra_psi=[str(folder / "prehensile.npz")])
    assert len(loaded.psi_members) == 2


@pytest.mark.slow
def test_psi_mirror_reads_the_mirrored_scene_from_the_mirrored_viewpoints(small_nets, small_cloud, scene2):
    """psi_mirror adds, per member, the table of the mirrored cloud with its viewpoint axis reversed: on a cloud
    that is itself mirrored, the plain and mirrored readings trade places, reversed."""
    import dataclasses

    import jax

    from gp3jax.nets import prehensile
    from gp3jax.perception import pointcloud, sensing

    (_, net_cfg), phi = small_nets
    raw = prehensile.init(jax.random.key(0), net_cfg)  # unscaled: scores off 0 and 1, so the readings differ
    cfg = PlannerConfig(search=SearchConfig(num_simulations=3, max_depth=4), psi_mirror=True,
                        psi_veto=None)  # the readings as ψ gives them
    gp3 = planner.Planner((raw, net_cfg), phi, cfg)

    def tables(cloud):
        return gp3.psi_tables([gp3.search_input(cloud, scene2.target)])[0]

    flipped = pointcloud.mirrored(small_cloud)
    np.testing.assert_array_equal(pointcloud.mirrored(flipped).xyz, small_cloud.xyz)
    a, b = tables(small_cloud), tables(flipped)
    assert a.shape == (2, 12, 12, 7)
    assert float(jnp.abs(a[0] - a[1]).max()) > 1e-3  # ψ reads the mirrored states differently
    np.testing.assert_allclose(a[1], b[0][..., ::-1], atol=1e-5)
    np.testing.assert_allclose(a[0], b[1][..., ::-1], atol=1e-5)
    assert gp3.plan(small_cloud, scene2.target).found

    with pytest.raises(ValueError, match="symmetric about a front view"):
        planner.Planner((raw, net_cfg), phi, cfg, viewpoints=sensing.Viewpoints((0.0, 10.0, 20.0)))
    with pytest.raises(ValueError, match="increasing order"):
        planner.Planner((raw, net_cfg), phi, cfg, viewpoints=sensing.Viewpoints((10.0, 0.0, -10.0)))
    with pytest.raises(ValueError, match="psi_mirror needs ψ scores reused"):
        planner.Planner((raw, net_cfg), phi, dataclasses.replace(cfg, reuse_prehensile=False))


def test_view_support_keeps_a_score_only_as_far_as_a_neighbouring_viewpoint_backs_it(small_nets):
    import dataclasses

    from gp3jax.perception import sensing

    scores = jnp.asarray([[0.9, 0.1, 0.8, 0.75, 0.2], [0.9, 0.95, 0.1, 0.1, 0.6]])
    np.testing.assert_allclose(psi_readings.view_support(scores), [[0.1, 0.1, 0.75, 0.75, 0.2],
                                                                   [0.9, 0.9, 0.1, 0.1, 0.1]])
    # On the oracle's 0 / 1 answers it blocks exactly the viewpoints free alone.
    free = jnp.asarray([1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0])
    np.testing.assert_array_equal(psi_readings.view_support(free), [0, 0, 1, 1, 0, 0, 0])
    (psi, net_cfg), phi = small_nets
    cfg = PlannerConfig(search=SearchConfig(num_simulations=3, max_depth=4), psi_view_support=True)
    with pytest.raises(ValueError, match="increasing order"):
        planner.Planner((psi, net_cfg), phi, cfg, viewpoints=sensing.Viewpoints((10.0, 0.0, -10.0)))
    with pytest.raises(ValueError, match="psi_view_support needs ψ scores reused"):
        planner.Planner((psi, net_cfg), phi, dataclasses.replace(cfg, reuse_prehensile=False, psi_veto=None))


@pytest.mark.slow
def test_psi_veto_zeroes_exactly_the_pairs_the_cloud_shows_blocked(small_nets, scene2, obs2):
    """psi_veto scores 0 the pairs `pruning.blocked_pairs` finds in some sampling, in every reading, and leaves
    every other score as ψ gave it."""
    import dataclasses

    import jax

    from gp3jax.perception import pointcloud, sensing
    from gp3jax.planning import pruning

    (psi, net_cfg), phi = small_nets
    clouds = pointcloud.cloud_from_observation(obs2, scene2.shelf, num_points=128, num_slots=12, samples=2)
    cfg = PlannerConfig(search=SearchConfig(num_simulations=16, max_depth=6), psi_mirror=True,
                        psi_veto=None)
    vetoing = dataclasses.replace(cfg, psi_veto=0.005, psi_veto_points=2)
    plain, gp3 = planner.Planner((psi, net_cfg), phi, cfg), planner.Planner((psi, net_cfg), phi, vetoing)
    a = np.asarray(plain.psi_tables([plain.search_input(clouds, scene2.target)]))[0]
    b = np.asarray(gp3.psi_tables([gp3.search_input(clouds, scene2.target)]))[0]
    front, views = (jnp.asarray(x) for x in pruning.front_pose_and_views(sensing.PAPER_VIEWPOINTS, scene2.shelf))
    blocked = np.zeros((12, 12, 7), bool)
    for n in range(2):
        one = jax.tree.map(lambda x: x[n], clouds)
        blocked |= np.asarray(pruning.blocked_pairs(one, front, views, 12, 0.005, 2))
    assert a.shape == b.shape == (4, 12, 12, 7) and blocked.sum() > 20 and (a[:, blocked] > 0.5).any()
    assert (b[:, blocked] == 0).all()
    np.testing.assert_array_equal(b[:, ~blocked], a[:, ~blocked])
    result = gp3.plan(clouds, scene2.target)
    assert result.found
    present = np.array(gp3.search_input(clouds, scene2.target).valid)  # objects with too few points block none
    for o, v in [*zip(result.objects, result.views), (scene2.target, result.target_view)]:
        assert not (blocked[o, :, v] & present).any()  # no move passes an object the cloud shows in its way
        present[o] = False

    for bad in (dict(psi_veto=-0.01), dict(psi_veto="near"), dict(psi_veto_points=0)):
        with pytest.raises(ValueError, match="psi_veto"):
            dataclasses.replace(cfg, **bad)
    assert PlannerConfig().psi_veto == 0.005  # on by default

    # A search that scores ψ at every node vetoes the same pairs there, whatever the node has removed.
    per_node = dataclasses.replace(vetoing, psi_mirror=False, reuse_prehensile=False)
    trusting = planner.Planner((psi, net_cfg), phi, dataclasses.replace(per_node, psi_veto=None))
    node = planner.Planner((psi, net_cfg), phi, per_node)
    data = node._data(clouds, None)
    removed = jnp.zeros(12, bool).at[int(np.argmax(blocked.sum((0, 2))))].set(True)
    raw = np.asarray(jax.jit(trusting.evaluator.prehensile.score)(trusting.params, data, removed))
    vetoed = np.asarray(jax.jit(node.evaluator.prehensile.score)(node.params, data, removed))
    assert (vetoed[blocked] == 0).all() and (raw[blocked] > 0.5).any()
    np.testing.assert_array_equal(vetoed[~blocked], raw[~blocked])


def _oracle_batch(specs):
    s, k = 12, 7
    tables = np.ones((len(specs), s, s, k), np.float32)
    for b, spec in enumerate(specs):
        t = oracle.pair_table(spec)
        tables[b, : t.shape[0], : t.shape[1]] = t
    return SearchInput(valid=jnp.stack([jnp.arange(s) < x.num_objects for x in specs]),
                       target=jnp.array([x.target for x in specs], jnp.int32),
                       removed=jnp.zeros((len(specs), s), bool), data=OracleData(table=jnp.asarray(tables)))


@pytest.mark.slow
def test_transpositions_keep_the_plans_and_save_evaluations(random_scenes):
    import functools

    import jax

    inp = _oracle_batch(random_scenes)
    keys = jax.random.split(jax.random.key(1), len(random_scenes))
    plans = {}
    for table in (True, False):
        cfg = SearchConfig(num_simulations=24, transpositions=table)
        plans[table] = jax.device_get(jax.jit(functools.partial(search_mod.search_batch, ORACLE_EVALUATOR, cfg))(
            None, inp, keys))
    with_table, without = plans[True], plans[False]
    for field in ("objects", "views", "length", "target_view", "found", "value", "num_nodes"):
        np.testing.assert_array_equal(getattr(with_table, field), getattr(without, field), err_msg=field)
    assert (with_table.num_evaluations <= without.num_evaluations).all()
    assert with_table.num_evaluations.sum() < 0.6 * without.num_evaluations.sum()


@pytest.mark.parametrize("step", [0, 2])
def test_packed_evaluations_equal_one_by_one(random_scenes, step):
    """evaluate_many packs the scenes that need a node evaluated into calls of a few scenes: each gets what
    evaluate gives it alone, the others zeros, whichever calls the count takes (one width padded, or the widest
    that the rest fills); packing_width follows eval_states."""
    import dataclasses

    import jax

    specs = random_scenes[:5]
    inp = _oracle_batch(specs)
    ev = dataclasses.replace(ORACLE_EVALUATOR, priority=dataclasses.replace(ORACLE_EVALUATOR.priority, states=12))
    cfg = SearchConfig(eval_states=48, packing_step=step)
    assert batching.packing_width(ev, cfg, 5) == 4 and batching.packing_width(ev, cfg, 1) == 1
    assert batching.packing_width(ORACLE_EVALUATOR, cfg, 5) == 5
    removed = jnp.zeros((5, 12), bool).at[:, 0].set(True).at[1, 3].set(True)
    want = [batching.evaluate(ev, cfg, None, jax.tree.map(lambda x: x[b], inp), removed=removed[b],
                              root_scores=inp.data.table[b])
            for b in range(5)]
    assert all(int(w.priority_states) == 12 for w in want)
    share = dataclasses.replace(ev, priority=dataclasses.replace(ev.priority, states=3))  # a group scorer's share: `evaluate` still scores 12
    assert int(batching.evaluate(share, cfg, None, jax.tree.map(lambda x: x[0], inp), removed=removed[0],
                                 root_scores=inp.data.table[0]).priority_states) == 12
    many = jax.jit(lambda need: batching.evaluate_many(ev, cfg, None, inp, removed=removed,
                                                             root_scores=inp.data.table, need=need))
    # Counts 0, 1, 3 (a call of 2 and one of 1 with step 2), 4 (one full call) and 5 (a full call and one more).
    for need in ([0, 0, 0, 0, 0], [0, 0, 0, 1, 0], [1, 0, 1, 1, 0], [1, 1, 0, 1, 1], [1, 1, 1, 1, 1]):
        got = many(jnp.array(need, bool))
        for b in range(5):
            for field in ("prehensile", "best_view", "priority", "actions", "target_ok", "priority_states"):
                g, w = np.asarray(getattr(got, field)[b]), np.asarray(getattr(want[b], field))
                np.testing.assert_array_equal(g, w if need[b] else np.zeros_like(w),
                                              err_msg=f"{field} of scene {b}, need {need}")


@pytest.mark.slow
def test_packing_widths_and_their_plans(random_scenes):
    """The call widths step down to one scene (or stay one width with step 0), and the search plans the same
    scenes the same way with either packing."""
    import functools

    import jax

    assert batching.packing_widths(85, 4) == (85, 21, 5, 1)
    assert batching.packing_widths(16, 2) == (16, 8, 4, 2, 1)
    assert batching.packing_widths(85, 0) == (85,) and batching.packing_widths(1, 4) == (1,)
    calls = lambda widths, left: [widths[int(batching.next_call(widths, jnp.int32(n)))] for n in left]
    assert calls((85, 21, 5, 1), [200, 85, 84, 21, 20, 5, 4, 1]) == [85, 85, 21, 21, 5, 5, 1, 1]
    assert calls((4,), [9, 4, 3, 1]) == [4, 4, 4, 4]
    specs = random_scenes[::4]
    inp, keys = _oracle_batch(specs), jax.random.split(jax.random.key(3), len(specs))
    plans = []
    for step in (0, 2):
        cfg = SearchConfig(num_simulations=12, packing_step=step)
        plans.append(jax.device_get(jax.jit(functools.partial(search_mod.search_batch, ORACLE_EVALUATOR, cfg))(
            None, inp, keys)))
    for field in ("objects", "views", "length", "target_view", "found", "value", "num_nodes", "num_evaluations"):
        np.testing.assert_array_equal(getattr(plans[0], field), getattr(plans[1], field), err_msg=field)
    assert plans[0].found.any() and plans[0].length.max() >= 2
    with pytest.raises(ValueError, match="eval_states"):
        SearchConfig(eval_states=-1)
    for bad in (1, -2):
        with pytest.raises(ValueError, match="packing_step"):
            SearchConfig(packing_step=bad)


def test_allowed_moves_are_the_only_moves_planned(random_scenes):
    spec = random_scenes[9]
    n, k = spec.num_objects, len(PLANNER.angles)
    free = PLANNER.plan(None, spec.target, scene=spec)
    assert free.found
    everything = np.ones((n, n, k), bool)
    same = PLANNER.plan(None, spec.target, scene=spec, allowed=everything)
    assert (same.objects, same.views, same.target_view) == (free.objects, free.views, free.target_view)
    # Forbid the target from the viewpoint it was planned from: another viewpoint (or more relocations) instead.
    allowed = everything.copy()
    allowed[spec.target, spec.target, free.target_view] = False
    other = PLANNER.plan(None, spec.target, scene=spec, allowed=allowed)
    assert other.found and other.target_view != free.target_view
    # A pair: the target may not pass its first blocker (nor anything, from every viewpoint): no plan.
    allowed = everything.copy()
    allowed[spec.target, :, :] = False
    assert not PLANNER.plan(None, spec.target, scene=spec, allowed=allowed).found
    if free.objects:  # the first relocated object may not be moved from its planned viewpoint
        allowed = everything.copy()
        allowed[free.objects[0], :, free.views[0]] = False
        again = PLANNER.plan(None, spec.target, scene=spec, allowed=allowed)
        assert (free.objects[0], free.views[0]) not in list(zip(again.objects, again.views))
    with pytest.raises(ValueError, match=r"allowed must be \[N, N, 7\]"):
        PLANNER.plan(None, spec.target, scene=spec, allowed=np.ones((n, k), bool))
    with pytest.raises(ValueError, match="bool table"):
        PLANNER.plan(None, spec.target, scene=spec, allowed=np.ones((n, n, k)))
    with pytest.raises(ValueError, match="one table"):
        PLANNER.plan_batch([None], [spec.target], scenes=[spec], allowed=[])


def test_the_episode_gives_a_limited_executors_moves_to_gp3(random_scenes):
    spec = random_scenes[9]
    free = PLANNER.plan(None, spec.target, scene=spec)
    calls = []

    class OneViewShut:
        """The kinematic executor on a robot that cannot take the target from its first planned viewpoint."""

        def __call__(self, scene, present, obj, view, angles):
            return episode.kinematic_executor(scene, present, obj, view, angles)

        def allowed_moves(self, present, angles):
            calls.append(present.copy())
            a = np.ones((spec.num_objects, spec.num_objects, len(angles)), bool)
            a[spec.target, spec.target, free.target_view] = False
            return a

    result = episode.run_episode(spec, PLANNER, executor=OneViewShut())
    assert result.success and len(calls) == result.pick_and_places
    assert (spec.target, free.target_view) not in result.moves
    off = episode.run_episode(spec, PLANNER, executor=OneViewShut(), robot_limits=False)
    assert off.success and off.moves[-1] == (spec.target, free.target_view)
